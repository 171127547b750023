"""The formation index (eq. 33) over named windows of a run, and the re-forming after each
obstacle: what summary.json reports under ``index_windows`` and ``obstacle_passes``.

The paper averages I(t) over a fixed number of iterations and gives no step size, so its
means cannot be matched sample for sample; these windows say what a mean covers:

* ``whole``: every sample, take-off and form-up included;
* ``after_form_up``: from the *form-up moment*, the first sample at which every vehicle is
  past take-off and every follower is within ``formed_within_m`` of its guidance point;
* ``fixed``: the first ``duration_s`` of the run (scenario key ``index.duration_s``), the
  same span for every strategy, as the paper's fixed iteration count;
* ``cruise``: after form-up, while no vehicle has an obstacle in range (within ``r + rho0``
  of its axis and below its top: where repulsion can act), at least ``settle_s`` after one
  last had, and while the leader is farther than ``approach_m`` from the target;
* ``approach``: the leader within ``approach_m`` of the target (it brakes to arrive).

**Passing an obstacle.** The leader passes obstacle ``m`` at the first sample, after some
vehicle first had it in range, at which its axis is no longer ahead of the leader:
``(c - X_0) . (T - X_0) <= 0`` horizontally, with ``T`` the mission target. The re-forming
time is the time from the pass to the first sample from which ``|I(t)| <= recovered_m``
holds until the *next event*: the next pass, the moment an obstacle not in range at the
pass comes in range, or the approach (``clear_s`` is that span). A pass with
``clear_s < settle_s`` is followed by the next avoidance before it had the allowed time, so
the requirement (re-formed within ``settle_s``) is judged on the passes with
``clear_s >= settle_s``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _stats(index: np.ndarray, t: np.ndarray, mask: np.ndarray, dt: float) -> dict[str, Any]:
    """Mean, mean of abs, largest abs and span of I(t) over the samples in ``mask``."""
    if not mask.any():
        return {"start_s": None, "end_s": None, "seconds": 0.0, "mean": None,
                "abs_mean": None, "max_abs": None}
    values = index[mask]
    times = t[mask]
    return {
        "start_s": float(times[0]),
        "end_s": float(times[-1]),
        "seconds": float(mask.sum() * dt),
        "mean": float(values.mean()),
        "abs_mean": float(np.abs(values).mean()),
        "max_abs": float(np.abs(values).max()),
    }


def in_range(positions: np.ndarray, obstacles: np.ndarray, rho0: np.ndarray,
             half_height_m: float) -> np.ndarray:
    """(T, M) bool: some vehicle within ``r + rho0`` of obstacle ``m``'s axis (horizontally)
    and below its top (``z - half_height <= h``): where its repulsion can act."""
    out = np.zeros((positions.shape[0], obstacles.shape[0]), dtype=bool)
    for m, (x, y, h, r) in enumerate(obstacles):
        reach = np.hypot(positions[:, :, 0] - x, positions[:, :, 1] - y) <= r + rho0[m]
        out[:, m] = (reach & (positions[:, :, 2] - half_height_m <= h)).any(axis=1)
    return out


def form_up_index(positions: np.ndarray, guidance: np.ndarray, formed: np.ndarray,
                  within_m: float) -> int | None:
    """First sample at which every vehicle is past take-off (``formed`` (T,) bool) and every
    follower is within ``within_m`` of its guidance point; None if never."""
    errors = np.linalg.norm(positions[:, 1:] - guidance[:, 1:], axis=2)
    worst = errors.max(axis=1) if errors.shape[1] else np.zeros(len(errors))
    hits = np.flatnonzero(formed & (worst <= within_m))
    return int(hits[0]) if hits.size else None


def _recovery(index: np.ndarray, t: np.ndarray, start: int, end: int, within: float):
    """Seconds from sample ``start`` to the first sample from which ``|I| <= within`` holds
    through sample ``end`` (inclusive); None if ``|I(end)| > within``."""
    outside = np.flatnonzero(np.abs(index[start:end + 1]) > within)
    if not outside.size:
        return 0.0
    last = start + int(outside[-1])
    if last >= end:
        return None
    return float(t[last + 1] - t[start])


def obstacle_passes(index: np.ndarray, t: np.ndarray, positions: np.ndarray,
                    ranged: np.ndarray, obstacles: np.ndarray, target: np.ndarray,
                    approach: int, recovered_m: float) -> list[dict[str, Any]]:
    """The leader's passes of the obstacles some vehicle had in range, in time order, each
    with its re-forming time (module docstring); ``approach``: first sample of the approach
    (or the number of samples)."""
    leader = positions[:, 0, :2]
    ahead = np.sum((obstacles[None, :, :2] - leader[:, None, :])
                   * (target[:2] - leader)[:, None, :], axis=2)  # (T, M)
    found = []
    for m in range(obstacles.shape[0]):
        first = np.flatnonzero(ranged[:, m])
        if not first.size:
            continue
        behind = np.flatnonzero(ahead[first[0]:, m] <= 0.0)
        if behind.size:
            found.append((int(first[0] + behind[0]), m))
    found.sort()
    out = []
    last = len(t) - 1
    for j, (k, m) in enumerate(found):
        end = min(approach, last + 1) - 1
        if j + 1 < len(found):
            end = min(end, found[j + 1][0])
        new = np.flatnonzero((ranged[k + 1:] & ~ranged[k]).any(axis=1))
        if new.size:
            end = min(end, k + int(new[0]))
        end = max(end, k)
        out.append({
            "obstacle": m,
            "pass_s": float(t[k]),
            "clear_s": float(t[end] - t[k]),
            "reformed_after_s": _recovery(index, t, k, end, recovered_m),
        })
    return out


def window_masks(t: np.ndarray, positions: np.ndarray, guidance: np.ndarray,
                 phases_formed: np.ndarray, obstacles: np.ndarray, rho0: np.ndarray,
                 target: np.ndarray, half_height_m: float, windows: Any):
    """``(formed, after, cruise, approach, ranged)``: the form-up sample (None: never), the
    (T,) masks of the ``after_form_up`` and ``cruise`` windows, the first sample of the
    approach (T: none) and the (T, M) obstacles in range (arguments: :func:`index_windows`)."""
    n_t = len(t)
    samples = np.arange(n_t)
    ranged = in_range(positions, obstacles, rho0, half_height_m)
    any_range = ranged.any(axis=1)
    since = np.full(n_t, math.inf)  # seconds since an obstacle was last in range
    last = -math.inf
    for k in range(n_t):
        if any_range[k]:
            last = t[k]
        since[k] = t[k] - last
    to_target = np.linalg.norm(positions[:, 0] - target, axis=1)
    near = np.flatnonzero(to_target <= windows.approach_m)
    approach = int(near[0]) if near.size else n_t
    formed = form_up_index(positions, guidance, phases_formed, windows.formed_within_m)
    after = samples >= (formed if formed is not None else n_t)
    cruise = after & ~any_range & (since >= windows.settle_s) & (samples < approach)
    return formed, after, cruise, approach, ranged


def index_windows(index: np.ndarray, t: np.ndarray, positions: np.ndarray,
                  guidance: np.ndarray, phases_formed: np.ndarray, obstacles: np.ndarray,
                  rho0: np.ndarray, target: np.ndarray, half_height_m: float,
                  windows: Any) -> dict[str, Any]:
    """The windows of the module docstring for one run -> a JSON-ready mapping.

    ``index`` (T,): I(t); ``phases_formed`` (T,) bool: every vehicle past take-off;
    ``windows``: the scenario's :class:`gcs.sim.scenario.IndexWindows`.
    """
    n_t = len(t)
    dt = float(t[1] - t[0]) if n_t > 1 else 0.0
    samples = np.arange(n_t)
    formed, after, cruise, approach, ranged = window_masks(
        t, positions, guidance, phases_formed, obstacles, rho0, target, half_height_m, windows)
    result = {
        "formed_within_m": windows.formed_within_m,
        "form_up_s": float(t[formed]) if formed is not None else None,
        "whole": _stats(index, t, samples >= 0, dt),
        "after_form_up": _stats(index, t, after, dt),
        "cruise": _stats(index, t, cruise, dt),
        "approach": _stats(index, t, samples >= approach, dt),
    }
    if windows.duration_s is not None:
        fixed = _stats(index, t, t <= windows.duration_s + 1e-9, dt)
        fixed["complete"] = bool(n_t and t[-1] >= windows.duration_s - 1e-9)
        result["fixed"] = fixed
    passes = obstacle_passes(index, t, positions, ranged, obstacles, target, approach,
                             windows.recovered_m)
    judged = [p for p in passes if p["clear_s"] >= windows.settle_s]
    result["passes"] = passes
    result["reformed_within_settle"] = all(
        p["reformed_after_s"] is not None and p["reformed_after_s"] <= windows.settle_s
        for p in judged
    )
    return result

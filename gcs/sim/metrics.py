"""Flight metrics: the formation performance index (eq. 33) and the safety figures.

Inputs are a run's samples: ``t`` (T,) [s], ``positions`` and ``guidance`` (T, N, 3) [m; ENU]
(guidance row of the leader, vehicle 0, = its own position, see
:func:`gcs.guidance.formation.guidance_points`), obstacles (M, 4) as in :mod:`gcs.guidance.apf`.
Time means are
sample means (the logger samples at the fixed outer-loop rate). Memory stays O(T N + N M):
the pairwise figures sweep the vehicles sorted along one axis, never an N x N matrix.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from gcs.guidance.apf import OB_H, OB_R, OB_X, OB_Y


@dataclass(frozen=True)
class FlightMetrics:
    """The figures of one run; :meth:`as_dict` is JSON-ready."""

    formation_index_mean: float  #: time mean of I(t), eq. 33 (signed, as the paper) [m]
    formation_index_abs_mean: float  #: time mean of |I(t)| [m]
    rms_guidance_error_m: list[float]  #: per follower (vehicles 1..N-1) RMS ||X_i - G_i||
    min_clearance_m: float | None  #: smallest clearance to any obstacle surface (None: never)
    min_clearance_per_obstacle_m: list[float | None]  #: per obstacle, while below its top
    min_separation_m: float | None  #: smallest distance between two vehicles (None: N < 2)
    path_length_m: list[float]  #: per vehicle
    time_to_target_s: float | None  #: first t with the leader within the radius (None: never)
    obstacle_contacts: int  #: (vehicle, obstacle) contact events: clearance < 0 below the top
    vehicle_contacts: int  #: (vehicle, vehicle) events closer than the collision distance
    collisions: int  #: obstacle_contacts + vehicle_contacts (none allowed)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def formation_index(positions: np.ndarray, guidance: np.ndarray) -> np.ndarray:
    """Eq. 33: ``I(t) = sum_i (||X_0 - X_i|| - ||X_0 - G_i||)`` over followers -> (T,) [m]."""
    leader = positions[:, :1, :]
    actual = np.linalg.norm(leader - positions[:, 1:, :], axis=2)
    ideal = np.linalg.norm(leader - guidance[:, 1:, :], axis=2)
    return np.sum(actual - ideal, axis=1)


@njit(cache=True)
def obstacle_clearances(positions: np.ndarray, obstacles: np.ndarray, half_height: float):
    """``(min clearance per obstacle (M,), contact events)``.

    Clearance = horizontal distance to the cylinder surface, counted while
    ``z - half_height <= h`` (inf if never); a contact event starts when a vehicle gets a
    negative clearance below the top and was not in contact with that obstacle the sample
    before.
    """
    n_t, n, m = positions.shape[0], positions.shape[1], obstacles.shape[0]
    best = np.full(m, np.inf)
    touching = np.zeros((n, m), dtype=np.bool_)
    events = 0
    for k in range(n_t):
        for i in range(n):
            x, y, z = positions[k, i, 0], positions[k, i, 1], positions[k, i, 2]
            for o in range(m):
                below = z - half_height <= obstacles[o, OB_H]
                clearance = math.hypot(x - obstacles[o, OB_X], y - obstacles[o, OB_Y])
                clearance -= obstacles[o, OB_R]
                if below:
                    best[o] = min(best[o], clearance)
                contact = below and clearance < 0.0
                if contact and not touching[i, o]:
                    events += 1
                touching[i, o] = contact
    return best, events


@njit(cache=True)
def _close_pairs(p: np.ndarray, threshold: float):
    """``(min distance, sorted keys i * N + j of the pairs closer than threshold)``.

    Sweep along the axis of largest spread: a pair can only be closer than the current best
    (or the threshold) if its coordinates along that axis are.
    """
    n = p.shape[0]
    axis, spread = 0, -1.0
    for a in range(3):
        if n and p[:, a].max() - p[:, a].min() > spread:
            axis, spread = a, p[:, a].max() - p[:, a].min()
    order = np.argsort(p[:, axis], kind="mergesort")
    best = np.inf
    keys = []
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            if p[j, axis] - p[i, axis] > max(best, threshold):
                break
            d = math.sqrt(
                (p[i, 0] - p[j, 0]) ** 2 + (p[i, 1] - p[j, 1]) ** 2 + (p[i, 2] - p[j, 2]) ** 2
            )
            best = min(best, d)
            if d < threshold:
                keys.append(min(i, j) * n + max(i, j))
    out = np.empty(len(keys), dtype=np.int64)
    for k in range(len(keys)):
        out[k] = keys[k]
    return best, np.sort(out)


@njit(cache=True)
def separations(positions: np.ndarray, collision_distance: float):
    """``(min separation over all samples, contact events)``; an event starts when a pair is
    closer than ``collision_distance`` and was not the sample before."""
    best = np.inf
    previous = np.empty(0, dtype=np.int64)
    events = 0
    for k in range(positions.shape[0]):
        d, current = _close_pairs(positions[k], collision_distance)
        best = min(best, d)
        for key in current:
            at = np.searchsorted(previous, key)
            if at == previous.shape[0] or previous[at] != key:
                events += 1
        previous = current
    return best, events


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def compute_metrics(
    t: np.ndarray,
    positions: np.ndarray,
    guidance: np.ndarray,
    obstacles: np.ndarray,
    mission_target: np.ndarray,
    half_height_m: float,
    target_radius_m: float = 2.0,
    collision_distance_m: float = 0.4,
) -> FlightMetrics:
    """All figures of one run (vehicle 0 is the leader); see :class:`FlightMetrics`."""
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    guidance = np.asarray(guidance, dtype=np.float64)
    obstacles = np.ascontiguousarray(obstacles, dtype=np.float64).reshape(-1, 4)
    if positions.ndim != 3 or positions.shape[0] == 0 or positions.shape != guidance.shape:
        raise ValueError("positions and guidance must both be (T, N, 3) with T >= 1")
    index = formation_index(positions, guidance)
    errors = np.linalg.norm(positions[:, 1:] - guidance[:, 1:], axis=2)
    clearance, obstacle_events = obstacle_clearances(positions, obstacles, half_height_m)
    separation, pair_events = separations(positions, collision_distance_m)
    to_target = np.linalg.norm(positions[:, 0] - np.asarray(mission_target), axis=1)
    arrived = np.flatnonzero(to_target <= target_radius_m)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=2)
    return FlightMetrics(
        formation_index_mean=float(np.mean(index)),
        formation_index_abs_mean=float(np.mean(np.abs(index))),
        rms_guidance_error_m=np.sqrt(np.mean(errors**2, axis=0)).tolist(),
        min_clearance_m=_finite_or_none(np.min(clearance, initial=np.inf)),
        min_clearance_per_obstacle_m=[_finite_or_none(c) for c in clearance],
        min_separation_m=_finite_or_none(separation),
        path_length_m=np.sum(steps, axis=0).tolist(),
        time_to_target_s=float(t[arrived[0]]) if arrived.size else None,
        obstacle_contacts=int(obstacle_events),
        vehicle_contacts=int(pair_events),
        collisions=int(obstacle_events + pair_events),
    )

"""The safety envelope every setpoint passes before it leaves the station.

The optimal APF (eq. 25-32) is a stiff field: the repulsion grows as ``1/rho^2`` scaled by
``||X - X_target||^n`` (eq. 26-27), so near a surface or another vehicle ``X + F_total``
(eq. 28) can lie hundreds of metres away, and two vehicles that report the same point give
``F`` of order ``1e10`` m. Any setpoint is therefore bounded here, inside the setpoint kernels
(:mod:`gcs.guidance.outer_loop`), so the in-process engine and every ground-station agent
clamp the same values to the same bits:

1. :func:`bounded_step`: the APF output ``F = X_ref - X`` (the reference's distance from the
   point the field was evaluated at), vertically at most ``max_step_z_m`` and, for a
   follower, horizontally at most ``max_step_xy_m`` (direction kept); the leader's horizontal
   ``F`` is the attraction of a target hundreds of metres away and sets only a direction and
   a braking speed (:func:`gcs.guidance.keeping.setpoint_of` caps its speed and puts its
   position one tick ahead), which step 2 bounds; a non-finite ``F`` becomes 0 (hold) and is
   counted;
2. :func:`bounded_setpoint`: the position setpoint at most ``max_lead_xy_m`` /
   ``max_lead_z_m`` from the vehicle's current position, inside the geofence (an ENU box)
   and between ``min_alt_m`` and ``max_alt_m``; the velocity setpoint horizontally at most
   ``max_speed_mps`` and vertically ``max_climb_mps``; a non-finite value makes the
   setpoint "hold the current position at rest" (counted).

Every clamp is counted per vehicle and kind (``CLAMP_*`` columns of the ``clamps`` array the
kernels are given); ``summary.json`` reports the sums. The limits come from the scenario key
``envelope`` (:class:`EnvelopeConfig`), resolved against the scenario by
:func:`envelope_array` (``ENV_*`` layout). Their defaults bind only where the field is stiff:
the paper's lockstep runs stay within them (docs/outer-loop.md gives the figures).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

(ENV_STEP_XY, ENV_STEP_Z, ENV_LEAD_XY, ENV_LEAD_Z, ENV_SPEED, ENV_CLIMB, ENV_ALT_MIN,
 ENV_ALT_MAX, ENV_X_MIN, ENV_X_MAX, ENV_Y_MIN, ENV_Y_MAX) = range(12)
ENV_SIZE = 12
#: The kinds of clamp counted (columns of the kernels' ``clamps`` array).
CLAMP_STEP, CLAMP_LEAD, CLAMP_SPEED, CLAMP_ALTITUDE, CLAMP_FENCE, CLAMP_NONFINITE = range(6)
CLAMP_KINDS = ("step", "lead", "speed", "altitude", "fence", "nonfinite")


@dataclass(frozen=True)
class EnvelopeConfig:
    """Scenario key ``envelope``: the bounds of every setpoint (module docstring)."""

    max_step_xy_m: float = 30.0  #: horizontal |F| of the APF (eq. 28), followers [m]
    max_step_z_m: float = 9.0  #: vertical |F| [m]
    max_lead_xy_m: float = 40.0  #: horizontal distance of the position setpoint from X [m]
    max_lead_z_m: float = 10.0  #: vertical distance of the position setpoint from X [m]
    max_speed_mps: float = 8.0  #: horizontal velocity setpoint [m/s]
    #: vertical velocity setpoint [m/s] (a follower's is its guide's climb rate, up to 15 m/s
    #: in the take-off of the paper's vehicle)
    max_climb_mps: float = 20.0
    min_alt_m: float = 0.0  #: lowest position setpoint, scenario z [m]
    #: highest position setpoint, scenario z [m]; None: the highest take-off point or target
    #: plus ``alt_margin_m``
    max_alt_m: float | None = None
    alt_margin_m: float = 5.0  #: see ``max_alt_m`` [m]
    #: the geofence ``[x_min, x_max, y_min, y_max]`` [m; ENU]; None: the box around the
    #: starts, the target and the obstacles grown by ``fence_margin_m``
    fence_m: tuple[float, float, float, float] | None = None
    fence_margin_m: float = 100.0  #: see ``fence_m`` [m]
    #: false: no bound at all (the paper's method has no envelope; ``profile=paper`` sets
    #: it); a non-finite setpoint still becomes "hold" and is counted
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("max_step_xy_m", "max_step_z_m", "max_lead_xy_m", "max_lead_z_m",
                     "max_speed_mps", "max_climb_mps"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("alt_margin_m", "fence_margin_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_alt_m is not None and not self.max_alt_m > self.min_alt_m:
            raise ValueError(f"max_alt_m must be > min_alt_m ({self.min_alt_m}), got "
                             f"{self.max_alt_m}")
        if self.fence_m is not None:
            x0, x1, y0, y1 = self.fence_m
            if not (x1 > x0 and y1 > y0):
                raise ValueError(f"fence_m must be [x_min, x_max, y_min, y_max] with min < max, "
                                 f"got {list(self.fence_m)}")


def envelope_array(env: EnvelopeConfig, points: np.ndarray, obstacles: np.ndarray,
                   top_m: float) -> np.ndarray:
    """The kernels' parameters (``ENV_*`` layout) of ``env`` for a scenario whose starts,
    take-off points and target are ``points`` (K, 3) and obstacles ``obstacles`` (M, 4 rows
    x, y, height, radius); ``top_m``: the highest point the mission flies to (take-off points,
    target) for the default ``max_alt_m``. ``env.enabled`` false: every bound infinite."""
    if not env.enabled:
        inf = math.inf
        return np.array([inf] * 6 + [-inf, inf, -inf, inf, -inf, inf], dtype=np.float64)
    max_alt = env.max_alt_m if env.max_alt_m is not None else top_m + env.alt_margin_m
    if env.fence_m is not None:
        x0, x1, y0, y1 = env.fence_m
    else:
        xs = [*points[:, 0].tolist(), *(obstacles[:, 0] - obstacles[:, 3]).tolist(),
              *(obstacles[:, 0] + obstacles[:, 3]).tolist()]
        ys = [*points[:, 1].tolist(), *(obstacles[:, 1] - obstacles[:, 3]).tolist(),
              *(obstacles[:, 1] + obstacles[:, 3]).tolist()]
        grow = env.fence_margin_m
        x0, x1, y0, y1 = min(xs) - grow, max(xs) + grow, min(ys) - grow, max(ys) + grow
    return np.array([env.max_step_xy_m, env.max_step_z_m, env.max_lead_xy_m, env.max_lead_z_m,
                     env.max_speed_mps, env.max_climb_mps, env.min_alt_m, max_alt,
                     x0, x1, y0, y1], dtype=np.float64)


def clamp_counts(clamps: np.ndarray) -> dict[str, int]:
    """The clamps of every vehicle summed per kind, ``{kind: count}`` (summary.json)."""
    sums = np.asarray(clamps).sum(axis=0).tolist()
    return {kind: int(count) for kind, count in zip(CLAMP_KINDS, sums, strict=True)}


@njit(cache=True, error_model="numpy", inline="always")
def _finite3(v) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@njit(cache=True, error_model="numpy", inline="always")
def _shorten(x: float, y: float, limit: float):
    """``(x, y)`` shortened to length ``limit`` if longer, and whether it was."""
    length = math.sqrt(x * x + y * y)
    if length > limit:
        return x * (limit / length), y * (limit / length), True
    return x, y, False


@njit(cache=True, error_model="numpy", inline="always")
def _within(v: float, lo: float, hi: float):
    """``v`` clamped to ``[lo, hi]`` and whether it was outside."""
    if v < lo:
        return lo, True
    if v > hi:
        return hi, True
    return v, False


@njit(cache=True, error_model="numpy")
def bounded_step(i: int, probe, ref, env: np.ndarray, clamps: np.ndarray):
    """Vehicle ``i``'s APF reference ``ref`` (eq. 28: ``probe + F``) with ``F`` bounded
    (module docstring, step 1); counts into ``clamps[i]``. A 3-tuple."""
    fx, fy, fz = ref[0] - probe[0], ref[1] - probe[1], ref[2] - probe[2]
    if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        clamps[i, CLAMP_NONFINITE] += 1
        return probe[0], probe[1], probe[2]
    cut = False
    if i > 0:
        fx, fy, cut = _shorten(fx, fy, env[ENV_STEP_XY])
    fz, cut_z = _within(fz, -env[ENV_STEP_Z], env[ENV_STEP_Z])
    if not (cut or cut_z):
        return ref[0], ref[1], ref[2]
    clamps[i, CLAMP_STEP] += 1
    return probe[0] + fx, probe[1] + fy, probe[2] + fz


@njit(cache=True, error_model="numpy")
def bounded_setpoint(i: int, x, pos, vel, env: np.ndarray, clamps: np.ndarray):
    """Vehicle ``i``'s ``(position, velocity)`` setpoint (two 3-tuples) inside the envelope
    (module docstring, step 2), ``x`` its current position; counts into ``clamps[i]``."""
    if not (_finite3(pos) and _finite3(vel)):
        clamps[i, CLAMP_NONFINITE] += 1
        if not _finite3(x):  # (nothing known to hold: the envelope's lowest safe point)
            return (0.5 * (env[ENV_X_MIN] + env[ENV_X_MAX]),
                    0.5 * (env[ENV_Y_MIN] + env[ENV_Y_MAX]), env[ENV_ALT_MIN]), (0.0, 0.0, 0.0)
        return (x[0], x[1], x[2]), (0.0, 0.0, 0.0)
    px, py, pz = pos
    dx, dy, lead = _shorten(px - x[0], py - x[1], env[ENV_LEAD_XY])
    dz, lead_z = _within(pz - x[2], -env[ENV_LEAD_Z], env[ENV_LEAD_Z])
    if lead or lead_z:
        clamps[i, CLAMP_LEAD] += 1
        px, py, pz = x[0] + dx, x[1] + dy, x[2] + dz
    px, out_x = _within(px, env[ENV_X_MIN], env[ENV_X_MAX])
    py, out_y = _within(py, env[ENV_Y_MIN], env[ENV_Y_MAX])
    if out_x or out_y:
        clamps[i, CLAMP_FENCE] += 1
    pz, out_z = _within(pz, env[ENV_ALT_MIN], env[ENV_ALT_MAX])
    if out_z:
        clamps[i, CLAMP_ALTITUDE] += 1
    vx, vy, fast = _shorten(vel[0], vel[1], env[ENV_SPEED])
    vz, climb = _within(vel[2], -env[ENV_CLIMB], env[ENV_CLIMB])
    if fast or climb:
        clamps[i, CLAMP_SPEED] += 1
    return (px, py, pz), (vx, vy, vz)

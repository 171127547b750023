"""Formation keeping: how a vehicle's APF output becomes the setpoint it flies (section II.D).

The optimal APF gives every vehicle ``F_total`` (eq. 28). Section II.D scales its X and Y
components to keep the formation (:func:`xy_scale`: the leader's are divided by
``leader_slowdown`` when the formation is stretched, a lagging follower's multiplied by
``follower_speedup``) and adds the result to the position: ``X_ref = X + F``. This module
then turns ``(X, F)`` into the position and velocity setpoint a vehicle accepts over
SET_POSITION_TARGET_LOCAL_NED (:func:`setpoint_of`):

* **leader, cruise speed** (``leader_speed_fraction > 0``): the horizontal ``F`` (evaluated
  ``leader_anticipation_s`` ahead along its velocity, :func:`leader_probe`) read as a
  velocity, ``v = leader_gain * F``, capped at ``leader_speed_fraction`` of the vehicles'
  cruise limit and by the braking limit ``sqrt(2 b |F| / k_att)``, sent with the position
  one outer-loop tick ahead along it (``X + v dt``).
  The leader flies the field's direction at a speed its followers can exceed: a follower
  behind its guidance point has speed left to close the gap. ``0`` gives the paper's
  ``X + F`` with no reference velocity (the far rule of the fuzzy controller then flies the
  leader at the cruise limit, as fast as any follower).
* **follower, velocity feed-forward**: its guidance point moves with its guide, so its
  reference velocity is the guide's velocity (``follower_guide_velocity``), plus
  ``follower_gain * F`` (the correction toward its guidance point and away from obstacles),
  capped at the cruise limit; the position is the paper's ``X + F``. ``follower_gain = 0``
  gives the guide's velocity alone, ``follower_guide_velocity: false`` the paper's bare
  position reference.

Every function here is a function of the vehicles' positions and velocities of this tick,
so the engine and each ground-station agent compute the same setpoints from the same inputs.
The kernels take the configuration as the float64 array of :meth:`KeepingConfig.as_array`
(``KP_*`` layout).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

(
    KP_TOO_FAR,
    KP_LEADER_SLOWDOWN,
    KP_FOLLOWER_SPEEDUP,
    KP_TRIGGER_DISTANCE,
    KP_LEADER_SPEED,
    KP_LEADER_GAIN,
    KP_LEADER_BRAKING,
    KP_FOLLOWER_GAIN,
    KP_GUIDE_VELOCITY,
    KP_SPEED_LIMIT,
    KP_LOOKAHEAD,
    KP_ANTICIPATION,
) = range(12)


@dataclass(frozen=True)
class KeepingConfig:
    """Scenario key ``keeping``: the formation-keeping rules of section II.D and the
    setpoint shaping that makes the formation converge (docs/outer-loop.md)."""

    too_far_m: float = 5.0  #: "too far" [m] (the paper gives no value)
    leader_slowdown: float = 100.0  #: the leader's X, Y force is divided by this (II.D)
    follower_speedup: float = 1.5  #: a lagging follower's X, Y force is multiplied by this (II.D)
    #: what makes the leader slow down: ``leader_distance`` (the paper: a follower is more
    #: than ``too_far_m`` farther from the leader than the formation says) or
    #: ``guidance_error`` (a follower is more than ``too_far_m`` from its guidance point)
    slowdown_trigger: Literal["leader_distance", "guidance_error"] = "guidance_error"
    #: the leader's cruise speed as a fraction of the vehicles' cruise limit
    #: (``InnerLoop.cruise_speed_mps``); 0 = the paper's ``X + F`` for the leader
    leader_speed_fraction: float = 0.8
    leader_gain_per_s: float = 1.0  #: the leader's velocity = this x its horizontal F [1/s]
    #: the leader brakes toward its goal at most this hard: its speed is at most
    #: sqrt(2 b |F| / k_att) [m/s^2] (0: no limit)
    leader_braking_mps2: float = 0.1
    #: the leader's field is evaluated this far ahead along its own velocity [s] (0: at X)
    leader_anticipation_s: float = 0.5
    follower_gain_per_s: float = 1.0  #: a follower's velocity adds this x its F [1/s] (0: off)
    follower_guide_velocity: bool = True  #: a follower's reference velocity includes its guide's

    def __post_init__(self) -> None:
        for name in ("too_far_m", "leader_slowdown", "follower_speedup", "leader_gain_per_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.leader_speed_fraction <= 1.0:
            raise ValueError(f"leader_speed_fraction must be in [0, 1], got "
                             f"{self.leader_speed_fraction}")
        for name in ("follower_gain_per_s", "leader_braking_mps2", "leader_anticipation_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def as_array(self, cruise_speed_mps: float, outer_dt_s: float, k_att: float) -> np.ndarray:
        """The kernels' parameters (``KP_*`` layout): ``cruise_speed_mps`` is the vehicles'
        horizontal speed limit, ``outer_dt_s`` the outer-loop period (the leader's
        look-ahead), ``k_att`` the attractive gain (``|F| / k_att`` is the distance to the
        goal where attraction alone acts)."""
        return np.array(
            [
                self.too_far_m,
                self.leader_slowdown,
                self.follower_speedup,
                1.0 if self.slowdown_trigger == "leader_distance" else 0.0,
                self.leader_speed_fraction * cruise_speed_mps,
                self.leader_gain_per_s,
                2.0 * self.leader_braking_mps2 / k_att,
                self.follower_gain_per_s,
                1.0 if self.follower_guide_velocity else 0.0,
                cruise_speed_mps,
                outer_dt_s,
                self.leader_anticipation_s,
            ],
            dtype=np.float64,
        )


@njit(cache=True, error_model="numpy")
def xy_scale(is_leader: bool, excess_m: float, keeping: np.ndarray) -> float:
    """Section II.D's factor on the X and Y components of ``F_total``.

    ``excess_m``: for the leader, the trigger quantity (:func:`xy_scales`); for a follower,
    its distance to its guidance point [m]. Beyond ``too_far`` the leader gets
    ``1 / leader_slowdown`` and a follower ``follower_speedup``; otherwise 1.
    """
    if excess_m <= keeping[KP_TOO_FAR]:
        return 1.0
    if is_leader:
        return 1.0 / keeping[KP_LEADER_SLOWDOWN]
    return keeping[KP_FOLLOWER_SPEEDUP]


@njit(cache=True, error_model="numpy", inline="always")
def _norm3(a: np.ndarray, i: int, b: np.ndarray, j: int) -> float:
    dx, dy, dz = a[i, 0] - b[j, 0], a[i, 1] - b[j, 1], a[i, 2] - b[j, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, error_model="numpy")
def xy_scales(positions: np.ndarray, guidance: np.ndarray, formation_distances: np.ndarray,
              keeping: np.ndarray) -> np.ndarray:
    """:func:`xy_scale` for every vehicle (vehicle 0 is the leader) -> (N,).

    A follower's quantity is its distance to its guidance point. The leader's is, with the
    ``leader_distance`` trigger, the largest ``||X_0 - X_i|| - formation_distances[i]``
    (``formation_distances``: leader-follower distances of the ideal formation, Table IV),
    else the largest follower distance to its guidance point.
    """
    n = positions.shape[0]
    out = np.empty(n)
    worst = -math.inf
    for i in range(1, n):
        error = _norm3(positions, i, guidance, i)
        out[i] = xy_scale(False, error, keeping)
        if keeping[KP_TRIGGER_DISTANCE] != 0.0:
            error = _norm3(positions, 0, positions, i) - formation_distances[i]
        worst = max(worst, error)
    out[0] = xy_scale(True, worst, keeping)
    return out


@njit(cache=True, error_model="numpy", inline="always")
def _capped(vx: float, vy: float, limit: float):
    """``(vx, vy)`` shortened to length ``limit`` if longer."""
    speed = math.sqrt(vx * vx + vy * vy)
    if speed > limit:
        return vx * (limit / speed), vy * (limit / speed)
    return vx, vy


@njit(cache=True, error_model="numpy", inline="always")
def leader_probe(x, velocity, keeping: np.ndarray):
    """Where the leader's field is evaluated: ``X`` plus ``leader_anticipation_s`` times its
    horizontal velocity when it cruises (``leader_speed_fraction > 0``), else ``X``.

    The leader follows the field's direction through an inner loop that lags about 0.5 s;
    near an obstacle the field turns within a metre (repulsion ~ 1/rho^3), so a leader
    steering by the field where it is overshoots and bounces along the obstacle. Steering by
    the field where it will be damps that.
    """
    ahead = keeping[KP_ANTICIPATION] if keeping[KP_LEADER_SPEED] > 0.0 else 0.0
    return x[0] + ahead * velocity[0], x[1] + ahead * velocity[1], x[2]


@njit(cache=True, error_model="numpy", inline="always")
def setpoint_of(i: int, x, probe, ref, guide_velocity, keeping: np.ndarray):
    """Vehicle ``i``'s ``(position, velocity)`` setpoint (two 3-tuples) from its position
    ``x``, the point its field was evaluated at (``probe``: :func:`leader_probe` for the
    leader, ``x`` for a follower), the APF reference there (``ref = probe + F``, eq. 28 with
    the II.D scales) and its guide's velocity (a follower; ignored for the leader), as the
    module docstring describes."""
    fx, fy = ref[0] - probe[0], ref[1] - probe[1]
    if i == 0:
        leader_speed = keeping[KP_LEADER_SPEED]
        if leader_speed <= 0.0:
            return ref, (0.0, 0.0, 0.0)
        gain = keeping[KP_LEADER_GAIN]
        braking = keeping[KP_LEADER_BRAKING]
        if braking > 0.0:  # v <= sqrt(2 b d) with d = |F| / k_att
            leader_speed = min(leader_speed, math.sqrt(braking * math.sqrt(fx * fx + fy * fy)))
        vx, vy = _capped(gain * fx, gain * fy, leader_speed)
        step = keeping[KP_LOOKAHEAD]
        return (x[0] + vx * step, x[1] + vy * step, ref[2]), (vx, vy, 0.0)
    follow = keeping[KP_GUIDE_VELOCITY]
    gain = keeping[KP_FOLLOWER_GAIN]
    vx = follow * guide_velocity[0] + gain * fx
    vy = follow * guide_velocity[1] + gain * fy
    if gain != 0.0:
        vx, vy = _capped(vx, vy, keeping[KP_SPEED_LIMIT])
    return ref, (vx, vy, follow * guide_velocity[2])

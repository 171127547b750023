"""Optimal artificial potential field (section II.D, eq. 25-32).

Each vehicle has its own target (the mission target for the leader, its guidance point for a
follower) and its position reference is ``X_ref = X + F_total`` (eq. 28), with the X and Y
components of ``F_total`` scaled by the formation-keeping rule
(:func:`gcs.guidance.keeping.xy_scale`).

Obstacles are vertical cylinders standing on the ground, rows ``(centre x, centre y, height
h, radius r)`` [m; ENU]. ``rho`` is the horizontal distance to the cylinder surface and
repulsion acts only if ``rho <= rho0`` and ``z - half_height <= h``. The goal-aware
repulsion ``1/2 k_rep (1/rho - 1/rho0)^2 ||X - X_target||^n`` (Ge & Cui) is written once
(:func:`_repulsion`) and used for obstacles (eq. 26) and for other vehicles (eq. 27).
The kernels take the scalar configuration as the float64 array of :meth:`ApfConfig.as_array`
(``APF_*`` layout). docs/outer-loop.md maps every equation and lists the designer's choices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

OB_X, OB_Y, OB_H, OB_R = range(4)  #: obstacle row layout (M, 4)
(
    APF_K_ATT,
    APF_K_REP,
    APF_N,
    APF_RHO_UAV,
    APF_RHO_MIN,
    APF_HALF_HEIGHT,
    APF_GOAL_FLOOR,
    APF_ESCAPE_GAIN,
    APF_ESCAPE_TURN,
) = range(9)


@dataclass(frozen=True)
class ApfConfig:
    """Scenario key ``apf``: the gains (section III), the strategies (section II.D) and the
    designer's choices that change the paper's field (each with the paper's setting; the
    ``paper`` profile sets them all, docs/outer-loop.md)."""

    k_att: float = 0.3  #: attractive gain (eq. 25) [-] (F is added to X: metres)
    k_rep: float = 0.04  #: repulsive gain (eq. 26-27)
    n: float = 2.0  #: goal-distance exponent (eq. 26-27)
    rho_uav_m: float = 4.0  #: vehicle-vehicle influence distance (eq. 27) [m], not given
    rho_min_m: float = 0.01  #: rho is floored here (inside an obstacle or a collision) [m]
    minimal_factor: float = 2.0  #: a in rho0 = a * radius (minimal avoidance)
    #: minimal rho0 is at least this: the reaction distance [m], choice (paper: 0)
    minimal_floor_m: float = 6.0
    total_margin_m: float = 20.0 - 8.0 * math.sqrt(5.0)  #: extent + this = 20 m for the V
    combined_fraction: float = 0.25  #: combined: minimal if r < this * leader-follower dist
    strategy: Literal["total", "minimal", "combined"] = "total"
    #: the leader turns at rho0: it sees each obstacle grown by rho0 - total_margin_m,
    #: choice (paper: false, eq. 26 as written for every vehicle)
    leader_turns_at_rho0: bool = True
    #: ||X - X_target|| is floored here in eq. 26-27 [m], choice (paper: 0)
    goal_floor_m: float = 100.0
    #: tangential escape around obstacles, x |F_rep1|, choice (paper: 0)
    escape_gain: float = 1.0
    #: which way the escape turns a vehicle whose goal is dead ahead (a tie of the field)
    escape_tie_turn: Literal["left", "right"] = "left"

    def __post_init__(self) -> None:
        for name in ("k_att", "k_rep", "n", "rho_uav_m", "rho_min_m", "minimal_factor"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("total_margin_m", "combined_fraction", "goal_floor_m", "escape_gain",
                     "minimal_floor_m"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def as_array(self, half_height_m: float) -> np.ndarray:
        """The kernels' parameters (``APF_*`` layout); ``half_height_m`` is the vehicle's
        (``Airframe.half_height_m``, 0.075 m for the Qdrone) used by the height rule."""
        return np.array(
            [
                self.k_att,
                self.k_rep,
                self.n,
                self.rho_uav_m,
                self.rho_min_m,
                half_height_m,
                self.goal_floor_m,
                self.escape_gain,
                1.0 if self.escape_tie_turn == "right" else -1.0,
            ],
            dtype=np.float64,
        )


@njit(cache=True, error_model="numpy", inline="always")
def _xyz(v):
    """The first three entries of a vector as a tuple (the kernels' in-register 3-vectors)."""
    return v[0], v[1], v[2]


@njit(cache=True, error_model="numpy", inline="always")
def constants(params: np.ndarray) -> tuple:
    """The ``APF_*`` array as a tuple: the inner kernels then touch no array (no refcounts)."""
    return (
        params[0], params[1], params[2], params[3], params[4], params[5],
        params[6], params[7], params[8],
    )  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def row3(a: np.ndarray, i: int):
    """Row ``i`` of an (N, 3) array as a 3-tuple (no array view: views cost refcounting)."""
    return a[i, 0], a[i, 1], a[i, 2]


@njit(cache=True, error_model="numpy", inline="always")
def _minus(a, b):
    """``a - b`` of two 3-vectors as a tuple."""
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


@njit(cache=True, error_model="numpy", inline="always")
def _array(v) -> np.ndarray:
    """A 3-tuple as a (3,) array (the public functions' return type)."""
    out = np.empty(3)
    out[0], out[1], out[2] = v[0], v[1], v[2]
    return out


@njit(cache=True, error_model="numpy")
def attractive_potential(x: np.ndarray, target: np.ndarray, params: np.ndarray) -> float:
    """Eq. 25: ``U_att = 1/2 k_att ||X - X_target||^2``."""
    return 0.5 * params[APF_K_ATT] * np.sum((x - target) ** 2)


@njit(cache=True, error_model="numpy", inline="always")
def _attraction(x, target, params: np.ndarray | tuple):
    """Eq. 29 as a 3-tuple: ``F_att = -grad U_att = -k_att (X - X_target)``."""
    k_att = params[APF_K_ATT]
    gx, gy, gz = _minus(x, target)
    return -k_att * gx, -k_att * gy, -k_att * gz


@njit(cache=True, error_model="numpy")
def attractive_force(x: np.ndarray, target: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Eq. 29: ``F_att = -grad U_att = -k_att (X - X_target)``."""
    return -params[APF_K_ATT] * (x - target)


@njit(cache=True, error_model="numpy", inline="always")
def goal_terms(x, target, params: np.ndarray | tuple):
    """``(G^n, d(G^n)/dg / (n g))`` with ``G = max(g, goal_floor)``, ``g = ||X - X_target||``.

    The floor keeps the goal-aware repulsion alive near a vehicle's own target: a follower's
    target is its guidance point, a few metres away, where ``g^n`` would switch its obstacle
    and neighbour repulsion off. Below the floor the factor is constant (gradient 0). The
    terms depend on the vehicle alone, so the kernels compute them once per vehicle.
    """
    n, floor = params[APF_N], params[APF_GOAL_FLOOR]
    gx, gy, gz = x[0] - target[0], x[1] - target[1], x[2] - target[2]
    g = math.sqrt(gx * gx + gy * gy + gz * gz)
    if g <= floor:
        return floor**n, 0.0
    return g**n, g ** (n - 2.0)


@njit(cache=True, error_model="numpy", inline="always")
def _repulsion(rho: float, rho0: float, ux: float, uy: float, uz: float, x, target, goal, params):
    """``-grad`` of ``1/2 k_rep (1/rho - 1/rho0)^2 ||X - X_target||^n`` as a 3-tuple.

    ``(ux, uy, uz) = d rho / dX``; ``goal = goal_terms(x, target)``. The first term is eq. 31
    (away from the obstacle), the second eq. 32 (toward the goal;
    ``||g||^(n-1) dg/dX = ||g||^(n-2) (X - X_target)``).
    """
    k_rep, n = params[APF_K_REP], params[APF_N]
    w = 1.0 / rho - 1.0 / rho0
    gn, gn2 = goal
    a = k_rep * w / (rho * rho) * gn
    b = -0.5 * n * k_rep * w * w * gn2
    return (
        a * ux + b * (x[0] - target[0]),
        a * uy + b * (x[1] - target[1]),
        a * uz + b * (x[2] - target[2]),
    )


@njit(cache=True, error_model="numpy", inline="always")
def _obstacle_rho(x, obstacles: np.ndarray, m: int, rho0: float, params: np.ndarray | tuple):
    """``(active, rho, ux, uy)`` of obstacle ``m``: horizontal distance to the surface and
    its gradient."""
    dx, dy = x[0] - obstacles[m, OB_X], x[1] - obstacles[m, OB_Y]
    d = math.sqrt(dx * dx + dy * dy)
    rho = max(d - obstacles[m, OB_R], params[APF_RHO_MIN])
    active = rho <= rho0 and x[2] - params[APF_HALF_HEIGHT] <= obstacles[m, OB_H]
    if d > 0.0:
        return active, rho, dx / d, dy / d
    return active, rho, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def obstacle_potential(
    x: np.ndarray, target: np.ndarray, obstacles: np.ndarray, rho0: np.ndarray, params: np.ndarray
) -> float:
    """Eq. 26 summed over the obstacles: 0 outside ``rho0`` or above the obstacle."""
    total = 0.0
    gn = goal_terms(x, target, params)[0]
    for m in range(obstacles.shape[0]):
        active, rho, _, _ = _obstacle_rho(x, obstacles, m, rho0[m], params)
        if active:
            w = 1.0 / rho - 1.0 / rho0[m]
            total += 0.5 * params[APF_K_REP] * w * w * gn
    return total


@njit(cache=True, error_model="numpy", inline="always")
def _obstacle_force(x, target, obstacles: np.ndarray, rho0: np.ndarray, goal, params):
    """Eq. 30-32 as a 3-tuple: ``F_rep = F_rep1 + F_rep2`` summed over the obstacles."""
    fx, fy, fz = 0.0, 0.0, 0.0
    for m in range(obstacles.shape[0]):
        active, rho, ux, uy = _obstacle_rho(x, obstacles, m, rho0[m], params)
        if active:
            dx, dy, dz = _repulsion(rho, rho0[m], ux, uy, 0.0, x, target, goal, params)
            fx, fy, fz = fx + dx, fy + dy, fz + dz
    return fx, fy, fz


@njit(cache=True, error_model="numpy")
def obstacle_force(
    x: np.ndarray, target: np.ndarray, obstacles: np.ndarray, rho0: np.ndarray, params: np.ndarray
) -> np.ndarray:
    """Eq. 30-32: ``F_rep = F_rep1 + F_rep2`` summed over the obstacles (in row order)."""
    goal = goal_terms(x, target, params)
    return _array(_obstacle_force(x, target, obstacles, rho0, goal, params))


@njit(cache=True, error_model="numpy", inline="always")
def _escape_force(x, target, obstacles: np.ndarray, rho0: np.ndarray, goal, params):
    """:func:`escape_force` as a 3-tuple (``goal = goal_terms(x, target)``)."""
    gain = params[APF_ESCAPE_GAIN]
    if gain == 0.0:
        return 0.0, 0.0, 0.0
    gn = goal[0]
    fx, fy = 0.0, 0.0
    for m in range(obstacles.shape[0]):
        active, rho, ux, uy = _obstacle_rho(x, obstacles, m, rho0[m], params)
        if not active:
            continue
        turn = params[APF_ESCAPE_TURN]  # +1: counter-clockwise tangent (a right turn), -1: left
        tx, ty = -turn * uy, turn * ux
        gx, gy = target[0] - x[0], target[1] - x[1]
        g = math.sqrt(gx * gx + gy * gy)
        side = 1.0 if g == 0.0 or (tx * gx + ty * gy) >= -0.05 * g else -1.0
        w = 1.0 / rho - 1.0 / rho0[m]
        magnitude = gain * params[APF_K_REP] * w / (rho * rho) * gn
        fx += side * magnitude * tx
        fy += side * magnitude * ty
    return fx, fy, 0.0


@njit(cache=True, error_model="numpy")
def escape_force(
    x: np.ndarray, target: np.ndarray, obstacles: np.ndarray, rho0: np.ndarray, params: np.ndarray
) -> np.ndarray:
    """Tangential escape around each active obstacle (beyond the paper, ``escape_gain``).

    Eq. 31 pushes straight away from the axis, so a vehicle flying head-on at an obstacle
    (the paper's cases I and II lie on the route) stalls where repulsion and attraction
    cancel: a saddle of the field. This adds ``escape_gain * |F_rep1|`` along the horizontal
    tangent of the cylinder on the side of the goal (when the goal is dead ahead, within 3
    degrees, the side of ``escape_tie_turn``), so the vehicle slides around the obstacle at
    the distance where the potential field holds it. It is not the gradient of a potential;
    ``escape_gain: 0`` gives the paper's field alone.
    """
    goal = goal_terms(x, target, params)
    return _array(_escape_force(x, target, obstacles, rho0, goal, params))


@njit(cache=True, error_model="numpy", inline="always")
def _pair_rho(x, other, params: np.ndarray | tuple):
    """``(active, rho, ux, uy, uz)`` of eq. 27: Euclidean distance and its gradient."""
    dx, dy, dz = x[0] - other[0], x[1] - other[1], x[2] - other[2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    rho = max(d, params[APF_RHO_MIN])
    if d > 0.0:
        return d <= params[APF_RHO_UAV], rho, dx / d, dy / d, dz / d
    return True, rho, 0.0, 0.0, 0.0


@njit(cache=True, error_model="numpy", inline="always")
def add_pair_force(x, target, other, goal, params: np.ndarray | tuple, f):
    """The one pairwise term of eq. 27: ``f`` plus the repulsion of vehicle ``other``."""
    active, rho, ux, uy, uz = _pair_rho(x, other, params)
    if not active:
        return f
    dx, dy, dz = _repulsion(rho, params[APF_RHO_UAV], ux, uy, uz, x, target, goal, params)
    return f[0] + dx, f[1] + dy, f[2] + dz


@njit(cache=True, error_model="numpy")
def vehicle_potential(
    x: np.ndarray, target: np.ndarray, neighbours: np.ndarray, params: np.ndarray
) -> float:
    """Eq. 27 with ``rho_uav`` in place of ``rho0`` (continuous at ``rho_uav``)."""
    total = 0.0
    gn = goal_terms(x, target, params)[0]
    for j in range(neighbours.shape[0]):
        active, rho, _, _, _ = _pair_rho(x, neighbours[j], params)
        if active:
            w = 1.0 / rho - 1.0 / params[APF_RHO_UAV]
            total += 0.5 * params[APF_K_REP] * w * w * gn
    return total


@njit(cache=True, error_model="numpy", inline="always")
def _vehicle_force(x, target, neighbours: np.ndarray, goal, params: np.ndarray | tuple):
    """:func:`vehicle_force` as a 3-tuple."""
    f = (0.0, 0.0, 0.0)
    for j in range(neighbours.shape[0]):
        f = add_pair_force(x, target, row3(neighbours, j), goal, params, f)
    return f


@njit(cache=True, error_model="numpy")
def vehicle_force(
    x: np.ndarray, target: np.ndarray, neighbours: np.ndarray, params: np.ndarray
) -> np.ndarray:
    """``F_quad = -grad U_quad`` from ``neighbours`` (K, 3), summed in the given row order
    (callers pass ascending vehicle index, as :func:`position_references` does)."""
    goal = goal_terms(x, target, params)
    return _array(_vehicle_force(x, target, neighbours, goal, params))


@njit(cache=True, error_model="numpy", inline="always")
def reference(
    x,
    target,
    obstacles: np.ndarray,
    rho0: np.ndarray,
    f_quad,
    scale_xy: float,
    goal,
    params: np.ndarray | tuple,
):
    """Eq. 28 and the position reference: ``X + (s, s, 1) * F_total`` as a 3-tuple, with
    ``F_total = F_att + F_rep + F_quad`` plus the tangential escape (:func:`escape_force`)."""
    att = _attraction(x, target, params)
    rep = _obstacle_force(x, target, obstacles, rho0, goal, params)
    esc = _escape_force(x, target, obstacles, rho0, goal, params)
    fx = (att[0] + rep[0]) + (f_quad[0] + esc[0])
    fy = (att[1] + rep[1]) + (f_quad[1] + esc[1])
    fz = (att[2] + rep[2]) + (f_quad[2] + esc[2])
    return x[0] + scale_xy * fx, x[1] + scale_xy * fy, x[2] + fz


@njit(cache=True, error_model="numpy")
def position_reference(
    x: np.ndarray,
    target: np.ndarray,
    obstacles: np.ndarray,
    rho0: np.ndarray,
    neighbour_positions: np.ndarray,
    params: np.ndarray,
    scale_xy: float,
) -> np.ndarray:
    """One vehicle's outer loop: ``X_ref = X + F_total`` (eq. 28) -> (3,) [m; ENU].

    ``neighbour_positions`` (K, 3): the other vehicles, in ascending vehicle index;
    ``scale_xy`` from :func:`gcs.guidance.keeping.xy_scale`; ``params`` from
    :meth:`ApfConfig.as_array`.
    """
    x, target, c = _xyz(x), _xyz(target), constants(params)
    goal = goal_terms(x, target, c)
    f_quad = _vehicle_force(x, target, neighbour_positions, goal, c)
    return _array(reference(x, target, obstacles, rho0, f_quad, scale_xy, goal, c))

"""The vehicle's rules in compiled code: the offboard setpoint row and the clearance that lets
a batch of control ticks run as one kernel call (numba).

:func:`offboard_row` is the offboard rule of :meth:`sitl.vehicle.vehicle.Vehicle.offboard_target`;
:func:`clear_ticks` the rule that lets :class:`sitl.vehicle.vehicle.Vehicle` run a batch of ticks as
one kernel call (it stays clear of the ground and of the geofence boundaries).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.model.dynamics import VX, VY, VZ, P, Q, R, X, Y, Z

#: On the ground: below this height [m] (sitl.vehicle.vehicle; a batch stays above twice it).
GROUND_Z_M = 0.05
#: ``clear`` parameters of :func:`clear_ticks`: control period [s], 2 (thrust_max / m + g),
#: drag, home x, y, z [m], geofence radius and altitude [m] (0: off).
C_TICK_S, C_ACC, C_DRAG, C_HX, C_HY, C_HZ, C_GF_R, C_GF_ALT = range(8)
CLEAR_SIZE = 8
#: What :func:`offboard_row` finds in an offboard target.
ROW_REJECTED, ROW_KEPT, ROW_FULL = -1, 0, 1
#: Layout of ``Vehicle.ob``: the offboard target (11 values, ENU, NaN = ignored), the setpoint
#: row of a whole target (10), the velocity reference of acceleration-only axes (3).
OB_TARGET, OB_ROW, OB_REF_VEL = 0, 11, 21
OB_SIZE = 24


@njit(cache=True, error_model="numpy")
def offboard_row(t: np.ndarray, row: np.ndarray) -> int:
    """The offboard rule of :meth:`sitl.vehicle.vehicle.Vehicle.offboard_target` for the ENU target
    ``t`` (x y z, vx vy vz, ax ay az, yaw, yaw rate; NaN = ignored): ROW_REJECTED if a value
    is infinite; ROW_FULL, with the setpoint row ``Modes.tick_offboard`` writes on every
    tick in ``row``, when every axis has a position and the yaw is given (velocity and
    acceleration feed-forward 0 where not given); else ROW_KEPT (an axis or the yaw is kept
    or integrated: the row depends on the previous one)."""
    for i in range(11):
        if math.isinf(t[i]):
            return ROW_REJECTED
    for i in (0, 1, 2, 9):
        if t[i] != t[i]:
            return ROW_KEPT
    for i in range(10):
        v = t[i]
        row[i] = 0.0 if v != v else v
    return ROW_FULL


@njit(cache=True, error_model="numpy")
def store_offboard(ob: np.ndarray, t: np.ndarray) -> int:
    """Keep the offboard target ``t`` in ``ob`` (layout ``OB_*``; its row too if it is whole,
    :func:`offboard_row`) unless it is rejected; its :func:`offboard_row` kind."""
    kind = offboard_row(t, ob[OB_ROW:OB_REF_VEL])
    if kind != ROW_REJECTED:
        ob[OB_TARGET:OB_ROW] = t
    return kind


@njit(cache=True, error_model="numpy")
def row_ref_vel(ob: np.ndarray) -> None:
    """A tick written from the whole row of ``ob``: its velocity is the reference velocity
    (``Modes.tick_offboard``)."""
    ob[OB_REF_VEL:OB_SIZE] = ob[OB_ROW + 3:OB_ROW + 6]


@njit(cache=True, error_model="numpy")
def clear_ticks(s: np.ndarray, k: int, clear: np.ndarray, breached: bool) -> int:
    """The longest of ``k, k // 2, k // 4, ...`` (>= 2) ticks in which the vehicle of state
    row ``s`` provably stays clear of the ground and of the geofence boundaries (parameters
    ``clear``, layout ``C_*``; ``breached``: it is outside the geofence); 0 if none.

    Thrust is saturated, so ``|dv/dt| <= A = 2 (thrust_max / m + g + d (|v0| + |dv|))`` (the 2
    covers RK4 stage quaternions off the unit norm, up to body rates of ~800 rad/s; batches
    start only below 100 rad/s), and the move in ``T`` is at most ``|v0| T + A T^2 + 1 mm``.
    """
    x, y, z, vx, vy, vz = s[X], s[Y], s[Z], s[VX], s[VY], s[VZ]
    rates = abs(s[P])  # Python's max(): a NaN after the first is passed over
    if abs(s[Q]) > rates:
        rates = abs(s[Q])
    if abs(s[R]) > rates:
        rates = abs(s[R])
    if not rates <= 100.0:  # also rejects NaN
        return 0
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    acc_thrust, drag = clear[C_ACC], clear[C_DRAG]
    gf_r, gf_alt = clear[C_GF_R], clear[C_GF_ALT]
    dx, dy, dz = x - clear[C_HX], y - clear[C_HY], z - clear[C_HZ]
    r_home = math.sqrt(dx * dx + dy * dy)
    while k >= 2:
        t = k * clear[C_TICK_S]
        drag_t = 2.0 * drag * t
        if not (speed < 1e6 and drag_t < 0.5):
            return 0
        # |dv| <= (acc_thrust + 2 d (speed + |dv|)) t, solved for the bound A = |dv| / t:
        acc_bound = (acc_thrust + 2.0 * drag * speed) / (1.0 - drag_t)
        reach = speed * t + acc_bound * t * t + 1e-3
        if z - reach > 2.0 * GROUND_Z_M:
            if breached:
                ok = ((gf_r > 0.0 and r_home - reach > gf_r)
                      or (gf_alt > 0.0 and dz - reach > gf_alt))
            else:
                ok = ((gf_r <= 0.0 or r_home + reach < gf_r)
                      and (gf_alt <= 0.0 or dz + reach < gf_alt))
            if ok:
                return k
        k //= 2
    return 0



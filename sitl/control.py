"""The Qdrone inner loop (section II.B): fuzzy position control and state-feedback attitude,
altitude and heading control, as numba kernels.

Setpoint row per vehicle (world ENU)::

    index  name                 unit
    0-2    x_ref, y_ref, z_ref  m
    3-5    vx_ref, vy_ref, vz_ref  m/s  (reference velocity: feed-forward and fuzzy input)
    6-8    ax_ref, ay_ref, az_ref  m/s^2 (acceleration feed-forward)
    9      yaw_ref              rad  (ENU heading; the paper's value is 0)

Output ``U = [U1, U2, U3, U4]`` as in :mod:`sitl.dynamics`. docs/model.md maps every
equation to its line here and lists the designer's choices.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.dynamics import VX, VY, VZ, P, Q, R, X, Y, Z, attitude_terms, euler_rates
from sitl.params import (
    AIR_D,
    AIR_G,
    AIR_JXX,
    AIR_JYY,
    AIR_JZZ,
    AIR_L,
    AIR_M,
    AIR_THRUST_MAX,
    FZ_CLOSE,
    FZ_CLOSE_OVERLAP,
    FZ_CLOSE_SLOW_KD,
    FZ_CLOSE_SLOW_KP,
    FZ_FAR,
    FZ_FAR_OVERLAP,
    FZ_FAST,
    FZ_OUT_CLOSE_FAST,
    FZ_OUT_CLOSE_SLOW,
    FZ_OUT_FAR,
    FZ_OUT_MIDDLE_FAST,
    FZ_OUT_MIDDLE_SLOW,
    FZ_SPEED_OVERLAP,
    GAIN_CANCEL_GYRO,
    GAIN_CRUISE,
    GAIN_CRUISE_GAIN,
    GAIN_K1,
    GAIN_K2,
    GAIN_K3,
    GAIN_K4,
    GAIN_L1,
    GAIN_L2,
    GAIN_L3,
    GAIN_L4,
    GAIN_TILT_MAX,
)

SP_X, SP_Y, SP_Z, SP_VX, SP_VY, SP_VZ, SP_AX, SP_AY, SP_AZ, SP_YAW = range(10)
SETPOINT_SIZE = 10


@njit(cache=True, inline="always")
def _ramp(v: float, lo: float, hi: float) -> float:
    """0 below ``lo``, 1 above ``hi``, linear between (one side of a trapezoid)."""
    if v <= lo:
        return 0.0
    if v >= hi:
        return 1.0
    return (v - lo) / (hi - lo)


@njit(cache=True)
def fuzzy_memberships(distance_m: float, closing_mps: float, gains: np.ndarray):
    """Membership degrees ``(close, middle, far, slow, fast)`` of Table III's categories.

    Trapezoids: close crosses middle at ``close`` (6 m) over +-``close_overlap``, middle
    crosses far at ``far`` (25 m) over +-``far_overlap``, slow crosses fast at ``fast``
    (4 m/s) over +-``speed_overlap``; moving away from the reference is slow. Memberships of
    each input sum to one, so the rule base interpolates bilinearly between the rules.
    """
    far = _ramp(
        distance_m, gains[FZ_FAR] - gains[FZ_FAR_OVERLAP], gains[FZ_FAR] + gains[FZ_FAR_OVERLAP]
    )
    close = 1.0 - _ramp(
        distance_m,
        gains[FZ_CLOSE] - gains[FZ_CLOSE_OVERLAP],
        gains[FZ_CLOSE] + gains[FZ_CLOSE_OVERLAP],
    )
    fast = _ramp(
        closing_mps,
        gains[FZ_FAST] - gains[FZ_SPEED_OVERLAP],
        gains[FZ_FAST] + gains[FZ_SPEED_OVERLAP],
    )
    return close, 1.0 - close - far, far, 1.0 - fast, fast


@njit(cache=True)
def fuzzy_position(error_m: float, rel_velocity_mps: float, gains: np.ndarray) -> float:
    """Sugeno controller of one horizontal axis (Table III) -> s_ref.

    ``error_m = X_ref - X``; ``rel_velocity_mps = Xdot - Xdot_ref``. Rule strengths are products
    of memberships and the output their weighted mean (the weights sum to one), signed by the
    direction of the error and saturated to ``|s_ref| <= tilt_ref_max``.
    """
    direction = 1.0 if error_m >= 0.0 else -1.0
    distance = abs(error_m)
    closing = direction * rel_velocity_mps
    close, middle, far, slow, fast = fuzzy_memberships(distance, closing, gains)
    close_slow = (
        gains[FZ_OUT_CLOSE_SLOW]
        + gains[FZ_CLOSE_SLOW_KP] * distance
        - gains[FZ_CLOSE_SLOW_KD] * closing
    )
    out = (
        far * gains[FZ_OUT_FAR]
        + middle * (fast * gains[FZ_OUT_MIDDLE_FAST] + slow * gains[FZ_OUT_MIDDLE_SLOW])
        + close * (fast * gains[FZ_OUT_CLOSE_FAST] + slow * close_slow)
    )
    limit = gains[GAIN_TILT_MAX]
    return min(max(direction * out, -limit), limit)


@njit(cache=True, inline="always")
def _limit_along(ax: float, ay: float, ux: float, uy: float, allowed: float):
    """Remove the part of (ax, ay) along the unit vector (ux, uy) that exceeds ``allowed``."""
    along = ax * ux + ay * uy
    if along > allowed:
        ax -= (along - allowed) * ux
        ay -= (along - allowed) * uy
    return ax, ay


@njit(cache=True)
def cruise_governor(ax: float, ay: float, vx: float, vy: float, g: float, gains: np.ndarray):
    """Keep the horizontal ground speed below ``cruise_speed`` (paper-notes 4).

    The commanded acceleration along the velocity may not exceed
    ``g * cruise_gain * (cruise_speed - |v|)``; turning and braking are never limited. Without
    it Table III's far rule accelerates without bound on a long leg.
    """
    speed = math.sqrt(vx * vx + vy * vy)
    if speed < 1e-9:
        return ax, ay
    allowed = g * gains[GAIN_CRUISE_GAIN] * (gains[GAIN_CRUISE] - speed)
    return _limit_along(ax, ay, vx / speed, vy / speed, allowed)


@njit(cache=True)
def inner_loop(
    s: np.ndarray, sp: np.ndarray, air: np.ndarray, gains: np.ndarray, u: np.ndarray
) -> None:
    """Compute ``u = [U1, U2, U3, U4]`` for state ``s`` and setpoint ``sp`` (one vehicle)."""
    m, g, d = air[AIR_M], air[AIR_G], air[AIR_D]
    jxx, jyy, jzz, arm = air[AIR_JXX], air[AIR_JYY], air[AIR_JZZ], air[AIR_L]
    p, q, r = s[P], s[Q], s[R]
    sin_p, cos_p, sin_t, cos_t, psi = attitude_terms(s)
    phi_dot, theta_dot, psi_dot = euler_rates(sin_p, cos_p, sin_t, cos_t, p, q, r)

    # Altitude, eq. 8 (-> eq. 9), thrust limited to [0, thrust_max].
    z_acc = gains[GAIN_K1] * (sp[SP_Z] - s[Z]) + gains[GAIN_L1] * (sp[SP_VZ] - s[VZ]) + sp[SP_AZ]
    u1 = m / (cos_p * cos_t) * (g + z_acc + d * s[VZ])
    u1 = min(max(u1, 0.0), air[AIR_THRUST_MAX])

    # Position, Table III per axis -> s7_ref (X'' = s7 U1/m, eq. 13), s8_ref (Y'' = -s8 U1/m,
    # eq. 18), with the acceleration feed-forward and the cruise-speed limit on the vector.
    limit = gains[GAIN_TILT_MAX]
    ex, ey = sp[SP_X] - s[X], sp[SP_Y] - s[Y]
    rvx, rvy = s[VX] - sp[SP_VX], s[VY] - sp[SP_VY]
    ax = g * fuzzy_position(ex, rvx, gains) + sp[SP_AX]
    ay = g * fuzzy_position(ey, rvy, gains) + sp[SP_AY]
    ax, ay = cruise_governor(ax, ay, s[VX], s[VY], g, gains)
    s7_ref = min(max(ax / g, -limit), limit)
    s8_ref = min(max(-ay / g, -limit), limit)

    # Attitude, eq. 13-20 as paper-notes 3: the angular acceleration follows
    # K (s_ref - s) - L s_dot (s_ref_dot = s_ref_ddot = 0, docs/model.md). s7 = cos phi sin theta
    # depends on pitch (U3), s8 = sin phi on roll (U2).
    s7 = cos_p * sin_t
    s7_dot = -sin_p * sin_t * phi_dot + cos_p * cos_t * theta_dot
    s8 = sin_p
    s8_dot = cos_p * phi_dot
    q_dot = gains[GAIN_K2] * (s7_ref - s7) - gains[GAIN_L2] * s7_dot
    p_dot = gains[GAIN_K3] * (s8_ref - s8) - gains[GAIN_L3] * s8_dot

    # Heading, eq. 10-12, generalised to a yaw reference (the paper's is 0).
    yaw_err = (sp[SP_YAW] - psi + math.pi) % (2.0 * math.pi) - math.pi
    r_dot = gains[GAIN_K4] * yaw_err - gains[GAIN_L4] * psi_dot

    gyro = gains[GAIN_CANCEL_GYRO]
    u[0] = u1
    u[1] = jxx / arm * (p_dot - gyro * (jyy - jzz) / jxx * q * r)
    u[2] = jyy / arm * (q_dot - gyro * (jzz - jxx) / jyy * p * r)
    u[3] = jzz / d * (r_dot - gyro * (jxx - jyy) / jzz * p * q)

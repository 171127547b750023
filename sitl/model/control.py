"""The Qdrone inner loop (section II.B): fuzzy position control and state-feedback attitude,
altitude and heading control, as numba kernels.

Setpoint row per vehicle (world ENU)::

    index  name                 unit
    0-2    x_ref, y_ref, z_ref  m
    3-5    vx_ref, vy_ref, vz_ref  m/s  (reference velocity: feed-forward and fuzzy input)
    6-8    ax_ref, ay_ref, az_ref  m/s^2 (acceleration feed-forward)
    9      yaw_ref              rad  (ENU heading; the paper's value is 0)

Output ``U = [U1, U2, U3, U4]`` as in :mod:`sitl.model.dynamics`. docs/model.md maps every
equation to its line here and lists the designer's choices.

The kernels read a state and a setpoint as rows or tuples and return tuples (they write no
array), and everything but :func:`heading_error` (atan2) is branch-free for LLVM, so
:mod:`sitl.model.stepping` runs :func:`control_inputs` vectorised across vehicles.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.model.dynamics import (
    QW,
    QX,
    QY,
    QZ,
    VX,
    VY,
    VZ,
    P,
    Q,
    R,
    X,
    Y,
    Z,
    euler_rates,
    heading,
    tilt_terms,
)
from sitl.model.params import (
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
    GAIN_LATERAL_DAMPING,
    GAIN_TILT_MAX,
)

SP_X, SP_Y, SP_Z, SP_VX, SP_VY, SP_VZ, SP_AX, SP_AY, SP_AZ, SP_YAW = range(10)
SETPOINT_SIZE = 10


@njit(cache=True, error_model="numpy", inline="always")
def _ramp(v: float, lo: float, hi: float) -> float:
    """0 below ``lo``, 1 above ``hi``, linear between (one side of a trapezoid)."""
    if v <= lo:
        return 0.0
    if v >= hi:
        return 1.0
    return (v - lo) / (hi - lo)


@njit(cache=True, error_model="numpy", inline="always")
def fuzzy_memberships(distance_m: float, closing_mps: float, gains: np.ndarray | tuple):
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


@njit(cache=True, error_model="numpy", inline="always")
def fuzzy_output(distance_m: float, closing_mps: float, gains: np.ndarray | tuple) -> float:
    """Table III: the Sugeno output for a distance to the reference [m] and a closing speed
    toward it [m/s] (relative to the reference velocity; negative when moving away).

    Rule strengths are products of memberships and the output their weighted mean (the
    weights sum to one), saturated to ``|s_ref| <= tilt_ref_max``; positive means
    "accelerate toward the reference".
    """
    close, middle, far, slow, fast = fuzzy_memberships(distance_m, closing_mps, gains)
    close_slow = (
        gains[FZ_OUT_CLOSE_SLOW]
        + gains[FZ_CLOSE_SLOW_KP] * distance_m
        - gains[FZ_CLOSE_SLOW_KD] * closing_mps
    )
    out = (  # Table III
        far * gains[FZ_OUT_FAR]
        + middle * (fast * gains[FZ_OUT_MIDDLE_FAST] + slow * gains[FZ_OUT_MIDDLE_SLOW])
        + close * (fast * gains[FZ_OUT_CLOSE_FAST] + slow * close_slow)
    )
    return min(max(out, -gains[GAIN_TILT_MAX]), gains[GAIN_TILT_MAX])


@njit(cache=True, error_model="numpy", inline="always")
def _limit_along(ax: float, ay: float, ux: float, uy: float, allowed: float):
    """Remove the part of (ax, ay) along the unit vector (ux, uy) that exceeds ``allowed``."""
    along = ax * ux + ay * uy
    if along > allowed:
        ax -= (along - allowed) * ux
        ay -= (along - allowed) * uy
    return ax, ay


@njit(cache=True, error_model="numpy", inline="always")
def cruise_governor(
    ax: float, ay: float, vx: float, vy: float, g: float, gains: np.ndarray | tuple
):
    """Keep the horizontal ground speed below ``cruise_speed`` (docs/model.md).

    The commanded acceleration along the velocity may not exceed
    ``g * cruise_gain * (cruise_speed - |v|)``; turning and braking are never limited. Without
    it Table III's far rule accelerates without bound on a long leg.
    """
    speed = math.sqrt(vx * vx + vy * vy)
    if speed < 1e-9:
        return ax, ay
    allowed = g * gains[GAIN_CRUISE_GAIN] * (gains[GAIN_CRUISE] - speed)
    return _limit_along(ax, ay, vx / speed, vy / speed, allowed)


@njit(cache=True, error_model="numpy", inline="always")
def tilt_references(s, sp, cos_psi: float, sin_psi: float, g: float, gains: np.ndarray | tuple):
    """Position control: Table III on the horizontal error vector -> ``(s7_ref, s8_ref)``.

    The paper's distance is the planar distance from the vehicle to the reference; the fuzzy
    output is applied along that direction, and the velocity across it (relative to the
    reference velocity) is damped with ``lateral_damping``. ``X'' = s7 U1/m`` (eq. 13) and
    ``Y'' = -s8 U1/m`` (eq. 18) read the result as accelerations ``g * s``. The setpoint's
    acceleration feed-forward is added, the cruise-speed limit applied, and the tilt vector
    saturated to ``|s| <= tilt_ref_max`` (30 deg in any direction, not per axis).

    Eq. 13 and 18 hold for psi = 0. For any heading, eq. 1-2 give
    ``[X'', Y''] = [[cos psi, sin psi], [sin psi, -cos psi]] [s7, s8] U1/m``; the matrix is its
    own inverse, so ``s7 = cos psi ax + sin psi ay`` and ``s8 = sin psi ax - cos psi ay`` (per g).
    """
    ex, ey = sp[SP_X] - s[X], sp[SP_Y] - s[Y]
    rvx, rvy = s[VX] - sp[SP_VX], s[VY] - sp[SP_VY]
    distance = math.sqrt(ex * ex + ey * ey)
    ux, uy = (ex / distance, ey / distance) if distance > 1e-12 else (0.0, 0.0)
    closing = rvx * ux + rvy * uy
    out = fuzzy_output(distance, closing, gains)
    k_lat = gains[GAIN_LATERAL_DAMPING]
    ax = g * (out * ux - k_lat * (rvx - closing * ux)) + sp[SP_AX]  # eq. 13
    ay = g * (out * uy - k_lat * (rvy - closing * uy)) + sp[SP_AY]  # eq. 18
    ax, ay = cruise_governor(ax, ay, s[VX], s[VY], g, gains)
    tilt = math.sqrt(ax * ax + ay * ay) / g
    scale = gains[GAIN_TILT_MAX] / tilt if tilt > gains[GAIN_TILT_MAX] else 1.0
    ax, ay = scale * ax / g, scale * ay / g
    return cos_psi * ax + sin_psi * ay, sin_psi * ax - cos_psi * ay


@njit(cache=True, error_model="numpy", inline="always")
def altitude_thrust(
    s, sp, cos_tilt: float, air: np.ndarray | tuple, gains: np.ndarray | tuple
) -> float:
    """Altitude control, eq. 8 (so that eq. 7 becomes eq. 9): ``U1`` in [0, thrust_max].

    ``cos_tilt = cos phi cos theta``; beyond ~84 deg of tilt (or upside down) it is floored at
    0.1 so the feedback linearisation stays finite.
    """
    z_acc = gains[GAIN_K1] * (sp[SP_Z] - s[Z]) + gains[GAIN_L1] * (sp[SP_VZ] - s[VZ]) + sp[SP_AZ]
    u1 = air[AIR_M] / max(cos_tilt, 0.1) * (air[AIR_G] + z_acc + air[AIR_D] * s[VZ])  # eq. 8
    return min(max(u1, 0.0), air[AIR_THRUST_MAX])


@njit(cache=True, error_model="numpy")
def _fmod(x: float, y: float) -> float:
    """C's ``fmod(x, y)`` for ``y > 0``, exactly, by long division (no libm call).

    ``t`` runs down the multiples ``y 2^k`` that fit in ``|x|``; each subtraction has
    ``t <= a < 2 t``, so it is exact (Sterbenz lemma), as fmod's result is.
    """
    a = abs(x)
    if not a < math.inf:
        return math.nan  # inf or NaN
    t = y
    while t * 2.0 <= a:
        t *= 2.0
    while t >= y:
        if a >= t:
            a -= t
        t *= 0.5
    return math.copysign(a, x)


@njit(cache=True, error_model="numpy", inline="always")
def _mod_two_pi(x: float) -> float:
    """``x % (2 pi)``: Python's float modulo, to the bit, without its libm fmod call.

    Python's ``x % y`` is ``r = fmod(x, y)``, then ``r + y`` if ``r < 0`` and +0.0 if ``r`` is
    zero. fmod is ``x`` itself for |x| < y and ``x - y`` (``x + y``) for y <= x < 2 y
    (-2 y < x <= -y), a subtraction that is exact there too (Sterbenz lemma): heading errors
    land there. Anything else takes :func:`_fmod`. (numba's ``%`` lowers to LLVM's ``frem``,
    which LLVM evaluates even on the branch not taken: a libm call per tick.)
    """
    y = 2.0 * math.pi
    if -y < x < y:
        r = x
    elif y <= x < 2.0 * y:
        r = x - y
    elif -2.0 * y < x <= -y:
        r = x + y
    else:
        r = _fmod(x, y)
    if r == 0.0:
        return 0.0
    return r + y if r < 0.0 else r


@njit(cache=True, error_model="numpy", inline="always")
def heading_error(s, yaw_ref: float) -> float:
    """``psi_ref - psi`` wrapped to [-pi, pi) (the heading error of eq. 12).

    The one part of the inner loop that calls libm (atan2), so :mod:`sitl.model.stepping` runs it
    per vehicle and the rest of :func:`control_inputs` vectorised across vehicles.
    """
    return _mod_two_pi(yaw_ref - heading(s) + math.pi) - math.pi


@njit(cache=True, error_model="numpy", inline="always")
def attitude_inputs(
    s,
    s7_ref: float,
    s8_ref: float,
    yaw_err: float,
    air: np.ndarray | tuple,
    gains: np.ndarray | tuple,
) -> tuple[float, float, float]:
    """Attitude (eq. 13-20, docs/model.md) and heading (eq. 10-12) control -> ``(U2, U3, U4)``.

    The angular acceleration follows ``K (s_ref - s) - L s_dot`` (``s_ref_dot = s_ref_ddot =
    0``, docs/model.md): s7 = cos phi sin theta depends on pitch, so it drives U3 (eq. 5);
    s8 = sin phi on roll, so U2 (eq. 4). ``s_dot`` uses the full body-rate to Euler-rate
    transform. Heading: ``r_dot = K4 (psi_ref - psi) - L4 psi_dot`` with ``yaw_err`` from
    :func:`heading_error` (the paper's psi_ref is 0). With ``cancel_gyroscopic`` the
    ``(J - J) q r`` terms of eq. 4-6 are cancelled exactly.
    """
    jxx, jyy, jzz = air[AIR_JXX], air[AIR_JYY], air[AIR_JZZ]
    p, q, r = s[P], s[Q], s[R]
    sin_p, cos_p, sin_t, cos_t = tilt_terms(s)
    phi_dot, theta_dot, psi_dot = euler_rates(sin_p, cos_p, sin_t, cos_t, p, q, r)
    s7_dot = -sin_p * sin_t * phi_dot + cos_p * cos_t * theta_dot
    q_dot = gains[GAIN_K2] * (s7_ref - cos_p * sin_t) - gains[GAIN_L2] * s7_dot  # eq. 17
    p_dot = gains[GAIN_K3] * (s8_ref - sin_p) - gains[GAIN_L3] * cos_p * phi_dot  # eq. 20
    r_dot = gains[GAIN_K4] * yaw_err - gains[GAIN_L4] * psi_dot  # eq. 12
    gyro = gains[GAIN_CANCEL_GYRO]
    return (
        jxx / air[AIR_L] * (p_dot - gyro * (jyy - jzz) / jxx * q * r),  # eq. 19
        jyy / air[AIR_L] * (q_dot - gyro * (jzz - jxx) / jyy * p * r),  # eq. 15
        jzz / air[AIR_D] * (r_dot - gyro * (jxx - jyy) / jzz * p * q),  # eq. 10
    )


@njit(cache=True, error_model="numpy", inline="always")
def control_inputs(
    s, sp, yaw_err: float, air: np.ndarray | tuple, gains: np.ndarray | tuple
) -> tuple[float, float, float, float]:
    """The inner loop of one vehicle given its :func:`heading_error` -> ``(U1, U2, U3, U4)``.

    No libm calls and no branches that LLVM cannot turn into selects: a loop of this over
    vehicles vectorises (:mod:`sitl.model.stepping`).
    """
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # R[2,2] = cos phi cos theta
    u1 = altitude_thrust(s, sp, cos_tilt, air, gains)
    # Heading from R[0,0] = cos psi cos theta, R[1,0] = sin psi cos theta.
    r00, r10 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz)
    norm = math.sqrt(r00 * r00 + r10 * r10)
    cos_psi, sin_psi = (r00 / norm, r10 / norm) if norm > 1e-12 else (1.0, 0.0)
    s7_ref, s8_ref = tilt_references(s, sp, cos_psi, sin_psi, air[AIR_G], gains)
    u2, u3, u4 = attitude_inputs(s, s7_ref, s8_ref, yaw_err, air, gains)
    return u1, u2, u3, u4


@njit(cache=True, error_model="numpy", inline="always")
def inner_loop(
    s, sp, air: np.ndarray | tuple, gains: np.ndarray | tuple
) -> tuple[float, float, float, float]:
    """The whole inner loop of one vehicle: ``(U1, U2, U3, U4)`` from state and setpoint."""
    return control_inputs(s, sp, heading_error(s, sp[SP_YAW]), air, gains)

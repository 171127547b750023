"""Quanser Qdrone rigid-body dynamics, eq. 1-7 of Sahal et al., as numba kernels.

State vector (one contiguous float64 row per vehicle, world frame ENU, body frame FLU)::

    index  name         unit     frame
    0-2    x, y, z      m        world ENU (X east, Y north, Z up)
    3-5    vx, vy, vz   m/s      world ENU
    6-9    qw,qx,qy,qz  -        attitude quaternion [w, x, y, z], body FLU -> world ENU
    10-12  p, q, r      rad/s    body rates (roll, pitch, yaw rate)

The attitude is integrated as a unit quaternion: its kinematics ``q_dot = 1/2 q (x) [0, p, q, r]``
is the full body-rate to Euler-rate transform written without trigonometry and without the
gimbal singularity; :func:`euler_rates` gives the Euler-angle form for the controller and the
boundary. The thrust direction is the third column of the rotation matrix, which is exactly the
bracket of eq. 1-3 (``sin phi sin psi + cos phi sin theta cos psi`` etc.).

Inputs per vehicle: ``U = [U1, U2, U3, U4]``: thrust [N], roll and pitch inputs [N] (torque is
``U * l``, eq. 4-5) and yaw input [N] (torque ``U4 * d``, eq. 6).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.model.params import (
    AIR_D,
    AIR_G,
    AIR_JXX,
    AIR_JYY,
    AIR_JZZ,
    AIR_L,
    AIR_M,
)

X, Y, Z, VX, VY, VZ, QW, QX, QY, QZ, P, Q, R = range(13)
STATE_SIZE = 13


def hover_state(x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0) -> np.ndarray:
    """A level, motionless state at the given ENU position (heading east, psi = 0)."""
    s = np.zeros(STATE_SIZE)
    s[X], s[Y], s[Z] = x_m, y_m, z_m
    s[QW] = 1.0
    return s


@njit(cache=True, error_model="numpy", inline="always")
def input_terms(u, air: np.ndarray | tuple) -> tuple[float, float, float, float]:
    """The input terms of eq. 1-7 for ``U`` held: ``(U1/m, U2 l/Jxx, U3 l/Jyy, U4 d/Jzz)``.

    Constant over a control period, so they are computed once per ``U``, not per RK4 stage.
    """
    return (
        u[0] / air[AIR_M],
        u[1] * air[AIR_L] / air[AIR_JXX],
        u[2] * air[AIR_L] / air[AIR_JYY],
        u[3] * air[AIR_D] / air[AIR_JZZ],
    )


@njit(cache=True, error_model="numpy", inline="always")
def rates(s, a, air: np.ndarray | tuple):
    """ds/dt of one vehicle as a 13-tuple: eq. 1-2 (X, Y), eq. 7 (Z with drag), eq. 4-6.

    ``s`` is a state row or a 13-tuple (RK4's stage states stay tuples, in registers); ``a``
    the :func:`input_terms` of the held ``U``.
    """
    g, d = air[AIR_G], air[AIR_D]
    jxx, jyy, jzz = air[AIR_JXX], air[AIR_JYY], air[AIR_JZZ]
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    p, q, r = s[P], s[Q], s[R]
    thrust_acc = a[0]
    return (
        s[VX],
        s[VY],
        s[VZ],
        # Third column of R(q): the brackets of eq. 1, 2 and 3.
        2.0 * (qx * qz + qw * qy) * thrust_acc,  # eq. 1
        2.0 * (qy * qz - qw * qx) * thrust_acc,  # eq. 2
        -g + (1.0 - 2.0 * (qx * qx + qy * qy)) * thrust_acc - d * s[VZ],  # eq. 7
        # Quaternion kinematics: q_dot = 1/2 q (x) [0, p, q, r].
        0.5 * (-qx * p - qy * q - qz * r),
        0.5 * (qw * p + qy * r - qz * q),
        0.5 * (qw * q + qz * p - qx * r),
        0.5 * (qw * r + qx * q - qy * p),
        (jyy - jzz) / jxx * q * r + a[1],  # eq. 4
        (jzz - jxx) / jyy * p * r + a[2],  # eq. 5
        (jxx - jyy) / jzz * p * q + a[3],  # eq. 6
    )


@njit(cache=True, error_model="numpy")
def derivative(s: np.ndarray, u: np.ndarray, air: np.ndarray, out: np.ndarray) -> None:
    """:func:`rates` for the input ``u = [U1, U2, U3, U4]``, written into the array ``out``."""
    ds = rates(s, input_terms(u, air), air)
    for i in range(STATE_SIZE):
        out[i] = ds[i]


@njit(cache=True, error_model="numpy", inline="always")
def as_tuple(s: np.ndarray):
    """A state row as a 13-tuple (the kernels' in-register form)."""
    return (s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12])


@njit(cache=True, error_model="numpy", inline="always")
def _stage(s, k, h: float):
    """The RK4 stage state ``s + h k`` as a 13-tuple."""
    return (
        s[0] + h * k[0],
        s[1] + h * k[1],
        s[2] + h * k[2],
        s[3] + h * k[3],
        s[4] + h * k[4],
        s[5] + h * k[5],
        s[6] + h * k[6],
        s[7] + h * k[7],
        s[8] + h * k[8],
        s[9] + h * k[9],
        s[10] + h * k[10],
        s[11] + h * k[11],
        s[12] + h * k[12],
    )


@njit(cache=True, error_model="numpy", inline="always")
def _rk4_sum(s: float, k1: float, k2: float, k3: float, k4: float, h: float) -> float:
    """One component of the RK4 update ``s + h (k1 + 2 k2 + 2 k3 + k4)``, ``h = dt / 6``."""
    return s + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True, error_model="numpy", inline="always")
def rk4(s, a, air: np.ndarray | tuple, dt: float):
    """One classical RK4 step of one vehicle with the input held -> the new state (13-tuple).

    ``a``: the :func:`input_terms` of ``U``. Everything stays in registers (tuples) and there
    are no branches, so a loop of this over vehicles vectorises (:mod:`sitl.model.stepping`). The
    quaternion is renormalised after the step (a projection that keeps 4th order); the ground
    (:func:`apply_ground`) comes after.
    """
    k1 = rates(s, a, air)
    k2 = rates(_stage(s, k1, 0.5 * dt), a, air)
    k3 = rates(_stage(s, k2, 0.5 * dt), a, air)
    k4 = rates(_stage(s, k3, dt), a, air)
    h = dt / 6.0
    qw = _rk4_sum(s[QW], k1[QW], k2[QW], k3[QW], k4[QW], h)
    qx = _rk4_sum(s[QX], k1[QX], k2[QX], k3[QX], k4[QX], h)
    qy = _rk4_sum(s[QY], k1[QY], k2[QY], k3[QY], k4[QY], h)
    qz = _rk4_sum(s[QZ], k1[QZ], k2[QZ], k3[QZ], k4[QZ], h)
    inv_norm = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (
        _rk4_sum(s[X], k1[X], k2[X], k3[X], k4[X], h),
        _rk4_sum(s[Y], k1[Y], k2[Y], k3[Y], k4[Y], h),
        _rk4_sum(s[Z], k1[Z], k2[Z], k3[Z], k4[Z], h),
        _rk4_sum(s[VX], k1[VX], k2[VX], k3[VX], k4[VX], h),
        _rk4_sum(s[VY], k1[VY], k2[VY], k3[VY], k4[VY], h),
        _rk4_sum(s[VZ], k1[VZ], k2[VZ], k3[VZ], k4[VZ], h),
        qw * inv_norm,
        qx * inv_norm,
        qy * inv_norm,
        qz * inv_norm,
        _rk4_sum(s[P], k1[P], k2[P], k3[P], k4[P], h),
        _rk4_sum(s[Q], k1[Q], k2[Q], k3[Q], k4[Q], h),
        _rk4_sum(s[R], k1[R], k2[R], k3[R], k4[R], h),
    )


@njit(cache=True, error_model="numpy", inline="always")
def on_floor(s) -> bool:
    """True if :func:`apply_ground` changes ``s``: at or below Z = 0 and not climbing away."""
    return not (s[Z] > 0.0 or (s[Z] == 0.0 and s[VZ] > 0.0))


@njit(cache=True, error_model="numpy")
def apply_ground(s):
    """The ground is a floor at Z = 0 (docs/model.md): the state (13-tuple) after it.

    A vehicle that reaches it while descending rests: Z = 0, no velocity, no body rates, level
    attitude with its heading kept (friction and the landing gear hold it). Nothing happens
    above the floor or while the vehicle climbs away from it.
    """
    if not on_floor(s):
        return s
    if s[VZ] > 0.0:
        return (s[0], s[1], 0.0, s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12])
    qw, qz = s[QW], s[QZ]
    yaw = math.atan2(2.0 * (qw * qz + s[QX] * s[QY]), 1.0 - 2.0 * (s[QY] * s[QY] + qz * qz))
    c, sn = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (s[0], s[1], 0.0, 0.0, 0.0, 0.0, c, 0.0, 0.0, sn, 0.0, 0.0, 0.0)


@njit(cache=True, error_model="numpy")
def rk4_step(s: np.ndarray, u: np.ndarray, air: np.ndarray, dt: float) -> None:
    """Advance one vehicle's state row ``s`` in place: :func:`rk4`, then :func:`apply_ground`."""
    new = apply_ground(rk4(as_tuple(s), input_terms(u, air), air, dt))
    for i in range(STATE_SIZE):
        s[i] = new[i]


@njit(cache=True, error_model="numpy", inline="always")
def tilt_terms(s) -> tuple[float, float, float, float]:
    """``(sin phi, cos phi, sin theta, cos theta)`` of one state from its quaternion.

    ZYX Euler angles (the paper's rotation); one sqrt, for |theta| < 90 deg.
    """
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    r20 = 2.0 * (qx * qz - qw * qy)  # -sin theta
    r21 = 2.0 * (qy * qz + qw * qx)  # sin phi cos theta
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)  # cos phi cos theta
    cos_t = max(math.sqrt(r21 * r21 + r22 * r22), 1e-12)  # finite at exactly +-90 deg
    return r21 / cos_t, r22 / cos_t, -r20, cos_t


@njit(cache=True, error_model="numpy", inline="always")
def heading(s) -> float:
    """The ZYX yaw angle psi [rad, ENU, from east CCW] of one state from its quaternion."""
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    return math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))


@njit(cache=True, error_model="numpy")
def attitude_terms(s) -> tuple[float, float, float, float, float]:
    """``(sin phi, cos phi, sin theta, cos theta, psi)``: :func:`tilt_terms` and :func:`heading`."""
    sin_p, cos_p, sin_t, cos_t = tilt_terms(s)
    return sin_p, cos_p, sin_t, cos_t, heading(s)


@njit(cache=True, error_model="numpy", inline="always")
def euler_rates(
    sin_p: float, cos_p: float, sin_t: float, cos_t: float, p: float, q: float, r: float
) -> tuple[float, float, float]:
    """Body rates -> ZYX Euler-angle rates (the full transform, not ``p = phi_dot``)."""
    a = q * sin_p + r * cos_p
    return p + a * sin_t / cos_t, q * cos_p - r * sin_p, a / cos_t

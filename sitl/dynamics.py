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

from sitl.params import (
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


@njit(cache=True, inline="always")
def rates(s, u: np.ndarray, air: np.ndarray):
    """ds/dt of one vehicle as a 13-tuple: eq. 1-2 (X, Y), eq. 7 (Z with drag), eq. 4-6.

    ``s`` is a state row or a 13-tuple (RK4's stage states stay tuples, in registers).
    """
    m, g, d = air[AIR_M], air[AIR_G], air[AIR_D]
    jxx, jyy, jzz, arm = air[AIR_JXX], air[AIR_JYY], air[AIR_JZZ], air[AIR_L]
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    p, q, r = s[P], s[Q], s[R]
    thrust_acc = u[0] / m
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
        (jyy - jzz) / jxx * q * r + u[1] * arm / jxx,  # eq. 4
        (jzz - jxx) / jyy * p * r + u[2] * arm / jyy,  # eq. 5
        (jxx - jyy) / jzz * p * q + u[3] * d / jzz,  # eq. 6
    )


@njit(cache=True)
def derivative(s: np.ndarray, u: np.ndarray, air: np.ndarray, out: np.ndarray) -> None:
    """:func:`rates` written into the array ``out``."""
    ds = rates(s, u, air)
    for i in range(STATE_SIZE):
        out[i] = ds[i]


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def rk4_step(s: np.ndarray, u: np.ndarray, air: np.ndarray, dt: float) -> None:
    """Advance one vehicle's state ``s`` in place by one classical RK4 step with ``u`` held.

    The stages are tuples, so the step allocates nothing and keeps them in registers. The
    quaternion is renormalised after the step (a projection that keeps 4th order), then the
    ground floor is applied.
    """
    k1 = rates(s, u, air)
    k2 = rates(_stage(s, k1, 0.5 * dt), u, air)
    k3 = rates(_stage(s, k2, 0.5 * dt), u, air)
    k4 = rates(_stage(s, k3, dt), u, air)
    for i in range(STATE_SIZE):
        s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    inv_norm = 1.0 / math.sqrt(s[QW] * s[QW] + s[QX] * s[QX] + s[QY] * s[QY] + s[QZ] * s[QZ])
    for i in range(QW, QZ + 1):
        s[i] *= inv_norm
    apply_ground(s)


@njit(cache=True, inline="always")
def apply_ground(s: np.ndarray) -> None:
    """The ground is a floor at Z = 0 (paper-notes 2).

    A vehicle that reaches it while descending rests: Z = 0, no velocity, no body rates, level
    attitude with its heading kept (friction and the landing gear hold it). Nothing happens
    above the floor or while the vehicle climbs away from it.
    """
    if s[Z] > 0.0 or (s[Z] == 0.0 and s[VZ] > 0.0):
        return
    s[Z] = 0.0
    if s[VZ] > 0.0:
        return
    for i in (VX, VY, VZ, P, Q, R):
        s[i] = 0.0
    qw, qz = s[QW], s[QZ]
    yaw = math.atan2(2.0 * (qw * qz + s[QX] * s[QY]), 1.0 - 2.0 * (s[QY] * s[QY] + qz * qz))
    s[QW], s[QX], s[QY], s[QZ] = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)


@njit(cache=True)
def attitude_terms(s: np.ndarray) -> tuple[float, float, float, float, float]:
    """``(sin phi, cos phi, sin theta, cos theta, psi)`` of one state from its quaternion.

    ZYX Euler angles (the paper's rotation); only one atan2 and one sqrt, for |theta| < 90 deg.
    """
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    r20 = 2.0 * (qx * qz - qw * qy)  # -sin theta
    r21 = 2.0 * (qy * qz + qw * qx)  # sin phi cos theta
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)  # cos phi cos theta
    cos_t = max(math.sqrt(r21 * r21 + r22 * r22), 1e-12)  # finite at exactly +-90 deg
    psi = math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
    return r21 / cos_t, r22 / cos_t, -r20, cos_t, psi


@njit(cache=True)
def euler_rates(
    sin_p: float, cos_p: float, sin_t: float, cos_t: float, p: float, q: float, r: float
) -> tuple[float, float, float]:
    """Body rates -> ZYX Euler-angle rates (the full transform, not ``p = phi_dot``)."""
    a = q * sin_p + r * cos_p
    return p + a * sin_t / cos_t, q * cos_p - r * sin_p, a / cos_t

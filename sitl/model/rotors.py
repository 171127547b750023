"""The Qdrone's four rotors as a firmware drives them: quad X, numba kernels over arrays.

A firmware face (:mod:`sitl.faces`) gives each rotor a normalised command ``c`` in 0..1. The
rotor's speed ``w`` follows ``c * speed_max`` through a first-order lag of the motor time
constant (integrated exactly over a step); its thrust is ``k w^2`` along body z and its yaw
reaction torque ``k_q w^2`` (:class:`sitl.model.params.Rotors`). The four forces and torques
are summed into the paper's inputs ``U1..U4`` (:mod:`sitl.model.dynamics`), so the one
physics step, :func:`sitl.model.dynamics.rk4_step`, flies them::

    U1 = sum F_i                      (thrust [N])
    U2 = sum y_i F_i / l              (roll torque / l, eq. 4)
    U3 = -sum x_i F_i / l             (pitch torque / l, eq. 5)
    U4 = sum s_i k_q w_i^2 / d        (yaw torque / d, eq. 6)

Rotor order and placement are ArduPilot's and PX4's quad X (the same for both): rotor 1
front right, 2 back left (both spinning counter-clockwise seen from above), 3 front left,
4 back right (clockwise), each at the arm length ``l`` from the centre on the diagonals.
``(x_i, y_i)`` are body FLU positions per unit arm length; ``s_i`` the sign of the rotor's
reaction torque about body z (up): a counter-clockwise rotor turns the frame clockwise (-1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sitl.model.dynamics import rk4_step
from sitl.model.params import (
    AIR_D,
    ROT_SPEED_MAX,
    ROT_THRUST_MAX,
    ROT_TIME_CONSTANT,
    ROT_TORQUE_MAX,
)

ROTOR_COUNT = 4
_D = math.sqrt(0.5)
#: body FLU position of each rotor per unit arm length (x forward, y left)
ROTOR_X = np.array([_D, -_D, _D, -_D])
ROTOR_Y = np.array([-_D, _D, _D, -_D])
#: sign of each rotor's reaction torque about body z (up): -1 counter-clockwise, +1 clockwise
ROTOR_YAW = np.array([-1.0, -1.0, 1.0, 1.0])


@njit(cache=True, error_model="numpy")
def spin_up(speed: np.ndarray, command: np.ndarray, rotors: np.ndarray, dt_s: float) -> None:
    """Advance the rotor speeds ``speed`` [rad/s] in place by ``dt_s`` toward their commands
    (clipped to 0..1): the exact solution of ``w' = (c w_max - w) / tau`` for ``c`` held."""
    lag = 1.0 - math.exp(-dt_s / rotors[ROT_TIME_CONSTANT])
    w_max = rotors[ROT_SPEED_MAX]
    for i in range(ROTOR_COUNT):
        c = min(max(command[i], 0.0), 1.0)
        speed[i] += (c * w_max - speed[i]) * lag


@njit(cache=True, error_model="numpy")
def rotor_inputs(speed: np.ndarray, rotors: np.ndarray, air: np.ndarray, u: np.ndarray) -> None:
    """The inputs ``U1..U4`` of :mod:`sitl.model.dynamics` that the rotors spinning at
    ``speed`` [rad/s] exert, written into ``u``."""
    w2_max = rotors[ROT_SPEED_MAX] * rotors[ROT_SPEED_MAX]
    k_f, k_q = rotors[ROT_THRUST_MAX] / w2_max, rotors[ROT_TORQUE_MAX] / w2_max
    u1 = u2 = u3 = yaw = 0.0
    for i in range(ROTOR_COUNT):
        w2 = speed[i] * speed[i]
        f = k_f * w2
        u1 += f
        u2 += ROTOR_Y[i] * f
        u3 -= ROTOR_X[i] * f
        yaw += ROTOR_YAW[i] * k_q * w2
    u[0], u[1], u[2], u[3] = u1, u2, u3, yaw / air[AIR_D]


@njit(cache=True, error_model="numpy")
def fly(s: np.ndarray, speed: np.ndarray, command: np.ndarray, rotors: np.ndarray,
        air: np.ndarray, dt_s: float, n: int) -> None:
    """``n`` physics steps of ``dt_s`` of one vehicle (state row ``s``, rotor speeds ``speed``,
    both in place) with the rotor ``command`` held: each step spins the rotors up
    (:func:`spin_up`), then runs :func:`sitl.model.dynamics.rk4_step` with their
    :func:`rotor_inputs` held over it."""
    u = np.empty(4)
    for _ in range(n):
        spin_up(speed, command, rotors, dt_s)
        rotor_inputs(speed, rotors, air, u)
        rk4_step(s, u, air, dt_s)

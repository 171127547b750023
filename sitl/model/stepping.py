"""The one stepping kernel: N vehicles, inner loop + RK4 physics, k control ticks per call.

Each control tick computes ``U`` with the inner loop (:func:`sitl.model.control.heading_error`, then
:func:`sitl.model.control.control_inputs`: :func:`sitl.model.control.inner_loop`) and holds it for
``physics_per_control`` RK4 steps of :func:`sitl.model.dynamics.rk4` and the ground (zero-order
hold, like a flight controller driving motors). The SITL process calls it with N = 1; the
in-process engine with all vehicles. :func:`advance` runs the vehicles one block after another;
:func:`advance_parallel` spreads the blocks over threads (worth it from a few hundred
vehicles). Both run the same block function, so a vehicle's result does not depend on which
block or thread ran it, or on N.

A block is ``LANES`` vehicles stored structure-of-arrays in one work array (row ``k`` of lane
``l`` at ``k * LANES + l``). Its loops over the lanes have a fixed trip count and touch only
that array, so LLVM vectorises them across vehicles: every lane does the same IEEE operations,
in the same order, as one vehicle alone (no fast-math), so the results are those of the scalar
code to the bit (tests/unit/test_control.py). Only :func:`sitl.model.control.heading_error` (atan2)
and :func:`sitl.model.dynamics.apply_ground` (taken only on the floor) run lane by lane. Lanes past
the
last vehicle repeat the block's first vehicle and are discarded.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sitl.model.control import SETPOINT_SIZE, SP_YAW, control_inputs, heading_error
from sitl.model.dynamics import STATE_SIZE, apply_ground, input_terms, on_floor, rk4

#: vehicles per block: one 256-bit vector of float64
LANES = 4
_SP = STATE_SIZE  # first setpoint row of a block
_U = _SP + SETPOINT_SIZE  # first row of the held input's terms (sitl.model.dynamics.input_terms)
_YAW_ERR = _U + 4  # heading error row
_ROWS = _YAW_ERR + 1


@njit(cache=True, error_model="numpy", inline="always")
def _state(w: np.ndarray, lane: int):
    """Lane ``lane``'s state as a 13-tuple."""
    return (
        w[0 * LANES + lane],
        w[1 * LANES + lane],
        w[2 * LANES + lane],
        w[3 * LANES + lane],
        w[4 * LANES + lane],
        w[5 * LANES + lane],
        w[6 * LANES + lane],
        w[7 * LANES + lane],
        w[8 * LANES + lane],
        w[9 * LANES + lane],
        w[10 * LANES + lane],
        w[11 * LANES + lane],
        w[12 * LANES + lane],
    )


@njit(cache=True, error_model="numpy", inline="always")
def _setpoint(w: np.ndarray, lane: int):
    """Lane ``lane``'s setpoint as a 10-tuple."""
    return (
        w[(_SP + 0) * LANES + lane],
        w[(_SP + 1) * LANES + lane],
        w[(_SP + 2) * LANES + lane],
        w[(_SP + 3) * LANES + lane],
        w[(_SP + 4) * LANES + lane],
        w[(_SP + 5) * LANES + lane],
        w[(_SP + 6) * LANES + lane],
        w[(_SP + 7) * LANES + lane],
        w[(_SP + 8) * LANES + lane],
        w[(_SP + 9) * LANES + lane],
    )


@njit(cache=True, error_model="numpy", inline="always")
def _input(w: np.ndarray, lane: int):
    """Lane ``lane``'s held input terms as a 4-tuple."""
    return (
        w[(_U + 0) * LANES + lane],
        w[(_U + 1) * LANES + lane],
        w[(_U + 2) * LANES + lane],
        w[(_U + 3) * LANES + lane],
    )


@njit(cache=True, error_model="numpy", inline="always")
def _put_state(w: np.ndarray, lane: int, s) -> None:
    """Store the 13-tuple ``s`` as lane ``lane``'s state (constant indices: no tuple loop)."""
    w[0 * LANES + lane] = s[0]
    w[1 * LANES + lane] = s[1]
    w[2 * LANES + lane] = s[2]
    w[3 * LANES + lane] = s[3]
    w[4 * LANES + lane] = s[4]
    w[5 * LANES + lane] = s[5]
    w[6 * LANES + lane] = s[6]
    w[7 * LANES + lane] = s[7]
    w[8 * LANES + lane] = s[8]
    w[9 * LANES + lane] = s[9]
    w[10 * LANES + lane] = s[10]
    w[11 * LANES + lane] = s[11]
    w[12 * LANES + lane] = s[12]


@njit(cache=True, error_model="numpy", inline="always")
def _put_input(w: np.ndarray, lane: int, u) -> None:
    """Store the 4-tuple ``u`` as lane ``lane``'s held input terms."""
    w[(_U + 0) * LANES + lane] = u[0]
    w[(_U + 1) * LANES + lane] = u[1]
    w[(_U + 2) * LANES + lane] = u[2]
    w[(_U + 3) * LANES + lane] = u[3]


@njit(cache=True, error_model="numpy")
def _control_tick(w: np.ndarray, used: int, air: tuple, gains: tuple) -> None:
    """The inner loop of every lane: ``U`` from state and setpoint (held until the next)."""
    for lane in range(used):
        yaw_ref = w[(_SP + SP_YAW) * LANES + lane]
        w[_YAW_ERR * LANES + lane] = heading_error(_state(w, lane), yaw_ref)
    for lane in range(used, LANES):
        w[_YAW_ERR * LANES + lane] = w[_YAW_ERR * LANES]
    for lane in range(LANES):  # vectorised
        s, sp, yaw_err = _state(w, lane), _setpoint(w, lane), w[_YAW_ERR * LANES + lane]
        _put_input(w, lane, input_terms(control_inputs(s, sp, yaw_err, air, gains), air))


@njit(cache=True, error_model="numpy")
def _physics_step(w: np.ndarray, air: tuple, dt_s: float) -> None:
    """One RK4 step of every lane, then the ground where a lane reached it."""
    floor = False
    for lane in range(LANES):  # vectorised
        s = rk4(_state(w, lane), _input(w, lane), air, dt_s)
        _put_state(w, lane, s)
        floor |= on_floor(s)
    if floor:
        for lane in range(LANES):
            _put_state(w, lane, apply_ground(_state(w, lane)))


@njit(cache=True, error_model="numpy", inline="always")
def _air(a: np.ndarray) -> tuple:
    """The airframe array (``AIR_*`` layout) as a tuple: constants LLVM can keep in registers."""
    return (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8])


@njit(cache=True, error_model="numpy", inline="always")
def _gains(g: np.ndarray) -> tuple:
    """The inner-loop array (``GAIN_*``/``FZ_*`` layout) as a tuple."""
    return (
        g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8], g[9], g[10], g[11], g[12],
        g[13], g[14], g[15], g[16], g[17], g[18], g[19], g[20], g[21], g[22], g[23], g[24], g[25],
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _advance_block(
    states: np.ndarray,
    setpoints: np.ndarray,
    first: int,
    air: tuple,
    gains: tuple,
    dt_s: float,
    physics_per_control: int,
    n_control: int,
) -> None:
    """Advance the vehicles ``first .. first + LANES - 1`` (those that exist) in place."""
    used = min(LANES, states.shape[0] - first)
    w = np.empty(_ROWS * LANES)
    for lane in range(LANES):
        i = first + lane if lane < used else first
        for k in range(STATE_SIZE):
            w[k * LANES + lane] = states[i, k]
        for k in range(SETPOINT_SIZE):
            w[(_SP + k) * LANES + lane] = setpoints[i, k]
    for _ in range(n_control):
        _control_tick(w, used, air, gains)
        for _ in range(physics_per_control):
            _physics_step(w, air, dt_s)
    for lane in range(used):
        for k in range(STATE_SIZE):
            states[first + lane, k] = w[k * LANES + lane]


@njit(cache=True, error_model="numpy")
def advance(
    states: np.ndarray,
    setpoints: np.ndarray,
    air: np.ndarray,
    gains: np.ndarray,
    dt_s: float,
    physics_per_control: int,
    n_control: int,
) -> None:
    """Advance ``states`` (N, 13) in place by ``n_control`` control ticks toward ``setpoints``
    (N, 10); ``dt_s`` is the physics step, ``physics_per_control`` steps per control tick."""
    air_t, gains_t = _air(air), _gains(gains)
    for first in range(0, states.shape[0], LANES):
        _advance_block(
            states, setpoints, first, air_t, gains_t, dt_s, physics_per_control, n_control
        )


@njit(cache=True, error_model="numpy", parallel=True)
def advance_parallel(
    states: np.ndarray,
    setpoints: np.ndarray,
    air: np.ndarray,
    gains: np.ndarray,
    dt_s: float,
    physics_per_control: int,
    n_control: int,
) -> None:
    """:func:`advance` with the blocks spread over numba's threads (same results)."""
    air_t, gains_t = _air(air), _gains(gains)
    for block in prange((states.shape[0] + LANES - 1) // LANES):
        _advance_block(
            states, setpoints, block * LANES, air_t, gains_t, dt_s, physics_per_control, n_control
        )

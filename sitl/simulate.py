"""The one stepping kernel: N vehicles, inner loop + RK4 physics, k control ticks per call.

Each control tick computes ``U`` with :func:`sitl.control.inner_loop` and holds it for
``physics_per_control`` RK4 steps of :func:`sitl.dynamics.rk4_step` (zero-order hold, like a
flight controller driving motors). The SITL process calls it with N = 1; the in-process engine
with all vehicles. :func:`advance` runs the vehicles one after another; :func:`advance_parallel`
spreads them over threads (worth it from a few hundred vehicles). Both call the same
per-vehicle function, so a vehicle's result does not depend on which one ran it or on N.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sitl.control import inner_loop
from sitl.dynamics import rk4_step


@njit(cache=True)
def _advance_one(
    s: np.ndarray,
    sp: np.ndarray,
    air: np.ndarray,
    gains: np.ndarray,
    dt_s: float,
    physics_per_control: int,
    n_control: int,
) -> None:
    u = np.empty(4)
    for _ in range(n_control):
        inner_loop(s, sp, air, gains, u)
        for _ in range(physics_per_control):
            rk4_step(s, u, air, dt_s)


@njit(cache=True)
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
    for i in range(states.shape[0]):
        _advance_one(states[i], setpoints[i], air, gains, dt_s, physics_per_control, n_control)


@njit(cache=True, parallel=True)
def advance_parallel(
    states: np.ndarray,
    setpoints: np.ndarray,
    air: np.ndarray,
    gains: np.ndarray,
    dt_s: float,
    physics_per_control: int,
    n_control: int,
) -> None:
    """:func:`advance` with the vehicles spread over numba's threads (same results)."""
    for i in prange(states.shape[0]):
        _advance_one(states[i], setpoints[i], air, gains, dt_s, physics_per_control, n_control)

"""The in-process engine: every vehicle and its outer loop in one process (issue 3).

It is the reference a lockstep multi-process run must match and the tool for fast sweeps. Per
outer-loop tick (``scenario.outer_hz``), top to bottom:

1. observe every vehicle's state as it crosses MAVLink (float32, :func:`gcs.mission.wire`);
2. each vehicle's phase, then every setpoint with :func:`gcs.mission.all_setpoints` (guidance
   route, eq. 21-24, and optimal APF, eq. 25-32: the functions a ground-station agent calls);
3. step all vehicles ``control_hz / outer_hz`` inner-loop ticks with the one stepping kernel.

The mission, from the ground: every vehicle climbs to its takeoff point, then the outer loop
forms up, flies and avoids until the leader is within ``arrive_radius_m`` of the target.
Deterministic: no clocks, no randomness, fixed summation orders.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs.mission import FORMATION, TAKEOFF, OuterLoop, all_setpoints, wire
from gcs.scenario import ResolvedScenario
from sitl.dynamics import STATE_SIZE, hover_state
from sitl.simulate import advance, advance_parallel

#: from this many vehicles on, the kernel's threaded variant is used (same results)
PARALLEL_FROM = 64


@dataclass
class Flight:
    """What one run recorded, one row per outer-loop tick (tick 0 = the start)."""

    t_s: np.ndarray  #: (T,) sim time [s]
    states: np.ndarray  #: (T, N, 13) vehicle states (layout of sitl.dynamics)
    references: np.ndarray  #: (T, N, 3) position references sent [m; ENU]
    guidance: np.ndarray  #: (T, N, 3) guidance points (leader: its own position) [m; ENU]
    phases: np.ndarray  #: (T, N) mission phase of each vehicle (gcs.mission.PHASE_NAMES)
    rho0_m: np.ndarray  #: (M,) influence distance per obstacle of the chosen strategy
    reached_target: bool
    time_to_target_s: float | None
    wall_time_s: float


def fly(res: ResolvedScenario, progress: Callable[[float, float], None] | None = None) -> Flight:
    """Fly the scenario; ``progress(sim_time_s, leader_distance_m)`` is called now and then."""
    sc, veh = res.scenario, res.vehicle
    n = res.n_vehicles
    loop = OuterLoop.from_scenario(res)
    kernel = advance_parallel if n >= PARALLEL_FROM else advance
    step_args = (
        veh.airframe.as_array(),
        veh.inner_loop.as_array(),
        veh.rates.physics_dt_s,
        veh.rates.physics_per_control,
        res.control_ticks_per_outer,
    )
    dt_outer = 1.0 / sc.outer_hz
    states = np.array([hover_state(*start) for start in sc.starts_m]).reshape(n, STATE_SIZE)
    phases = np.full(n, TAKEOFF)
    course = loop.initial_course()
    rows_t, rows_s, rows_ref, rows_g, rows_phase = [], [], [], [], []
    tick, reached_at = 0, None
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    wall_start = time.perf_counter()
    while True:
        observed = wire(states[:, :6])
        positions, velocities = observed[:, :3], observed[:, 3:]
        phases = loop.next_phases(positions, phases)
        course = loop.course(positions, course)
        setpoints, guidance = all_setpoints(loop, positions, velocities, phases, course)
        rows_t.append(tick * dt_outer)
        rows_s.append(states.copy())
        rows_ref.append(setpoints[:, :3])
        rows_g.append(guidance)
        rows_phase.append(phases)
        distance = float(np.linalg.norm(positions[0] - loop.target))
        if progress is not None and tick % round(sc.outer_hz) == 0:
            progress(tick * dt_outer, distance)
        if phases[0] == FORMATION and distance <= sc.mission.arrive_radius_m:
            reached_at = tick * dt_outer
            break
        if tick == max_ticks:
            break
        kernel(states, setpoints, *step_args)
        tick += 1
    return Flight(
        t_s=np.array(rows_t),
        states=np.array(rows_s),
        references=np.array(rows_ref),
        guidance=np.array(rows_g),
        phases=np.array(rows_phase),
        rho0_m=loop.rho0,
        reached_target=reached_at is not None,
        time_to_target_s=reached_at,
        wall_time_s=time.perf_counter() - wall_start,
    )

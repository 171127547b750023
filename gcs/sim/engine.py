"""The in-process engine: every vehicle and its outer loop in one process.

It is the reference a lockstep multi-process run must match and the tool for fast sweeps. Per
outer-loop tick (``scenario.outer_hz``), top to bottom:

1. observe every vehicle's state as it crosses MAVLink: each vehicle flies in its own local
   frame, whose origin is the geodetic point of its start (:mod:`common.origin`, as a
   ``qswarm sitl`` vehicle or a real autopilot has it), its position goes out as float32 in
   that frame and the station adds the origin's offset in the scenario frame (float64);
2. each vehicle's phase, then every setpoint with
   :func:`gcs.guidance.outer_loop.tick_setpoints` (guidance route, eq. 21-24, and optimal
   APF, eq. 25-32: the kernel a ground station calls for the vehicles it owns);
3. every position setpoint goes out as float32 in the vehicle's own frame (the scenario's
   minus the origin's offset), as a station's link sends it; step all vehicles
   ``control_hz / outer_hz`` inner-loop ticks with the one stepping kernel.

The ticks run in one kernel (:func:`_fly_ticks`), one second of sim time per call, so no
Python runs per tick; it calls the same kernels as the functions above. The mission, from the
ground: every vehicle climbs to its takeoff point, then the outer loop forms up, flies and
avoids until the leader is within ``arrive_radius_m`` of the target. Deterministic: no
clocks, no randomness, fixed summation orders.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit

from common.origin import origin_offset, vehicle_origin
from gcs.guidance.outer_loop import (
    FORMATION,
    TAKEOFF,
    OuterLoop,
    may_arrive,
    tick_setpoints,
    update_phases,
)
from gcs.sim.scenario import ResolvedScenario
from sitl.model.control import SETPOINT_SIZE
from sitl.model.dynamics import STATE_SIZE, hover_state
from sitl.model.stepping import advance, advance_parallel

#: from this many vehicles on, the kernel's threaded variant is used (same results)
PARALLEL_FROM = 64
#: :func:`_fly_ticks` stopped because: it ran its ticks, the leader may have arrived (the
#: caller decides), or the last tick (``max_time_s``) is recorded
RAN, MAY_HAVE_ARRIVED, LAST_TICK = 0, 1, 2


@dataclass
class Flight:
    """What one run recorded, one row per outer-loop tick (tick 0 = the start)."""

    t_s: np.ndarray  #: (T,) sim time [s]
    states: np.ndarray  #: (T, N, 13) vehicle states (layout of sitl.model.dynamics)
    references: np.ndarray  #: (T, N, 3) position references sent [m; ENU]
    guidance: np.ndarray  #: (T, N, 3) guidance points (leader: its own position) [m; ENU]
    phases: np.ndarray  #: (T, N) mission phase of each vehicle (outer_loop.PHASE_NAMES)
    rho0_m: np.ndarray  #: (M,) influence distance per obstacle of the chosen strategy
    reached_target: bool
    time_to_target_s: float | None
    wall_time_s: float
    #: (N, len(gcs.guidance.envelope.CLAMP_KINDS)) setpoints clamped by the safety envelope
    clamps: np.ndarray | None = None
    #: (T, N, 6) position and velocity as the station observes them (the engine: the float32
    #: telemetry of each vehicle's own frame mapped into the scenario's; None: ``states``)
    observed: np.ndarray | None = None
    #: a station's in-flight link events (gcs.mavlink.watch.LinkEvent.as_dict), None: none kept
    events: list | None = None

    def rows(self, start: int) -> Flight:
        """The ticks from ``start`` on (what the trajectory file shows of them)."""
        return dataclasses.replace(
            self, t_s=self.t_s[start:], states=self.states[start:],
            references=self.references[start:], guidance=self.guidance[start:],
            phases=self.phases[start:],
            observed=None if self.observed is None else self.observed[start:])


def _leader_distance(observed: np.ndarray, target: np.ndarray) -> float:
    """The leader's distance to the target as observed over the wire [m] (the arrival test)."""
    return float(np.linalg.norm(observed[0, :3] - target))


def vehicle_origins(res: ResolvedScenario) -> np.ndarray:
    """(N, 3) the offsets [m; ENU] of every vehicle's own local origin in the scenario frame:
    the origin of a vehicle is the geodetic point of its start (:mod:`common.origin`),
    as ``qswarm sitl`` places it and a station reads it back from GPS_GLOBAL_ORIGIN."""
    origin = res.scenario.origin
    return np.array([origin_offset(vehicle_origin(origin, start), origin)
                     for start in res.scenario.starts_m]).reshape(-1, 3)


def fly(res: ResolvedScenario, progress: Callable[[float, float], None] | None = None) -> Flight:
    """Fly the scenario; ``progress(sim_time_s, leader_distance_m)`` is called now and then."""
    sc, veh = res.scenario, res.vehicle
    n = res.n_vehicles
    loop = OuterLoop.from_scenario(res)
    dt_outer = 1.0 / sc.outer_hz
    per_second = max(1, round(sc.outer_hz))
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    origins = vehicle_origins(res)
    starts = np.array(sc.starts_m, dtype=np.float64).reshape(n, 3) - origins  # own frames
    states = np.array([hover_state(*start) for start in starts]).reshape(n, STATE_SIZE)
    phases = np.full(n, TAKEOFF)
    setpoints = np.zeros((n, SETPOINT_SIZE))
    course = loop.initial_course()
    step = (veh.airframe.as_array(), veh.inner_loop.as_array(), veh.rates.physics_dt_s,
            veh.rates.physics_per_control, res.control_ticks_per_outer)
    # Start numba's thread pool: _fly_ticks calls the threaded kernel, and loaded from the cache
    # it does not start the pool itself (only advance_parallel's own dispatcher does).
    numba.get_num_threads()
    chunks: list[tuple[np.ndarray, ...]] = []
    tick, reached_at, step_first = 0, None, False
    wall_start = time.perf_counter()
    while True:
        length = per_second - tick % per_second  # up to the next whole second of sim time
        record = (
            np.empty(length),
            np.empty((length, n, STATE_SIZE)),
            np.empty((length, n, 6)),
            np.empty((length, n, 3)),
            np.empty((length, n, 3)),
            np.empty((length, n), dtype=phases.dtype),
        )
        rows, status, course = _fly_ticks(loop, states, phases, setpoints, course, tick, length,
                                          step_first, record, origins, step, n >= PARALLEL_FROM,
                                          dt_outer, max_ticks)
        chunks.append(tuple(a[:rows] for a in record))
        if progress is not None and tick % per_second == 0:
            progress(tick * dt_outer, _leader_distance(record[2][0], loop.target))
        last = tick + rows - 1  # the last tick recorded
        if status == LAST_TICK:
            break
        if status == MAY_HAVE_ARRIVED:
            if loop.arrived(FORMATION, record[2][rows - 1, 0, :3]):
                reached_at = last * dt_outer
                break
            if last == max_ticks:
                break
        tick, step_first = last + 1, status == MAY_HAVE_ARRIVED
    t_s, rec_states, observed, references, guidance, rec_phases = (
        np.concatenate([c[k] for c in chunks]) for k in range(6)
    )
    return Flight(
        t_s=t_s,
        states=rec_states,
        references=references,
        guidance=guidance,
        phases=rec_phases,
        rho0_m=loop.rho0,
        reached_target=reached_at is not None,
        time_to_target_s=reached_at,
        wall_time_s=time.perf_counter() - wall_start,
        clamps=loop.clamps.copy(),
        observed=observed,
    )


@njit(cache=True, error_model="numpy")
def _fly_ticks(loop, states, phases, setpoints, course, tick, n_rows, step_first, record,
               origins, step, parallel, dt_outer, max_ticks):
    """Ticks ``tick, tick + 1, ...`` of :func:`fly` for the outer loop ``loop``: one recorded
    row each (``record``: time, states, observed, references, guidance and phases rows).

    ``states`` (each vehicle in its own frame, whose origin is ``origins[i]`` in the
    scenario's), ``phases``, ``setpoints`` (the last sent, in the vehicles' frames) are
    updated in place; the rows record the states in the scenario frame. With
    ``step_first`` the vehicles first finish the previous tick (step with ``setpoints``).
    Returns ``(rows, status, course)``: after ``n_rows`` rows (``RAN``, the vehicles stepped
    past the last), or at a row where the leader may have arrived (``MAY_HAVE_ARRIVED``,
    :func:`gcs.guidance.outer_loop.may_arrive`; :func:`fly` decides with
    :meth:`gcs.guidance.outer_loop.OuterLoop.arrived`, as the station does) or at
    ``max_ticks`` (``LAST_TICK``), both before stepping.
    """
    rec_t, rec_states, rec_observed, rec_references, rec_guidance, rec_phases = record
    n = states.shape[0]
    positions, velocities = np.empty((n, 3)), np.empty((n, 3))
    every, stale, held = np.arange(n), np.zeros(n, np.bool_), np.full((n, 3), np.nan)
    if step_first:
        _step(states, setpoints, step, parallel)
    for row in range(n_rows):
        for i in range(n):
            for k in range(3):  # the wire (float32, the vehicle's frame), then the station
                positions[i, k] = np.float64(np.float32(states[i, k])) + origins[i, k]
                velocities[i, k] = np.float64(np.float32(states[i, 3 + k]))
        update_phases(loop, every, positions, phases)
        for i in range(n):  # a guide still taking off is not followed yet (as the station)
            stale[i] = phases[i] == TAKEOFF
        sent, guidance, course = tick_setpoints(loop, every, positions, velocities, phases,
                                                course, stale, held)
        setpoints[:] = sent
        for i in range(n):
            for k in range(3):  # the wire: float32 in the vehicle's own frame
                setpoints[i, k] = np.float64(np.float32(sent[i, k] - origins[i, k]))
        rec_t[row] = (tick + row) * dt_outer
        rec_states[row] = states
        for i in range(n):
            for k in range(3):
                rec_states[row, i, k] = states[i, k] + origins[i, k]
                rec_observed[row, i, k] = positions[i, k]
                rec_observed[row, i, 3 + k] = velocities[i, k]
        rec_references[row] = sent[:, :3]
        rec_guidance[row] = guidance
        rec_phases[row] = phases
        if may_arrive(loop, phases[0], positions):
            return row + 1, MAY_HAVE_ARRIVED, course
        if tick + row == max_ticks:
            return row + 1, LAST_TICK, course
        _step(states, setpoints, step, parallel)
    return n_rows, RAN, course


@njit(cache=True, error_model="numpy")
def _step(states: np.ndarray, setpoints: np.ndarray, step: tuple, parallel: bool) -> None:
    """One outer-loop tick of the stepping kernel (threaded from ``PARALLEL_FROM`` vehicles)."""
    if parallel:
        advance_parallel(states, setpoints, *step)
    else:
        advance(states, setpoints, *step)

"""The ground-station loop: agents flown tick by tick, in lockstep or in real time (issue 5).

One loop serves ``qswarm run --engine sitl`` (every agent in one station) and ``qswarm gcs
--vehicles ...`` (a subset of agents; the others in other processes or on other machines).
Per outer-loop tick ``k`` (``scenario.outer_hz``), in the order of :mod:`gcs.engine`, so a
lockstep run flies the engine's trajectory to the bit:

1. every own agent reads its vehicle's telemetry and publishes state ``k`` on the bus;
2. the states of all N vehicles are taken from the bus: **lockstep** waits for exactly state
   ``k`` of every vehicle (:meth:`gcs.bus.Bus.wait_seq`), which also keeps stations in other
   processes in step; **realtime** takes the latest ones and marks those older than
   ``mission.stale_after_s`` (sim seconds: wall age times ``speed``) as stale;
3. every own agent computes and sends its setpoint;
4. the tick is recorded; the run ends when the leader's state carries the ``FORMATION``
   flag and is within ``mission.arrive_radius_m`` of the target, or at ``max_time_s``;
5. **lockstep**: every own vehicle is granted ``control_hz / outer_hz`` control ticks, all
   grants sent first, then all ACKs collected (the vehicle processes run in parallel);
   **realtime**: the loop sleeps to the tick's deadline ``start + k / (outer_hz * speed)``.
   A tick *misses its deadline* when its work ends after the next tick's deadline.

What the station records of a vehicle is what it sees of it: the float32 telemetry and the
heading (a yaw-only attitude); setpoints of vehicles flown by other stations are NaN.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from gcs.agent import Agent
from gcs.bus import Bus, StateFlags, VehicleState
from gcs.engine import Flight
from gcs.mission import FORMATION, TAKEOFF
from gcs.scenario import ResolvedScenario
from sitl.dynamics import STATE_SIZE

Clock = Literal["lockstep", "realtime"]
STARTUP_TIMEOUT_S = 60.0  #: lockstep: wait this long for every vehicle's first state
TICK_TIMEOUT_S = 10.0  #: lockstep: then this long per tick


@dataclass(frozen=True)
class ClockReport:
    """How the station kept its schedule."""

    clock: Clock
    speed: float
    ticks: int  #: outer-loop ticks flown
    deadline_misses: int  #: realtime: ticks whose work ended after the next deadline
    max_lateness_s: float  #: realtime: latest start of a tick after its deadline [s]

    def as_dict(self) -> dict:
        return {
            "clock": self.clock,
            "speed": self.speed,
            "outer_ticks": self.ticks,
            "deadline_misses": self.deadline_misses,
            "max_lateness_s": self.max_lateness_s,
        }


def fly_station(
    res: ResolvedScenario,
    agents: Sequence[Agent],
    bus: Bus,
    sysids: Sequence[int],
    *,
    clock: Clock = "lockstep",
    speed: float = 1.0,
    progress: Callable[[float, float], None] | None = None,
) -> tuple[Flight, ClockReport]:
    """Fly ``agents`` (already started, :meth:`Agent.start_mission`) to the end of the
    mission; ``sysids`` are all N vehicles' system ids in scenario order."""
    sc, n = res.scenario, res.n_vehicles
    loop = agents[0].loop
    period = 1.0 / sc.outer_hz
    ticks_per_grant = res.control_ticks_per_outer
    starts = np.array(sc.starts_m, dtype=np.float64).reshape(n, 3)
    bus.subscribe(sysids)
    rows_t, rows_s, rows_ref, rows_g, rows_phase = [], [], [], [], []
    tick, reached_at, misses, max_late = 0, None, 0, 0.0
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    wall_start = time.perf_counter()
    while True:
        t_s = tick * period
        if clock == "realtime":
            deadline = wall_start + t_s / speed
            late = time.perf_counter() - deadline
            if late < 0:
                time.sleep(-late)
            max_late = max(max_late, late)
            for agent in agents:
                agent.link.poll()
        for agent in agents:
            agent.observe(tick, t_s)
        if clock == "lockstep":
            timeout = STARTUP_TIMEOUT_S if tick == 0 else TICK_TIMEOUT_S
            states: list[VehicleState | None] = list(bus.wait_seq(sysids, tick, timeout))
            stale = np.zeros(n, dtype=bool)
        else:
            now, alive = time.monotonic(), bus.alive()
            states = [bus.latest(s) for s in sysids]
            ages = [bus.age_s(s, now) for s in sysids]
            stale = np.array(
                [
                    s not in alive or a is None or a * speed > sc.mission.stale_after_s
                    for s, a in zip(sysids, ages, strict=True)
                ]
            )
        seen = _seen(states, starts)
        references = np.full((n, 3), np.nan)
        for agent in agents:
            references[agent.index] = agent.act(seen[:, :6], stale)[:3]
        phases = np.array(
            [
                FORMATION if st is not None and st.flags & StateFlags.FORMATION else TAKEOFF
                for st in states
            ]
        )
        rows_t.append(t_s)
        rows_s.append(_state_rows(seen))
        rows_ref.append(references)
        rows_g.append(loop.guidance(seen[:, :3], agents[0].course_rad))
        rows_phase.append(phases)
        distance = float(np.linalg.norm(seen[0, :3] - loop.target))
        if progress is not None and tick % round(sc.outer_hz) == 0:
            progress(t_s, distance)
        if phases[0] == FORMATION and distance <= sc.mission.arrive_radius_m:
            reached_at = t_s
            break
        if tick == max_ticks:
            break
        if clock == "lockstep":
            for agent in agents:
                agent.link.send_grant(ticks_per_grant)
            for agent in agents:
                agent.link.wait_grant()
        elif time.perf_counter() > wall_start + (t_s + period) / speed:
            misses += 1
        tick += 1
    flight = Flight(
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
    return flight, ClockReport(clock, speed, tick + 1, misses, max_late)


def _seen(states: Sequence[VehicleState | None], starts: np.ndarray) -> np.ndarray:
    """(N, 7) position, velocity and heading of every vehicle as the bus gave them; a vehicle
    never heard of is assumed at rest at its start."""
    seen = np.zeros((len(states), 7))
    for i, st in enumerate(states):
        if st is None:
            seen[i, :3] = starts[i]
        else:
            seen[i] = (st.x_m, st.y_m, st.z_m, st.vx_mps, st.vy_mps, st.vz_mps, st.yaw_rad)
    return seen


def _state_rows(seen: np.ndarray) -> np.ndarray:
    """State rows (layout of sitl.dynamics) from what the station sees: position, velocity and
    the heading (a yaw-only attitude quaternion); body rates unknown (0)."""
    out = np.zeros((seen.shape[0], STATE_SIZE))
    out[:, :6] = seen[:, :6]
    out[:, 6] = np.cos(0.5 * seen[:, 6])
    out[:, 9] = np.sin(0.5 * seen[:, 6])
    return out

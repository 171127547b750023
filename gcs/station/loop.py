"""The ground-station loop: agents flown tick by tick, in lockstep or in real time (issue 5).

One loop serves ``qswarm run --engine sitl`` (every agent in one station) and ``qswarm gcs
--vehicles ...`` (a subset of agents; the others in other processes or on other machines).
Per outer-loop tick ``k`` (``scenario.outer_hz``), in the order of :mod:`gcs.sim.engine`, so a
lockstep run flies the engine's trajectory to the bit:

1. every own agent reads its vehicle's telemetry and publishes state ``k`` on the bus;
2. the states of all N vehicles are taken from the bus: **lockstep** waits for exactly state
   ``k`` of every vehicle (:meth:`gcs.bus.bus.Bus.wait_seq`), which also keeps stations in other
   processes in step; **realtime** takes the latest ones and marks those older than
   ``mission.stale_after_s`` (sim seconds: wall age times ``speed``) as stale;
3. every own agent computes and sends its setpoint; **lockstep**: with the grant of the
   next ``control_hz / outer_hz`` control ticks in the same datagram (grant protocol v2,
   :mod:`gcs.mavlink.client`), so vehicle ``i`` already runs while agent ``i + 1`` computes;
4. the tick is recorded; the run ends when the leader's state carries the ``FORMATION``
   flag and is within ``mission.arrive_radius_m`` of the target, or at ``max_time_s`` (that
   tick's setpoints go out without a grant);
5. **lockstep**: the grants are collected in the order the vehicles answer
   (:meth:`gcs.station.agent.AgentGroup.observe_as_answered`) and each agent observes and
   publishes state ``k + 1`` (step 1 of the next tick) as soon as its vehicle has answered;
   **realtime**: the loop sleeps to the tick's deadline ``start + k / (outer_hz * speed)``.
   A tick *misses its deadline* when its work ends after the next tick's deadline.

Before tick 0, lockstep grants every own vehicle 0 ticks (the vehicles' tick counts, the
start of protocol v2) and publishes state 0 the same way.

What the station records of a vehicle is what it sees of it: the float32 telemetry and the
heading (a yaw-only attitude); setpoints of vehicles flown by other stations are NaN. Per
tick it keeps the bus states, its own references, the phases and the leader's course; the
state rows and the guidance points are computed from them once, after the flight (the same
functions on the same values: the same numbers as per tick).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from gcs.bus import KINEMATICS, Bus, StateFlags, VehicleState
from gcs.guidance.outer_loop import FORMATION, TAKEOFF, OuterLoop
from gcs.mavlink.client import poll_all
from gcs.mavlink.startup import leave_safe
from gcs.mavlink.watch import LOST_AFTER_S
from gcs.sim.engine import Flight
from gcs.sim.scenario import ResolvedScenario
from gcs.station.agent import Agent, AgentGroup
from sitl.model.dynamics import STATE_SIZE

Clock = Literal["lockstep", "realtime"]
#: lockstep: wait this long for every vehicle's first state and first interval (the vehicles
#: may load their kernels then)
STARTUP_TIMEOUT_S = 60.0
TICK_TIMEOUT_S = 10.0  #: lockstep: then this long per tick
_FORMATION = int(StateFlags.FORMATION)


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
    safe_mode: str = "hold",
) -> tuple[Flight, ClockReport]:
    """Fly ``agents`` (already started, :meth:`Agent.start_mission`) to the end of the
    mission; ``sysids`` are all N vehicles' system ids in scenario order. The links are
    watched in flight (:meth:`gcs.mavlink.client.VehicleLink.events`): an event (a disarm,
    a foreign mode change, lost telemetry, a reset link) is said, recorded in
    ``Flight.events`` and ends the flight. However it ends, every vehicle is then left in
    ``safe_mode`` (:func:`gcs.mavlink.startup.leave_safe`)."""
    links = [agent.link for agent in agents]
    for link in links:
        link.watch(None if clock == "lockstep" else LOST_AFTER_S)
    try:
        return _fly_station(res, agents, bus, sysids, clock, speed, progress)
    finally:
        leave_safe(links, safe_mode)


def _fly_station(res, agents, bus, sysids, clock, speed, progress):
    """:func:`fly_station`'s flight."""
    sc, n = res.scenario, res.n_vehicles
    loop = agents[0].loop
    period = 1.0 / sc.outer_hz
    per_second = round(sc.outer_hz)
    lockstep = clock == "lockstep"
    ticks_per_grant = res.control_ticks_per_outer if lockstep else None
    starts = [tuple(map(float, start)) for start in sc.starts_m]
    fresh = [False] * n
    bus.subscribe(sysids)
    record = _Record(loop, n, [agent.index for agent in agents])
    together = AgentGroup(agents)
    links = [agent.link for agent in agents]
    tick, reached_at, misses, max_late = 0, None, 0, 0.0
    events: list = []  # the links' in-flight events (gcs.mavlink.watch)
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    loop.warm_kernels(np.array(starts))
    wall_start = time.perf_counter()
    if lockstep:  # a 0-tick grant each: the vehicles' tick counts, then state 0 is published
        for agent in agents:
            agent.link.send_grant(0)
        together.observe_as_answered(0, 0.0, STARTUP_TIMEOUT_S)
    while True:
        t_s = tick * period
        if lockstep:
            timeout = STARTUP_TIMEOUT_S if tick == 0 else TICK_TIMEOUT_S
            states: Sequence[VehicleState | None] = bus.wait_seq(sysids, tick, timeout)
            stale = fresh
        else:
            max_late = max(max_late, _sleep_until(wall_start + t_s / speed))
            poll_all(links)
            for agent in agents:
                agent.observe(tick, t_s)
            states, stale = _latest(bus, sysids, speed, sc.mission.stale_after_s)
        seen = _seen(states, starts)
        positions, velocities = seen[:, :3].copy(), seen[:, 3:6].copy()
        phases = [
            FORMATION if st is not None and st.flags.value & _FORMATION else TAKEOFF
            for st in states
        ]
        report = progress is not None and tick % per_second == 0
        arrived = phases[0] == FORMATION and _within(seen[0, :3], loop.target,
                                                     sc.mission.arrive_radius_m)
        last = arrived or tick == max_ticks or _link_events(links, events)
        grant = None if last else ticks_per_grant  # lockstep: the next interval's grant
        acted = together.act(states, positions, velocities, stale, grant)
        references = [setpoint[:3] for setpoint in acted]
        record.add(t_s, seen, references, agents[0].course_rad, phases)
        if report:
            progress(t_s, float(np.linalg.norm(seen[0, :3] - loop.target)))
        if last:
            reached_at = t_s if arrived else None
            break
        if lockstep:
            together.observe_as_answered(tick + 1, (tick + 1) * period, timeout)
        elif time.perf_counter() > wall_start + (t_s + period) / speed:
            misses += 1
        tick += 1
    flight = record.flight(reached_at, time.perf_counter() - wall_start)
    flight.clamps = loop.clamps.copy()
    flight.events = [event.as_dict(wall_start) for event in events]
    return flight, ClockReport(clock, speed, tick + 1, misses, max_late)


def _link_events(links, events: list) -> bool:
    """Take the links' in-flight events into ``events``, each said in one line; whether
    there was one (the flight then ends: every vehicle holds, :func:`fly_station`)."""
    new = [event for link in links for event in link.events()]
    for event in new:
        print(f"qswarm: {event.line()}; ending the flight", file=sys.stderr, flush=True)
    events += new
    return bool(new)


def _sleep_until(deadline: float) -> float:
    """Realtime: sleep to ``deadline`` (``time.perf_counter()``); how late it is [s]."""
    late = time.perf_counter() - deadline
    if late < 0:
        time.sleep(-late)
    return late


def _latest(bus: Bus, sysids: Sequence[int], speed: float,
            stale_after_s: float) -> tuple[list[VehicleState | None], list[bool]]:
    """Realtime: every vehicle's latest state on the bus and whether it is stale (older
    than ``stale_after_s`` sim seconds, never seen, or its liveliness token gone)."""
    now, alive = time.monotonic(), bus.alive()
    states = [bus.latest(s) for s in sysids]
    stale = []
    for sysid in sysids:
        age = bus.age_s(sysid, now)
        stale.append(sysid not in alive or age is None or age * speed > stale_after_s)
    return states, stale


def _within(position: np.ndarray, target: np.ndarray, radius: float) -> bool:
    """Whether ``position`` is within ``radius`` of ``target`` by numpy's norm (the
    engine's arrival test), decided by plain floats when it is not near the radius."""
    (x, y, z), (tx, ty, tz) = position.tolist(), target.tolist()
    if math.sqrt((x - tx) ** 2 + (y - ty) ** 2 + (z - tz) ** 2) > radius * (1.0 + 1e-9):
        return False
    return float(np.linalg.norm(position - target)) <= radius


def _seen(states: Sequence[VehicleState | None], starts: Sequence[tuple]) -> np.ndarray:
    """(N, 7) position, velocity and heading of every vehicle as the bus gave them; a vehicle
    never heard of is assumed at rest at its start."""
    return np.array([
        (*starts[i], 0.0, 0.0, 0.0, 0.0) if st is None else st[KINEMATICS]
        for i, st in enumerate(states)
    ])


class _Record:
    """The rows of a :class:`gcs.sim.engine.Flight`, one per tick; what can be derived from the
    states (the state rows' attitude, the guidance points) is derived once at the end."""

    def __init__(self, loop: OuterLoop, n: int, own: list[int]) -> None:
        self.loop, self.n, self.own = loop, n, own
        self.t: list[float] = []
        self.seen: list[np.ndarray] = []
        self.references: list[list[np.ndarray]] = []
        self.courses: list[float] = []
        self.phases: list[list[int]] = []

    def add(self, t_s: float, seen: np.ndarray, references: list[np.ndarray],
            course_rad: float, phases: list[int]) -> None:
        """One tick: the bus states ``seen`` (N, 7), the own agents' position references,
        the leader's course as the first own agent saw it and every vehicle's phase."""
        self.t.append(t_s)
        self.seen.append(seen)
        self.references.append(references)
        self.courses.append(course_rad)
        self.phases.append(phases)

    def flight(self, reached_at: float | None, wall_time_s: float) -> Flight:
        seen = np.array(self.seen)
        references = np.full((len(self.t), self.n, 3), np.nan)
        references[:, self.own] = np.array(self.references)
        guidance = np.array([self.loop.guidance(np.ascontiguousarray(row[:, :3]), course)
                             for row, course in zip(seen, self.courses, strict=True)])
        return Flight(
            t_s=np.array(self.t),
            states=_state_rows(seen),
            references=references,
            guidance=guidance,
            phases=np.array(self.phases),
            rho0_m=self.loop.rho0,
            reached_target=reached_at is not None,
            time_to_target_s=reached_at,
            wall_time_s=wall_time_s,
        )


def _state_rows(seen: np.ndarray) -> np.ndarray:
    """State rows (layout of sitl.model.dynamics) from what the station sees, (..., 7) -> (...,
    STATE_SIZE): position, velocity and the heading (a yaw-only attitude quaternion); body
    rates unknown (0)."""
    out = np.zeros((*seen.shape[:-1], STATE_SIZE))
    out[..., :6] = seen[..., :6]
    out[..., 6] = np.cos(0.5 * seen[..., 6])
    out[..., 9] = np.sin(0.5 * seen[..., 6])
    return out

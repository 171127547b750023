"""The ground-station loop: agents flown tick by tick, in lockstep or in real time.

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

Losses, operator holds, the leader policies and an early end are the formation's
(:class:`gcs.station.events.Formation`, owned by the loop).
"""


from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from common.terminal import say
from gcs.bus import KINEMATICS, Bus, StateFlags, VehicleState
from gcs.guidance.outer_loop import FORMATION, TAKEOFF
from gcs.mavlink.client import poll_all
from gcs.mavlink.errors import LinkTimeoutError
from gcs.mavlink.startup import leave_safe
from gcs.sim.engine import Flight
from gcs.sim.run_folder import TrajectoryFile
from gcs.sim.scenario import ResolvedScenario
from gcs.station.agent import Agent, AgentGroup
from gcs.station.events import HELD_ALL, FlightInterruptedError, Formation, ending_of
from gcs.station.membership import Loss
from gcs.station.record import Record
from gcs.station.watch import HELD, LOCKSTEP_LOST_AFTER_S, LOST, LOST_AFTER_S, RESUMED, LinkWatch
from sitl.warmups import STATION, warm

Clock = Literal["lockstep", "realtime"]
#: lockstep: wait this long for every vehicle's first state and first interval (the vehicles
#: may load their kernels then)
STARTUP_TIMEOUT_S = 60.0
#: lockstep: then per tick, this much longer than ``lockstep_lost_after_s``: a remote
#: vehicle's state (its own station declares it lost after that bound) [wall s]
TICK_MARGIN_S = 10.0
_FORMATION, _LOST = int(StateFlags.FORMATION), int(StateFlags.LOST)
_HELD = int(StateFlags.HELD)
_WAIT_SLICE_S = 0.1  #: lockstep: a missing state is looked into this often [wall s]


#: lockstep: ``lost(agent, waited_s)``, the cause if that own vehicle, not yet at its tick
#: after ``waited_s`` [wall s], is lost (None: wait on)
LostCheck = Callable[[Agent, float], "str | None"]


class LockstepTime(Protocol):
    """What advances the own vehicles' sim time in lockstep: :class:`VehicleGrants` (our
    vehicles' own tick grants) or the firmware faces' fleet clock
    (:class:`gcs.station.fleet.FaceClocks`). Each step returns the agents whose vehicles it
    declared lost (:meth:`gcs.station.agent.Agent.declare_lost`), with the cause."""

    #: control ticks granted in each setpoint datagram (None: the setpoints carry no grant)
    ticks_per_grant: int | None

    def start(self, group: AgentGroup, timeout_s: float,
              lost: LostCheck) -> list[tuple[Agent, str]]:
        """Before tick 0: hold the vehicles where they are; each agent observes and
        publishes state 0."""

    def advance(self, group: AgentGroup, seq: int, t_s: float, timeout_s: float,
                lost: LostCheck) -> list[tuple[Agent, str]]:
        """Run the vehicles of ``group`` to tick ``seq`` (sim time ``t_s``); each agent
        observes and publishes state ``seq`` once its vehicle is there."""

    def summary(self) -> dict:
        """Its own keys of the run's summary."""


class VehicleGrants:
    """Lockstep on the vehicles' tick grants (grant protocol v2, :mod:`gcs.mavlink.client`):
    a 0-tick grant each before tick 0 (their tick counts), then each tick's setpoints carry
    the grant of the next ``ticks_per_grant`` control ticks, and the answers are collected as
    they come (:meth:`gcs.station.agent.AgentGroup.observe_as_answered`)."""

    def __init__(self, ticks_per_grant: int) -> None:
        self.ticks_per_grant = ticks_per_grant

    def start(self, group: AgentGroup, timeout_s: float,
              lost: LostCheck) -> list[tuple[Agent, str]]:
        for agent in group.agents:
            agent.link.send_grant(0)
        return group.observe_as_answered(0, 0.0, timeout_s, lost)

    def advance(self, group: AgentGroup, seq: int, t_s: float, timeout_s: float,
                lost: LostCheck) -> list[tuple[Agent, str]]:
        return group.observe_as_answered(seq, t_s, timeout_s, lost)

    def summary(self) -> dict:
        return {}


@dataclass(frozen=True)
class ClockReport:
    """How the station kept its schedule."""

    clock: Clock
    speed: float
    ticks: int  #: outer-loop ticks flown
    deadline_misses: int  #: realtime: ticks whose work ended after the next deadline
    max_lateness_s: float  #: realtime: latest start of a tick after its deadline [s]
    grant_resends: int = 0  #: lockstep: grants resent (lost datagrams, late answers)
    #: summary keys of what happened to the formation (``lost_vehicles``, ...)
    formation: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return self.formation | {
            "clock": self.clock,
            "speed": self.speed,
            "outer_ticks": self.ticks,
            "deadline_misses": self.deadline_misses,
            "max_lateness_s": self.max_lateness_s,
            "grant_resends": self.grant_resends,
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
    watches: dict[int, LinkWatch] | None = None,
    leader_policy: str = "continue",
    lost_after_s: float = LOST_AFTER_S,
    lockstep_lost_after_s: float = LOCKSTEP_LOST_AFTER_S,
    events: Callable[[str], None] = say,
    safe_mode: str | None = "hold",
    trajectory: TrajectoryFile | None = None,
    lockstep_time: LockstepTime | None = None,
) -> tuple[Flight, ClockReport]:
    """Fly ``agents`` (already started, :meth:`Agent.start_mission`) to the end of the
    mission; ``sysids`` are all N vehicles' system ids in scenario order. ``watches``: per
    own sysid, how its loss is seen (default: its link alone, with ``lost_after_s`` and
    ``lockstep_lost_after_s``, :mod:`gcs.station.watch`). Returns the flight (with the links'
    events) and the schedule report (with the losses, ``lost_vehicles``); raises
    :class:`FlightInterruptedError` when it ends early. However it ends, every own vehicle is
    then left in ``safe_mode`` (:func:`gcs.mavlink.startup.leave_safe`; None: the caller stops
    the vehicles itself); a vehicle an operator holds at the end is left as the operator has
    it. ``trajectory``: the run folder's trajectory file, written while flying
    (:class:`gcs.sim.run_folder.TrajectoryFile`). ``lockstep_time``: what advances the own
    vehicles' sim time in lockstep (default: their tick grants, :class:`VehicleGrants`)."""
    links = [agent.link for agent in agents]
    for link in links:
        link.watch(None if clock == "lockstep" else lost_after_s)
    station = _Station(res, agents, bus, list(sysids), clock, speed, progress,
                       watches or {}, leader_policy, lost_after_s, lockstep_lost_after_s,
                       events, trajectory, lockstep_time)
    try:
        return station.fly()
    except BaseException as exc:
        raise station.interrupted(exc) from exc
    finally:
        if safe_mode is not None:
            held_agents = station.formation.held_agents
            held = {agent.link for agent in held_agents}
            for agent in held_agents:
                events(f"vehicle {agent.sysid}: held by an operator at the end: left in "
                       f"{agent.link.mode_name}")
            leave_safe([link for link in links if link not in held], safe_mode)


class _Station:
    """One flight of :func:`fly_station`."""

    def __init__(self, res, agents, bus, sysids, clock, speed, progress, watches,
                 leader_policy, lost_after_s, lockstep_lost_after_s, events,
                 trajectory, lockstep_time) -> None:
        sc = res.scenario
        self.res, self.bus, self.sysids, self.clock, self.speed = res, bus, sysids, clock, speed
        self.progress, self.events = progress, events
        self.agents = list(agents)
        self.loop = agents[0].loop
        self.watches = {a.sysid: watches.get(a.sysid)
                        or LinkWatch(a.link, None, lost_after_s, lockstep_lost_after_s)
                        for a in agents}
        self.lost_after_s = lost_after_s
        self.tick_timeout_s = lockstep_lost_after_s + TICK_MARGIN_S  #: lockstep, per tick
        self.period = 1.0 / sc.outer_hz
        self.starts = [tuple(map(float, start)) for start in sc.starts_m]
        self.record = Record(self.loop, res.n_vehicles, trajectory)
        self.together = AgentGroup(agents, res.outer_ticks_per_setpoint)
        self.formation = Formation(res, agents, bus, sysids, leader_policy, lost_after_s,
                                   events, self.record, self.together)
        self.members = self.formation.members
        self.time: LockstepTime = lockstep_time or VehicleGrants(res.control_ticks_per_outer)
        self.tick, self.misses, self.max_late = 0, 0, 0.0
        self.wall_start = time.perf_counter()
        self.wall_start_monotonic = time.monotonic()

    # ------------------------------------------------------------------ the loop
    def fly(self) -> tuple[Flight, ClockReport]:
        res, sc, bus = self.res, self.res.scenario, self.bus
        n, loop, period = res.n_vehicles, self.loop, self.period
        per_second = round(sc.outer_hz)
        lockstep = self.clock == "lockstep"
        ticks_per_grant = self.time.ticks_per_grant if lockstep else None
        bus.subscribe(self.sysids)
        reached_at = None
        max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
        warm(STATION, res)  # loaded now, not at the first tick
        self.wall_start = time.perf_counter()
        self.wall_start_monotonic = time.monotonic()
        together, members, formation = self.together, self.members, self.formation
        first_timeout = max(STARTUP_TIMEOUT_S, self.tick_timeout_s)  # (lockstep, tick 0)
        if lockstep:  # the vehicles held at their tick 0, state 0 published
            self._advance(0, 0.0, first_timeout, startup=True)
        while True:
            tick = self.tick
            t_s = tick * period
            if lockstep:
                timeout = first_timeout if tick == 0 else self.tick_timeout_s
                full, stale = self._lockstep_states(tick, t_s, timeout)
            else:
                self.max_late = max(self.max_late, _sleep_until(self.wall_start + t_s / self.speed))
                full, stale = self._realtime_states(tick, t_s)
            if not together.agents and not formation.held_agents:
                formation.ending = "every own vehicle is lost"
                break
            if formation.ending == HELD_ALL:
                break
            rows = members.rows
            seen = _seen(full, self.starts)
            phases = [FORMATION if st is not None and st.flags.value & _FORMATION else TAKEOFF
                      for st in full]
            if len(rows) < n:  # (a lost vehicle is out of the formation: not held in take-off)
                for i in set(range(n)) - set(rows):
                    phases[i] = FORMATION
            # a guide still taking off is not followed yet, as a stale one (its followers hold)
            stale = [old or phase == TAKEOFF for old, phase in zip(stale, phases, strict=True)]
            if len(rows) == n:
                states, positions, velocities = full, seen[:, :3].copy(), seen[:, 3:6].copy()
            else:
                states = [full[i] for i in rows]
                stale = [stale[i] for i in rows]
                positions = np.ascontiguousarray(seen[list(rows), :3])
                velocities = np.ascontiguousarray(seen[list(rows), 3:6])
                seen[[members.index(s) for s in members.lost]] = np.nan  # (held: seen)
            leader = rows[0]
            arrived = formation.ending is None and members.loop().arrived(phases[leader],
                                                                          seen[leader, :3])
            holding = formation.holding()
            last = arrived or tick == max_ticks or (formation.ending is not None and not holding)
            grant = None if last else ticks_per_grant
            references = np.full((n, 3), np.nan)
            if not together.agents:
                acted = []
            elif holding:
                acted = formation.hold(grant)
            else:
                acted = together.act(states, positions, velocities, stale, grant)
            for agent in formation.held_agents:
                agent.stream_position()
            for agent, setpoint in zip(together.agents, acted, strict=True):
                references[agent.vehicle] = setpoint[:3]
            self.record.add(t_s, seen, references, together.course_rad, phases)
            if self.progress is not None and tick % per_second == 0:
                self.progress(t_s, float(np.linalg.norm(seen[leader, :3] - loop.target)))
            if last:
                reached_at = t_s if arrived else None
                break
            if lockstep:
                self._advance(tick + 1, (tick + 1) * period, timeout)
            elif time.perf_counter() > self.wall_start + (t_s + period) / self.speed:
                self.misses += 1
            self.tick += 1
        flight = self._flight(reached_at)
        return flight, self.report(self.tick + 1)

    def _flight(self, reached_at: float | None) -> Flight:
        """The flight so far, with the setpoints the envelope clamped and the links' events."""
        flight = self.record.flight(reached_at, time.perf_counter() - self.wall_start)
        flight.clamps = self.loop.clamps.copy()
        events = sorted((e for w in self.watches.values() for e in w.events),
                        key=lambda e: e.wall_s)
        flight.events = [e.as_dict(self.wall_start_monotonic) for e in events]
        return flight

    def report(self, ticks: int) -> ClockReport:
        return ClockReport(self.clock, self.speed, ticks, self.misses, self.max_late,
                           self.together.resends, self.summary())

    def summary(self) -> dict:
        out = self.members.summary() | {"bus_dropped": self.bus.dropped}
        if self.clock == "lockstep":
            out |= self.time.summary()
        if self.formation.ending is not None:
            out["ended_early"] = self.formation.ending
        return out

    def interrupted(self, exc: BaseException) -> FlightInterruptedError:
        """The flight so far, for an exception that ended it."""
        reason, code = ending_of(exc)
        return FlightInterruptedError(reason, self._flight(None), self.report(len(self.record.t)),
                                      self.summary(), code)

    # ------------------------------------------------------------------ states and losses
    def _lockstep_states(self, tick: int, t_s: float, timeout: float
                         ) -> tuple[list[VehicleState | None], list[bool]]:
        """Lockstep: state ``tick`` of every survivor (waiting for it); a survivor whose
        owner's liveliness is gone while its state is missing is lost at this tick."""
        bus, members, formation = self.bus, self.members, self.formation
        want = members.row_sysids
        deadline = time.monotonic() + timeout
        while True:
            try:
                got = bus.wait_seq(want, tick, min(_WAIT_SLICE_S, max(0.0, deadline
                                                                      - time.monotonic())))
                break
            except TimeoutError:
                missing = [s for s in want if bus.numbered(s, tick) is None]
                alive, now = bus.alive(), time.monotonic()
                gone = [s for s in missing if formation.token_gone(s, s in alive, now)]
                if gone:
                    formation.lose([Loss(s, t_s, "bus liveliness lost") for s in gone])
                    want = members.row_sysids
                    if not want:
                        raise
                elif time.monotonic() >= deadline:
                    raise LinkTimeoutError(
                        f"no state {tick} of vehicles {missing} on the bus within {timeout:g} s"
                    ) from None
        full: list[VehicleState | None] = [None] * len(self.sysids)
        for sysid, state in zip(want, got, strict=True):
            full[self.members.index(sysid)] = state
        announced = [Loss(st.sysid, t_s, formation.cause(st.sysid)) for st in got
                     if st.flags.value & _LOST]
        if announced:
            formation.lose(announced)
            for loss in announced:
                full[self.members.index(loss.sysid)] = None
        return full, [False] * len(self.sysids)

    def _realtime_states(self, tick: int, t_s: float
                         ) -> tuple[list[VehicleState | None], list[bool]]:
        """Realtime: read the own links, find own and remote losses, take the latest states."""
        together, bus, formation = self.together, self.bus, self.formation
        own = together.agents + formation.held_agents
        poll_all([agent.link for agent in own])
        now = time.monotonic()
        for agent in own:
            found = self.watches[agent.sysid].realtime()
            what, text = found or (None, "")
            if what == LOST:
                agent.declare_lost(tick, t_s)
                formation.causes[agent.sysid] = text
                continue
            if what in (HELD, RESUMED) and agent.operator_hold != (what == HELD):
                agent.operator_hold = what == HELD
                formation.reasons[agent.sysid] = text
            agent.observe(tick, t_s)
        alive = bus.alive()
        losses = []
        held: list[VehicleState] = []
        back: list[int] = []
        full: list[VehicleState | None] = []
        stale: list[bool] = []
        for sysid in self.sysids:
            state = bus.latest(sysid)
            age = bus.age_s(sysid, now)
            if sysid in self.members.lost:
                state = None
            elif state is not None and state.flags.value & _LOST:
                losses.append(Loss(sysid, t_s, formation.cause(sysid)))
                state = None
            elif state is not None and formation.token_gone(sysid, sysid in alive, now) \
                    and age is not None and age >= self.lost_after_s:
                losses.append(Loss(sysid, t_s, "bus liveliness lost"))
                state = None
            elif state is not None and state.flags.value & _HELD:
                held.append(state)
            elif state is not None and sysid in self.members.held:
                back.append(sysid)
            full.append(state)
            stale.append(sysid not in alive or age is None
                         or age * self.speed > self.res.scenario.mission.stale_after_s)
        if losses:
            formation.lose(losses)
        if held or back:
            formation.hold_and_release(held, back, t_s)
        return full, stale

    def _advance(self, seq: int, t_s: float, timeout: float, startup: bool = False) -> None:
        """Lockstep: the own vehicles to tick ``seq`` (:attr:`time`), each observed there;
        own vehicles lost meanwhile are declared as state ``seq`` (the loss takes effect at
        that tick on every station)."""
        watches = self.watches

        def lost(agent: Agent, waited_s: float) -> str | None:
            watch = watches[agent.sysid]
            return watch.exited() if startup else watch.lockstep(waited_s)

        if startup:
            gone = self.time.start(self.together, timeout, lost)
        else:
            gone = self.time.advance(self.together, seq, t_s, timeout, lost)
        for agent, cause in gone:
            self.formation.causes[agent.sysid] = cause


def _sleep_until(deadline: float) -> float:
    """Realtime: sleep to ``deadline`` (``time.perf_counter()``); how late it is [s]."""
    late = time.perf_counter() - deadline
    if late < 0:
        time.sleep(-late)
    return late


def _seen(states: Sequence[VehicleState | None], starts: Sequence[tuple]) -> np.ndarray:
    """(N, 7) position, velocity and heading of every vehicle as the bus gave them; a vehicle
    never heard of is assumed at rest at its start."""
    return np.array([
        (*starts[i], 0.0, 0.0, 0.0, 0.0) if st is None else st[KINEMATICS]
        for i, st in enumerate(states)
    ])

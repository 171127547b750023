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

**Lost vehicles** (:mod:`gcs.station.membership`, :mod:`gcs.station.watch`). An own vehicle
whose process exited or, realtime, whose link is silent for ``lost_after_s``, that was
disarmed, or whose connection was reset, or,
lockstep, whose grant stays unanswered for ``lockstep_lost_after_s`` (a slow vehicle is
waited for), is declared lost on the bus at the tick it was found. A remote one is lost when
its state carries the ``LOST`` flag or its owner's liveliness has been gone for
``lost_after_s`` while the station's bus is connected (lockstep: while the station waits for
its state, up to :data:`TICK_MARGIN_S` longer than ``lockstep_lost_after_s``: its own station
may be waiting for it); a bus cut off from every router and peer loses nobody. The
station says so in one line, re-parents the survivors and flies on with them; lockstep waits
only for the survivors' states from then on. A lost leader: ``leader_policy`` (continue /
hold / land).

**Held vehicles** (realtime). An own vehicle switched by someone else to a mode the station
did not set while its telemetry flows is *held by an operator*: from that tick its states
carry the ``HELD`` flag, every station takes it out of the formation as a lost one (the same
re-parented tree) and puts an obstacle where its states say it is
(:meth:`gcs.station.membership.Membership.hold`); its own station keeps reading it and, instead
of the outer loop's setpoints, streams its own current position. Switched back to the
station's mode, its states go without the flag and it rejoins at that tick. A held vehicle
that disarms, falls silent or is reset is lost. In lockstep the mode is not watched: a vehicle
switched away from OFFBOARD stays in the formation, ignores its setpoints, and follows them
again once switched back.

**Nothing lost on the way out.** Whatever ends the flight early (Ctrl-C, SIGTERM, a link or
bus error) is raised as :class:`FlightInterruptedError`, which carries the flight so far, the
schedule report and the reason, for a partial run folder.
"""


from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from common.errors import ConfigError
from gcs.bus import KINEMATICS, Bus, StateFlags, VehicleState
from gcs.guidance.outer_loop import FORMATION, TAKEOFF, hold_setpoint
from gcs.mavlink.client import poll_all
from gcs.mavlink.errors import LinkError
from gcs.mavlink.startup import leave_safe
from gcs.sim.engine import Flight
from gcs.sim.run_folder import TrajectoryFile
from gcs.sim.scenario import ResolvedScenario
from gcs.station.agent import Agent, AgentGroup
from gcs.station.membership import Loss, Membership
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
HELD_ALL = "every other vehicle is lost or held"  #: why a mission ends when nobody flies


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


class FlightInterruptedError(Exception):
    """The flight ended early; :attr:`flight` and :attr:`report` hold what was flown."""

    def __init__(self, reason: str, flight: Flight, report: ClockReport, extra: dict,
                 exit_code: int) -> None:
        super().__init__(reason)
        self.reason, self.flight, self.report = reason, flight, report
        self.extra = extra  #: summary keys (lost vehicles)
        self.exit_code = exit_code  #: what the command should exit with


def say(text: str) -> None:
    """A station event on stderr, one line of its own (on a terminal it first clears the
    refreshing progress line, which the next refresh draws again below it)."""
    clear = "\r\033[K" if sys.stderr.isatty() else ""
    print(f"{clear}qswarm: {text}", file=sys.stderr, flush=True)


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
    (:class:`gcs.sim.run_folder.TrajectoryFile`)."""
    links = [agent.link for agent in agents]
    for link in links:
        link.watch(None if clock == "lockstep" else lost_after_s)
    station = _Station(res, agents, bus, list(sysids), clock, speed, progress,
                       watches or {}, leader_policy, lost_after_s, lockstep_lost_after_s,
                       events, trajectory)
    try:
        return station.fly()
    except BaseException as exc:
        raise station.interrupted(exc) from exc
    finally:
        if safe_mode is not None:
            held = {agent.link for agent in station.held_agents}
            for agent in station.held_agents:
                events(f"vehicle {agent.sysid}: held by an operator at the end: left in "
                       f"{agent.link.mode_name}")
            leave_safe([link for link in links if link not in held], safe_mode)


class _Station:
    """One flight of :func:`fly_station`."""

    def __init__(self, res, agents, bus, sysids, clock, speed, progress, watches,
                 leader_policy, lost_after_s, lockstep_lost_after_s, events,
                 trajectory) -> None:
        sc = res.scenario
        self.res, self.bus, self.sysids, self.clock, self.speed = res, bus, sysids, clock, speed
        self.progress, self.events = progress, events
        self.agents = list(agents)
        self.loop = agents[0].loop
        self.members = Membership(res, self.loop, sysids, leader_policy)
        self.held_agents: list[Agent] = []  #: own agents whose vehicles an operator holds
        self.watches = {a.sysid: watches.get(a.sysid)
                        or LinkWatch(a.link, None, lost_after_s, lockstep_lost_after_s)
                        for a in agents}
        self.lost_after_s = lost_after_s
        self.tick_timeout_s = lockstep_lost_after_s + TICK_MARGIN_S  #: lockstep, per tick
        self.own = {a.sysid for a in agents}
        self.period = 1.0 / sc.outer_hz
        self.starts = [tuple(map(float, start)) for start in sc.starts_m]
        self.record = Record(self.loop, res.n_vehicles, trajectory)
        self.together = AgentGroup(agents, res.outer_ticks_per_setpoint)
        self.tick, self.misses, self.max_late = 0, 0, 0.0
        self.wall_start = time.perf_counter()
        self.wall_start_monotonic = time.monotonic()
        self.gone_since: dict[int, float] = {}  # remote sysid -> monotonic, no token since
        self.cut_off = False  # the bus has no router or peer (said once)
        self.ending: str | None = None  # why the mission ends early (a leader policy)
        self.causes: dict[int, str] = {}  # own sysid -> why it was declared lost
        self.reasons: dict[int, str] = {}  # own sysid -> why it was declared held / back

    # ------------------------------------------------------------------ the loop
    def fly(self) -> tuple[Flight, ClockReport]:
        res, sc, bus = self.res, self.res.scenario, self.bus
        n, loop, period = res.n_vehicles, self.loop, self.period
        per_second = round(sc.outer_hz)
        lockstep = self.clock == "lockstep"
        ticks_per_grant = res.control_ticks_per_outer if lockstep else None
        bus.subscribe(self.sysids)
        reached_at = None
        max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
        warm(STATION, res)  # loaded now, not at the first tick
        self.wall_start = time.perf_counter()
        self.wall_start_monotonic = time.monotonic()
        together, members = self.together, self.members
        first_timeout = max(STARTUP_TIMEOUT_S, self.tick_timeout_s)  # (lockstep, tick 0)
        if lockstep:  # a 0-tick grant each: the vehicles' tick counts, then state 0 is published
            for agent in self.agents:
                agent.link.send_grant(0)
            self._collect(0, 0.0, first_timeout, startup=True)
        while True:
            tick = self.tick
            t_s = tick * period
            if lockstep:
                timeout = first_timeout if tick == 0 else self.tick_timeout_s
                full, stale = self._lockstep_states(tick, t_s, timeout)
            else:
                self.max_late = max(self.max_late, _sleep_until(self.wall_start + t_s / self.speed))
                full, stale = self._realtime_states(tick, t_s)
            if not together.agents and not self.held_agents:
                self.ending = "every own vehicle is lost"
                break
            if self.ending == HELD_ALL:
                break
            rows = members.rows
            seen = _seen(full, self.starts)
            if len(rows) == n:
                states, positions, velocities = full, seen[:, :3].copy(), seen[:, 3:6].copy()
            else:
                states = [full[i] for i in rows]
                stale = [stale[i] for i in rows]
                positions = np.ascontiguousarray(seen[list(rows), :3])
                velocities = np.ascontiguousarray(seen[list(rows), 3:6])
                seen[[members.index(s) for s in members.lost]] = np.nan  # (held: seen)
            phases = [FORMATION if st is not None and st.flags.value & _FORMATION else TAKEOFF
                      for st in full]
            if len(rows) < n:  # (a lost vehicle is out of the formation: not held in take-off)
                for i in set(range(n)) - set(rows):
                    phases[i] = FORMATION
            leader = rows[0]
            arrived = self.ending is None and members.loop().arrived(phases[leader],
                                                                     seen[leader, :3])
            last = arrived or tick == max_ticks or (self.ending is not None and not self._holding())
            grant = None if last else ticks_per_grant
            references = np.full((n, 3), np.nan)
            if not together.agents:
                acted = []
            elif self._holding():
                acted = self._hold(positions, grant)
            else:
                acted = together.act(states, positions, velocities, stale, grant)
            for agent in self.held_agents:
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
                self._collect(tick + 1, (tick + 1) * period, timeout)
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
        if self.ending is not None:
            out["ended_early"] = self.ending
        return out

    def interrupted(self, exc: BaseException) -> FlightInterruptedError:
        """The flight so far, for an exception that ended it."""
        if isinstance(exc, KeyboardInterrupt):
            reason, code = "interrupted (SIGINT)", 130
        elif isinstance(exc, SystemExit):
            code = exc.code if isinstance(exc.code, int) else 1
            reason = "terminated (SIGTERM)" if code == 143 else f"exit {code}"
        elif isinstance(exc, LinkError | ConfigError):
            reason, code = str(exc), 1
        else:  # (a defect: its kind helps whoever reads the report)
            reason, code = f"internal error ({type(exc).__name__}: {exc})", 1
        flight = self._flight(None)
        return FlightInterruptedError(reason, flight, self.report(len(self.record.t)),
                                 self.summary(), code)

    # ------------------------------------------------------------------ states and losses
    def _lockstep_states(self, tick: int, t_s: float, timeout: float
                         ) -> tuple[list[VehicleState | None], list[bool]]:
        """Lockstep: state ``tick`` of every survivor (waiting for it); a survivor whose
        owner's liveliness is gone while its state is missing is lost at this tick."""
        bus, members = self.bus, self.members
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
                gone = [s for s in missing if self._token_gone(s, s in alive, now)]
                if gone:
                    self._lose([Loss(s, t_s, "bus liveliness lost") for s in gone])
                    want = members.row_sysids
                    if not want:
                        raise
                elif time.monotonic() >= deadline:
                    raise
        full: list[VehicleState | None] = [None] * len(self.sysids)
        for sysid, state in zip(want, got, strict=True):
            full[self.members.index(sysid)] = state
        announced = [Loss(st.sysid, t_s, self._cause(st.sysid)) for st in got
                     if st.flags.value & _LOST]
        if announced:
            self._lose(announced)
            for loss in announced:
                full[self.members.index(loss.sysid)] = None
        return full, [False] * len(self.sysids)

    def _realtime_states(self, tick: int, t_s: float
                         ) -> tuple[list[VehicleState | None], list[bool]]:
        """Realtime: read the own links, find own and remote losses, take the latest states."""
        together, bus = self.together, self.bus
        own = together.agents + self.held_agents
        poll_all([agent.link for agent in own])
        now = time.monotonic()
        for agent in own:
            found = self.watches[agent.sysid].realtime()
            what, text = found or (None, "")
            if what == LOST:
                agent.declare_lost(tick, t_s)
                self.causes[agent.sysid] = text
                continue
            if what in (HELD, RESUMED) and agent.operator_hold != (what == HELD):
                agent.operator_hold = what == HELD
                self.reasons[agent.sysid] = text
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
                losses.append(Loss(sysid, t_s, self._cause(sysid)))
                state = None
            elif state is not None and self._token_gone(sysid, sysid in alive, now) \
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
            self._lose(losses)
        if held or back:
            self._hold_and_release(held, back, t_s)
        return full, stale

    def _token_gone(self, sysid: int, alive: bool, now: float) -> bool:
        """Whether remote ``sysid``'s liveliness token has been gone for ``lost_after_s``
        while this station's bus was connected (a bus cut off from every router and peer,
        e.g. a restarted router, loses nobody: its vehicles come back with it)."""
        if sysid in self.own or alive:
            self.gone_since.pop(sysid, None)
            return False
        if not self.bus.connected():
            if not self.cut_off:
                self.events("bus: no router or peer reachable; remote vehicles held as stale")
            self.cut_off = True
            self.gone_since.pop(sysid, None)
            return False
        if self.cut_off:
            self.events("bus: reconnected")
            self.cut_off = False
        return now - self.gone_since.setdefault(sysid, now) >= self.lost_after_s

    def _cause(self, sysid: int) -> str:
        """Why ``sysid`` was declared lost: the own watch's cause, else its owner's word."""
        return self.causes.pop(sysid, "declared lost by its station")

    def _collect(self, seq: int, t_s: float, timeout: float, startup: bool = False) -> None:
        """Lockstep: collect the grants; own vehicles lost meanwhile are declared as state
        ``seq`` (the loss takes effect at that tick on every station)."""
        watches = self.watches

        def lost(agent: Agent, waited_s: float) -> str | None:
            watch = watches[agent.sysid]
            return watch.exited() if startup else watch.lockstep(waited_s)

        for agent, cause in self.together.observe_as_answered(seq, t_s, timeout, lost):
            self.causes[agent.sysid] = cause

    def _lose(self, losses: list[Loss]) -> None:
        """Take ``losses`` out of the formation: one line each, the survivors re-parented."""
        members = self.members
        before = members.lost
        try:
            new = members.lose(losses)
        except ValueError:
            self.ending = "every vehicle is lost"
            for loss in sorted(losses, key=lambda x: x.sysid):
                if loss.sysid not in before:
                    self.events(f"vehicle {loss.sysid} lost at sim {loss.t_s:.2f} s "
                                f"({loss.cause}); no vehicle is left")
            raise LinkError("every vehicle of the formation is lost") from None
        if not new:
            return
        tree = self._regroup()
        for loss in new:
            self.events(f"vehicle {loss.sysid} lost at sim {loss.t_s:.2f} s ({loss.cause}); "
                        f"{tree}")
        if members.leader_lost and members.policy != "continue" and self.ending is None:
            self.ending = f"leader lost: {members.policy}"
            self.events(f"leader lost: every remaining vehicle "
                        f"{'holds' if members.policy == 'hold' else 'lands'}")
            if members.policy == "land":
                for agent in self.together.agents:
                    agent.link.land()

    def _hold_and_release(self, held: list[VehicleState], back: list[int], t_s: float) -> None:
        """Vehicles whose states carry ``HELD`` leave the formation, or have their obstacle
        moved (:meth:`Membership.hold`); held ones whose states no longer do rejoin: one line
        each when the formation changes."""
        members, lines = self.members, []
        for sysid in back:
            if members.release(sysid, t_s):
                why = self.reasons.pop(sysid, "its station's word")
                lines.append(f"vehicle {sysid} handed back at sim {t_s:.2f} s ({why}); "
                             "it rejoins the formation")
        moved = False
        for state in held:
            new = state.sysid not in members.held
            try:
                moved |= members.hold(state.sysid, t_s, state[3:6])
            except ValueError:
                self.ending = HELD_ALL
                self.events(f"vehicle {state.sysid} held by an operator at sim {t_s:.2f} s: "
                            "no other vehicle left to fly; the mission ends")
                return
            if new:
                why = self.reasons.pop(state.sysid, "declared held by its station")
                lines.append(f"vehicle {state.sysid} held by an operator at sim {t_s:.2f} s "
                             f"({why}); an obstacle for the others until handed back")
        if lines or moved:
            tree = self._regroup()
            for line in lines:
                self.events(f"{line}; {tree}")

    def _regroup(self) -> str:
        """Hand the own agents the survivors' outer loop (the others are held or lost): the
        new tree, in words."""
        members = self.members
        loop, rows = members.loop(), members.rows
        flying = set(members.row_sysids)
        self.together.regroup(loop, rows, [a for a in self.agents if a.sysid in flying])
        self.held_agents = [a for a in self.agents if a.sysid in members.held]
        self.record.regroup(loop, rows)
        sysids = self.sysids
        tree = ", ".join(f"{sysids[i]}->{sysids[rows[g]]}" for i, g in
                         zip(rows[1:], loop.guides[1:].tolist(), strict=True))
        return f"formation now led by {sysids[rows[0]]}: {tree or 'alone'}"

    # ------------------------------------------------------------------ leader policies
    def _holding(self) -> bool:
        """Whether the survivors hold or land (a leader policy) instead of flying on."""
        return self.ending is not None and self.members.policy in ("hold", "land") \
            and self.members.leader_lost and not self._landed()

    def _landed(self) -> bool:
        """Policy ``land``: every own survivor has landed (disarmed); ``hold``: never."""
        if self.members.policy != "land":
            return False
        return all(not agent.link.armed for agent in self.together.agents)

    def _hold(self, positions: np.ndarray, grant: int | None) -> list[np.ndarray]:
        """Every own survivor holds where it was when the policy began (``land``: grants
        only, the vehicles land by themselves)."""
        out = []
        for agent in self.together.agents:
            if agent.held is None:
                agent.held = agent.position
            out.append(hold_setpoint(agent.loop, np.array(agent.held)))
        if self.members.policy == "land":
            if grant is not None:
                self.together.grant_only(grant)
            return out
        for agent, setpoint in zip(self.together.agents, out, strict=True):
            sp = setpoint.tolist()
            if grant is None:
                agent.link.send_setpoint(sp[:3], sp[3:6], agent.loop.yaw_ref)
            else:
                agent.link.send_setpoint_and_grant(sp[:3], sp[3:6], agent.loop.yaw_ref, grant)
        return out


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


def _seen(states: Sequence[VehicleState | None], starts: Sequence[tuple]) -> np.ndarray:
    """(N, 7) position, velocity and heading of every vehicle as the bus gave them; a vehicle
    never heard of is assumed at rest at its start."""
    return np.array([
        (*starts[i], 0.0, 0.0, 0.0, 0.0) if st is None else st[KINEMATICS]
        for i, st in enumerate(states)
    ])

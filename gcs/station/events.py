"""What changes a station's formation during a flight, and how a flight ends early.

:class:`Formation` is owned by the tick loop (:mod:`gcs.station.loop`): the loop finds the
states and the losses of a tick, the formation takes vehicles out, puts them back, applies
the leader policy and says each change in one line.

**Lost vehicles** (:mod:`gcs.station.membership`, :mod:`gcs.station.watch`). An own vehicle
whose process exited or, realtime, whose link is silent for ``lost_after_s``, that was
disarmed, or whose connection was reset, or,
lockstep, whose grant stays unanswered for ``lockstep_lost_after_s`` (a slow vehicle is
waited for), is declared lost on the bus at the tick it was found. A remote one is lost when
its state carries the ``LOST`` flag or its owner's liveliness has been gone for
``lost_after_s`` while the station's bus is connected (lockstep: while the station waits for
its state, up to :data:`gcs.station.loop.TICK_MARGIN_S` longer than
``lockstep_lost_after_s``: its own station may be waiting for it); a bus cut off from every
router and peer loses nobody. The station says so in one line, re-parents the survivors and
flies on with them; lockstep waits only for the survivors' states from then on. A lost
leader: ``leader_policy`` (continue / hold / land).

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
schedule report and the reason (:func:`ending_of`), for a partial run folder.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from common import stopping
from common.errors import ConfigError, internal_error
from gcs.bus import Bus, VehicleState
from gcs.guidance.outer_loop import hold_setpoint
from gcs.mavlink.errors import LinkError
from gcs.sim.engine import Flight
from gcs.sim.scenario import ResolvedScenario
from gcs.station.agent import Agent, AgentGroup
from gcs.station.membership import Loss, Membership
from gcs.station.record import Record

if TYPE_CHECKING:
    from gcs.station.loop import ClockReport

HELD_ALL = "every other vehicle is lost or held"  #: why a mission ends when nobody flies


class FlightInterruptedError(Exception):
    """The flight ended early; :attr:`flight` and :attr:`report` hold what was flown."""

    def __init__(self, reason: str, flight: Flight, report: ClockReport, extra: dict,
                 exit_code: int) -> None:
        super().__init__(reason)
        self.reason, self.flight, self.report = reason, flight, report
        self.extra = extra  #: summary keys (lost vehicles)
        self.exit_code = exit_code  #: what the command should exit with


def ending_of(exc: BaseException) -> tuple[str, int]:
    """Why an exception ended a flight, in words, and the exit code the command gives. Once
    the process has received SIGINT or SIGTERM (:mod:`common.stopping`), the flight ends as
    that signal, whatever exception its handler's raise turned into on the way (inside a
    compiled call it can reach Python as a SystemError)."""
    signum = stopping.received()
    if signum is not None and not isinstance(exc, KeyboardInterrupt | SystemExit):
        exc = KeyboardInterrupt() if signum == signal.SIGINT else SystemExit(128 + signum)
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT)", 130
    if isinstance(exc, SystemExit):
        code = exc.code if isinstance(exc.code, int) else 1
        return ("terminated (SIGTERM)" if code == 143 else f"exit {code}"), code
    if isinstance(exc, LinkError | ConfigError):
        return str(exc), 1
    return internal_error(exc), 1


class Formation:
    """The survivors of one flight: who is lost or held, the re-parented tree, the leader
    policy and why the mission ends early (:attr:`ending`)."""

    def __init__(self, res: ResolvedScenario, agents: Sequence[Agent], bus: Bus,
                 sysids: list[int], leader_policy: str, lost_after_s: float,
                 events: Callable[[str], None], record: Record, together: AgentGroup) -> None:
        self.bus, self.sysids, self.events = bus, sysids, events
        self.agents = list(agents)
        self.members = Membership(res, agents[0].loop, sysids, leader_policy)
        self.record, self.together = record, together
        self.held_agents: list[Agent] = []  #: own agents whose vehicles an operator holds
        self.lost_after_s = lost_after_s
        self.own = {a.sysid for a in agents}
        self.gone_since: dict[int, float] = {}  # remote sysid -> monotonic, no token since
        self.cut_off = False  # the bus has no router or peer (said once)
        self.ending: str | None = None  #: why the mission ends early (a leader policy)
        self.causes: dict[int, str] = {}  #: own sysid -> why it was declared lost
        self.reasons: dict[int, str] = {}  #: own sysid -> why it was declared held / back

    def token_gone(self, sysid: int, alive: bool, now: float) -> bool:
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

    def cause(self, sysid: int) -> str:
        """Why ``sysid`` was declared lost: the own watch's cause, else its owner's word."""
        return self.causes.pop(sysid, "declared lost by its station")

    def lose(self, losses: list[Loss]) -> None:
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
        tree = self.regroup()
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

    def hold_and_release(self, held: list[VehicleState], back: list[int], t_s: float) -> None:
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
            tree = self.regroup()
            for line in lines:
                self.events(f"{line}; {tree}")

    def regroup(self) -> str:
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
    def holding(self) -> bool:
        """Whether the survivors hold or land (a leader policy) instead of flying on."""
        return self.ending is not None and self.members.policy in ("hold", "land") \
            and self.members.leader_lost and not self._landed()

    def _landed(self) -> bool:
        """Policy ``land``: every own survivor has landed (disarmed); ``hold``: never."""
        if self.members.policy != "land":
            return False
        return all(not agent.link.armed for agent in self.together.agents)

    def hold(self, grant: int | None) -> list[np.ndarray]:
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

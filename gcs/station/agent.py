"""One vehicle's outer loop in the ground station.

An :class:`Agent` owns one vehicle: it reads that vehicle's state from MAVLink only
(:class:`gcs.mavlink.client.VehicleLink`) and publishes it on the neighbour bus
(:class:`gcs.bus.bus.Bus`);
it takes its guide's and neighbours' states from the bus only, never from another agent, so
agents can share a process or live on different machines. Each tick:

1. :meth:`Agent.observe`: own state -> own phase
   (:meth:`gcs.guidance.outer_loop.OuterLoop.next_phase`) -> published with the
   ``FORMATION`` flag set once past take-off;
2. :meth:`AgentGroup.act`: the outer loop of the paper (the leader's course, guidance route
   eq. 21-24, optimal APF eq. 25-32) for every agent of the station in one kernel call
   (:func:`gcs.guidance.outer_loop.tick_setpoints`) on the bus states -> one setpoint per
   vehicle sent (in lockstep with the next grant, in one datagram).

The per-tick path works on plain floats and tuples (no per-tick dataclasses or small arrays
besides the setpoint kernel's).

**Stale guide -> hold.** A follower whose guide's state is stale (older than
``mission.stale_after_s``, or never seen) or whose guide is still taking off (its state
without the ``FORMATION`` flag), or whose guide holds for either reason, stops following: it
holds the position it had then (zero velocity) until every guide up its chain is fresh and
past take-off. So no follower forms up beside a guide that is still waiting to fly off to its
own place (autopilots that arm one after the other, PX4), which would cross their paths.
The leader has no guide and flies on (its neighbours' last states still repel it).

**Lost vehicles.** When vehicles are lost the station hands every agent the survivors' outer
loop and its row in it (:meth:`Agent.regroup`, :mod:`gcs.station.membership`); an agent whose
own vehicle is lost announces it on the bus (:meth:`Agent.declare_lost`) and stops.

**Held by an operator.** An agent whose vehicle an operator holds
(:attr:`Agent.operator_hold`) goes on observing and publishing its state, with the ``HELD``
flag, and instead of the outer loop's setpoint sends its own current position at rest
(:meth:`Agent.stream_position`): outside the station's mode the vehicle ignores it, and PX4
takes OFFBOARD back only while setpoints stream.

**Taking over.** :meth:`Agent.start_mission` takes over a vehicle that is already airborne
and armed (a station restarted mid-flight) where it is: no arming, no take-off, its last
position held until the outer loop's first setpoint.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.bus import Bus, StateFlags, VehicleState
from gcs.guidance.outer_loop import (
    FORMATION,
    TAKEOFF,
    OuterLoop,
    hold_setpoint,
    tick_setpoints,
    wire,
)
from gcs.mavlink.client import LinkGroup, Vector, VehicleLink
from gcs.mavlink.startup import hand_over, keeping_alive, start_vehicle
from sitl.model.control import SP_VX

#: flight modes in which the vehicle follows the setpoint stream (ours/PX4, ArduPilot)
SETPOINT_MODES = frozenset({"OFFBOARD", "GUIDED"})
_ARMED, _OFFBOARD, _FORMATION = (int(StateFlags.ARMED), int(StateFlags.OFFBOARD),
                                 int(StateFlags.FORMATION))
_LOST, _HELD = int(StateFlags.LOST), int(StateFlags.HELD)
#: a vehicle armed and this far above its start is airborne (taken over, not launched) [m]
AIRBORNE_ABOVE_M = 0.5
_NOT_HELD = (math.nan,) * 3  #: :attr:`Agent.held` of an agent that does not hold


@dataclass
class Agent:
    """The outer loop of vehicle ``index`` (0 = leader) of the scenario."""

    loop: OuterLoop
    index: int
    sysid: int
    link: VehicleLink
    bus: Bus
    start: np.ndarray  #: (3,) start position [m; ENU], assumed until the first telemetry
    phase: int = TAKEOFF
    position: Vector = field(init=False)  #: own position of this tick [m; ENU]
    velocity: Vector = field(init=False)  #: own velocity of this tick [m/s; ENU]
    yaw: float = field(init=False)  #: own heading of this tick [rad; ENU], 0 if unknown
    held: Vector | None = None  #: position held while the guide is stale [m; ENU]
    published: VehicleState | None = None  #: the own state last published, as the bus took it
    taken_over: bool = False  #: the vehicle was airborne when the station started
    operator_hold: bool = False  #: an operator holds the vehicle (its states carry ``HELD``)

    def __post_init__(self) -> None:
        self.vehicle = self.index  #: original index of the vehicle in the scenario
        self.start = wire(self.start)
        self.position, self.velocity, self.yaw = tuple(self.start.tolist()), (0.0,) * 3, 0.0

    def observe(self, seq: int, t_s: float) -> None:
        """Read the own state (telemetry received so far), update the phase, publish it as
        state ``seq`` at sim time ``t_s``."""
        link = self.link
        pos, vel, yaw = link.kinematics()
        self.yaw = 0.0
        if math.isfinite(sum(pos) + sum(vel)):  # (NaN before the first LOCAL_POSITION_NED)
            self.position, self.velocity = pos, vel
            if math.isfinite(yaw):
                self.yaw = yaw
        if self.phase == TAKEOFF:  # (the phase never goes back)
            self.phase = self.loop.next_phase(self.index, self.position, TAKEOFF)
        flags = _FORMATION if self.phase == FORMATION else 0
        if link.armed:
            flags |= _ARMED
        if link.mode_name in SETPOINT_MODES:
            flags |= _OFFBOARD
        if self.operator_hold:
            flags |= _HELD
        self.published = self.bus.publish_values(self.sysid, seq, t_s, *self.position,
                                                 *self.velocity, self.yaw, flags)

    def regroup(self, loop: OuterLoop, row: int) -> None:
        """Fly on in the survivors' formation ``loop`` as its row ``row``."""
        self.loop, self.index = loop, row
        self.held = None

    def declare_lost(self, seq: int, t_s: float) -> VehicleState | None:
        """Publish the vehicle's last state as state ``seq`` at ``t_s`` with the ``LOST``
        flag: every station takes the vehicle out of the formation at that tick."""
        last = self.published
        flags = (int(last.flags) if last is not None else 0) | _LOST
        self.published = self.bus.publish_values(self.sysid, seq, t_s, *self.position,
                                                 *self.velocity, self.yaw, flags)
        return self.published

    def stream_position(self) -> None:
        """Held by an operator: send the own current position at rest as the setpoint."""
        sp = hold_setpoint(self.loop, np.array(self.position)).tolist()
        self.link.send_setpoint(sp[:3], sp[SP_VX : SP_VX + 3], self.loop.yaw_ref)

    def airborne(self) -> bool:
        """Whether the vehicle is armed and above its start (telemetry read so far)."""
        pos = self.link.kinematics()[0]
        return (self.link.armed and math.isfinite(pos[2])
                and pos[2] > float(self.start[2]) + AIRBORNE_ABOVE_M)

    def start_mission(self, keep_alive: Callable[[], None] | None = None) -> None:
        """Arm and hand the vehicle to the setpoint stream, aimed at the takeoff point; or,
        when it is airborne already (:meth:`airborne`), take it over where it is.
        ``keep_alive`` is called while the start-up waits (:func:`start_all`).

        Ours and PX4 take off from the ground in OFFBOARD; ArduPilot Copter ignores position
        targets on the ground, so it first takes off by command and climbs before the first
        position target (:func:`gcs.mavlink.startup.start_vehicle`; arming is retried while
        the autopilot refuses).
        """
        if self.airborne():
            pos, _, _ = self.link.kinematics()
            self.position, self.phase, self.taken_over = pos, FORMATION, True
            self.link.send_setpoint(pos, np.zeros(3), self.loop.yaw_ref)
            with keeping_alive(self.link, keep_alive):
                hand_over(self.link)
            return
        climb = float(self.loop.takeoff[self.index, 2] - self.start[2])
        start_vehicle(self.link, self.loop.takeoff[self.index], climb, self.loop.yaw_ref,
                      keep_alive=keep_alive)


def start_all(agents: Sequence[Agent]) -> None:
    """:meth:`Agent.start_mission` of each agent in turn; while one waits (for an ACK, an arm
    the autopilot refuses for a while, ArduPilot's climb), the vehicles already started and
    the one starting keep receiving their last setpoint, so none drops out of OFFBOARD (PX4
    leaves it after ``COM_OF_LOSS_T``, 1 s of its time, without setpoints; a lost ACK of the
    mode change costs half a second). An ArduPilot vehicle has no setpoint until it has
    climbed, so its take-off is not cancelled by one."""
    started: list[Agent] = []

    def keep_alive() -> None:
        for agent in started:
            if agent.link.last_setpoint is not None:
                agent.link.send_setpoint(*agent.link.last_setpoint)

    for agent in agents:
        started.append(agent)
        agent.start_mission(keep_alive)


class AgentGroup:
    """The agents of one station, tick by tick, in few compiled calls.

    :meth:`act` computes every agent's setpoint in one kernel call
    (:func:`gcs.guidance.outer_loop.tick_setpoints`, with the station's leader course
    :attr:`course_rad`) and sends them in one call (:meth:`gcs.mavlink.client.LinkGroup.send`),
    each computed from the bus states only; an own vehicle whose bus state is not the one its
    agent published counts with its own telemetry. With ``setpoint_every`` > 1 (the scenario's
    ``link.setpoint_hz`` below ``outer_hz``) the outer loop still runs every tick, and the
    setpoints go out every ``setpoint_every``-th call, from the first (in lockstep the grants
    of the other ticks go alone: the vehicle keeps the last setpoint).
    :meth:`observe_as_answered` (lockstep) collects the grants
    (:meth:`gcs.mavlink.client.LinkGroup.finish`) and lets each agent observe as soon as its
    vehicle has
    answered.
    """

    def __init__(self, agents: Sequence[Agent], setpoint_every: int = 1) -> None:
        self.agents = list(agents)
        self.setpoint_every = setpoint_every
        self._acts = 0  # act() calls so far
        self._indices = np.array([agent.index for agent in self.agents], np.int64)
        self._links = LinkGroup([agent.link for agent in self.agents], adaptive=True)
        self._by_link = {agent.link: agent for agent in self.agents}
        self.course_rad = self.agents[0].loop.initial_course()  #: the leader's course

    def regroup(self, loop: OuterLoop, rows: Sequence[int], keep: Sequence[Agent]) -> None:
        """Fly the agents ``keep`` from now on, each in its row of the survivors' ``loop``
        (``rows``: original index of each row)."""
        keep = list(keep)
        for agent in keep:
            agent.regroup(loop, list(rows).index(agent.vehicle))
        old = self._links
        self.agents = keep
        self._indices = np.array([agent.index for agent in keep], np.int64)
        self._links = LinkGroup([agent.link for agent in keep], adaptive=True)
        self._links.typical_s, self._links.resends = old.typical_s, old.resends
        self._by_link = {agent.link: agent for agent in keep}

    @property
    def resends(self) -> int:
        """Grants resent so far (lost datagrams, or answers later than the resend time)."""
        return self._links.resends

    def grant_only(self, grant_ticks: int) -> None:
        """Lockstep: grant every agent's vehicle ``grant_ticks`` ticks with no setpoint."""
        self._links.send(None, math.nan, grant_ticks)

    def act(self, states: Sequence[VehicleState | None], positions: np.ndarray,
            velocities: np.ndarray, stale: Sequence[bool],
            grant_ticks: int | None = None) -> np.ndarray:
        """Compute every agent's setpoint of this tick and send them (every
        ``setpoint_every``-th call; the grant, if any, every call); returns them
        (len(agents), 10).

        ``states``: every vehicle's as taken from the bus (their ``positions`` and
        ``velocities``, (N, 3)); ``stale`` (N,): whose state is stale (a follower whose guide
        is stale holds, :attr:`Agent.held`). ``grant_ticks``: lockstep, send the grant of the
        next interval with the setpoints (:meth:`gcs.mavlink.client.LinkGroup.send`).
        """
        agents = self.agents
        own = [a for a in agents if states[a.index] is not a.published or a.published is None]
        if own:
            positions, velocities = positions.copy(), velocities.copy()
            for agent in own:
                positions[agent.index], velocities[agent.index] = agent.position, agent.velocity
        loop = agents[0].loop
        held = np.array([_NOT_HELD if a.held is None else a.held for a in agents])
        setpoints, _, self.course_rad = tick_setpoints(
            loop, self._indices, positions, velocities, np.array([a.phase for a in agents]),
            self.course_rad, np.array(stale, np.bool_), held)
        for agent, row in zip(agents, held.tolist(), strict=True):
            agent.held = None if math.isnan(row[0]) else tuple(row)
        due = self._acts % self.setpoint_every == 0
        self._acts += 1
        if due or grant_ticks is not None:
            self._links.send(setpoints if due else None, loop.yaw_ref, grant_ticks)
        return setpoints

    def observe_as_answered(self, seq: int, t_s: float, timeout_s: float,
                            lost: Callable[[Agent, float], str | None] | None = None,
                            ) -> list[tuple[Agent, str]]:
        """Collect every agent's grant; each agent observes and publishes state ``seq`` at sim
        time ``t_s`` as soon as its vehicle has answered (the others may still be running).
        ``lost(agent, waited_s)``: the cause if that agent's vehicle, still unanswered, is lost
        (then it declares so as state ``seq``, :meth:`Agent.declare_lost`); returns those."""
        by_link = self._by_link
        causes: dict[object, str] = {}

        def give_up(link, waited_s: float) -> bool:
            cause = lost(by_link[link], waited_s)
            if cause is not None:
                causes[link] = cause
            return cause is not None

        group = self._links
        for link, _ in group.finish(timeout_s, None if lost is None else give_up):
            by_link[link].observe(seq, t_s)
        out = []
        for link in group.given_up:
            agent = by_link[link]
            agent.declare_lost(seq, t_s)
            out.append((agent, causes[link]))
        return out

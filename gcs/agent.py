"""One vehicle's outer loop in the ground station (issue 5).

An :class:`Agent` owns one vehicle: it reads that vehicle's state from MAVLink only
(:class:`gcs.link.VehicleLink`) and publishes it on the neighbour bus (:class:`gcs.bus.Bus`);
it takes its guide's and neighbours' states from the bus only, never from another agent, so
agents can share a process or live on different machines. Each tick:

1. :meth:`Agent.observe`: own state -> own phase (:meth:`gcs.mission.OuterLoop.next_phases`)
   -> published with the ``FORMATION`` flag set once past take-off;
2. :meth:`Agent.act`: the outer loop of the paper (guidance route eq. 21-24, optimal APF
   eq. 25-32, :func:`gcs.mission.vehicle_setpoint`) on the bus states -> one setpoint sent.

**Stale guide -> hold.** A follower whose guide's state is stale (older than
``mission.stale_after_s``, or never seen) stops following: it holds the position it had when
the guide went stale (zero velocity) until the guide is fresh again. The leader has no guide
and flies on (its neighbours' last states still repel it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gcs.bus import Bus, StateFlags, VehicleState
from gcs.link import Flavour, VehicleLink
from gcs.mission import FORMATION, TAKEOFF, OuterLoop, hold_setpoint, vehicle_setpoint, wire
from sitl.control import SP_VX

#: flight modes in which the vehicle follows the setpoint stream (ours/PX4, ArduPilot)
SETPOINT_MODES = frozenset({"OFFBOARD", "GUIDED"})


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
    course_rad: float = field(init=False)
    position: np.ndarray = field(init=False)  #: own position of this tick [m; ENU]
    velocity: np.ndarray = field(init=False)  #: own velocity of this tick [m/s; ENU]
    held: np.ndarray | None = None  #: position held while the guide is stale [m; ENU]

    def __post_init__(self) -> None:
        self.course_rad = self.loop.initial_course()
        self.start = wire(self.start)
        self.position, self.velocity = self.start, np.zeros(3)

    @property
    def guide(self) -> int:
        """Index of this vehicle's guide, -1 for the leader."""
        return int(self.loop.guides[self.index])

    def observe(self, seq: int, t_s: float) -> VehicleState:
        """Read the own state (telemetry received so far), update the phase, publish it."""
        st = self.link.state()
        yaw = 0.0
        if np.all(np.isfinite(st.pos_enu)) and np.all(np.isfinite(st.vel_enu)):
            self.position, self.velocity = st.pos_enu, st.vel_enu
            yaw = st.yaw_enu if np.isfinite(st.yaw_enu) else 0.0
        i = self.index
        self.phase = int(
            self.loop.next_phases(self.position[None, :], np.array([self.phase]), slice(i, i + 1))[
                0
            ]
        )
        flags = StateFlags.NONE
        if st.armed:
            flags |= StateFlags.ARMED
        if st.mode_name in SETPOINT_MODES:
            flags |= StateFlags.OFFBOARD
        if self.phase == FORMATION:
            flags |= StateFlags.FORMATION
        state = VehicleState(self.sysid, seq, t_s, *self.position, *self.velocity, yaw, flags)
        self.bus.publish(state)
        return state

    def act(self, seen: np.ndarray, stale: np.ndarray) -> np.ndarray:
        """Compute and send this tick's setpoint (10,); returns it.

        ``seen`` (N, 6): every vehicle's position and velocity as taken from the bus (the own
        row is replaced by the own telemetry); ``stale`` (N,) bool: whose state is stale.
        """
        i = self.index
        positions, velocities = seen[:, :3].copy(), seen[:, 3:6].copy()
        positions[i], velocities[i] = self.position, self.velocity
        self.course_rad = self.loop.course(positions, self.course_rad)
        if self.phase == FORMATION and self.guide >= 0 and stale[self.guide]:
            if self.held is None:
                self.held = self.position.copy()
            setpoint = hold_setpoint(self.loop, self.held)
        else:
            self.held = None
            setpoint = vehicle_setpoint(
                self.loop, i, positions, velocities, self.phase, self.course_rad
            )
        self.link.send_setpoint(setpoint[:3], setpoint[SP_VX : SP_VX + 3], self.loop.yaw_ref)
        return setpoint

    def start_mission(self) -> None:
        """Arm and hand the vehicle to the setpoint stream, aimed at the takeoff point.

        Ours and PX4 take off from the ground in OFFBOARD; ArduPilot Copter ignores position
        targets on the ground, so it first takes off by command (GUIDED, arm, NAV_TAKEOFF).
        """
        if self.link.flavour == Flavour.ARDUPILOT:
            climb = self.loop.takeoff[self.index, 2] - self.start[2]
            self.link.takeoff(float(climb))
        else:
            self.link.arm()
        self.link.send_setpoint(self.loop.takeoff[self.index], np.zeros(3), self.loop.yaw_ref)
        self.link.start_offboard()

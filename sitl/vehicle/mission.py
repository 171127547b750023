"""AUTO.MISSION: a vehicle's mission executor (:class:`Mission`), in sim time.

A mission is a tuple of :class:`Step` (world ENU, converted from MAVLink items by
:mod:`sitl.mavlink.plans`). The executor flies the current step, reports each step reached
and each change of the current step as :attr:`Mission.events` (the server sends them as
MISSION_ITEM_REACHED and MISSION_CURRENT), and goes on with the next one, as PX4 does:

* TAKEOFF: on the ground, climb vertically at MPC_TKO_SPEED to the step's altitude (at
  least MIS_TAKEOFF_ALT, within 0.2 m), then fly to its position if it has one; in the air,
  a waypoint;
* WAYPOINT: fly there (the inner loop limits the ground speed to the cruise speed; the
  altitude reference moves at MPC_TKO_SPEED up, MPC_LAND_SPEED down), reached within the
  step's acceptance radius (NAV_ACC_RAD if 0) and NAV_MC_ALT_RAD, then hold ``hold_s``;
* LOITER_TIME / LOITER_UNLIM: a waypoint held ``hold_s`` / forever;
* LAND: fly above the point (if given), descend at MPC_LAND_SPEED, reached on touchdown (the
  vehicle then disarms after COM_DISARM_LAND);
* RTL: reached at once, then AUTO.RTL (to the nearest rally point or home);
* SPEED (DO_CHANGE_SPEED): the cruise speed from now on, reached at once;
* JUMP (DO_JUMP): reached at once, then step ``target`` next while it has jumped fewer than
  ``repeat`` times (so the steps in between fly ``repeat`` + 1 times; the counts start
  again with each load, reboot and restart of the mission), else the next step;
* LAND_START (DO_LAND_START): a marker, reached at once; :meth:`Mission.land_start`
  flies the mission from there.

Armed on the ground with a current step that is not a take-off, it first climbs to the
step's altitude (at least MIS_TAKEOFF_ALT), as PX4 does without a take-off item. Hold
pauses the mission; AUTO.MISSION (or MAV_CMD_MISSION_START) resumes the current step from
where the vehicle is. After the last step the vehicle holds there (mission complete).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20.common import MAV_SEVERITY_INFO as SEV_INFO
from pymavlink.dialects.v20.common import MAV_SEVERITY_WARNING as SEV_WARNING

from sitl.model.dynamics import X, Y, Z
from sitl.vehicle.settings import ALT_ACCEPT_M, NEVER, Mode, Result

TAKEOFF, WAYPOINT, LOITER_TIME, LOITER_UNLIM, LAND, RTL, SPEED, JUMP, LAND_START = range(9)
#: Altitude acceptance of a waypoint [m] (PX4's NAV_MC_ALT_RAD default).
ALT_RADIUS_M = 0.8
#: What :attr:`Mission.events` holds: (REACHED, seq) and (CURRENT, seq).
REACHED, CURRENT = "reached", "current"


@dataclass(frozen=True, slots=True)
class Step:
    """One mission step, world ENU; NaN coordinates: the vehicle's own (keep)."""

    kind: int  #: TAKEOFF, WAYPOINT, LOITER_TIME, LOITER_UNLIM, LAND, RTL, SPEED, JUMP, ...
    x: float = math.nan
    y: float = math.nan
    z: float = math.nan
    radius_m: float = 0.0  #: acceptance radius [m] (0: NAV_ACC_RAD)
    hold_s: float = 0.0  #: hold time after reaching it [sim s]
    speed_mps: float = -1.0  #: SPEED: the new cruise speed (-1: unchanged, -2: the default)
    target: int = 0  #: JUMP: the step it jumps to
    repeat: int = 0  #: JUMP: how many times it jumps


class Mission:
    """A vehicle's mission, its rally points and the executor that flies it: the current
    step, its phase and target, the jumps made, the events for the server."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle
        self.steps: tuple[Step, ...] = ()
        self.seq = 0  #: the current step
        self.done = False  #: past the last step
        self.started = False  #: flown since it was loaded or restarted
        #: (REACHED | CURRENT, seq) for the server, in order
        self.events: list[tuple[str, int]] = []
        self.rally: tuple[tuple[float, float, float], ...] = ()  #: RTL destinations [m; ENU]
        self.phase = ""  #: "", "climb", "go", "hold", "land", "done"
        self._target = (0.0, 0.0, 0.0)
        self._hold_end = NEVER
        self._jumps: dict[int, int] = {}  # seq of a JUMP step -> jumps made

    # ------------------------------------------------------------------ loading, current
    def load(self, steps, current: int = 0) -> None:
        """A new mission replaces the old one; in AUTO.MISSION the vehicle flies its step
        ``current`` at once (an empty mission: Hold)."""
        self.steps = tuple(steps)
        self.seq = current if 0 <= current < len(self.steps) else 0
        self.done = self.started = False
        self.phase = ""
        self._jumps = {}
        self.events.append((CURRENT, self.seq))
        if self.v.mode == Mode.MISSION:
            if self.steps:
                self.start_step()
            else:
                self.v.hold()

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: fly step ``seq`` next (at once in AUTO.MISSION); False if
        there is no such step."""
        v = self.v
        if not 0 <= seq < len(self.steps):
            v.note(SEV_WARNING, f"Mission item {seq} does not exist")
            return False
        self.seq, self.done, self.phase = seq, False, ""
        self.events.append((CURRENT, seq))
        if v.mode == Mode.MISSION and v.armed:
            self.start_step()
        return True

    def start(self, first: int | None = None) -> tuple[Result, str]:
        """AUTO.MISSION (MAV_CMD_MISSION_START: from step ``first``): fly the current step
        (a finished mission: from the start)."""
        v = self.v
        if not self.steps:
            why = "Mission denied: no mission"
            v.note(SEV_WARNING, why)
            return Result.DENIED, why
        if first is None and self.done:
            first = 0
            self._jumps = {}
        if first is not None and not self.set_current(first):
            return Result.DENIED, "Mission denied: no such item"
        v.modes.set(Mode.MISSION)
        self.phase = ""
        if v.armed:
            self.start_step()
        return Result.ACCEPTED, ""

    def land_start(self) -> tuple[Result, str]:
        """DO_LAND_START: fly the mission from its first LAND_START step (AUTO.MISSION);
        CANCELLED without one, as PX4 does."""
        first = next((k for k, st in enumerate(self.steps) if st.kind == LAND_START), None)
        if first is None:
            why = "Planned mission landing not available"
            self.v.note(SEV_WARNING, why)
            return Result.CANCELLED, why
        return self.start(first)

    # ------------------------------------------------------------------ RTL target
    def rtl_destination(self) -> tuple[float, float]:
        """Where AUTO.RTL lands: the nearest rally point, or home if it is nearer."""
        s, h = self.v.state[0], self.v.home_enu
        best, dist = (float(h[0]), float(h[1])), math.hypot(s[X] - h[0], s[Y] - h[1])
        for x, y, _ in self.rally:
            d = math.hypot(s[X] - x, s[Y] - y)
            if d < dist:
                best, dist = (x, y), d
        return best

    # ------------------------------------------------------------------ per tick
    def start_step(self) -> None:
        """Begin the current step from where the vehicle is."""
        if self.done:
            self.phase = "done"
            return
        v = self.v
        self.started = True
        step = self.steps[self.seq]
        s, sp = v.state[0], v.setpoint[0]
        kind = step.kind
        if kind == SPEED:
            if step.speed_mps != -1.0:
                v.set_cruise(step.speed_mps)
            self._step_reached()
            return
        if kind == RTL:
            self._step_reached()
            v.rtl()
            return
        if kind == LAND_START:
            self._step_reached()
            return
        if kind == JUMP:
            seq = self.seq
            done = self._jumps.get(seq, 0)
            if done < step.repeat:
                self._jumps[seq] = done + 1
                self._step_reached(step.target)
            else:
                self._step_reached()
            return
        x = s[X] if math.isnan(step.x) else step.x
        y = s[Y] if math.isnan(step.y) else step.y
        z = s[Z] if math.isnan(step.z) or kind == LAND else step.z
        self._target = (x, y, z)
        sp[3:9] = 0.0
        if v.on_ground or not v.was_airborne:
            sp[:3] = s[:3]
            sp[9] = v.yaw()
            if kind != LAND:  # (no take-off item: climb first)
                z = max(z, v.home_enu[2] + v.settings.takeoff_alt_m)
                self._target = (x, y, z)
            self.phase = "land" if kind == LAND and v.on_ground else "climb"
            return
        sp[0], sp[1] = x, y
        self.phase = "go"

    def tick(self) -> None:
        """One tick of AUTO.MISSION."""
        phase = self.phase
        if phase == "":
            self.start_step()
            phase = self.phase
        if phase == "done":
            return
        v = self.v
        s, sp, st, modes = v.state[0], v.setpoint[0], v.settings, v.modes
        step = self.steps[self.seq]
        x, y, z = self._target
        if phase == "climb":
            modes.ramp_z(z, st.takeoff_speed_mps)
            if abs(s[Z] - z) < ALT_ACCEPT_M:
                if step.kind == TAKEOFF and math.hypot(s[X] - x, s[Y] - y) <= self._radius(step):
                    sp[5] = 0.0
                    self._step_reached()
                else:
                    sp[0], sp[1] = x, y
                    self.phase = "go"
        elif phase == "go":
            speed = st.takeoff_speed_mps if z > sp[2] else st.land_speed_mps
            at_z = modes.ramp_z(z, speed)
            if (at_z and math.hypot(s[X] - x, s[Y] - y) <= self._radius(step)
                    and abs(s[Z] - z) <= ALT_RADIUS_M):
                self._waypoint_reached(step)
        elif phase == "hold":
            if v.ticks >= self._hold_end:
                self._step_reached()
        elif phase == "land":
            if v.on_ground:
                self._step_reached()
            else:
                modes.tick_land()

    def _radius(self, step: Step) -> float:
        """The step's acceptance radius [m] (NAV_ACC_RAD if it has none)."""
        return step.radius_m if step.radius_m > 0.0 else self.v.settings.acceptance_radius_m

    def _waypoint_reached(self, step: Step) -> None:
        """At the step's position: land, hold or go on."""
        v = self.v
        if step.kind == LAND:
            self.phase = "land"
            v.modes.start_land()
            v.setpoint[0, 0], v.setpoint[0, 1] = self._target[:2]  # down at the point
        elif step.kind == LOITER_UNLIM:
            self.phase, self._hold_end = "hold", NEVER
        elif step.hold_s > 0.0:
            self.phase, self._hold_end = "hold", v.ticks + v.ticks_of(step.hold_s)
        else:
            self._step_reached()

    def _step_reached(self, following: int | None = None) -> None:
        """The current step is done: report it, then step ``following`` (None: the next one,
        or the end)."""
        seq = self.seq
        self.events.append((REACHED, seq))
        nxt = seq + 1 if following is None else following
        if nxt < len(self.steps):
            self.seq = nxt
            self.events.append((CURRENT, nxt))
            self.phase = ""
            if self.v.mode == Mode.MISSION:
                self.start_step()
        else:
            self.done = True
            self.phase = "done"
            self.events.append((CURRENT, seq))  # (its state: complete)
            self.v.note(SEV_INFO, "Mission finished")

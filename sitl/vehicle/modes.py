"""The flight modes' per-tick logic of :class:`sitl.vehicle.vehicle.Vehicle`: mode changes,
take-off and landing ramps, return to launch, the offboard setpoint rules and their
failsafe (docs/sitl.md "Modes, arming, failsafes")."""

from __future__ import annotations

import math

from pymavlink.dialects.v20.common import MAV_SEVERITY_CRITICAL as SEV_CRITICAL
from pymavlink.dialects.v20.common import MAV_SEVERITY_INFO as SEV_INFO

from common.mavlink.constants import PX4_HOLD as MODE_HOLD
from common.mavlink.constants import PX4_NAMES as MODE_NAMES
from common.mavlink.constants import PX4_RTL as MODE_RTL
from sitl.model.dynamics import QW, QX, QY, QZ, VX, VY, VZ, X, Y, Z
from sitl.vehicle import kernels
from sitl.vehicle.settings import ALT_ACCEPT_M, LAND_REF_BELOW_M, RTL_ACCEPT_M, RTL_ACCEPT_MPS


class ModeLogic:
    """The mode logic of :class:`sitl.vehicle.vehicle.Vehicle` (its state, settings, notes)."""

    def _set_mode(self, mode: int) -> None:
        if mode != self.mode:
            self.mode = mode
            self._note(SEV_INFO, f"Mode {MODE_NAMES.get(mode, hex(mode))}")
        self._failsafe_hold_since = -1
        if mode != MODE_RTL:
            self._rtl_phase = ""

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.was_airborne = False
        self._ground_ticks = 0
        self._set_mode(MODE_HOLD)
        self._hold_here()
        self.set_cruise(-2.0)  # a DO_CHANGE_SPEED lasts until the disarm
        self._note(SEV_INFO, text)

    def _hold_here(self) -> None:
        s, sp = self.state[0], self.setpoint[0]
        sp[:3] = s[:3]
        sp[3:9] = 0.0
        sp[9] = self._yaw()
        if self.on_ground:
            sp[2] = s[Z] - LAND_REF_BELOW_M  # idle: thrust below the weight

    def _yaw(self) -> float:
        s = self.state[0]
        return math.atan2(
            2.0 * (s[QW] * s[QZ] + s[QX] * s[QY]), 1.0 - 2.0 * (s[QY] ** 2 + s[QZ] ** 2)
        )

    def _start_takeoff(self, target_z: float) -> None:
        sp = self.setpoint[0]
        sp[:3] = self.state[0, :3]
        sp[3:9] = 0.0
        sp[9] = self._yaw()
        self._takeoff_target_z = target_z

    def _ramp_z(self, target_z: float, speed: float) -> bool:
        """Move the altitude reference toward ``target_z``; True once it is there."""
        sp = self.setpoint[0]
        step = speed * self.tick_s
        err = target_z - sp[2]
        if abs(err) <= step:
            sp[2], sp[5] = target_z, 0.0
            return True
        sp[2] += math.copysign(step, err)
        sp[5] = math.copysign(speed, err)
        return False

    def _tick_takeoff(self) -> None:
        target = self._takeoff_target_z
        self._ramp_z(target, self.settings.takeoff_speed_mps)
        if abs(self.state[0, Z] - target) < ALT_ACCEPT_M:
            self._set_mode(MODE_HOLD)
            self.setpoint[0, 5] = 0.0
            self._note(SEV_INFO, "Takeoff complete")

    def _start_land(self) -> None:
        sp = self.setpoint[0]
        sp[:3] = self.state[0, :3]
        sp[3:9] = 0.0

    def _tick_land(self) -> None:
        self._ramp_z(-LAND_REF_BELOW_M, self.settings.land_speed_mps)  # the ground is Z = 0

    def _tick_rtl(self) -> None:
        s, sp = self.state[0], self.setpoint[0]
        if self._rtl_phase == "climb":
            self._ramp_z(self._takeoff_target_z, self.settings.takeoff_speed_mps)
            if abs(s[Z] - self._takeoff_target_z) < ALT_ACCEPT_M:
                self._rtl_phase = "return"
                sp[0], sp[1] = self._rtl_xy
        elif self._rtl_phase == "return":
            dist = math.hypot(s[X] - self._rtl_xy[0], s[Y] - self._rtl_xy[1])
            if dist < RTL_ACCEPT_M and math.hypot(s[VX], s[VY]) < RTL_ACCEPT_MPS:
                self._rtl_phase = "land"
        else:
            self._tick_land()

    def _enter_offboard(self) -> None:
        s, sp = self.state[0], self.setpoint[0]
        sp[:3] = s[:3]
        sp[3:9] = 0.0
        sp[9] = self._yaw()
        self.ob[kernels.OB_REF_VEL:] = s[VX:VZ + 1]

    def _tick_offboard(self) -> None:
        if self.ticks - self.last_setpoint_tick > self._loss_ticks:
            self._note(SEV_CRITICAL, "Failsafe: offboard lost, holding")
            self.hold()
            self._failsafe_hold_since = self.ticks
            return
        ob, x = self.ob, kernels
        if self._ob_full:  # every axis position-given and the yaw given: the whole row
            self.setpoint[0, :10] = ob[x.OB_ROW:x.OB_REF_VEL]
            x.row_ref_vel(ob)
            return
        sp, dt = self.setpoint[0], self.tick_s
        t, ref_v = ob[:x.OB_ROW].tolist(), ob[x.OB_REF_VEL:].tolist()
        for i in range(3):
            p, v, a = t[i], t[3 + i], t[6 + i]
            a_ff = 0.0 if a != a else a
            if p == p:  # position given (NaN != NaN)
                sp[i], sp[3 + i], sp[6 + i] = p, (0.0 if v != v else v), a_ff
                ref_v[i] = sp[3 + i]
            elif v == v:  # velocity only: integrate a moving position reference
                sp[i] += v * dt
                sp[3 + i], sp[6 + i] = v, a_ff
                ref_v[i] = v
            elif a == a:  # acceleration only: integrate velocity and position references
                ref_v[i] += a * dt
                sp[i] += ref_v[i] * dt
                sp[3 + i], sp[6 + i] = ref_v[i], a
            # nothing given on this axis: keep its reference
        ob[x.OB_REF_VEL:] = ref_v
        yaw, yaw_rate = t[9], t[10]
        if yaw == yaw:
            sp[9] = yaw
        elif yaw_rate == yaw_rate:
            sp[9] = (sp[9] + yaw_rate * dt + math.pi) % (2.0 * math.pi) - math.pi

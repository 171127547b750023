"""The flight modes of :class:`sitl.vehicle.vehicle.Vehicle`: mode changes, take-off and
landing ramps, return to launch, the offboard setpoint rules and their failsafe
(docs/sitl.md "Modes, arming, failsafes")."""

from __future__ import annotations

import math

from pymavlink.dialects.v20.common import MAV_SEVERITY_CRITICAL as SEV_CRITICAL
from pymavlink.dialects.v20.common import MAV_SEVERITY_INFO as SEV_INFO

from sitl.model.dynamics import VX, VY, VZ, X, Y, Z
from sitl.vehicle import kernels
from sitl.vehicle.settings import (
    ALT_ACCEPT_M,
    LAND_REF_BELOW_M,
    RTL_ACCEPT_M,
    RTL_ACCEPT_MPS,
    Mode,
)


class Modes:
    """The per-tick logic of a vehicle's modes and the references it keeps between ticks (the
    take-off / RTL altitude, the RTL phase and destination, the failsafe Hold's start); it
    writes the vehicle's setpoint row."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle
        #: where AUTO.TAKEOFF and the RTL climb end [m; ENU z]
        self.takeoff_target_z = math.nan
        self.rtl_phase = ""  #: "climb", "return", "land" in AUTO.RTL, else ""
        self.rtl_xy = (float(vehicle.home_enu[0]), float(vehicle.home_enu[1]))  #: RTL lands here
        self.failsafe_hold_since = -1  #: tick the loss-of-offboard Hold began, -1 if none

    def set(self, mode: Mode) -> None:
        """Switch the vehicle to ``mode`` (a note if it changes); ends a failsafe Hold's timer."""
        v = self.v
        if mode != v.mode:
            v.mode = mode
            v.note(SEV_INFO, f"Mode {v.mode_names[mode]}")
        self.failsafe_hold_since = -1
        if mode != Mode.RTL:
            self.rtl_phase = ""

    def hold_here(self) -> None:
        """The reference of Hold where the vehicle is (idle thrust on the ground)."""
        v = self.v
        s, sp = v.state[0], v.setpoint[0]
        sp[:3] = s[:3]
        sp[3:9] = 0.0
        sp[9] = v.yaw()
        if v.on_ground:
            sp[2] = s[Z] - LAND_REF_BELOW_M  # idle: thrust below the weight

    def start_takeoff(self, target_z: float) -> None:
        v = self.v
        sp = v.setpoint[0]
        sp[:3] = v.state[0, :3]
        sp[3:9] = 0.0
        sp[9] = v.yaw()
        self.takeoff_target_z = target_z

    def ramp_z(self, target_z: float, speed: float) -> bool:
        """Move the altitude reference toward ``target_z``; True once it is there."""
        v = self.v
        sp = v.setpoint[0]
        step = speed * v.tick_s
        err = target_z - sp[2]
        if abs(err) <= step:
            sp[2], sp[5] = target_z, 0.0
            return True
        sp[2] += math.copysign(step, err)
        sp[5] = math.copysign(speed, err)
        return False

    def tick_takeoff(self) -> None:
        v = self.v
        target = self.takeoff_target_z
        self.ramp_z(target, v.settings.takeoff_speed_mps)
        if abs(v.state[0, Z] - target) < ALT_ACCEPT_M:
            self.set(Mode.HOLD)
            v.setpoint[0, 5] = 0.0
            v.note(SEV_INFO, "Takeoff complete")

    def start_land(self) -> None:
        v = self.v
        sp = v.setpoint[0]
        sp[:3] = v.state[0, :3]
        sp[3:9] = 0.0

    def tick_land(self) -> None:
        self.ramp_z(-LAND_REF_BELOW_M, self.v.settings.land_speed_mps)  # the ground is Z = 0

    def start_rtl(self, destination_xy: tuple[float, float]) -> None:
        """Climb to RTL_RETURN_ALT (or stay higher), fly to ``destination_xy``, land."""
        v = self.v
        self.rtl_phase = "climb"
        self.rtl_xy = destination_xy
        sp = v.setpoint[0]
        sp[:3] = v.state[0, :3]
        sp[3:9] = 0.0
        self.takeoff_target_z = max(v.state[0, Z], v.home_enu[2] + v.settings.rtl_alt_m)

    def tick_rtl(self) -> None:
        v = self.v
        s, sp = v.state[0], v.setpoint[0]
        if self.rtl_phase == "climb":
            self.ramp_z(self.takeoff_target_z, v.settings.takeoff_speed_mps)
            if abs(s[Z] - self.takeoff_target_z) < ALT_ACCEPT_M:
                self.rtl_phase = "return"
                sp[0], sp[1] = self.rtl_xy
        elif self.rtl_phase == "return":
            dist = math.hypot(s[X] - self.rtl_xy[0], s[Y] - self.rtl_xy[1])
            if dist < RTL_ACCEPT_M and math.hypot(s[VX], s[VY]) < RTL_ACCEPT_MPS:
                self.rtl_phase = "land"
        else:
            self.tick_land()

    def enter_offboard(self) -> None:
        v = self.v
        s, sp = v.state[0], v.setpoint[0]
        sp[:3] = s[:3]
        sp[3:9] = 0.0
        sp[9] = v.yaw()
        v.ob[kernels.OB_REF_VEL:] = s[VX:VZ + 1]

    def tick_offboard(self) -> None:
        v = self.v
        if v.ticks - v.last_setpoint_tick > v.loss_ticks:
            v.note(SEV_CRITICAL, "Failsafe: offboard lost, holding")
            v.hold()
            self.failsafe_hold_since = v.ticks
            return
        ob, x = v.ob, kernels
        if v.ob_full:  # every axis position-given and the yaw given: the whole row
            v.setpoint[0, :10] = ob[x.OB_ROW:x.OB_REF_VEL]
            x.row_ref_vel(ob)
            return
        sp, dt = v.setpoint[0], v.tick_s
        t, ref_v = ob[:x.OB_ROW].tolist(), ob[x.OB_REF_VEL:].tolist()
        for i in range(3):
            p, vel, a = t[i], t[3 + i], t[6 + i]
            a_ff = 0.0 if a != a else a
            if p == p:  # position given (NaN != NaN)
                sp[i], sp[3 + i], sp[6 + i] = p, (0.0 if vel != vel else vel), a_ff
                ref_v[i] = sp[3 + i]
            elif vel == vel:  # velocity only: integrate a moving position reference
                sp[i] += vel * dt
                sp[3 + i], sp[6 + i] = vel, a_ff
                ref_v[i] = vel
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

    def tick_failsafe_hold(self) -> None:
        """Hold after a loss of offboard: land once COM_OFLD_T has passed."""
        v = self.v
        if self.failsafe_hold_since >= 0 and (
                v.ticks - self.failsafe_hold_since >= v.loss_land_ticks):
            v.note(SEV_CRITICAL, "Failsafe: offboard lost, landing")
            self.set(Mode.LAND)
            self.start_land()

"""The vehicle's behaviour settings (PX4-named parameters), its modes and the results of its
commands, in its own terms (:mod:`sitl.mavlink.modes` maps them to MAVLink's); landed states
and severities are the MAVLink standard's (pymavlink's). docs/sitl.md lists every behaviour
and default value.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass


class Mode(enum.Enum):
    """The vehicle's flight modes (docs/sitl.md "Modes, arming, failsafes")."""

    HOLD = enum.auto()  #: stay where it is (idle thrust on the ground); the mode at power-on
    TAKEOFF = enum.auto()  #: climb to the take-off altitude, then Hold
    OFFBOARD = enum.auto()  #: follow the streamed setpoints
    LAND = enum.auto()  #: descend where it is, disarm after touchdown
    RTL = enum.auto()  #: climb, fly to home or the nearest rally point, land
    MISSION = enum.auto()  #: fly the uploaded mission


class Result(enum.Enum):
    """What a vehicle command answers."""

    ACCEPTED = enum.auto()
    TEMPORARILY_REJECTED = enum.auto()  #: not now (e.g. Offboard without a setpoint stream)
    DENIED = enum.auto()
    CANCELLED = enum.auto()  #: nothing to do it with (DO_LAND_START without a landing)


#: On the ground: below GROUND_Z_M [m] (sitl.stretch) and this vertical speed [m/s].
GROUND_VZ_MPS = 0.2
#: Takeoff / RTL climb is complete within this altitude error [m].
ALT_ACCEPT_M = 0.2
#: RTL starts its descent within this horizontal distance [m] and speed [m/s] of home.
RTL_ACCEPT_M = 1.0
RTL_ACCEPT_MPS = 0.5
#: Height of the landing reference below the ground [m]: keeps the thrust under the weight.
LAND_REF_BELOW_M = 1.0
NEVER = 1 << 62  #: a tick never reached (Vehicle.idle_end of an untimed Hold)


@dataclass(frozen=True)
class Settings:
    """SITL behaviour; each field is a PX4-named parameter (docs/sitl.md), sim seconds."""

    takeoff_alt_m: float = 2.5  #: MIS_TAKEOFF_ALT, above home (PX4 default 2.5)
    takeoff_speed_mps: float = 1.5  #: MPC_TKO_SPEED, reference climb rate
    land_speed_mps: float = 0.7  #: MPC_LAND_SPEED, reference descent rate
    offboard_loss_s: float = 1.0  #: COM_OF_LOSS_T: no setpoint this long -> Hold
    offboard_loss_land_s: float = 5.0  #: COM_OFLD_T: then Hold this long -> Land
    disarm_land_s: float = 2.0  #: COM_DISARM_LAND: on the ground after a flight -> disarm
    disarm_preflight_s: float = 10.0  #: COM_DISARM_PRFLT: armed on the ground, no takeoff
    geofence_radius_m: float = 2000.0  #: GF_MAX_HOR_DIST from home (0 = off)
    geofence_alt_m: float = 150.0  #: GF_MAX_VER_DIST above home (0 = off)
    geofence_action: int = 2  #: GF_ACTION: 0 none, 1 warn, 2 hold, 3 RTL, 5 land
    rtl_alt_m: float = 30.0  #: RTL_RETURN_ALT above home
    #: NAV_ACC_RAD: a mission waypoint is reached this close [m] (PX4's default is 10 m,
    #: meant for outdoor flight; the Qdrone flies in arenas of tens of metres)
    acceptance_radius_m: float = 2.0
    arm_deny: int = 0  #: QS_ARM_DENY: 1 simulates a failing pre-arm check (tests, GCS drills)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{f.name} must be finite and >= 0, got {v}")
        for name in ("takeoff_speed_mps", "land_speed_mps", "offboard_loss_s",
                     "acceptance_radius_m"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0")
        if self.arm_deny not in (0, 1):
            raise ValueError("arm_deny must be 0 or 1")
        if self.geofence_action not in (0, 1, 2, 3, 5):
            raise ValueError("geofence_action must be one of 0, 1, 2, 3, 5")

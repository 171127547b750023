"""The MAVLink numbers of the project, each defined once: the lockstep grant protocol, the
forcing magic of ARM_DISARM, PX4's and ArduPilot Copter's flight modes, the datagram limit.

The vehicle (:mod:`sitl`) and the ground station (:mod:`gcs.mavlink`) both import them from
here. The numbers of the MAVLink standard itself (MAV_RESULT, MAV_CMD, message ids, ...) are
pymavlink's (``pymavlink.dialects.v20.common``), never repeated.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

# ------------------------------------------------------------------ lockstep grant (docs/sitl.md)
#: The grant: COMMAND_LONG MAV_CMD_USER_1 (31010), param1 = ticks, param2 + param3 *
#: :data:`END_SPLIT` = the tick count T at which it ends (0: a relative grant).
CMD_LOCKSTEP_GRANT = mavlink.MAV_CMD_USER_1
#: The largest grant [ticks] (a whole number in a float32 stays exact far above it).
MAX_GRANT_TICKS = 10_000_000
#: T travels as param2 = T mod 2^24 and param3 = T // 2^24: each exact in a float32.
END_SPLIT = 1 << 24
#: COMMAND_ACK.result_param2 of a grant: the vehicle's tick count & this.
TICKS_MASK = 0x7FFFFFFF

# ------------------------------------------------------------------ arming
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming without checks / disarming in
#: flight (PX4 and ArduPilot).
FORCE_MAGIC = 21196

# ------------------------------------------------------------------ PX4 custom_mode
#: PX4 ``custom_mode`` values: ``main << 16 | sub << 24``.
PX4_MANUAL = 0x00010000
PX4_ALTCTL = 0x00020000
PX4_POSCTL = 0x00030000
PX4_OFFBOARD = 0x00060000
PX4_STABILIZED = 0x00070000
PX4_TAKEOFF = 0x02040000
PX4_HOLD = 0x03040000  #: AUTO.LOITER
PX4_MISSION = 0x04040000
PX4_RTL = 0x05040000
PX4_LAND = 0x06040000
PX4_NAMES = {
    PX4_MANUAL: "MANUAL",
    PX4_ALTCTL: "ALTCTL",
    PX4_POSCTL: "POSCTL",
    PX4_OFFBOARD: "OFFBOARD",
    PX4_STABILIZED: "STABILIZED",
    PX4_TAKEOFF: "AUTO.TAKEOFF",
    PX4_HOLD: "AUTO.LOITER",
    PX4_MISSION: "AUTO.MISSION",
    PX4_RTL: "AUTO.RTL",
    PX4_LAND: "AUTO.LAND",
}

# ------------------------------------------------------------------ ArduPilot Copter modes
APM_STABILIZE, APM_AUTO, APM_GUIDED, APM_LOITER, APM_RTL, APM_LAND, APM_BRAKE = (
    0, 3, 4, 5, 6, 9, 17)
APM_NAMES = {APM_STABILIZE: "STABILIZE", APM_AUTO: "AUTO", APM_GUIDED: "GUIDED",
             APM_LOITER: "LOITER", APM_RTL: "RTL", APM_LAND: "LAND", APM_BRAKE: "BRAKE"}

# ------------------------------------------------------------------ datagrams
#: The largest datagram built of queued frames [bytes]: a 1500-byte MTU less IP and UDP.
MAX_DATAGRAM = 1472

#: MAV_RESULT_CANCELLED of MAVLink's common dialect (pymavlink 2.4.50's lacks it): PX4's answer
#: to DO_LAND_START without a landing sequence.
RESULT_CANCELLED = 6

# ------------------------------------------------------------------ one station per vehicle
#: How a vehicle held by one station (docs/safety.md "One station per vehicle") starts the
#: STATUSTEXT that answers another station's command (after its COMMAND_ACK DENIED):
#: ``held by station SYSID:COMPID at HOST:PORT`` (at most 48 characters: it fits the 50 of a
#: STATUSTEXT). The station that reads it stops (:class:`gcs.mavlink.errors.VehicleHeldError`).
HELD_BY = "held by station"

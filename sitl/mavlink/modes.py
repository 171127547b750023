"""The vehicle's modes and command results on the wire: PX4's ``custom_mode`` and display
name of each :class:`sitl.vehicle.settings.Mode`, the MAV_RESULT of each
:class:`sitl.vehicle.settings.Result`, and a mode change asked for by ``custom_mode``."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink import constants as c
from sitl.vehicle.settings import Mode, Result

#: PX4's ``custom_mode`` (``main << 16 | sub << 24``) of each mode.
CUSTOM_MODE = {Mode.HOLD: c.PX4_HOLD, Mode.TAKEOFF: c.PX4_TAKEOFF, Mode.OFFBOARD: c.PX4_OFFBOARD,
               Mode.LAND: c.PX4_LAND, Mode.RTL: c.PX4_RTL, Mode.MISSION: c.PX4_MISSION}
#: The mode of each ``custom_mode`` the vehicle flies.
MODE = {custom: mode for mode, custom in CUSTOM_MODE.items()}
#: PX4's name of each mode (AUTO.LOITER, ...), as the vehicle's notes say it.
NAMES = {mode: c.PX4_NAMES[custom] for mode, custom in CUSTOM_MODE.items()}
#: The MAV_RESULT of each result.
MAV_RESULT = {Result.ACCEPTED: mavlink.MAV_RESULT_ACCEPTED,
              Result.TEMPORARILY_REJECTED: mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
              Result.DENIED: mavlink.MAV_RESULT_DENIED, Result.CANCELLED: c.RESULT_CANCELLED}


def set_custom_mode(vehicle, custom_mode: int) -> tuple[Result, str]:
    """DO_SET_MODE / SET_MODE with a PX4 ``custom_mode``: the vehicle's mode change, DENIED
    (with a note) for a mode it does not fly."""
    mode = MODE.get(custom_mode)
    if mode is not None:
        return vehicle.set_mode(mode)
    why = f"Mode {c.PX4_NAMES.get(custom_mode, hex(custom_mode))} not available"
    vehicle.note(mavlink.MAV_SEVERITY_WARNING, why)
    return Result.DENIED, why

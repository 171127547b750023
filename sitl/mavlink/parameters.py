"""The vehicle's MAVLink parameters: the table, PX4 bytewise encoding, get/set, the protocol.

Every parameter maps to one field of the config dataclasses (:mod:`sitl.model.params`) or of
:class:`sitl.vehicle.settings.Settings`; PARAM_SET validates through them and rebuilds the kernel
arrays
in place. Integers are INT32 encoded bytewise, as PX4 does (MAVSDK picks the encoding from
the autopilot type). Names follow PX4 where PX4 has the concept (docs/sitl.md).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl.vehicle import vehicle as vh

if TYPE_CHECKING:
    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.services import Server

INT_TYPES = (1, 2, 3, 4, 5, 6)  # MAV_PARAM_TYPE_UINT8 .. INT32
T_REAL32, T_INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32


def int_to_param_float(value: int) -> float:
    """PX4 bytewise encoding: the int32's bytes read as a float32."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def param_float_to_int(value: float) -> int:
    """The inverse of :func:`int_to_param_float`."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


# name -> (section, field, type); sections: airframe, inner_loop, fuzzy, rates (read-only),
# settings, sysid (read-only). Names follow PX4 where PX4 has the concept.
PARAM_TABLE: list[tuple[str, str, str, int]] = [
    ("QD_MASS", "airframe", "mass_kg", T_REAL32),
    ("QD_GRAVITY", "airframe", "gravity_mps2", T_REAL32),
    ("QD_JXX", "airframe", "jxx_kgm2", T_REAL32),
    ("QD_JYY", "airframe", "jyy_kgm2", T_REAL32),
    ("QD_JZZ", "airframe", "jzz_kgm2", T_REAL32),
    ("QD_ARM_L", "airframe", "arm_m", T_REAL32),
    ("QD_DRAG", "airframe", "drag", T_REAL32),
    ("QD_THRUST_MAX", "airframe", "thrust_max_n", T_REAL32),
    ("QD_HALF_H", "airframe", "half_height_m", T_REAL32),
    ("QD_K1", "inner_loop", "k1", T_REAL32),
    ("QD_L1", "inner_loop", "l1", T_REAL32),
    ("QD_K2", "inner_loop", "k2", T_REAL32),
    ("QD_L2", "inner_loop", "l2", T_REAL32),
    ("QD_K3", "inner_loop", "k3", T_REAL32),
    ("QD_L3", "inner_loop", "l3", T_REAL32),
    ("QD_K4", "inner_loop", "k4", T_REAL32),
    ("QD_L4", "inner_loop", "l4", T_REAL32),
    ("QD_TILT_MAX", "inner_loop", "tilt_ref_max", T_REAL32),
    ("MPC_XY_CRUISE", "inner_loop", "cruise_speed_mps", T_REAL32),
    ("QD_CRUISE_GAIN", "inner_loop", "cruise_gain", T_REAL32),
    ("QD_CANCEL_GYRO", "inner_loop", "cancel_gyroscopic", T_INT32),
    ("QD_FZ_CLOSE", "fuzzy", "close_m", T_REAL32),
    ("QD_FZ_FAR", "fuzzy", "far_m", T_REAL32),
    ("QD_FZ_CLOSE_OV", "fuzzy", "close_overlap_m", T_REAL32),
    ("QD_FZ_FAR_OV", "fuzzy", "far_overlap_m", T_REAL32),
    ("QD_FZ_FAST", "fuzzy", "fast_mps", T_REAL32),
    ("QD_FZ_SPEED_OV", "fuzzy", "speed_overlap_mps", T_REAL32),
    ("QD_FZ_OUT_FAR", "fuzzy", "out_far", T_REAL32),
    ("QD_FZ_OUT_MF", "fuzzy", "out_middle_fast", T_REAL32),
    ("QD_FZ_OUT_MS", "fuzzy", "out_middle_slow", T_REAL32),
    ("QD_FZ_OUT_CF", "fuzzy", "out_close_fast", T_REAL32),
    ("QD_FZ_OUT_CS", "fuzzy", "out_close_slow", T_REAL32),
    ("QD_FZ_CS_KP", "fuzzy", "close_slow_kp", T_REAL32),
    ("QD_FZ_CS_KD", "fuzzy", "close_slow_kd", T_REAL32),
    ("QD_PHYS_HZ", "rates", "physics_hz", T_REAL32),
    ("QD_CTRL_HZ", "rates", "control_hz", T_REAL32),
    ("MIS_TAKEOFF_ALT", "settings", "takeoff_alt_m", T_REAL32),
    ("MPC_TKO_SPEED", "settings", "takeoff_speed_mps", T_REAL32),
    ("MPC_LAND_SPEED", "settings", "land_speed_mps", T_REAL32),
    ("COM_OF_LOSS_T", "settings", "offboard_loss_s", T_REAL32),
    ("COM_OF_LAND_T", "settings", "offboard_loss_land_s", T_REAL32),
    ("COM_DISARM_LAND", "settings", "disarm_land_s", T_REAL32),
    ("COM_DISARM_PRFLT", "settings", "disarm_preflight_s", T_REAL32),
    ("GF_MAX_HOR_DIST", "settings", "geofence_radius_m", T_REAL32),
    ("GF_MAX_VER_DIST", "settings", "geofence_alt_m", T_REAL32),
    ("GF_ACTION", "settings", "geofence_action", T_INT32),
    ("RTL_RETURN_ALT", "settings", "rtl_alt_m", T_REAL32),
    ("NAV_ACC_RAD", "settings", "acceptance_radius_m", T_REAL32),
    ("QS_ARM_DENY", "settings", "arm_deny", T_INT32),
    ("MAV_SYS_ID", "sysid", "sysid", T_INT32),
]
PARAM_INDEX = {name: i for i, (name, *_rest) in enumerate(PARAM_TABLE)}


class ParamError(ValueError):
    """A PARAM_SET that cannot be applied: ``error`` is its MAV_PARAM_ERROR (READ_ONLY or
    VALUE_OUT_OF_RANGE)."""

    def __init__(self, text: str, error: int = mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE):
        super().__init__(text)
        self.error = error


def get_param(v: vh.Vehicle, sysid: int, index: int) -> float:
    """The value of parameter ``index`` as a Python number (int for INT32 params)."""
    _name, section, field, ptype = PARAM_TABLE[index]
    if section == "sysid":
        return sysid
    obj = {
        "airframe": v.config.airframe,
        "inner_loop": v.config.inner_loop,
        "fuzzy": v.config.inner_loop.fuzzy,
        "rates": v.config.rates,
        "settings": v.settings,
    }[section]
    value = getattr(obj, field)
    return int(value) if ptype == T_INT32 else float(value)


def set_param(v: vh.Vehicle, index: int, value: float) -> None:
    """Apply one parameter; the dataclasses validate (ValueError -> :class:`ParamError`)."""
    name, section, field, ptype = PARAM_TABLE[index]
    if section in ("rates", "sysid"):
        raise ParamError(f"{name} is read-only", mavlink.MAV_PARAM_ERROR_READ_ONLY)
    if not math.isfinite(value):
        raise ParamError(f"{name}: value not finite")
    if ptype == T_INT32:
        value = int(value)
        if field == "cancel_gyroscopic":
            if value not in (0, 1):
                raise ParamError(f"{name} must be 0 or 1")
            value = bool(value)
    try:
        cfg = v.config
        if section == "airframe":
            v.set_config(dataclasses.replace(cfg, airframe=dataclasses.replace(
                cfg.airframe, **{field: value})))
        elif section == "inner_loop":
            v.set_config(dataclasses.replace(cfg, inner_loop=dataclasses.replace(
                cfg.inner_loop, **{field: value})))
        elif section == "fuzzy":
            il = cfg.inner_loop
            v.set_config(dataclasses.replace(cfg, inner_loop=dataclasses.replace(
                il, fuzzy=dataclasses.replace(il.fuzzy, **{field: value}))))
        else:
            v.set_settings(dataclasses.replace(v.settings, **{field: value}))
    except ValueError as exc:
        raise ParamError(f"{name}: {exc}"[:50]) from None



class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET for a server
    (:class:`sitl.mavlink.services.Server`)."""

    def __init__(self, server: Server) -> None:
        self.server = server

    def handlers(self) -> dict:
        """Message type -> handler(ep, msg)."""
        return {
            "PARAM_REQUEST_LIST": self.on_list,
            "PARAM_REQUEST_READ": self.on_read,
            "PARAM_SET": self.on_set,
        }

    def value_message(self, index: int):
        """PARAM_VALUE of parameter ``index`` (integers encoded bytewise)."""
        name, _s, _f, ptype = PARAM_TABLE[index]
        value = get_param(self.server.v, self.server.sysid, index)
        wire = int_to_param_float(value) if ptype == T_INT32 else value
        return mavlink.MAVLink_param_value_message(
            name.encode(), wire, ptype, len(PARAM_TABLE), index)

    def on_list(self, ep: Endpoint, msg) -> None:
        for i in range(len(PARAM_TABLE)):
            self.server.send(ep, self.value_message(i))

    def on_read(self, ep: Endpoint, msg) -> None:
        idx = msg.param_index
        if idx < 0:
            idx = PARAM_INDEX.get(msg.param_id.rstrip("\x00"))
        if idx is None or not 0 <= idx < len(PARAM_TABLE):
            return  # PX4 stays silent on unknown parameters
        self.server.send(ep, self.value_message(idx))

    def _refuse(self, ep: Endpoint, msg, index: int, error: int, text: str) -> None:
        """A refused PARAM_SET: a STATUSTEXT, then PARAM_ERROR to its sender (the MAVLink
        parameter protocol's answer; no PARAM_VALUE)."""
        srv = self.server
        srv.statustext(vh.SEV_WARNING, text, throttle=True)
        srv.send(ep, mavlink.MAVLink_param_error_message(
            msg.get_srcSystem(), msg.get_srcComponent(), msg.param_id.encode()[:16], index,
            error))

    def on_set(self, ep: Endpoint, msg) -> None:
        srv = self.server
        idx = PARAM_INDEX.get(msg.param_id.rstrip("\x00"))
        if idx is None:
            self._refuse(ep, msg, -1, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                         f"Unknown parameter {msg.param_id[:16]}")
            return
        ptype = PARAM_TABLE[idx][3]
        value = msg.param_value
        if ptype == T_INT32:
            value = param_float_to_int(value) if msg.param_type in INT_TYPES else (
                round(value) if math.isfinite(value) else value)
        try:
            set_param(srv.v, idx, value)
        except ParamError as exc:
            self._refuse(ep, msg, idx, exc.error, str(exc))
            return
        srv.send_all(self.value_message(idx))

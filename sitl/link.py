"""The vehicle's MAVLink 2 side: endpoints, telemetry streams, commands, parameters, missions.

:class:`Endpoint` is one pymavlink connection (any ``mavutil.mavlink_connection`` string:
``udpout:``, ``udpin:``, ``tcp:``) with its own parser, stream table and ``.tlog``.
:class:`MavlinkServer` serves a :class:`sitl.vehicle.Vehicle` over two endpoints (the API link
and the ground-control link): it converts MAVLink's NED to the vehicle's ENU at this boundary
only (:mod:`sitl.frames`) and answers like a PX4 SITL vehicle (docs/mavlink-notes.md,
docs/sitl.md). Single-threaded: the caller's select loop hands it readable endpoints
(:meth:`MavlinkServer.poll`) and asks it to run due ticks (:meth:`MavlinkServer.run_ticks`).

Every received datagram is handled inside ``try``: a malformed frame, a field out of range or a
bug in one handler costs that datagram, never the process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import struct
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl import frames
from sitl import vehicle as vh
from sitl.dynamics import QW, QX, QY, QZ, VX, VY, VZ, P, Q, R, X, Y, Z

#: Lockstep time grant (docs/sitl.md): param1 = control ticks to advance.
CMD_LOCKSTEP_GRANT = mavlink.MAV_CMD_USER_1
#: Sim epoch of SYSTEM_TIME and the .tlog when no wall epoch is wanted (2026-01-01T00:00Z).
SIM_EPOCH_US = 1767225600 * 1_000_000

# Telemetry streams: message id -> (API link Hz, GCS link Hz); 0 = off by default.
DEFAULT_RATES_HZ: dict[int, tuple[float, float]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: (2.0, 1.0),
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: (0.5, 0.5),
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (10.0, 5.0),
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (50.0, 10.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE: (20.0, 10.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (50.0, 0.0),
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_VFR_HUD: (4.0, 4.0),
    mavlink.MAVLINK_MSG_ID_ALTITUDE: (10.0, 1.0),
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: (1.0, 1.0),
}

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_GEOFENCE
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: PX4-style version word: 1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
BATTERY_MV = 12150  # a constant 3S pack: the model has no battery (docs/sitl.md)

INT_TYPES = (1, 2, 3, 4, 5, 6)  # MAV_PARAM_TYPE_UINT8 .. INT32
T_REAL32, T_INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32


def int_to_param_float(value: int) -> float:
    """PX4 bytewise encoding: the int32's bytes read as a float32."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def param_float_to_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


# --------------------------------------------------------------------------- parameters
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
    ("QS_ARM_DENY", "settings", "arm_deny", T_INT32),
    ("MAV_SYS_ID", "sysid", "sysid", T_INT32),
]
PARAM_INDEX = {name: i for i, (name, *_rest) in enumerate(PARAM_TABLE)}
#: Settings field -> parameter name (for ``--param`` on the command line).
SETTINGS_PARAMS = {n: f for n, s, f, _t in PARAM_TABLE if s == "settings"}


class ParamError(ValueError):
    """A PARAM_SET that cannot be applied (read-only, invalid value)."""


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
        raise ParamError(f"{name} is read-only")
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


# --------------------------------------------------------------------------- endpoint
class Tlog:
    """pymavlink ``.tlog``: per frame an 8-byte big-endian microsecond stamp + raw bytes."""

    def __init__(self, path: Path) -> None:
        self.file = open(path, "wb", buffering=1 << 16)  # noqa: SIM115 (closed in close())
        self._pack = struct.Struct(">Q").pack

    def write(self, stamp_us: int, frame: bytes) -> None:
        self.file.write(self._pack(stamp_us) + frame)

    def close(self) -> None:
        self.file.flush()
        self.file.close()


class Endpoint:
    """One link: a pymavlink connection, a private parser, a stream table, a tlog."""

    def __init__(self, name: str, url: str, sysid: int, rates_hz: dict[int, float],
                 tick_us: float, tlog_path: Path | None = None) -> None:
        self.name = name
        self.url = url
        self.conn = mavutil.mavlink_connection(
            url, source_system=sysid, source_component=1, dialect="common", autoreconnect=True
        )
        self.mav = self.conn.mav  # sender: sequence numbers, sysid/compid
        self.udp = isinstance(self.conn, mavutil.mavudp)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.tick_us = tick_us
        self.interval_us: dict[int, float] = {}
        self.next_due_us: dict[int, float] = {}
        for msg_id, hz in rates_hz.items():
            self.set_interval(msg_id, 1e6 / hz if hz > 0 else -1.0, 0.0)
        self.default_interval_us = dict(self.interval_us)
        self.tlog = Tlog(tlog_path) if tlog_path else None
        self.received = 0
        self.bad = 0

    def fileno(self) -> int:
        return self.conn.fd if self.conn.fd is not None else -1

    def set_interval(self, msg_id: int, interval_us: float, now_us: float) -> None:
        """Stream ``msg_id`` every ``interval_us`` (<= 0: off); at most once per tick."""
        if interval_us > 0:
            self.interval_us[msg_id] = max(interval_us, self.tick_us)
            self.next_due_us[msg_id] = now_us
        else:
            self.interval_us.pop(msg_id, None)
            self.next_due_us.pop(msg_id, None)

    def due(self, now_us: float) -> list[int]:
        """Message ids due at ``now_us``; each is rescheduled one interval later."""
        out = []
        nd = self.next_due_us
        for msg_id, due in nd.items():
            if now_us >= due:
                out.append(msg_id)
                nxt = due + self.interval_us[msg_id]
                nd[msg_id] = nxt if nxt > now_us else now_us + self.interval_us[msg_id]
        return out

    def reset_parser(self) -> None:
        """Forget any partial frame (one UDP datagram carries whole frames only)."""
        p = self.parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def read(self, max_datagrams: int = 256):
        """Yield lists of decoded messages, one list per datagram (UDP) or read (TCP)."""
        for _ in range(max_datagrams):
            try:
                data = self.conn.recv()
            except OSError:
                return
            if not data:
                return
            if self.udp:
                self.reset_parser()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:
                self.reset_parser()
                self.bad += 1
                continue
            yield msgs

    def send(self, msg, stamp_us: int) -> None:
        try:
            self.mav.send(msg)
        except Exception:
            return
        if self.tlog:
            self.tlog.write(stamp_us, bytes(msg.get_msgbuf()))

    def log_received(self, msg, stamp_us: int) -> None:
        if self.tlog:
            self.tlog.write(stamp_us, bytes(msg.get_msgbuf()))

    def close(self) -> None:
        if self.tlog:
            self.tlog.close()
            self.tlog = None
        with contextlib.suppress(OSError):
            self.conn.close()


# --------------------------------------------------------------------------- server
class MavlinkServer:
    """A :class:`Vehicle` on two MAVLink links (API first, GCS second).

    Parameters
    ----------
    vehicle : Vehicle
    sysid : int
        Our system id (component 1).
    origin : (lat_deg, lon_deg, alt_m)
        Geodetic position of the world ENU origin (``--home``), shared by all vehicles.
    api_url, gcs_url : str
        pymavlink connection strings.
    lockstep : bool
        Accept MAV_CMD_USER_1 time grants on the API link.
    log_dir : Path or None
        Write ``sitl-<sysid>-api.tlog`` and ``sitl-<sysid>-gcs.tlog`` there.
    """

    def __init__(self, vehicle: vh.Vehicle, sysid: int, origin, api_url: str, gcs_url: str,
                 lockstep: bool = False, log_dir: Path | None = None,
                 wall_epoch: bool = True) -> None:
        self.v = vehicle
        self.sysid = sysid
        self.origin = tuple(float(x) for x in origin)
        self.lockstep = lockstep
        tick_us = vehicle.tick_us
        api_rates = {k: hz[0] for k, hz in DEFAULT_RATES_HZ.items()}
        gcs_rates = {k: hz[1] for k, hz in DEFAULT_RATES_HZ.items()}
        log = Path(log_dir) if log_dir else None
        if log:
            log.mkdir(parents=True, exist_ok=True)
        self.api = Endpoint("api", api_url, sysid, api_rates, tick_us,
                            log / f"sitl-{sysid}-api.tlog" if log else None)
        self.gcs = Endpoint("gcs", gcs_url, sysid, gcs_rates, tick_us,
                            log / f"sitl-{sysid}-gcs.tlog" if log else None)
        self.links = (self.api, self.gcs)
        #: SYSTEM_TIME / tlog stamps: epoch + sim time (wall epoch of the start, or fixed).
        self.epoch_us = int(time.time() * 1e6) if wall_epoch else SIM_EPOCH_US
        self.home_global = frames.local_enu_to_global(vehicle.home_enu, *self.origin)
        self._build_messages()
        self._mission_upload: dict[int, tuple[int, int, int, int]] = {}  # link -> upload state
        self._throttle: dict[str, int] = {}
        self.grants = 0
        self.last_grant_wall = 0.0
        self.setpoint_wall = 0.0  # perf_counter() of the first unapplied setpoint, 0 if none
        self.latencies_s: list[float] = []
        self._handlers = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_sp_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_list,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_CLEAR_ALL": self._on_mission_clear,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "TIMESYNC": self._on_timesync,
        }

    # ------------------------------------------------------------------ messages
    def _build_messages(self) -> None:
        """Pre-built message objects: per send only their fields change."""
        m = mavlink
        self.m_heartbeat = m.MAVLink_heartbeat_message(
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, m.MAV_STATE_STANDBY, 3)
        self.m_sys_status = m.MAVLink_sys_status_message(
            SENSORS, SENSORS, SENSORS, 100, BATTERY_MV, -1, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        self.m_ext_state = m.MAVLink_extended_sys_state_message(0, 1)
        self.m_home = m.MAVLink_home_position_message(
            0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)
        self.m_gpi = m.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
        self.m_lpn = m.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.m_att = m.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.m_attq = m.MAVLink_attitude_quaternion_message(
            0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])
        self.m_gps = m.MAVLink_gps_raw_int_message(
            0, 3, 0, 0, 0, 80, 120, 0, 0, 14, 0, 500, 800, 100, 0, 0)
        self.m_batt = m.MAVLink_battery_status_message(
            0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 32767,
            [4050, 4050, 4050] + [65535] * 7, -1, -1, -1, 100, 0, 1, [0, 0, 0, 0], 0, 0)
        self.m_hud = m.MAVLink_vfr_hud_message(0.0, 0.0, 0, 0, 0.0, 0.0)
        self.m_alt = m.MAVLink_altitude_message(0, 0.0, 0.0, 0.0, 0.0, math.nan, 0.0)
        self.m_time = m.MAVLink_system_time_message(0, 0)
        self.m_ack = m.MAVLink_command_ack_message(0, 0, 0, 0, 0, 0)
        self._fill = {
            m.MAVLINK_MSG_ID_HEARTBEAT: self._fill_heartbeat,
            m.MAVLINK_MSG_ID_SYS_STATUS: self._fill_sys_status,
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._fill_ext_state,
            m.MAVLINK_MSG_ID_HOME_POSITION: self._fill_home,
            m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._fill_gpi,
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._fill_lpn,
            m.MAVLINK_MSG_ID_ATTITUDE: self._fill_att,
            m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._fill_attq,
            m.MAVLINK_MSG_ID_GPS_RAW_INT: self._fill_gps,
            m.MAVLINK_MSG_ID_BATTERY_STATUS: self._fill_batt,
            m.MAVLINK_MSG_ID_VFR_HUD: self._fill_hud,
            m.MAVLINK_MSG_ID_ALTITUDE: self._fill_alt,
            m.MAVLINK_MSG_ID_SYSTEM_TIME: self._fill_time,
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._make_version,
            m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._make_origin,
        }
        self._filled_tick: dict[int, int] = {}
        self._cache: dict[int, object] = {}

    def _message(self, msg_id: int):
        """The message ``msg_id`` with fields for the current tick (filled once per tick)."""
        t = self.v.ticks
        if self._filled_tick.get(msg_id) == t and msg_id in self._cache:
            return self._cache[msg_id]
        msg = self._fill[msg_id]()
        self._cache[msg_id] = msg
        self._filled_tick[msg_id] = t
        return msg

    def _fill_heartbeat(self):
        v, m = self.v, self.m_heartbeat
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if v.mode in vh.SUPPORTED_MODES:
            base |= (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                     | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        m.base_mode = base
        m.custom_mode = v.mode
        if v._failsafe_hold_since >= 0 or v.geofence_breached:
            m.system_status = mavlink.MAV_STATE_CRITICAL
        else:
            m.system_status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return m

    def _fill_sys_status(self):
        v, m = self.v, self.m_sys_status
        health = SENSORS
        if v.geofence_breached:
            health &= ~mavlink.MAV_SYS_STATUS_GEOFENCE
        if not v.is_armable:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        m.onboard_control_sensors_health = health
        return m

    def _fill_ext_state(self):
        self.m_ext_state.landed_state = self.v.landed_state
        return self.m_ext_state

    def _fill_home(self):
        m, h = self.m_home, self.home_global
        m.latitude, m.longitude = round(h[0] * 1e7), round(h[1] * 1e7)
        m.altitude = round(h[2] * 1000.0)
        e = self.v.home_enu
        m.x, m.y, m.z = e[1], e[0], -e[2]
        m.time_usec = self.v.time_us
        return m

    def _global(self):
        s = self.v.state[0]
        return frames.local_enu_to_global(s[:3], *self.origin)

    def _fill_gpi(self):
        s, m = self.v.state[0], self.m_gpi
        g = self._global()
        m.time_boot_ms = self.v.time_boot_ms
        m.lat, m.lon = round(g[0] * 1e7), round(g[1] * 1e7)
        m.alt = round(g[2] * 1000.0)
        m.relative_alt = round((s[Z] - self.v.home_enu[2]) * 1000.0)
        m.vx, m.vy, m.vz = _i16(s[VY] * 100.0), _i16(s[VX] * 100.0), _i16(-s[VZ] * 100.0)
        m.hdg = round(math.degrees(self._yaw_ned()) * 100.0) % 36000
        return m

    def _yaw_ned(self) -> float:
        return frames.yaw_enu_to_ned(self.v._yaw())

    def _fill_lpn(self):
        # Exactly float32(state) on the wire: north = y, east = x, down = -z (docs/sitl.md).
        s, m = self.v.state[0], self.m_lpn
        m.time_boot_ms = self.v.time_boot_ms
        m.x, m.y, m.z = s[Y], s[X], -s[Z]
        m.vx, m.vy, m.vz = s[VY], s[VX], -s[VZ]
        return m

    def _fill_att(self):
        s, m = self.v.state[0], self.m_att
        w, x, y, z = frames.quat_enu_flu_to_ned_frd_fast(s[QW], s[QX], s[QY], s[QZ])
        m.time_boot_ms = self.v.time_boot_ms
        m.roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        m.pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z))))
        m.yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        m.rollspeed, m.pitchspeed, m.yawspeed = s[P], -s[Q], -s[R]
        return m

    def _fill_attq(self):
        s, m = self.v.state[0], self.m_attq
        m.time_boot_ms = self.v.time_boot_ms
        m.q1, m.q2, m.q3, m.q4 = frames.quat_enu_flu_to_ned_frd_fast(s[QW], s[QX], s[QY], s[QZ])
        m.rollspeed, m.pitchspeed, m.yawspeed = s[P], -s[Q], -s[R]
        return m

    def _fill_gps(self):
        s, m = self.v.state[0], self.m_gps
        g = self._global()
        m.time_usec = self.v.time_us
        m.lat, m.lon, m.alt = round(g[0] * 1e7), round(g[1] * 1e7), round(g[2] * 1000.0)
        m.alt_ellipsoid = m.alt
        m.vel = min(65534, round(math.hypot(s[VX], s[VY]) * 100.0))
        cog = math.degrees(math.atan2(s[VX], s[VY])) % 360.0  # NED course over ground
        m.cog = round(cog * 100.0) % 36000
        return m

    def _fill_batt(self):
        return self.m_batt

    def _fill_hud(self):
        s, m = self.v.state[0], self.m_hud
        gs = math.hypot(s[VX], s[VY])
        m.airspeed, m.groundspeed = gs, gs
        m.heading = round(math.degrees(self._yaw_ned())) % 360
        m.throttle = 50 if self.v.armed else 0
        m.alt = self.origin[2] + s[Z]
        m.climb = s[VZ]
        return m

    def _fill_alt(self):
        s, m = self.v.state[0], self.m_alt
        m.time_usec = self.v.time_us
        m.altitude_monotonic = m.altitude_amsl = self.origin[2] + s[Z]
        m.altitude_local = s[Z]
        m.altitude_relative = s[Z] - self.v.home_enu[2]
        m.bottom_clearance = s[Z]
        return m

    def _fill_time(self):
        m = self.m_time
        m.time_boot_ms = self.v.time_boot_ms
        m.time_unix_usec = self.epoch_us + self.v.time_us
        return m

    def _make_version(self):
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5153_0000_0000_0000 + self.sysid, [0] * 18)

    def _make_origin(self):
        lat, lon, alt = self.origin
        return mavlink.MAVLink_gps_global_origin_message(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0), self.v.time_us)

    def stamp_us(self) -> int:
        return self.epoch_us + self.v.time_us

    def send(self, ep: Endpoint, msg) -> None:
        ep.send(msg, self.stamp_us())

    def send_all(self, msg) -> None:
        for ep in self.links:
            ep.send(msg, self.stamp_us())

    def statustext(self, severity: int, text: str, throttle: bool = False) -> None:
        """STATUSTEXT on both links; ``throttle``: a repeated text at most once per sim s."""
        if throttle:
            last = self._throttle.get(text)
            if last is not None and self.v.ticks - last < self.v.control_hz:
                return
            self._throttle[text] = self.v.ticks
        msg = mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)
        self.send_all(msg)

    def flush_vehicle_messages(self) -> None:
        msgs = self.v.messages
        if msgs:
            self.v.messages = []
            for severity, text in msgs:
                self.statustext(severity, text)

    # ------------------------------------------------------------------ time
    def run_ticks(self, n: int) -> None:
        """Advance ``n`` control ticks; after each, send the streams that fell due."""
        if self.setpoint_wall:
            self.latencies_s.append(time.perf_counter() - self.setpoint_wall)
            self.setpoint_wall = 0.0
        v = self.v
        api, gcs = self.api, self.gcs
        for _ in range(n):
            v.step(1)
            now = v.time_us
            if v.messages:
                self.flush_vehicle_messages()
            for ep in (api, gcs):
                for msg_id in ep.due(now):
                    ep.send(self._message(msg_id), self.epoch_us + now)

    def presence_heartbeat(self) -> None:
        """Lockstep idle: a heartbeat off the sim schedule so stations can find us."""
        self.send_all(self._message(mavlink.MAVLINK_MSG_ID_HEARTBEAT))

    # ------------------------------------------------------------------ input
    def poll(self, ep: Endpoint) -> None:
        """Read and handle everything waiting on ``ep``."""
        for msgs in ep.read():
            for msg in msgs:
                try:
                    self._handle(ep, msg)
                except Exception as exc:
                    ep.bad += 1
                    with contextlib.suppress(Exception):
                        self.statustext(vh.SEV_WARNING,
                                        f"Rejected {msg.get_type()}: {type(exc).__name__}",
                                        throttle=True)

    def _handle(self, ep: Endpoint, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            ep.bad += 1
            return
        ep.received += 1
        ep.log_received(msg, self.stamp_us())
        handler = self._handlers.get(mtype)
        if handler is None:
            return
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, 1):
            return  # addressed to another vehicle or component
        handler(ep, msg)

    def _ack(self, ep: Endpoint, msg, command: int, result: int, param2: int = 0) -> None:
        a = self.m_ack
        a.command, a.result, a.progress, a.result_param2 = command, result, 0, param2
        a.target_system, a.target_component = msg.get_srcSystem(), msg.get_srcComponent()
        self.send(ep, a)

    def _reply_result(self, ep, msg, command, result_reason) -> None:
        result, _reason = result_reason
        self._ack(ep, msg, command, result)
        self.flush_vehicle_messages()

    # ------------------------------------------------------------------ commands
    def _on_command_long(self, ep, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
             msg.param7)
        lat, lon = p[4], p[5]
        self._command(ep, msg, msg.command, p, lat, lon, p[6], mavlink.MAV_FRAME_GLOBAL)

    def _on_command_int(self, ep, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, math.nan, math.nan, msg.z)
        lat = msg.x / 1e7 if msg.x not in (0, 2**31 - 1) else math.nan
        lon = msg.y / 1e7 if msg.y not in (0, 2**31 - 1) else math.nan
        self._command(ep, msg, msg.command, p, lat, lon, msg.z, msg.frame)

    def _alt_to_z(self, alt: float, frame: int) -> float:
        """A command altitude (AMSL, or relative to home for *_RELATIVE_ALT frames) -> ENU z."""
        if not math.isfinite(alt):
            return math.nan
        if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                     mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                     mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return self.v.home_enu[2] + alt
        return alt - self.origin[2]

    def _command(self, ep, msg, cmd, p, lat, lon, alt, frame) -> None:
        v, m = self.v, mavlink
        if cmd == CMD_LOCKSTEP_GRANT:
            self._grant(ep, msg, p[0])
        elif cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == vh.FORCE_MAGIC
            if p[0] == 1.0:
                self._reply_result(ep, msg, cmd, v.arm(force))
            elif p[0] == 0.0:
                self._reply_result(ep, msg, cmd, v.disarm(force))
            else:
                self._ack(ep, msg, cmd, m.MAV_RESULT_DENIED)
        elif cmd == m.MAV_CMD_NAV_TAKEOFF:
            self._reply_result(ep, msg, cmd, v.takeoff(self._alt_to_z(alt, frame)))
        elif cmd == m.MAV_CMD_NAV_LAND:
            self._reply_result(ep, msg, cmd, v.land())
        elif cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._reply_result(ep, msg, cmd, v.rtl())
        elif cmd == m.MAV_CMD_NAV_LOITER_UNLIM:
            self._reply_result(ep, msg, cmd, v.hold())
        elif cmd == m.MAV_CMD_DO_REPOSITION:
            self._reposition(ep, msg, cmd, p, lat, lon, alt, frame)
        elif cmd == m.MAV_CMD_DO_SET_MODE:
            self._set_mode(ep, msg, cmd, p[0], p[1], p[2])
        elif cmd == m.MAV_CMD_DO_CHANGE_SPEED:
            self._change_speed(ep, msg, cmd, p[1])
        elif cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_interval(ep, msg, cmd, p[0], p[1])
        elif cmd == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._get_interval(ep, msg, cmd, p[0])
        elif cmd == m.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(ep, msg, cmd, p[0])
        elif cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(ep, msg, cmd, m.MAV_RESULT_ACCEPTED)
            self.send(ep, self._make_version())
        elif cmd == m.MAV_CMD_GET_HOME_POSITION:
            self._ack(ep, msg, cmd, m.MAV_RESULT_ACCEPTED)
            self.send(ep, self._fill_home())
        else:
            self._ack(ep, msg, cmd, m.MAV_RESULT_UNSUPPORTED)

    def _grant(self, ep, msg, n: float) -> None:
        cmd = CMD_LOCKSTEP_GRANT
        if not self.lockstep or ep is not self.api:
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_DENIED)
            self.statustext(vh.SEV_WARNING, "Time grant refused: not lockstep API link",
                            throttle=True)
            return
        if not (math.isfinite(n) and n >= 0 and n == int(n) and n <= 10_000_000):
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_DENIED)
            self.statustext(vh.SEV_WARNING, "Time grant refused: bad tick count", throttle=True)
            return
        self.run_ticks(int(n))
        self.grants += 1
        self.last_grant_wall = time.perf_counter()
        self._ack(ep, msg, cmd, mavlink.MAV_RESULT_ACCEPTED, self.v.ticks & 0x7FFFFFFF)

    def _set_mode(self, ep, msg, cmd, base_mode, main_mode, sub_mode) -> None:
        vals = (base_mode, main_mode, sub_mode)
        if not all(math.isfinite(x) and 0 <= x < 256 for x in vals):
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_DENIED)
            return
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.statustext(vh.SEV_WARNING, "Mode change needs a PX4 custom mode")
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        custom = (int(main_mode) << 16) | (int(sub_mode) << 24)
        self._reply_result(ep, msg, cmd, self.v.set_mode(custom))

    def _on_set_mode(self, ep, msg) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(ep, msg, mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        custom = msg.custom_mode & 0xFFFF0000
        self._reply_result(ep, msg, mavlink.MAVLINK_MSG_ID_SET_MODE, self.v.set_mode(custom))

    def _reposition(self, ep, msg, cmd, p, lat, lon, alt, frame) -> None:
        z = self._alt_to_z(alt, frame)
        x = y = math.nan
        if math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
            if abs(lat) > 90.0 or abs(lon) > 180.0:
                self._ack(ep, msg, cmd, mavlink.MAV_RESULT_DENIED)
                return
            e = frames.global_to_local_enu(lat, lon, 0.0, *self.origin)
            x, y = float(e[0]), float(e[1])
        yaw = frames.yaw_ned_to_enu(p[3]) if math.isfinite(p[3]) else math.nan
        self._reply_result(ep, msg, cmd, self.v.reposition((x, y, z), yaw))

    def _change_speed(self, ep, msg, cmd, speed) -> None:
        if speed == -1.0:
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)
            return
        try:
            set_param(self.v, PARAM_INDEX["MPC_XY_CRUISE"], float(speed))
        except ParamError as exc:
            self.statustext(vh.SEV_WARNING, str(exc))
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_DENIED)
            return
        self._ack(ep, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)

    def _set_interval(self, ep, msg, cmd, msg_id, interval_us) -> None:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_DENIED)
            return
        mid = int(msg_id)
        if mid not in self._fill or mid in (148, 49):
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        if interval_us == 0:  # default rate
            interval_us = ep.default_interval_us.get(mid, -1.0)
        ep.set_interval(mid, interval_us, self.v.time_us)
        self._ack(ep, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)

    def _get_interval(self, ep, msg, cmd, msg_id) -> None:
        if not math.isfinite(msg_id) or int(msg_id) not in self._fill:
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        self._ack(ep, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)
        iv = ep.interval_us.get(int(msg_id), -1)
        self.send(ep, mavlink.MAVLink_message_interval_message(int(msg_id), int(iv)))

    def _request_message(self, ep, msg, cmd, msg_id) -> None:
        if not math.isfinite(msg_id) or int(msg_id) not in self._fill:
            self._ack(ep, msg, cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        self._ack(ep, msg, cmd, mavlink.MAV_RESULT_ACCEPTED)
        self._filled_tick.pop(int(msg_id), None)
        self.send(ep, self._message(int(msg_id)))

    # ------------------------------------------------------------------ setpoints
    def _reject_setpoint(self, why: str) -> None:
        self.statustext(vh.SEV_WARNING, f"Setpoint rejected: {why}", throttle=True)

    @staticmethod
    def _masked(mask: int, bits: int, values) -> tuple[list[float], bool]:
        """Values with ignored bits set to NaN, and whether the used ones are all finite."""
        out, ok = [], True
        for i, val in enumerate(values):
            if mask & (bits << i):
                out.append(math.nan)
            else:
                out.append(float(val))
                ok = ok and math.isfinite(val)
        return out, ok

    def _decode_sp(self, msg, pos_ned):
        """Common part of both SET_POSITION_TARGET_*: (pos, vel, acc, yaw, yaw_rate) masked."""
        mask = msg.type_mask
        pos, ok_p = self._masked(mask, 1, pos_ned)
        vel, ok_v = self._masked(mask, 1 << 3, (msg.vx, msg.vy, msg.vz))
        acc, ok_a = self._masked(mask, 1 << 6, (msg.afx, msg.afy, msg.afz))
        # NaN yaw / yaw rate mean "keep the heading" (common practice); inf is rejected.
        yaw, _ = self._masked(mask, 1 << 10, (msg.yaw,))
        rate, _ = self._masked(mask, 1 << 11, (msg.yaw_rate,))
        if math.isinf(yaw[0]) or math.isinf(rate[0]):
            return None
        if not (ok_p and ok_v and ok_a):
            return None
        return pos, vel, acc, yaw[0], rate[0]

    def _apply_sp(self, pos_enu, vel_ned, acc_ned, yaw_ned, rate_ned) -> None:
        vel = [vel_ned[1], vel_ned[0], -vel_ned[2]]
        acc = [acc_ned[1], acc_ned[0], -acc_ned[2]]
        yaw = frames.yaw_ned_to_enu(yaw_ned) if yaw_ned == yaw_ned else math.nan
        rate = -rate_ned  # NED yaw rate is clockwise
        if self.v.offboard_setpoint(pos_enu, vel, acc, yaw, rate):
            if not self.setpoint_wall:
                self.setpoint_wall = time.perf_counter()
        else:
            self.flush_vehicle_messages()

    def _on_sp_local(self, ep, msg) -> None:
        d = self._decode_sp(msg, (msg.x, msg.y, msg.z))
        if d is None:
            self._reject_setpoint("NaN or inf")
            return
        pos, vel, acc, yaw, rate = d
        frame = msg.coordinate_frame
        s = self.v.state[0]
        m = mavlink
        if frame in (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED, m.MAV_FRAME_BODY_FRD):
            c, sn = math.cos(self._yaw_ned()), math.sin(self._yaw_ned())
            vel = [c * vel[0] - sn * vel[1], sn * vel[0] + c * vel[1], vel[2]]
            acc = [c * acc[0] - sn * acc[1], sn * acc[0] + c * acc[1], acc[2]]
            if frame != m.MAV_FRAME_BODY_NED:
                pos = [c * pos[0] - sn * pos[1], sn * pos[0] + c * pos[1], pos[2]]
        elif frame not in (m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_LOCAL_OFFSET_NED):
            self._reject_setpoint(f"frame {frame} unsupported")
            return
        pos_enu = [pos[1], pos[0], -pos[2]]
        if frame in (m.MAV_FRAME_LOCAL_OFFSET_NED, m.MAV_FRAME_BODY_OFFSET_NED,
                     m.MAV_FRAME_BODY_FRD):
            pos_enu = [pos_enu[i] + s[i] for i in range(3)]  # NaN stays NaN (ignored)
        self._apply_sp(pos_enu, vel, acc, yaw, rate)

    def _on_sp_global(self, ep, msg) -> None:
        m = mavlink
        lat = msg.lat_int / 1e7
        lon = msg.lon_int / 1e7
        d = self._decode_sp(msg, (lat, lon, msg.alt))
        if d is None:
            self._reject_setpoint("NaN or inf")
            return
        pos, vel, acc, yaw, rate = d
        frame = msg.coordinate_frame
        if frame not in (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT,
                         m.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                         m.MAV_FRAME_GLOBAL_TERRAIN_ALT, m.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            self._reject_setpoint(f"frame {frame} unsupported")
            return
        e = frames.global_to_local_enu(pos[0], pos[1], 0.0, *self.origin)
        z = self._alt_to_z(pos[2], frame) if pos[2] == pos[2] else math.nan
        self._apply_sp([float(e[0]), float(e[1]), z], vel, acc, yaw, rate)

    # ------------------------------------------------------------------ parameters
    def _param_value(self, index: int):
        name, _s, _f, ptype = PARAM_TABLE[index]
        value = get_param(self.v, self.sysid, index)
        wire = int_to_param_float(value) if ptype == T_INT32 else value
        return mavlink.MAVLink_param_value_message(
            name.encode(), wire, ptype, len(PARAM_TABLE), index)

    def _on_param_list(self, ep, msg) -> None:
        for i in range(len(PARAM_TABLE)):
            self.send(ep, self._param_value(i))

    def _param_lookup(self, msg) -> int | None:
        name = msg.param_id.rstrip("\x00")
        return PARAM_INDEX.get(name)

    def _on_param_read(self, ep, msg) -> None:
        idx = msg.param_index
        if idx < 0:
            idx = self._param_lookup(msg)
        if idx is None or not 0 <= idx < len(PARAM_TABLE):
            return  # PX4 stays silent on unknown parameters
        self.send(ep, self._param_value(idx))

    def _on_param_set(self, ep, msg) -> None:
        idx = self._param_lookup(msg)
        if idx is None:
            self.statustext(vh.SEV_WARNING, f"Unknown parameter {msg.param_id[:16]}",
                            throttle=True)
            return
        ptype = PARAM_TABLE[idx][3]
        value = msg.param_value
        if ptype == T_INT32:
            value = param_float_to_int(value) if msg.param_type in INT_TYPES else (
                round(value) if math.isfinite(value) else value)
        try:
            set_param(self.v, idx, value)
        except ParamError as exc:
            self.statustext(vh.SEV_WARNING, str(exc))
            self.send(ep, self._param_value(idx))  # the unchanged value: "not applied"
            return
        self.send_all(self._param_value(idx))

    # ------------------------------------------------------------------ missions (stub)
    def _mission_ack(self, ep, msg, result: int, mission_type: int) -> None:
        self.send(ep, mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))

    def _on_mission_list(self, ep, msg) -> None:
        self.send(ep, mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))

    def _on_mission_count(self, ep, msg) -> None:
        if msg.count == 0:
            self._mission_ack(ep, msg, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)
            self._mission_upload.pop(id(ep), None)
            return
        self._mission_upload[id(ep)] = (msg.count, 0, msg.mission_type, msg.get_srcSystem())
        self._request_item(ep, msg, 0, msg.mission_type)

    def _request_item(self, ep, msg, seq: int, mission_type: int) -> None:
        self.send(ep, mavlink.MAVLink_mission_request_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), seq, mission_type))

    def _on_mission_item(self, ep, msg) -> None:
        up = self._mission_upload.get(id(ep))
        if up is None:
            return
        count, expected, mtype, _src = up
        if msg.seq != expected:
            self._request_item(ep, msg, expected, mtype)
            return
        if expected + 1 >= count:
            self._mission_upload.pop(id(ep), None)
            self._mission_ack(ep, msg, mavlink.MAV_MISSION_ACCEPTED, mtype)
        else:
            self._mission_upload[id(ep)] = (count, expected + 1, mtype, _src)
            self._request_item(ep, msg, expected + 1, mtype)

    def _on_mission_clear(self, ep, msg) -> None:
        self._mission_ack(ep, msg, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)

    def _on_mission_request(self, ep, msg) -> None:
        self._mission_ack(ep, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)

    def _on_timesync(self, ep, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our (sim) time in ns, echo ts1
            self.send(ep, mavlink.MAVLink_timesync_message(self.v.time_us * 1000, msg.ts1))

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        for ep in self.links:
            ep.close()


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))

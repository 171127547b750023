"""Telemetry messages of the vehicle: their field values from the vehicle state (world ENU
inside, NED on the wire, :mod:`common.frames`).

:meth:`Telemetry.values` computes a message's fields for the current tick (at most once per
tick, however many links send it) and :meth:`Telemetry.message` makes the pymavlink message of
them, which pymavlink packs. The hot messages (:data:`sitl.mavlink.hotframes.HOT_IDS`:
LOCAL_POSITION_NED, ATTITUDE, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, VFR_HUD) have one
producer, the compiled one (:meth:`Telemetry.hot_frames`). The state row is read as Python
floats (the same IEEE doubles as numpy's, without numpy's per-element cost).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from common import frames
from sitl.mavlink import hotframes as hf
from sitl.mavlink.hotframes import HOT_IDS, OUT_SIZE, pack_hot
from sitl.mavlink.modes import CUSTOM_MODE
from sitl.model.dynamics import VX, VY, X, Y, Z
from sitl.vehicle import vehicle as vh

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
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE  # (QGroundControl's Plan view asks)
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
#: PX4-style version word: 1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
BATTERY_MV = 12150  # a constant 3S pack: the model has no battery (docs/sitl.md)


class Telemetry:
    """The vehicle's telemetry, as the field values of each message for the current tick.

    :meth:`values` gives a message's field values in declaration order (the arguments of its
    pymavlink constructor), computed once per tick however many links send it;
    :meth:`message` builds the pymavlink message of them; :meth:`hot_frames` frames the hot
    ones.

    Parameters
    ----------
    vehicle : Vehicle
    sysid : int
        Our system id (AUTOPILOT_VERSION uid).
    origin : (lat_deg, lon_deg, alt_m)
        Geodetic position of the world ENU origin.
    epoch_us : int
        SYSTEM_TIME's ``time_unix_usec`` = ``epoch_us`` + sim time [us].
    """

    def __init__(self, vehicle: vh.Vehicle, sysid: int, origin: tuple[float, float, float],
                 epoch_us: int) -> None:
        self.v = vehicle
        self.sysid = sysid
        self.origin = origin
        self.epoch_us = epoch_us
        #: metres east per radian of longitude (common.frames.enu_to_geodetic)
        self._m_per_rad_lon = frames.metres_per_radian_lon(origin[0])
        #: the origin and home for :func:`sitl.mavlink.hotframes.pack_hot` (:data:`hf.GEO`)
        self.geo = np.zeros(1, hf.GEO)
        g = self.geo[0]
        g["lat0"], g["lon0"], g["alt0"] = origin
        g["m_per_rad_lon"] = self._m_per_rad_lon
        self.home_moved()
        m = mavlink
        #: message id -> function returning its field values (streams and on-request messages)
        self.fill = {
            m.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            m.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._ext_state,
            m.MAVLINK_MSG_ID_HOME_POSITION: self._home,
            m.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps,
            m.MAVLINK_MSG_ID_BATTERY_STATUS: self._batt,
            m.MAVLINK_MSG_ID_ALTITUDE: self._alt,
            m.MAVLINK_MSG_ID_SYSTEM_TIME: self._time,
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._version,
            m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._origin,
        }
        #: every message it sends: the ones of :attr:`fill` and the compiled ones (HOT_IDS)
        self.ids = frozenset(self.fill) | HOT_IDS
        #: message id -> its pymavlink class
        self.classes = {msg_id: m.mavlink_map[msg_id] for msg_id in self.ids}
        self.dropped = 0  #: hot messages not sent: a value did not fit its field
        self._cache: dict[int, tuple[int, tuple]] = {}  # msg id -> (tick, field values)
        self._snap: tuple = (-1, [], 0, 0)  # _snapshot() of the tick of the latest fill
        # hot_frames: scratch of the frames and their ends; message ids -> their array
        self._hot_out = np.empty(OUT_SIZE, np.uint8)
        self._hot_ends = np.empty(len(HOT_IDS), np.int64)
        self._hot_ids: dict[tuple, np.ndarray] = {}

    def values(self, msg_id: int, refill: bool = False) -> tuple:
        """The field values of ``msg_id`` for the current tick, in declaration order (computed
        once per tick unless ``refill``)."""
        t = self.v.ticks
        if not refill:
            hit = self._cache.get(msg_id)
            if hit is not None and hit[0] == t:
                return hit[1]
        if refill or self._snap[0] != t:
            self._snap = self._snapshot()
        vals = self.fill[msg_id]()
        self._cache[msg_id] = (t, vals)
        return vals

    def hot_frames(self, msg_ids, seq: int, sysid: int, compid: int) -> tuple:
        """The MAVLink 2 frames of ``msg_ids`` (distinct, each in :data:`HOT_IDS`) for the
        current tick, sequence numbers from ``seq``, produced by one compiled call
        (:func:`sitl.mavlink.hotframes.pack_hot`): ``(bytes, ends, ids)``, the frames back to
        back, the end of each and the ids sent; a message with a value that does not fit its
        field is dropped and counted in :attr:`dropped`."""
        key = tuple(msg_ids)
        ids = self._hot_ids.get(key)
        if ids is None:
            ids = self._hot_ids[key] = np.array(key, np.int64)
        v, ends = self.v, self._hot_ends
        size = pack_hot(self._hot_out, ends, ids, len(key), v.state[0], v.time_us // 1000,
                        self.geo, hf.THROTTLE_ARMED if v.armed else 0, seq, sysid, compid)
        data = self._hot_out[:size].tobytes()
        ends = ends[:len(key)].tolist()
        if min(ends) >= 0:
            return data, ends, key
        self.dropped += ends.count(-1)
        sent = [k for k, end in enumerate(ends) if end >= 0]
        return data, [ends[k] for k in sent], tuple(key[k] for k in sent)

    def message(self, msg_id: int, refill: bool = False):
        """The pymavlink message ``msg_id`` of :meth:`values` (not one of :data:`HOT_IDS`)."""
        return self.classes[msg_id](*self.values(msg_id, refill))

    def yaw_ned(self) -> float:
        """The vehicle's heading, NED [rad]."""
        return frames.yaw_enu_to_ned(self.v.yaw())

    def _snapshot(self) -> tuple[int, list[float], int, int]:
        """``(tick, state row, time_boot_ms, time_usec)`` now, the row as Python floats (the
        same doubles as numpy's). :meth:`values` takes it once per tick (the state changes
        only with the tick count) for the fills to read as ``self._snap``."""
        v = self.v
        t_us = v.time_us
        return (v.ticks, v.state[0].tolist(), t_us // 1000, t_us)

    def _global(self, s: list[float]) -> tuple[float, float, float]:
        """:func:`common.frames.enu_to_geodetic` of the position."""
        return frames.enu_to_geodetic(s[X], s[Y], s[Z], *self.origin, self._m_per_rad_lon)

    def _heartbeat(self) -> tuple:
        v = self.v
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if v.modes.failsafe_hold_since >= 0 or v.fence.breached:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, CUSTOM_MODE[v.mode],
                status, 3)

    def _sys_status(self) -> tuple:
        v = self.v
        health = SENSORS
        if v.fence.breached:
            health &= ~mavlink.MAV_SYS_STATUS_GEOFENCE
        if not v.is_armable:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        return (SENSORS, SENSORS, health, 100, BATTERY_MV, -1, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _ext_state(self) -> tuple:
        return (0, self.v.landed_state)

    def home_moved(self) -> None:
        """Take the vehicle's home (``home_enu``) again: HOME_POSITION and the relative
        altitudes."""
        self.home_global = frames.local_enu_to_global(self.v.home_enu, *self.origin)
        self.geo[0]["home_z"] = self.v.home_enu[2]

    def _home(self) -> tuple:
        h, e = self.home_global, self.v.home_enu
        return (round(h[0] * 1e7), round(h[1] * 1e7), round(h[2] * 1000.0), e[1], e[0], -e[2],
                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.v.time_us)

    def _gps(self) -> tuple:
        _, s, _, t_us = self._snap
        lat, lon, alt = self._global(s)
        alt_mm = round(alt * 1000.0)
        vel = min(65534, round(math.hypot(s[VX], s[VY]) * 100.0))
        cog = math.degrees(math.atan2(s[VX], s[VY])) % 360.0  # NED course over ground
        return (t_us, 3, round(lat * 1e7), round(lon * 1e7), alt_mm, 80, 120, vel,
                round(cog * 100.0) % 36000, 14, alt_mm, 500, 800, 100, 0, 0)

    def _batt(self) -> tuple:
        return (0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                [4050, 4050, 4050] + [65535] * 7, -1, -1, -1, 100, 0, 1, [0, 0, 0, 0], 0, 0)

    def _alt(self) -> tuple:
        _, s, _, t_us = self._snap
        amsl = self.origin[2] + s[Z]
        return (t_us, amsl, amsl, s[Z], s[Z] - self.v.home_enu[2], math.nan, s[Z])

    def _time(self) -> tuple:
        return (self.epoch_us + self.v.time_us, self.v.time_boot_ms)

    def _version(self) -> tuple:
        return (CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                0x5153_0000_0000_0000 + self.sysid, [0] * 18)

    def _origin(self) -> tuple:
        lat, lon, alt = self.origin
        return (round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0), self.v.time_us)


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))

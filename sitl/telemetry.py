"""Telemetry messages of the vehicle: pre-built pymavlink objects whose fields are refreshed
from the vehicle state (world ENU inside, NED on the wire, :mod:`sitl.frames`).

:class:`Telemetry` builds every streamed message once; :meth:`Telemetry.message` fills one for
the current tick (at most once per tick, however many links send it). LOCAL_POSITION_NED
carries exactly ``float32(state)`` (docs/sitl.md), so the in-process engine can reproduce it.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink.dialects.v20 import common as mavlink

from sitl import frames
from sitl import vehicle as vh
from sitl.dynamics import QW, QX, QY, QZ, VX, VY, VZ, P, Q, R, X, Y, Z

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


class Telemetry:
    """The vehicle's telemetry messages, filled on demand for the current tick.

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
        self.home_global = frames.local_enu_to_global(vehicle.home_enu, *origin)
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
        #: message id -> function returning it filled (streams and on-request messages).
        self.fill = {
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

    def message(self, msg_id: int, refill: bool = False):
        """The message ``msg_id`` with fields for the current tick (filled once per tick
        unless ``refill``)."""
        t = self.v.ticks
        if not refill and self._filled_tick.get(msg_id) == t and msg_id in self._cache:
            return self._cache[msg_id]
        msg = self.fill[msg_id]()
        self._cache[msg_id] = msg
        self._filled_tick[msg_id] = t
        return msg

    def yaw_ned(self) -> float:
        """The vehicle's heading, NED [rad]."""
        return frames.yaw_enu_to_ned(self.v._yaw())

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
        m.hdg = round(math.degrees(self.yaw_ned()) * 100.0) % 36000
        return m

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
        m.heading = round(math.degrees(self.yaw_ned())) % 360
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



def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))

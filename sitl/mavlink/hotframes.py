"""The one producer of the hottest telemetry frames: LOCAL_POSITION_NED, ATTITUDE,
ATTITUDE_QUATERNION, GLOBAL_POSITION_INT and VFR_HUD, straight from the state row (numba).

They stream at up to 50 Hz on both links and are functions of the state row alone (and, for
GLOBAL_POSITION_INT and VFR_HUD, of the fixed origin and home, :data:`GEO`, and the
throttle), so :func:`pack_hot` computes their field values, packs the payloads and frames
them (:func:`common.mavlink.framing.frame_payload`) in one call, message by message. A value
that does not fit its field (a float beyond float32, a time beyond uint32, an integer field
beyond its range, a NaN or inf in an integer field) drops that message only; the caller
counts it. LOCAL_POSITION_NED carries exactly ``float32`` of the state (docs/sitl.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from common.frames import RAD_TO_DEG, enu_to_geodetic, yaw_enu_to_ned
from common.mavlink.framing import frame_payload, put_float32, put_int
from sitl.model.dynamics import QW, QX, QY, QZ, VX, VY, VZ, P, Q, R, X, Y, Z

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTQ = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
GPI = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
#: The message ids :func:`pack_hot` packs.
HOT_IDS = frozenset((LPN, ATT, ATTQ, GPI, HUD))
#: VFR_HUD's throttle [%] of an armed vehicle (0 disarmed: the model has no throttle).
THROTTLE_ARMED = 50
#: ``geo`` of :func:`pack_hot` (an array of one record): the origin's latitude, longitude [deg]
#: and altitude [m], metres east per radian of longitude there, home's height z [m]
#: (:attr:`sitl.mavlink.telemetry.Telemetry.geo`).
GEO = np.dtype([("lat0", np.float64), ("lon0", np.float64), ("alt0", np.float64),
                ("m_per_rad_lon", np.float64), ("home_z", np.float64)])
_GPI_EXTRA = mavlink.MAVLink_global_position_int_message.crc_extra
_HUD_EXTRA = mavlink.MAVLink_vfr_hud_message.crc_extra
_INT32_MIN, _INT32_MAX = -2147483648.0, 2147483647.0
_LPN_EXTRA = mavlink.MAVLink_local_position_ned_message.crc_extra
_ATT_EXTRA = mavlink.MAVLink_attitude_message.crc_extra
_ATTQ_EXTRA = mavlink.MAVLink_attitude_quaternion_message.crc_extra
_SQRT_HALF = 0.7071067811865476  # common.frames.quat_enu_flu_to_ned_frd_fast
#: Bytes :func:`pack_hot` may write for one call (five frames, 212 bytes at most).
OUT_SIZE = 256


@njit(cache=True, error_model="numpy")
def _frame(out: np.ndarray, pos: int, mid: int, extra: int, t_ms: int, vals: np.ndarray,
           n: int, seq: int, sysid: int, compid: int) -> int:
    """Write the frame of payload ``(uint32 t_ms, float32 vals[:n])`` at ``out[pos:]``; the
    position after it, -1 if a value does not fit float32."""
    pay = np.zeros(4 + 4 * n, np.uint8)
    pay.view(np.uint32)[0] = t_ms
    floats = pay.view(np.float32)
    for i in range(n):
        if not put_float32(floats, 1 + i, vals[i]):
            return -1
    return frame_payload(out, pos, pay, 4 + 4 * n, mid, extra, seq, sysid, compid)


@njit(cache=True, error_model="numpy", inline="always")
def _yaw_enu(s: np.ndarray) -> float:
    """The heading of the state row's quaternion, ENU [rad] (``Vehicle.yaw``)."""
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@njit(cache=True, error_model="numpy")
def _values(mid: int, s: np.ndarray, vals: np.ndarray) -> int:
    """The float fields of LOCAL_POSITION_NED, ATTITUDE or ATTITUDE_QUATERNION ``mid`` (after
    time_boot_ms) into ``vals``; how many. NED and FRD on the wire
    (:func:`common.frames.quat_enu_flu_to_ned_frd_fast`), Euler angles ZYX."""
    if mid == LPN:  # north = y, east = x, down = -z (docs/sitl.md)
        vals[0], vals[1], vals[2] = s[Y], s[X], -s[Z]
        vals[3], vals[4], vals[5] = s[VY], s[VX], -s[VZ]
        return 6
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    w, x = (qw + qz) * _SQRT_HALF, (qx + qy) * _SQRT_HALF
    y, z = (qx - qy) * _SQRT_HALF, (qw - qz) * _SQRT_HALF
    if mid == ATT:
        vals[0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        vals[1] = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - x * z))))
        vals[2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        vals[3], vals[4], vals[5] = s[P], -s[Q], -s[R]
        return 6
    vals[0], vals[1], vals[2], vals[3] = w, x, y, z  # ATTITUDE_QUATERNION
    vals[4], vals[5], vals[6] = s[P], -s[Q], -s[R]
    vals[7] = vals[8] = vals[9] = vals[10] = 0.0  # repr_offset_q
    return 11


@njit(cache=True, error_model="numpy", inline="always")
def _round_i32(x: float) -> tuple:
    """``x`` rounded half to even and whether it is an int32 (False for NaN, inf)."""
    r = np.rint(x)
    return int(r) if _INT32_MIN <= r <= _INT32_MAX else 0, _INT32_MIN <= r <= _INT32_MAX


@njit(cache=True, error_model="numpy", inline="always")
def _i16(x: float) -> tuple:
    """``x`` rounded half to even, clamped to int16, and False for NaN, inf."""
    r = np.rint(x)
    if not np.isfinite(r):
        return 0, False
    return int(min(32767.0, max(-32768.0, r))), True


@njit(cache=True, error_model="numpy")
def _gpi(out: np.ndarray, pos: int, s: np.ndarray, t_ms: int, geo: np.ndarray, seq: int,
         sysid: int, compid: int) -> int:
    """The GLOBAL_POSITION_INT frame at ``out[pos:]`` (position on the equirectangular tangent
    plane, :func:`common.frames.enu_to_geodetic`, relative altitude above home,
    velocity NED [cm/s], heading [cdeg]); the position after it, -1 if a value does not fit."""
    pay, g = np.zeros(28, np.uint8), geo[0]
    put_int(pay, 0, t_ms, 4)
    lat, lon, alt = enu_to_geodetic(s[X], s[Y], s[Z], g.lat0, g.lon0, g.alt0, g.m_per_rad_lon)
    ints = (lat * 1e7, lon * 1e7, alt * 1000.0, (s[Z] - g.home_z) * 1000.0)
    for k in range(4):
        value, ok = _round_i32(ints[k])
        if not ok:
            return -1
        put_int(pay, 4 + 4 * k, value, 4)
    shorts = (s[VY] * 100.0, s[VX] * 100.0, -s[VZ] * 100.0)
    for k in range(3):
        value, ok = _i16(shorts[k])
        if not ok:
            return -1
        put_int(pay, 20 + 2 * k, value, 2)
    hdg = np.rint(yaw_enu_to_ned(_yaw_enu(s)) * RAD_TO_DEG * 100.0)
    if not np.isfinite(hdg):
        return -1
    put_int(pay, 26, int(hdg) % 36000, 2)
    return frame_payload(out, pos, pay, 28, GPI, _GPI_EXTRA, seq, sysid, compid)


@njit(cache=True, error_model="numpy")
def _hud(out: np.ndarray, pos: int, s: np.ndarray, geo: np.ndarray, throttle: int, seq: int,
         sysid: int, compid: int) -> int:
    """The VFR_HUD frame at ``out[pos:]`` (air speed = ground speed, heading [deg], throttle,
    altitude AMSL, climb rate); the position after it, -1 if a value does not fit."""
    pay = np.zeros(20, np.uint8)
    floats = pay[:16].view(np.float32)
    gs = math.hypot(s[VX], s[VY])
    for k, value in enumerate((gs, gs, geo[0].alt0 + s[Z], s[VZ])):
        if not put_float32(floats, k, value):
            return -1
    hdg = np.rint(yaw_enu_to_ned(_yaw_enu(s)) * RAD_TO_DEG)
    if not np.isfinite(hdg):
        return -1
    put_int(pay, 16, int(hdg) % 360, 2)
    put_int(pay, 18, throttle, 2)
    return frame_payload(out, pos, pay, 20, HUD, _HUD_EXTRA, seq, sysid, compid)


@njit(cache=True, error_model="numpy")
def pack_hot(out: np.ndarray, ends: np.ndarray, ids: np.ndarray, n_ids: int, s: np.ndarray,
             t_ms: int, geo: np.ndarray, throttle: int, seq: int, sysid: int,
             compid: int) -> int:
    """Frame the messages ``ids[:n_ids]`` (each in :data:`HOT_IDS`) of state row ``s`` at
    ``time_boot_ms = t_ms`` (``geo``: :data:`GEO`; ``throttle``: VFR_HUD's) into ``out``
    back to back, sequence numbers from ``seq``; returns the bytes written. ``ends[k]`` is
    the end of message ``k``'s frame, -1 if a value of it did not fit (the message dropped,
    no sequence number spent)."""
    vals = np.empty(11)
    pos, sent = 0, 0
    for k in range(n_ids):
        mid = ids[k]
        ends[k] = -1
        q = (seq + sent) & 0xFF
        if mid != HUD and not 0 <= t_ms <= 0xFFFFFFFF:  # time_boot_ms is a uint32
            continue
        if mid == GPI:
            end = _gpi(out, pos, s, t_ms, geo, q, sysid, compid)
        elif mid == HUD:
            end = _hud(out, pos, s, geo, throttle, q, sysid, compid)
        else:
            extra = _LPN_EXTRA if mid == LPN else (_ATT_EXTRA if mid == ATT else _ATTQ_EXTRA)
            end = _frame(out, pos, mid, extra, t_ms, vals, _values(mid, s, vals), q, sysid,
                         compid)
        if end >= 0:
            pos = ends[k] = end
            sent += 1
    return pos

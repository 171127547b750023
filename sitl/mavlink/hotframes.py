"""The hottest telemetry frames packed in one compiled call: LOCAL_POSITION_NED, ATTITUDE,
ATTITUDE_QUATERNION, GLOBAL_POSITION_INT and VFR_HUD, straight from the state row (numba).

They stream at up to 50 Hz on both links and are functions of the state row alone (and, for
GLOBAL_POSITION_INT and VFR_HUD, of the fixed origin and home, :data:`GEO_SIZE`, and the
throttle), so
:func:`pack_hot` computes their field values, packs the payloads and frames them (MAVLink 2,
unsigned, trailing zeros stripped, CRC-16/MCRF4XX with the message's CRC extra) in one call:
byte for byte the frames :mod:`sitl.mavlink.telemetry` and :mod:`sitl.mavlink.endpoint`
(pymavlink's bytes)
build of the same state, with the same IEEE operations in the same order (no fast-math; the
libm ``atan2``/``asin`` CPython's ``math`` calls, CPython's own ``math.hypot``
(:func:`_hypot32`); Python's NaN rules of ``min``/``max`` and
``math.atan2``). tests/unit/test_vehicle.py compares them for random and special states. A
value that would not fit its field (a float beyond float32, a time beyond uint32: pymavlink
refuses to pack it; an integer field beyond its range, or a NaN or inf where Python's
``round`` raises) makes the call return -1, and the caller packs those messages one by one
instead (dropping the one that does not fit, as before).

The MAVLink 2 framing itself (:func:`crc16`, :func:`frame_payload`, :func:`read_frame`) is
also what the vehicle's and the station's lockstep fast paths (:mod:`sitl.mavlink.fastpath`,
:mod:`gcs.mavlink.wire`) frame and check their datagrams with.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from sitl.model.dynamics import QW, QX, QY, QZ, VX, VY, VZ, P, Q, R, X, Y, Z
from sitl.model.frames import EARTH_RADIUS_M, yaw_enu_to_ned

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTQ = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
GPI = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
#: The message ids :func:`pack_hot` packs.
HOT_IDS = frozenset((LPN, ATT, ATTQ, GPI, HUD))
#: VFR_HUD's throttle [%] of an armed vehicle (0 disarmed: the model has no throttle).
THROTTLE_ARMED = 50
#: ``geo`` of :func:`pack_hot`: the origin's latitude, longitude [deg] and altitude [m], metres
#: east per radian of longitude there, home's height z [m] (sitl.mavlink.telemetry.Telemetry.geo).
G_LAT0, G_LON0, G_ALT0, G_M_PER_RAD_LON, G_HOME_Z = range(5)
GEO_SIZE = 5
_GPI_EXTRA = mavlink.MAVLink_global_position_int_message.crc_extra
_HUD_EXTRA = mavlink.MAVLink_vfr_hud_message.crc_extra
_SPLIT = 134217729.0  # 2^27 + 1: Veltkamp's split of a double into two halves
_DBL_MIN = 2.2250738585072014e-308  # the smallest normal double
_RAD_TO_DEG = 180.0 / math.pi  # math.degrees(x) is x * this
_INT32_MIN, _INT32_MAX = -2147483648.0, 2147483647.0
_LPN_EXTRA = mavlink.MAVLink_local_position_ned_message.crc_extra
_ATT_EXTRA = mavlink.MAVLink_attitude_message.crc_extra
_ATTQ_EXTRA = mavlink.MAVLink_attitude_quaternion_message.crc_extra
_SQRT_HALF = 0.7071067811865476  # sitl.model.frames.quat_enu_flu_to_ned_frd_fast
#: Bytes :func:`pack_hot` may write for one call (five frames, 212 bytes at most).
OUT_SIZE = 256


@njit(cache=True, error_model="numpy", inline="always")
def _crc_byte(crc: int, b: int) -> int:
    """One byte into a CRC-16/MCRF4XX (MAVLink's X.25 accumulate)."""
    tmp = (b ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit(cache=True, error_model="numpy")
def crc16(data: np.ndarray, start: int, stop: int, extra: int) -> int:
    """MAVLink's frame checksum: CRC-16/MCRF4XX of ``data[start:stop]`` (the header after the
    magic byte and the payload), then the message's CRC extra byte."""
    crc = 0xFFFF
    for i in range(start, stop):
        crc = _crc_byte(crc, data[i])
    return _crc_byte(crc, extra)


@njit(cache=True, error_model="numpy")
def read_frame(data: np.ndarray, i: int, mid: int, extra: int, pay: np.ndarray) -> int:
    """The end of the unsigned MAVLink 2 frame of id ``mid`` starting at ``data[i]`` with a
    good CRC (no incompatibility flag), its payload in ``pay`` (zero padded, truncated to
    ``pay``'s size, as pymavlink reads it); -1 if there is no such frame."""
    size = data.shape[0]
    if i + 12 > size or data[i] != 0xFD or data[i + 2] != 0:  # magic, incompatibility flags
        return -1
    length = int(data[i + 1])
    end = i + 12 + length
    if end > size or data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16 != mid:
        return -1
    if crc16(data, i + 1, end - 2, extra) != data[end - 2] | data[end - 1] << 8:
        return -1
    n = min(length, pay.shape[0])
    pay[:n] = data[i + 10:i + 10 + n]
    pay[n:] = 0
    return end


@njit(cache=True, error_model="numpy", inline="always")
def put_float32(floats: np.ndarray, index: int, value: float) -> bool:
    """``floats[index] = value`` (a float32 array); False, and nothing written, if it does not
    fit (beyond float32, where struct's ``"f"`` raises OverflowError)."""
    f = np.float32(value)
    if np.isinf(f) and not np.isinf(value):
        return False
    floats[index] = f
    return True


@njit(cache=True, error_model="numpy")
def frame_payload(out: np.ndarray, pos: int, payload: np.ndarray, size: int, mid: int,
                  extra: int, seq: int, sysid: int, compid: int) -> int:
    """The unsigned MAVLink 2 frame of ``payload[:size]`` (trailing zeros stripped, as
    pymavlink sends it) at ``out[pos:]``; the position after it."""
    while size > 1 and payload[size - 1] == 0:
        size -= 1
    out[pos], out[pos + 1], out[pos + 2], out[pos + 3] = 0xFD, size, 0, 0
    out[pos + 4], out[pos + 5], out[pos + 6] = seq & 0xFF, sysid, compid
    out[pos + 7], out[pos + 8], out[pos + 9] = mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16
    out[pos + 10:pos + 10 + size] = payload[:size]
    end = pos + 10 + size
    crc = crc16(out, pos + 1, end, extra)
    out[end], out[end + 1] = crc & 0xFF, crc >> 8
    return end + 2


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
def _atan2(y: float, x: float) -> float:
    """``math.atan2`` exactly as CPython computes it (its ``m_atan2``: the special values
    itself, libm's ``atan2`` for the rest)."""
    if math.isnan(x) or math.isnan(y):
        return np.nan
    if math.isinf(y):
        if math.isinf(x):
            return math.copysign((0.25 if x > 0.0 else 0.75) * math.pi, y)
        return math.copysign(0.5 * math.pi, y)
    if math.isinf(x) or y == 0.0:
        return math.copysign(0.0 if math.copysign(1.0, x) == 1.0 else math.pi, y)
    return math.atan2(y, x)


@njit(cache=True, error_model="numpy")
def _values(mid: int, s: np.ndarray, vals: np.ndarray) -> int:
    """The float fields of ``mid`` (after time_boot_ms) into ``vals``; how many
    (:meth:`sitl.mavlink.telemetry.Telemetry._lpn`, ``_att``, ``_attq``)."""
    if mid == LPN:  # north = y, east = x, down = -z (docs/sitl.md)
        vals[0], vals[1], vals[2] = s[Y], s[X], -s[Z]
        vals[3], vals[4], vals[5] = s[VY], s[VX], -s[VZ]
        return 6
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]
    w, x = (qw + qz) * _SQRT_HALF, (qx + qy) * _SQRT_HALF
    y, z = (qx - qy) * _SQRT_HALF, (qw - qz) * _SQRT_HALF
    if mid == ATT:
        vals[0] = _atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        sin_p = 2.0 * (w * y - x * z)
        lo = sin_p if sin_p < 1.0 else 1.0  # min(1.0, sin_p): NaN -> 1.0, as Python's
        vals[1] = math.asin(lo if lo > -1.0 else -1.0)  # max(-1.0, lo)
        vals[2] = _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        vals[3], vals[4], vals[5] = s[P], -s[Q], -s[R]
        return 6
    vals[0], vals[1], vals[2], vals[3] = w, x, y, z  # ATTITUDE_QUATERNION
    vals[4], vals[5], vals[6] = s[P], -s[Q], -s[R]
    vals[7] = vals[8] = vals[9] = vals[10] = 0.0  # repr_offset_q
    return 11


@njit(cache=True, error_model="numpy", inline="always")
def _put_int(pay: np.ndarray, off: int, value: int, size: int) -> None:
    """``value`` as a little-endian two's complement integer of ``size`` bytes at
    ``pay[off:]``."""
    for k in range(size):
        pay[off + k] = (value >> (8 * k)) & 0xFF


@njit(cache=True, error_model="numpy", inline="always")
def _round_i32(x: float) -> tuple:
    """Python's ``round(x)`` (half to even) and whether it is an int32 (False for NaN, inf)."""
    r = np.rint(x)
    return int(r) if _INT32_MIN <= r <= _INT32_MAX else 0, _INT32_MIN <= r <= _INT32_MAX


@njit(cache=True, error_model="numpy", inline="always")
def _i16(x: float) -> tuple:
    """``sitl.mavlink.telemetry._i16(x)`` (round, clamped to int16) and False where ``round`` raises
    (NaN, inf)."""
    r = np.rint(x)
    if not np.isfinite(r):
        return 0, False
    return int(min(32767.0, max(-32768.0, r))), True


@njit(cache=True, error_model="numpy")
def _gpi(out: np.ndarray, pos: int, s: np.ndarray, t_ms: int, geo: np.ndarray, seq: int,
         sysid: int, compid: int) -> int:
    """The GLOBAL_POSITION_INT frame of :meth:`sitl.mavlink.telemetry.Telemetry._gpi` at
    ``out[pos:]``; the position after it, -1 where Python's would not be sent."""
    pay = np.zeros(28, np.uint8)
    _put_int(pay, 0, t_ms, 4)
    lat = geo[G_LAT0] + s[Y] / EARTH_RADIUS_M * _RAD_TO_DEG
    lon = geo[G_LON0] + s[X] / geo[G_M_PER_RAD_LON] * _RAD_TO_DEG
    ints = (lat * 1e7, lon * 1e7, (geo[G_ALT0] + s[Z]) * 1000.0,
            (s[Z] - geo[G_HOME_Z]) * 1000.0)
    for k in range(4):
        value, ok = _round_i32(ints[k])
        if not ok:
            return -1
        _put_int(pay, 4 + 4 * k, value, 4)
    shorts = (s[VY] * 100.0, s[VX] * 100.0, -s[VZ] * 100.0)
    for k in range(3):
        value, ok = _i16(shorts[k])
        if not ok:
            return -1
        _put_int(pay, 20 + 2 * k, value, 2)
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]  # sitl.vehicle.vehicle.Vehicle._yaw
    yaw = _atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy ** 2 + qz ** 2))
    hdg = np.rint(yaw_enu_to_ned(yaw) * _RAD_TO_DEG * 100.0)
    if not np.isfinite(hdg):
        return -1
    _put_int(pay, 26, int(hdg) % 36000, 2)
    return frame_payload(out, pos, pay, 28, GPI, _GPI_EXTRA, seq, sysid, compid)


@njit(cache=True, error_model="numpy", inline="always")
def _dl_mul(x: float, y: float) -> tuple:
    """``x * y`` and its exact rounding error (Dekker's product; CPython's ``dl_mul``)."""
    z = x * y
    c = _SPLIT * x
    xh = c - (c - x)
    xl = x - xh
    c = _SPLIT * y
    yh = c - (c - y)
    yl = y - yh
    return z, (((xh * yh - z) + xh * yl) + xl * yh) + xl * yl


@njit(cache=True, error_model="numpy", inline="always")
def _fast_sum(a: float, b: float) -> tuple:
    """``a + b`` (``|a| >= |b|``) and its exact rounding error (CPython's ``dl_fast_sum``)."""
    hi = a + b
    return hi, (a - hi) + b


@njit(cache=True, error_model="numpy", inline="always")
def _norm(x0: float, x1: float, top: float) -> float:
    """CPython's ``vector_norm`` of ``(x0, x1)`` (both finite, >= 0; ``top`` the larger, a
    normal number): scaled, double-length sums, a differential correction."""
    scale = math.ldexp(1.0, -math.frexp(top)[1])
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for x in (x0 * scale, x1 * scale):
        hi, lo = _dl_mul(x, x)
        csum, err = _fast_sum(csum, hi)
        frac1 += lo
        frac2 += err
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _dl_mul(-h, h)
    csum, err = _fast_sum(csum, hi)
    frac1 += lo
    frac2 += err
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return h / scale


@njit(cache=True, error_model="numpy")
def _hypot32(a: float, b: float) -> float:
    """``float32(math.hypot(a, b))`` as CPython 3.11 computes it (``vector_norm``, not
    libm's ``hypot``, which differs in the last bit now and then): the same double, except
    below the smallest normal double, where both give float32 0.0."""
    x0, x1 = abs(a), abs(b)
    if math.isinf(x0) or math.isinf(x1):
        return math.inf
    if math.isnan(x0) or math.isnan(x1):
        return math.nan
    top = max(x0, x1)
    if top == 0.0:
        return top
    if top < _DBL_MIN:  # subnormal: float32 0.0 all the same (CPython's bits differ here)
        return top
    return _norm(x0, x1, top)


@njit(cache=True, error_model="numpy")
def _hud(out: np.ndarray, pos: int, s: np.ndarray, geo: np.ndarray, throttle: int, seq: int,
         sysid: int, compid: int) -> int:
    """The VFR_HUD frame of :meth:`sitl.mavlink.telemetry.Telemetry._hud` at ``out[pos:]``; the
    position after it, -1 where Python's would not be sent."""
    pay = np.zeros(20, np.uint8)
    floats = pay[:16].view(np.float32)
    gs = _hypot32(s[VX], s[VY])
    for k, value in enumerate((gs, gs, geo[G_ALT0] + s[Z], s[VZ])):
        if not put_float32(floats, k, value):
            return -1
    qw, qx, qy, qz = s[QW], s[QX], s[QY], s[QZ]  # sitl.vehicle.vehicle.Vehicle._yaw
    yaw = _atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy ** 2 + qz ** 2))
    hdg = np.rint(yaw_enu_to_ned(yaw) * _RAD_TO_DEG)
    if not np.isfinite(hdg):
        return -1
    _put_int(pay, 16, int(hdg) % 360, 2)
    _put_int(pay, 18, throttle, 2)
    return frame_payload(out, pos, pay, 20, HUD, _HUD_EXTRA, seq, sysid, compid)


@njit(cache=True, error_model="numpy")
def pack_hot(out: np.ndarray, ends: np.ndarray, ids: np.ndarray, n_ids: int, s: np.ndarray,
             t_ms: int, geo: np.ndarray, throttle: int, seq: int, sysid: int,
             compid: int) -> int:
    """Frame the messages ``ids[:n_ids]`` (each in :data:`HOT_IDS`) of state row ``s`` at
    ``time_boot_ms = t_ms`` (``geo``: layout ``G_*``; ``throttle``: VFR_HUD's) into ``out``
    back to back, sequence
    numbers from ``seq``; the end of frame ``k`` in ``ends[k]``. Returns the bytes written, -1
    if a value does not fit."""
    vals = np.empty(11)
    pos = 0
    for k in range(n_ids):
        mid = ids[k]
        if mid != HUD and not 0 <= t_ms <= 0xFFFFFFFF:  # time_boot_ms is a uint32
            return -1
        if mid == GPI:
            pos = _gpi(out, pos, s, t_ms, geo, (seq + k) & 0xFF, sysid, compid)
        elif mid == HUD:
            pos = _hud(out, pos, s, geo, throttle, (seq + k) & 0xFF, sysid, compid)
        else:
            extra = _LPN_EXTRA if mid == LPN else (_ATT_EXTRA if mid == ATT else _ATTQ_EXTRA)
            n = _values(mid, s, vals)
            pos = _frame(out, pos, mid, extra, t_ms, vals, n, (seq + k) & 0xFF, sysid, compid)
        if pos < 0:
            return -1
        ends[k] = pos
    return pos

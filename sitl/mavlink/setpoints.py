"""MAVLink position targets -> world ENU: offboard setpoints and command altitudes.

Pure functions of the message and the vehicle's state (no sockets): SET_POSITION_TARGET_LOCAL_NED
(frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD) and
SET_POSITION_TARGET_GLOBAL_INT (GLOBAL*, RELATIVE_ALT*, TERRAIN_ALT* = relative). type_mask
bits set mean "ignore": such fields become NaN. A NaN/inf in a used position, velocity or
acceleration field, or an inf yaw, rejects the whole setpoint; NaN yaw / yaw rate mean "keep
the heading" (docs/sitl.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from common import frames

m = mavlink
#: Frames whose altitude is relative to home (terrain is flat: relative too).
RELATIVE_ALT_FRAMES = (m.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                       m.MAV_FRAME_GLOBAL_TERRAIN_ALT, m.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
GLOBAL_FRAMES = (m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_INT, *RELATIVE_ALT_FRAMES)
LOCAL_FRAMES = (m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_LOCAL_OFFSET_NED)
BODY_FRAMES = (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED, m.MAV_FRAME_BODY_FRD)
#: Frames whose position is an offset from the vehicle.
OFFSET_FRAMES = (m.MAV_FRAME_LOCAL_OFFSET_NED, m.MAV_FRAME_BODY_OFFSET_NED, m.MAV_FRAME_BODY_FRD)
#: SET_POSITION_TARGET_LOCAL_NED's fields in declaration order (:func:`from_local_ned_fields`).
LOCAL_NED_FIELDS = tuple(m.MAVLink_set_position_target_local_ned_message.fieldnames)
_LOCAL_NED_TYPES = tuple(m.MAVLink_set_position_target_local_ned_message.fieldtypes)
_IGNORE_YAW, _IGNORE_YAW_RATE = 1 << 10, 1 << 11  # type_mask bits


class Setpoint(NamedTuple):
    """An offboard setpoint in world ENU; NaN components are ignored (type_mask)."""

    pos_enu: list[float]  #: position [m]
    vel_enu: list[float]  #: velocity [m/s]
    acc_enu: list[float]  #: acceleration [m/s^2]
    yaw_enu: float  #: heading [rad], NaN = keep
    yaw_rate_enu: float  #: heading rate [rad/s, counter-clockwise], NaN = none


def alt_to_z(alt_m: float, frame: int, home_z_m: float, origin_alt_m: float) -> float:
    """A command altitude (AMSL, or above home for relative frames) -> ENU z [m]; NaN stays."""
    if not math.isfinite(alt_m):
        return math.nan
    if frame in RELATIVE_ALT_FRAMES:
        return home_z_m + alt_m
    return alt_m - origin_alt_m


@njit(cache=True, error_model="numpy")
def decode_target(mask: int, vals: np.ndarray, out: np.ndarray) -> bool:
    """The common part of both SET_POSITION_TARGET_* (compiled: also read straight from a
    datagram, :mod:`sitl.mavlink.fastpath`): ``vals`` = x y z, vx vy vz, afx afy afz, yaw, yaw_rate
    (NED, floats) into ``out`` with the ignored ones (``mask`` bits) NaN; False if a used
    position, velocity or acceleration is not finite or the yaw or yaw rate is infinite (NaN
    yaw / yaw rate are allowed: "keep")."""
    yaw = math.nan if mask & _IGNORE_YAW else vals[9]
    rate = math.nan if mask & _IGNORE_YAW_RATE else vals[10]
    if math.isinf(yaw) or math.isinf(rate):
        return False
    for i in range(9):
        if mask >> i & 1:
            out[i] = math.nan
        else:
            v = vals[i]
            if v - v != 0.0:  # x - x is 0.0 exactly for a finite x (NaN for inf and NaN)
                return False
            out[i] = v
    out[9], out[10] = yaw, rate
    return True


@njit(cache=True, error_model="numpy")
def to_enu(t: np.ndarray) -> None:
    """A target as :func:`decode_target` gives it (x y z, vx vy vz, afx afy afz, yaw, yaw_rate)
    from NED to world ENU in place: each vector ``[east, north, -down]``, the heading to ENU
    (NaN stays: keep it), the yaw rate negated (NED yaw rate is clockwise)."""
    for i in range(0, 9, 3):
        north, east, down = t[i], t[i + 1], t[i + 2]
        t[i], t[i + 1], t[i + 2] = east, north, -down
    yaw = t[9]
    t[9] = frames.yaw_ned_to_enu(yaw) if yaw == yaw else math.nan
    t[10] = -t[10]


def _target(mask: int, *vals: float) -> np.ndarray | None:
    """:func:`decode_target` of the float fields ``vals`` (NED), None if rejected."""
    t = np.empty(11)
    if not decode_target(mask, np.array(vals, np.float64), t):
        return None
    return t


def _setpoint(t: np.ndarray) -> Setpoint:
    """The :class:`Setpoint` of an ENU target (the layout of :func:`to_enu`)."""
    v = t.tolist()
    return Setpoint(v[0:3], v[3:6], v[6:9], v[9], v[10])


def _rotate(v: list[float], i: int, c: float, sn: float) -> None:
    """Rotate the horizontal part of the vector ``v[i:i + 3]`` by the heading (cos ``c``,
    sin ``sn``) in place."""
    x, y = v[i], v[i + 1]
    v[i], v[i + 1] = c * x - sn * y, sn * x + c * y


def from_local_ned(msg, state_row, yaw_ned_rad: float) -> Setpoint | str:
    """SET_POSITION_TARGET_LOCAL_NED (a pymavlink message) -> :class:`Setpoint`, or why it
    is rejected; see :func:`from_local_ned_fields`."""
    fields = tuple(float(getattr(msg, name)) if kind == "float" else getattr(msg, name)
                   for name, kind in zip(LOCAL_NED_FIELDS, _LOCAL_NED_TYPES, strict=True))
    return from_local_ned_fields(fields, state_row, lambda: yaw_ned_rad)


def from_local_ned_fields(fields: tuple, state_row,
                          yaw_ned: Callable[[], float]) -> Setpoint | str:
    """SET_POSITION_TARGET_LOCAL_NED as its field values (:data:`LOCAL_NED_FIELDS` order, as
    :class:`common.mavlink.reader.FrameReader` gives them) -> :class:`Setpoint`, or why it is
    rejected.

    ``state_row`` is the vehicle's state (position in [0:3], ENU); ``yaw_ned()`` its heading
    [rad], asked only for the body frames.
    """
    t = _target(*fields[4:])  # type_mask, x y z, vx vy vz, afx afy afz, yaw, yaw_rate
    if t is None:
        return "NaN or inf"
    return from_local_ned_target(fields[3], t, state_row, yaw_ned)


def from_local_ned_target(frame: int, t: np.ndarray, state_row,
                          yaw_ned: Callable[[], float]) -> Setpoint | str:
    """:func:`from_local_ned_fields` of the coordinate frame and the accepted
    :func:`decode_target` target ``t`` (NED; overwritten). The usual frame, LOCAL_NED, is
    :func:`to_enu` alone (the lockstep fast path does that in compiled code,
    :mod:`sitl.mavlink.fastpath`)."""
    if frame in BODY_FRAMES:
        heading = yaw_ned()
        c, sn = math.cos(heading), math.sin(heading)
        v = t.tolist()
        _rotate(v, 3, c, sn)
        _rotate(v, 6, c, sn)
        if frame != m.MAV_FRAME_BODY_NED:
            _rotate(v, 0, c, sn)
        t[:] = v
    elif frame not in LOCAL_FRAMES:
        return f"frame {frame} unsupported"
    to_enu(t)
    if frame in OFFSET_FRAMES:
        t[0:3] += state_row[0:3]  # NaN stays NaN (ignored)
    return _setpoint(t)


def from_global_int(msg, origin, home_z_m: float) -> Setpoint | str:
    """SET_POSITION_TARGET_GLOBAL_INT -> :class:`Setpoint`, or why it is rejected.

    ``origin`` is the geodetic (lat, lon, alt) of the world ENU origin, ``home_z_m`` the
    vehicle's home height (relative-altitude frames).
    """
    t = _target(msg.type_mask, msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt),
                *map(float, (msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw,
                             msg.yaw_rate)))
    if t is None:
        return "NaN or inf"
    frame = msg.coordinate_frame
    if frame not in GLOBAL_FRAMES:
        return f"frame {frame} unsupported"
    lat, lon, alt = t[0:3].tolist()
    e = frames.global_to_local_enu(lat, lon, 0.0, *origin)
    z = alt_to_z(alt, frame, home_z_m, origin[2]) if alt == alt else math.nan
    to_enu(t)
    t[0:3] = float(e[0]), float(e[1]), z
    return _setpoint(t)

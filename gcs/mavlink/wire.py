"""The station's two lockstep datagrams in compiled code (numba), one call each.

Per vehicle and outer-loop tick a lockstep station reads one datagram, the vehicle's answer
(LOCAL_POSITION_NED, ATTITUDE and the grant's COMMAND_ACK), and sends one, the next setpoint
and grant (SET_POSITION_TARGET_LOCAL_NED and COMMAND_LONG 31010; grant protocol v2,
docs/gcs-link.md). :class:`gcs.mavlink.client.VehicleLink` does both here when it can and takes the
general path otherwise; the results are the same (tests/unit/test_wire.py compares them with
:class:`sitl.mavlink.reader.FrameReader` and pymavlink on random, special and corrupt input):

* :func:`scan_answer` reads a datagram only if every frame in it is an unsigned MAVLink 2
  frame (no incompatibility flag) of LOCAL_POSITION_NED, ATTITUDE or COMMAND_ACK (at most one
  of each) from the vehicle's system id, with a valid CRC; anything else (a heartbeat, a
  STATUSTEXT, garbage, a signed or bad frame) is declined whole, and the general path reads it.
  Values are those pymavlink decodes (float32 fields as their exact float64; a MAVLink 2
  payload cut at its trailing zeros is padded with zeros; a longer one is read to the length
  this dialect knows).
* :func:`frame_setpoint_and_grant` writes the two frames pymavlink packs (trailing zeros
  stripped, CRC-16/MCRF4XX with the CRC extra), byte for byte; it declines a value beyond
  float32 (pymavlink refuses to pack it), and the general path then raises as before.
  :func:`frame_setpoint` writes the first alone (a realtime station's datagram), and
  :func:`frame_grant_datagram` either from a setpoint row (:mod:`gcs.mavlink.exchange`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as m

from sitl.mavlink.constants import END_SPLIT
from sitl.mavlink.framing import frame_payload, put_float32
from sitl.mavlink.scan import FRAME, OK, payload, scan, table

LPN, ATTITUDE, ACK = (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_ATTITUDE,
                      m.MAVLINK_MSG_ID_COMMAND_ACK)
#: :func:`scan_answer`'s result bits: which messages the datagram held.
HAS_LPN, HAS_ATTITUDE, HAS_ACK = 1, 2, 4
#: :func:`scan_answer`'s outputs: ``ints`` = time_boot_ms of LOCAL_POSITION_NED, then the
#: COMMAND_ACK fields in declaration order; ``floats`` = LOCAL_POSITION_NED x .. vz, then
#: ATTITUDE yaw.
INTS_SIZE, FLOATS_SIZE = 7, 7
#: The most bytes :func:`frame_setpoint_and_grant` writes (two frames with full payloads).
OUT_SIZE = 2 * 12 + 53 + 33
_SETPOINT, _LONG = m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, m.MAVLINK_MSG_ID_COMMAND_LONG
#: The ids :func:`scan_answer` reads (:func:`sitl.mavlink.scan.scan`'s table).
ANSWER = table((LPN, ATTITUDE, ACK))
_EXTRA_SETPOINT = m.MAVLink_set_position_target_local_ned_message.crc_extra
_EXTRA_LONG = m.MAVLink_command_long_message.crc_extra
_SIZE_TELEMETRY = m.MAVLink_local_position_ned_message.unpacker.size  # (= ATTITUDE's: 28)
_SIZE_ACK = m.MAVLink_command_ack_message.unpacker.size


@njit(cache=True, error_model="numpy")
def scan_answer(data: np.ndarray, sysid: int, ints: np.ndarray, floats: np.ndarray) -> int:
    """Read a datagram of the vehicle ``sysid`` (uint8 array) into ``ints`` and ``floats``
    (see :data:`INTS_SIZE`); the ``HAS_*`` bits of what it held, -1 if it is declined."""
    frames = np.empty(4, FRAME)
    n = scan(data, ANSWER, frames)
    if n < 0:
        return -1
    words = np.zeros(8, np.uint32)  # one payload, zero-padded, read through views
    raw = words.view(np.uint8)
    found = 0
    for k in range(n):
        f = frames[k]
        if f.status != OK or f.src != sysid:
            return -1
        if f.id == LPN:
            bit, known = HAS_LPN, _SIZE_TELEMETRY
        elif f.id == ATTITUDE:
            bit, known = HAS_ATTITUDE, _SIZE_TELEMETRY
        else:
            bit, known = HAS_ACK, _SIZE_ACK
        if found & bit:
            return -1
        found |= bit
        payload(data, f, raw[:known])
        if bit == HAS_LPN:
            ints[0] = words[0]
            values = words.view(np.float32)
            for j in range(6):
                floats[j] = values[1 + j]
        elif bit == HAS_ATTITUDE:
            floats[6] = words.view(np.float32)[3]
        else:  # command uint16, result, progress, result_param2 int32, target sys, comp
            ints[1] = words.view(np.uint16)[0]
            ints[2], ints[3] = raw[2], raw[3]
            ints[4] = words.view(np.int32)[1]
            ints[5], ints[6] = raw[8], raw[9]
    return found


@njit(cache=True, error_model="numpy")
def frame_setpoint(out: np.ndarray, seq: int, sysid: int, compid: int, target_system: int,
                   target_component: int, type_mask: int, x: float, y: float, z: float,
                   vx: float, vy: float, vz: float, yaw: float) -> int:
    """SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED; time_boot_ms, acceleration and yaw
    rate 0) with sequence number ``seq`` into ``out``; the bytes written, -1 if a value does
    not fit float32."""
    payload = np.zeros(56, np.uint8)  # 53 bytes, a whole number of float32 for the view
    floats = payload.view(np.float32)
    values = (x, y, z, vx, vy, vz)
    for k in range(6):
        if not put_float32(floats, 1 + k, values[k]):
            return -1
    if not put_float32(floats, 10, yaw):
        return -1
    payload[48], payload[49] = type_mask & 0xFF, (type_mask >> 8) & 0xFF
    payload[50], payload[51], payload[52] = target_system, target_component, m.MAV_FRAME_LOCAL_NED
    return frame_payload(out, 0, payload, 53, _SETPOINT, _EXTRA_SETPOINT, seq, sysid, compid)


@njit(cache=True, error_model="numpy")
def frame_setpoint_and_grant(out: np.ndarray, seq: int, sysid: int, compid: int,
                             target_system: int, target_component: int, type_mask: int,
                             x: float, y: float, z: float, vx: float, vy: float, vz: float,
                             yaw: float, command: int, ticks: float, end_low: float,
                             end_high: float) -> int:
    """:func:`frame_setpoint`, then the grant's COMMAND_LONG ``command`` (param1..3 =
    ``ticks, end_low, end_high``, the others 0; confirmation 0) with ``seq + 1``, into
    ``out``; the bytes written, -1 if a value does not fit float32."""
    pos = frame_setpoint(out, seq, sysid, compid, target_system, target_component, type_mask,
                         x, y, z, vx, vy, vz, yaw)
    if pos < 0:
        return -1
    payload = np.zeros(36, np.uint8)  # 33 bytes, a whole number of float32 for the view
    floats = payload.view(np.float32)
    params = (ticks, end_low, end_high)
    for k in range(3):
        if not put_float32(floats, k, params[k]):
            return -1
    payload[28], payload[29] = command & 0xFF, command >> 8
    payload[30], payload[31] = target_system, target_component
    return frame_payload(out, pos, payload, 33, _LONG, _EXTRA_LONG, seq + 1, sysid, compid)


#: :func:`frame_grant_datagram`'s ``head`` items: the sequence number, the station's system
#: and component ids, the vehicle's system and component ids.
H_SEQ, H_SYS, H_COMP, H_TARGET_SYS, H_TARGET_COMP = range(5)
HEAD_SIZE = 5


@njit(cache=True, error_model="numpy")
def frame_grant_datagram(out: np.ndarray, head: np.ndarray, setpoint: np.ndarray,
                         type_mask: int, yaw_ned: float, command: int, ticks: float,
                         end: int) -> int:
    """The :func:`frame_setpoint_and_grant` datagram of ``setpoint`` (ENU position and
    velocity, :mod:`sitl.model.control`'s setpoint layout) with ``head`` (``H_*``) and the grant of
    ``ticks`` ending at tick ``end`` (``ticks < 0``: no grant, the setpoint alone,
    :func:`frame_setpoint`) into ``out``; its size, -1 if ``end < 0`` (none wanted), a value
    is not finite or one does not fit (then it is sent the general way,
    :meth:`gcs.mavlink.client.VehicleLink.send_setpoint_and_grant` or
    :meth:`~gcs.mavlink.client.VehicleLink.send_setpoint`, which says why)."""
    sp = setpoint
    ned = (sp[1], sp[0], -sp[2], sp[4], sp[3], -sp[5])  # ENU -> NED (exact)
    if end < 0 or not math.isfinite(ned[0] + ned[1] + ned[2] + ned[3] + ned[4] + ned[5]):
        return -1
    if ticks < 0:
        return frame_setpoint(out, head[H_SEQ], head[H_SYS], head[H_COMP], head[H_TARGET_SYS],
                              head[H_TARGET_COMP], type_mask, *ned, yaw_ned)
    return frame_setpoint_and_grant(out, head[H_SEQ], head[H_SYS], head[H_COMP],
                                    head[H_TARGET_SYS], head[H_TARGET_COMP], type_mask, *ned,
                                    yaw_ned, command, ticks, float(end % END_SPLIT),
                                    float(end // END_SPLIT))

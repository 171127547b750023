"""The station's lockstep datagrams in compiled code (numba): the setpoint and grant it sends,
the answer it reads.

Per vehicle and outer-loop tick a lockstep station sends one datagram, the setpoint and the
grant (SET_POSITION_TARGET_LOCAL_NED and COMMAND_LONG 31010; grant protocol v2,
docs/gcs-link.md), and reads one, the vehicle's answer (LOCAL_POSITION_NED, ATTITUDE and the
grant's COMMAND_ACK):

* :func:`setpoint_ned` turns a setpoint (position and velocity NED, :func:`ned_row`; NaN = not
  given) into the SET_POSITION_TARGET_LOCAL_NED fields and the type_mask (a NaN component sets its
  ignore bit and goes out as 0; acceleration and yaw rate always ignored; a NaN heading keeps
  it). Every setpoint the station sends, compiled or through pymavlink, is converted here.
* :func:`frame_datagram` frames a link's datagram (the setpoint, the grant, or both; frames of
  :func:`common.mavlink.framing.frame_payload`, signed on a signing link) into its
  :data:`gcs.mavlink.exchange.LINK` row.
* :func:`scan_answer` reads a datagram only if every frame in it is a MAVLink 2 frame of
  LOCAL_POSITION_NED, ATTITUDE or COMMAND_ACK (at most one of each) from the vehicle, with a
  valid CRC (:func:`common.mavlink.scan.scan`), unsigned, or on a signing link signed and
  checked (:mod:`common.mavlink.signatures`); anything else (a heartbeat, a STATUSTEXT,
  garbage, a bad frame or signature) is declined whole, for the general reader. Values are those
  pymavlink decodes (float32 fields as their exact float64, short payloads padded, long ones
  truncated).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as m

from common.mavlink.constants import CMD_LOCKSTEP_GRANT, END_SPLIT
from common.mavlink.framing import frame_payload, put_float32
from common.mavlink.scan import FRAME, OK, SIGNED, entry, payload, scan, table
from common.mavlink.signatures import SIGNATURE_SIZE, check_frame, sign_frame, stream_of
from sitl.model.control import SP_VX, SP_VY, SP_VZ, SP_X, SP_Y, SP_Z

LPN, ATTITUDE, ACK = (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_ATTITUDE,
                      m.MAVLINK_MSG_ID_COMMAND_ACK)
#: :func:`scan_answer`'s result bits: which messages the datagram held.
HAS_LPN, HAS_ATTITUDE, HAS_ACK = 1, 2, 4
#: :func:`scan_answer`'s output (one row per link): LOCAL_POSITION_NED's time_boot_ms and x ..
#: vz, ATTITUDE's yaw, the COMMAND_ACK's fields in declaration order.
ANSWER = np.dtype([("time_boot_ms", np.int64), ("x", np.float64), ("y", np.float64),
                   ("z", np.float64), ("vx", np.float64), ("vy", np.float64),
                   ("vz", np.float64), ("yaw", np.float64), ("command", np.int64),
                   ("result", np.int64), ("progress", np.int64), ("result_param2", np.int64),
                   ("target_system", np.int64), ("target_component", np.int64)])
ACK_FIELDS = ANSWER.names.index("command")  #: where the COMMAND_ACK's fields start
#: The most bytes :func:`frame_datagram` writes (two signed frames with full payloads).
OUT_SIZE = 2 * (12 + SIGNATURE_SIZE) + 53 + 33
_SETPOINT, _LONG = m.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, m.MAVLINK_MSG_ID_COMMAND_LONG
#: The ids :func:`scan_answer` reads (:func:`common.mavlink.scan.scan`'s table).
ANSWERED_IDS = table((LPN, ATTITUDE, ACK))
_EXTRA_SETPOINT = m.MAVLink_set_position_target_local_ned_message.crc_extra
_EXTRA_LONG = m.MAVLink_command_long_message.crc_extra
_SIZE_TELEMETRY = m.MAVLink_local_position_ned_message.unpacker.size  # (= ATTITUDE's: 28)
_SIZE_ACK = m.MAVLink_command_ack_message.unpacker.size


@njit(cache=True, error_model="numpy")
def _signed_answer(data: np.ndarray, frames: np.ndarray, n: int, link) -> int:
    """Whether the signed frames ``frames[:n]`` of ``data`` are all of the vehicle's stream
    ``link.rx_stream`` and their CRCs and signatures hold with ``link.key``, with timestamps
    newer than ``link.rx_stamp``, in order: the last timestamp, -1 if not. If they hold their
    ends are moved before their signatures (for :func:`common.mavlink.scan.payload`)."""
    after = link.rx_stamp
    for k in range(n):
        f = frames[k]
        if f.status != SIGNED or stream_of(data, f.start, f.end) != link.rx_stream:
            return -1
        e = entry(ANSWERED_IDS, f.id)
        if e < 0:
            return -1
        after = check_frame(data, f.start, f.end, ANSWERED_IDS[e].extra, link.key, after)
        if after < 0:
            return -1
    for k in range(n):
        frames[k].end -= SIGNATURE_SIZE
        frames[k].status = OK
    return after


@njit(cache=True, error_model="numpy")
def scan_answer(data: np.ndarray, sysid: int, answers: np.ndarray, j: int,
                links: np.ndarray) -> int:
    """Read a datagram of the vehicle ``sysid`` (uint8 array) into ``answers[j]``
    (:data:`ANSWER`); the ``HAS_*`` bits of what it held, -1 if it is declined. ``links[j]``:
    the link's :data:`gcs.mavlink.exchange.LINK` row; if it is ``signed`` every frame must be
    signed, of the vehicle's stream ``rx_stream`` whose last timestamp ``rx_stamp`` they
    follow, and hold (else declined): then ``rx_stamp`` is the last one's and ``rx_frames``
    how many, for the caller to accept (:func:`common.mavlink.signatures.accept_frames`)."""
    frames = np.empty(4, FRAME)
    n = scan(data, ANSWERED_IDS, frames)
    if n < 0:
        return -1
    link = links[j]
    stamp = -1
    if link.signed:
        if link.rx_stream < 0:
            return -1  # a new stream: the general reader's rules (common.mavlink.signing)
        stamp = _signed_answer(data, frames, n, link)
        if stamp < 0:
            return -1
    words = np.zeros(8, np.uint32)  # one payload, zero-padded, read through views
    raw = words.view(np.uint8)
    a = answers[j]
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
            v = words.view(np.float32)
            a.time_boot_ms = words[0]
            a.x, a.y, a.z, a.vx, a.vy, a.vz = v[1], v[2], v[3], v[4], v[5], v[6]
        elif bit == HAS_ATTITUDE:
            a.yaw = words.view(np.float32)[3]
        else:  # command uint16, result, progress, result_param2 int32, target sys, comp
            a.command, a.result, a.progress = words.view(np.uint16)[0], raw[2], raw[3]
            a.result_param2 = words.view(np.int32)[1]
            a.target_system, a.target_component = raw[8], raw[9]
    if stamp >= 0:
        link.rx_stamp, link.rx_frames = stamp, n
    return found


#: SET_POSITION_TARGET type_mask bits (set = ignore).
IGNORE_ACC = 0x1C0
IGNORE_YAW = 0x400
IGNORE_YAW_RATE = 0x800
_SETPOINT_SIZE = m.MAVLink_set_position_target_local_ned_message.unpacker.size
_LONG_SIZE = m.MAVLink_command_long_message.unpacker.size


@njit(cache=True, error_model="numpy")
def setpoint_ned(row: np.ndarray, yaw_ned: float, ned: np.ndarray) -> int:
    """The fields ``x, y, z, vx, vy, vz, yaw`` of the setpoint ``row`` (position and velocity
    NED, NaN = not given; :func:`ned_row`) and heading ``yaw_ned`` (NaN: keep it) into
    ``ned``; its type_mask, -1 if a component is infinite (it cannot go out as float32)."""
    mask = IGNORE_ACC | IGNORE_YAW_RATE
    for k in range(6):
        v = row[k]
        if math.isnan(v):
            mask |= 1 << k
            v = 0.0
        elif math.isinf(v):
            return -1
        ned[k] = v
    if math.isnan(yaw_ned):
        mask |= IGNORE_YAW
        yaw_ned = 0.0
    ned[6] = yaw_ned
    return mask


@njit(cache=True, error_model="numpy")
def ned_rows(setpoints: np.ndarray, offsets: np.ndarray, rows: np.ndarray) -> None:
    """Position and velocity ENU of each row of ``setpoints`` (:mod:`sitl.model.control`'s
    setpoint layout) as the NED rows of :func:`setpoint_ned` in ``rows``, the position in the
    vehicle's own frame: minus ``offsets[j]``, where that frame's origin lies (float64, then
    float32 on the wire: what :mod:`gcs.sim.engine` models)."""
    for j in range(setpoints.shape[0]):
        sp, r, o = setpoints[j], rows[j], offsets[j]
        r[0], r[1], r[2] = sp[SP_Y] - o[1], sp[SP_X] - o[0], -(sp[SP_Z] - o[2])
        r[3], r[4], r[5] = sp[SP_VY], sp[SP_VX], -sp[SP_VZ]


def ned_row(pos_enu, vel_enu, offset=(0.0, 0.0, 0.0)) -> list[float]:
    """A setpoint's position and velocity ENU (``vel_enu`` None: not given) as the NED row of
    :func:`setpoint_ned`: the position minus ``offset`` (the vehicle's own frame, as
    :func:`ned_rows`), the axes permuted and z negated (no offset: as given, an integer 0
    going out as +0.0)."""
    ox, oy, oz = offset
    if ox == oy == oz == 0.0:
        row = [float(pos_enu[1]), float(pos_enu[0]), float(-pos_enu[2])]
    else:
        row = [float(pos_enu[1]) - oy, float(pos_enu[0]) - ox, -(float(pos_enu[2]) - oz)]
    if vel_enu is None:
        return [*row, math.nan, math.nan, math.nan]
    return [*row, float(vel_enu[1]), float(vel_enu[0]), float(-vel_enu[2])]


@njit(cache=True, error_model="numpy")
def _frame_setpoint(out: np.ndarray, pos: int, link, ned: np.ndarray, mask: int,
                    seq: int) -> int:
    """SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED; time_boot_ms, acceleration and yaw
    rate 0) of ``ned`` (:func:`setpoint_ned`) from ``link`` (a LINK row) at ``out[pos:]``; the
    position after it, -1 if a value does not fit float32."""
    payload = np.zeros(56, np.uint8)  # 53 bytes, a whole number of float32 for the view
    floats = payload.view(np.float32)
    for k in range(6):
        if not put_float32(floats, 1 + k, ned[k]):
            return -1
    if not put_float32(floats, 10, ned[6]):
        return -1
    payload[48], payload[49] = mask & 0xFF, (mask >> 8) & 0xFF
    payload[50], payload[51], payload[52] = link.sysid, link.compid, m.MAV_FRAME_LOCAL_NED
    end = frame_payload(out, pos, payload, _SETPOINT_SIZE, _SETPOINT, _EXTRA_SETPOINT, seq,
                        link.own_system, link.own_component)
    return sign_frame(out, pos, end, _EXTRA_SETPOINT, link) if link.signed else end


@njit(cache=True, error_model="numpy")
def _frame_grant(out: np.ndarray, pos: int, link, ticks: float, seq: int) -> int:
    """The grant's COMMAND_LONG (31010, param1 = ``ticks``, param2 + param3 * 2^24 = the end
    tick ``link.end``, confirmation 0) at ``out[pos:]``; the position after it, -1 if
    ``ticks`` does not fit float32."""
    payload = np.zeros(36, np.uint8)  # 33 bytes, a whole number of float32 for the view
    floats = payload.view(np.float32)
    if not put_float32(floats, 0, ticks):
        return -1
    floats[1], floats[2] = link.end % END_SPLIT, link.end // END_SPLIT
    payload[28], payload[29] = CMD_LOCKSTEP_GRANT & 0xFF, CMD_LOCKSTEP_GRANT >> 8
    payload[30], payload[31] = link.sysid, link.compid
    end = frame_payload(out, pos, payload, _LONG_SIZE, _LONG, _EXTRA_LONG, seq,
                        link.own_system, link.own_component)
    return sign_frame(out, pos, end, _EXTRA_LONG, link) if link.signed else end


@njit(cache=True, error_model="numpy")
def frame_datagram(link, row: np.ndarray, yaw_ned: float, ticks: float) -> int:
    """``link``'s datagram (a :data:`gcs.mavlink.exchange.LINK` row, sequence numbers from
    ``link.seq``) into ``link.out``: the setpoint ``row`` (:func:`setpoint_ned`; none if
    ``link.setpoint`` is 0), then the grant of ``ticks`` ending at ``link.end`` (none if
    ``link.grant`` is 0); its size, -1 if a value is infinite or does not fit (the general route
    then packs it with pymavlink, which says why)."""
    pos, seq, out = 0, link.seq, link.out
    if link.setpoint:
        ned = np.empty(7)
        mask = setpoint_ned(row, yaw_ned, ned)
        if mask < 0:
            return -1
        pos = _frame_setpoint(out, 0, link, ned, mask, seq)
        seq += 1
    if pos >= 0 and link.grant:
        pos = _frame_grant(out, pos, link, ticks, seq)
    return pos

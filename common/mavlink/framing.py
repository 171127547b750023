"""The project's one MAVLink 2 framer (numba): CRC, header, trailing-zero truncation.

Every frame the vehicle or the station builds itself goes through :func:`frame_payload`
(MAVLink 2, unsigned): the compiled telemetry producer (:mod:`sitl.mavlink.hotframes`), the
COMMAND_ACK (:func:`frame_ack`), the station's setpoint and grant (:mod:`gcs.mavlink.wire`)
and every pymavlink message whose payload pymavlink's generated code packed
(:func:`fast_pack`, installed on a message by :func:`install_fast_pack`). Signed and MAVLink 1
frames are pymavlink's own packing (signing is pymavlink's job).
"""

from __future__ import annotations

import types

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

_ACK = mavlink.MAVLink_command_ack_message
ACK_ID, ACK_EXTRA, ACK_SIZE = _ACK.id, _ACK.crc_extra, _ACK.unpacker.size
#: A MAVLink 2 frame without signature: magic, 9 header bytes, payload, 2 CRC bytes.
HEADER_SIZE, CRC_SIZE = 10, 2
#: The longest unsigned MAVLink 2 frame [bytes] (255 payload bytes).
MAX_FRAME = HEADER_SIZE + 255 + CRC_SIZE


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


@njit(cache=True, error_model="numpy", inline="always")
def put_float32(floats: np.ndarray, index: int, value: float) -> bool:
    """``floats[index] = value`` (a float32 array); False, and nothing written, if it does not
    fit (beyond float32, where pymavlink's ``struct`` packing raises)."""
    f = np.float32(value)
    if np.isinf(f) and not np.isinf(value):
        return False
    floats[index] = f
    return True


@njit(cache=True, error_model="numpy", inline="always")
def put_int(pay: np.ndarray, off: int, value: int, size: int) -> None:
    """``value`` as a little-endian two's complement integer of ``size`` bytes at
    ``pay[off:]``."""
    for k in range(size):
        pay[off + k] = (value >> (8 * k)) & 0xFF


@njit(cache=True, error_model="numpy")
def frame_payload(out: np.ndarray, pos: int, payload: np.ndarray, size: int, mid: int,
                  extra: int, seq: int, sysid: int, compid: int) -> int:
    """The unsigned MAVLink 2 frame of ``payload[:size]`` (trailing zeros stripped, at least
    one byte kept, as the MAVLink 2 specification asks) at ``out[pos:]``; the position after
    it."""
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
def frame_ack(out: np.ndarray, pos: int, command: int, result: int, param2: int,
              target_system: int, target_component: int, seq: int, sysid: int,
              compid: int) -> int:
    """The COMMAND_ACK frame (progress 0; ``param2``: result_param2, an int32) at
    ``out[pos:]``; the position after it."""
    ack = np.zeros(ACK_SIZE, np.uint8)  # command, result, progress, result_param2, target
    put_int(ack, 0, command, 2)
    ack[2] = result
    put_int(ack, 4, param2, 4)
    ack[8], ack[9] = target_system, target_component
    return frame_payload(out, pos, ack, ACK_SIZE, ACK_ID, ACK_EXTRA, seq, sysid, compid)


_OUT = np.zeros(MAX_FRAME, np.uint8)  # fast_pack's frame (single-threaded callers)
_generic_pack = mavlink.MAVLink_message._pack


def fast_pack(msg, mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    """pymavlink's ``MAVLink_message._pack`` with the frame built by :func:`frame_payload`
    (unsigned MAVLink 2; signed and MAVLink 1 frames take pymavlink's own path).

    pymavlink's generated ``msg.pack(mav)`` computes the payload and hands it to ``_pack``;
    bound to a message as its ``_pack`` (:func:`install_fast_pack`) this frames it. Unlike
    pymavlink it does not rewrite ``msg._header`` (read ``get_msgbuf()``).
    """
    if force_mavlink1 or mav.signing.sign_outgoing:
        return _generic_pack(msg, mav, crc_extra, payload, force_mavlink1)
    end = frame_payload(_OUT, 0, np.frombuffer(payload, np.uint8), len(payload),
                        msg._header.msgId, crc_extra, mav.seq, mav.srcSystem, mav.srcComponent)
    frame = _OUT[:end].tobytes()
    msg._msgbuf = frame
    return frame


def install_fast_pack(msg):
    """Make ``msg.pack()`` use :func:`fast_pack` (once per message object); returns ``msg``."""
    if "_pack" not in msg.__dict__:
        msg._pack = types.MethodType(fast_pack, msg)
    return msg

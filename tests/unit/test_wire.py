"""gcs.mavlink.wire: the station's compiled lockstep datagrams against pymavlink.

frame_datagram (setpoint and grant) against pymavlink's packing; scan_answer against what
pymavlink's robust parser decodes of well-formed, mixed, foreign and corrupt datagrams.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m

from common.mavlink.constants import CMD_LOCKSTEP_GRANT
from gcs.mavlink.exchange import buffers
from gcs.mavlink.wire import (
    ANSWER,
    HAS_ACK,
    HAS_ATTITUDE,
    HAS_LPN,
    frame_datagram,
    scan_answer,
)

FLOAT32_MAX = float(np.finfo(np.float32).max)
floats32 = st.floats(width=32)  # every float32 value, NaN and infinities included
anything = st.one_of(floats32, st.floats(allow_nan=True, allow_infinity=True))
byte = st.integers(0, 255)
SYSID = 7


def _pymavlink_pair(seq, sysid, compid, tsys, tcomp, ned, yaw, ticks, low, high):
    """pymavlink's frames of the setpoint (NaN components ignored, sent as 0) and the grant."""
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    mask = 0x1C0 | 0x800 | sum(1 << k for k, v in enumerate(ned) if math.isnan(v))
    mask |= 0x400 if math.isnan(yaw) else 0
    values = [0.0 if math.isnan(v) else v for v in ned]
    first = m.MAVLink_set_position_target_local_ned_message(
        0, tsys, tcomp, m.MAV_FRAME_LOCAL_NED, mask, *values, 0.0, 0.0, 0.0,
        0.0 if math.isnan(yaw) else yaw, 0.0).pack(mav)
    mav.seq = (seq + 1) % 256
    second = m.MAVLink_command_long_message(
        tsys, tcomp, CMD_LOCKSTEP_GRANT, 0, ticks, low, high, 0, 0, 0, 0).pack(mav)
    return first + second


def _framed(seq, sysid, compid, tsys, tcomp, ned, yaw, ticks, low, high) -> bytes | None:
    links = buffers(1)[0]
    link = links[0]
    link["seq"], link["own_system"], link["own_component"] = seq, sysid, compid
    link["sysid"], link["compid"], link["end"] = tsys, tcomp, int(low) + int(high) * 2**24
    link["setpoint"] = link["grant"] = 1
    n = frame_datagram(link, np.array(ned, float), yaw, ticks)
    return None if n < 0 else link["out"][:n].tobytes()


@settings(max_examples=400, deadline=None)
@given(byte, byte, byte, byte, byte, st.lists(anything, min_size=6, max_size=6), anything,
       floats32, st.integers(0, (1 << 24) - 1).map(float), st.integers(0, 255).map(float))
def test_setpoint_and_grant_are_pymavlinks_bytes(seq, sysid, compid, tsys, tcomp, ned, yaw,
                                                 ticks, low, high):
    args = (seq, sysid, compid, tsys, tcomp, ned, yaw, ticks, low, high)
    if any(math.isinf(v) for v in ned):  # an infinite position or velocity is refused
        assert _framed(*args) is None
        return
    try:
        expected = _pymavlink_pair(*args)
    except (struct.error, OverflowError):  # a value beyond float32: pymavlink refuses it
        assert _framed(*args) is None
        return
    assert _framed(*args) == expected


def test_values_beyond_float32_are_declined():
    ned = [1.0, 2.0, 3.0, 0.0, 0.0, 0.0]
    assert _framed(0, 1, 1, 1, 1, ned, 0.0, 10.0, 0.0, 0.0) is not None
    for k in range(6):
        big = list(ned)
        big[k] = FLOAT32_MAX * 2.0
        assert _framed(0, 1, 1, 1, 1, big, 0.0, 10.0, 0.0, 0.0) is None
    assert _framed(0, 1, 1, 1, 1, ned, -1e300, 10.0, 0.0, 0.0) is None


# --- scan_answer -----------------------------------------------------------------------------

def _telemetry(src: int, kind: str, values: list[float], t_ms: int, acks: tuple) -> bytes:
    mav = m.MAVLink(None, srcSystem=src, srcComponent=1)
    if kind == "lpn":
        return m.MAVLink_local_position_ned_message(t_ms, *values).pack(mav)
    if kind == "att":
        return m.MAVLink_attitude_message(t_ms, *values).pack(mav)
    if kind == "ack":
        return m.MAVLink_command_ack_message(*acks).pack(mav)
    return m.MAVLink_heartbeat_message(2, 12, 129, 0x60000, 4, 3).pack(mav)


def _general(data: bytes) -> tuple[list, int]:
    """pymavlink's robust parser: (mid, src, comp, field values) of each frame, bad frames."""
    parser = m.MAVLink(None)
    parser.robust_parsing = True
    msgs = parser.parse_buffer(data) or []
    frames = [(msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent(),
               tuple(getattr(msg, f) for f in msg.fieldnames))
              for msg in msgs if msg.get_type() != "BAD_DATA"]
    return frames, len(msgs) - len(frames)


def _scan(data: bytes):
    answer = np.zeros(1, ANSWER)
    found = scan_answer(np.frombuffer(data, np.uint8), SYSID, answer, 0, buffers(1)[0])
    a = answer[0].tolist()
    return found, np.array([a[0], *a[8:]], np.int64), np.array(a[1:8])


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _check_against_pymavlink(data: bytes) -> int:
    """scan_answer's reading of ``data`` is pymavlink's (or it declines); its result."""
    found, ints, floats = _scan(data)
    if found < 0:
        return found
    frames, bad = _general(data)
    assert bad == 0
    assert all(src == SYSID for _, src, _, _ in frames)
    by_id = {mid: body for mid, _, _, body in frames}
    assert len(by_id) == len(frames) == bin(found).count("1")
    lpn = by_id.get(m.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert (lpn is not None) == bool(found & HAS_LPN)
    if lpn is not None:
        assert ints[0] == lpn[0]
        assert all(_same(a, b) for a, b in zip(floats[:6].tolist(), lpn[1:], strict=True))
    att = by_id.get(m.MAVLINK_MSG_ID_ATTITUDE)
    assert (att is not None) == bool(found & HAS_ATTITUDE)
    if att is not None:
        assert _same(floats[6], att[3])
    ack = by_id.get(m.MAVLINK_MSG_ID_COMMAND_ACK)
    assert (ack is not None) == bool(found & HAS_ACK)
    if ack is not None:
        assert tuple(ints[1:].tolist()) == ack
    return found


acks = st.tuples(st.integers(0, 0xFFFF), byte, byte, st.integers(-(2**31), 2**31 - 1), byte,
                 byte)
frames = st.tuples(st.sampled_from(["lpn", "att", "ack", "heartbeat"]),
                   st.lists(floats32, min_size=6, max_size=6), st.integers(0, 2**32 - 1), acks,
                   st.sampled_from([SYSID, SYSID, SYSID, 3]))


@settings(max_examples=400, deadline=None)
@given(st.lists(frames, min_size=0, max_size=4), st.integers(0, 400), byte)
def test_scan_reads_what_pymavlink_reads(parts, flip_at, flip):
    data = b"".join(_telemetry(src, kind, values, t_ms, ack)
                    for kind, values, t_ms, ack, src in parts)
    clean = _check_against_pymavlink(data)
    kinds = [kind for kind, *_, src in parts if src == SYSID]
    if all(src == SYSID for *_, src in parts) and "heartbeat" not in kinds and len(
            set(kinds)) == len(kinds):
        assert clean >= 0  # the lockstep answer itself is never declined
    if data:
        corrupt = bytearray(data)
        corrupt[flip_at % len(data)] ^= flip or 1
        _check_against_pymavlink(bytes(corrupt))
        _check_against_pymavlink(data[: flip_at % len(data)])  # truncated


def test_the_answer_of_a_tick_is_read_and_others_are_declined():
    lpn = _telemetry(SYSID, "lpn", [1.5, -2.25, 3.0, 0.1, 0.0, -0.5], 1234, ())
    att = _telemetry(SYSID, "att", [0.1, 0.2, 1.3, 0.0, 0.0, 0.0], 1234, ())
    ack = _telemetry(SYSID, "ack", [], 0, (CMD_LOCKSTEP_GRANT, 0, 0, 4567, 245, 190))
    assert _check_against_pymavlink(lpn + att + ack) == HAS_LPN | HAS_ATTITUDE | HAS_ACK
    assert _check_against_pymavlink(ack) == HAS_ACK
    for declined in (lpn + lpn, lpn + _telemetry(SYSID, "heartbeat", [], 0, ()),
                     _telemetry(3, "lpn", [0.0] * 6, 0, ()), b"\x00" + lpn, lpn[:-1]):
        assert _scan(declined)[0] == -1


@pytest.mark.parametrize("length", [0, 1, 27, 28, 40])
def test_short_and_long_payloads_read_like_pymavlink(length):
    """A payload cut at its trailing zeros is padded; a longer one (a newer dialect) is read
    to the known length, with a valid CRC either way."""
    mav = m.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    msg = m.MAVLink_local_position_ned_message(5, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0)
    payload = struct.pack("<Iffffff", 5, 1.0, 2.0, *[0.0] * 4)
    body = (payload + bytes(64))[:length]
    header = struct.pack("<BBBBBBBHB", 0xFD, length, 0, 0, mav.seq, SYSID, 1,
                         m.MAVLINK_MSG_ID_LOCAL_POSITION_NED & 0xFFFF, 0)
    crc = m.x25crc(header[1:] + body)
    crc.accumulate(bytes([msg.crc_extra]))
    frame = header + body + struct.pack("<H", crc.crc)
    assert _check_against_pymavlink(frame) == HAS_LPN

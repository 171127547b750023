"""common.mavlink.reader.FrameReader: the frames pymavlink's robust parser finds, garbage never
fatal."""

from __future__ import annotations

import itertools

import pytest
from fastcrc.crc16 import mcrf4xx
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.reader import FrameReader

LPN, ATT = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE
HB, ACK, TEXT = (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
                 mavlink.MAVLINK_MSG_ID_STATUSTEXT)
FIELDS, MESSAGES = (LPN, ATT), (HB, ACK, TEXT)
KEY = bytes(range(32))


def reader() -> FrameReader:
    return FrameReader(messages=MESSAGES, fields=FIELDS)


def packer(src: int = 1, comp: int = 1, signed: bool = False) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=src, srcComponent=comp)
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing = KEY, True
        mav.signing.link_id, mav.signing.timestamp = 1, 1000
    return mav


def lpn(*values: float, t: int = 1234):
    return mavlink.MAVLink_local_position_ned_message(t, *values)


def key(frame) -> tuple:
    """Comparable form of a frame: field tuples by repr (NaN == NaN), messages by bytes."""
    mid, src, comp, body = frame
    if isinstance(body, tuple):
        return (mid, src, comp, repr(body))
    return (mid, src, comp, bytes(body.get_msgbuf()))


def pymavlink_frames(data: bytes) -> list:
    """What pymavlink's robust parser decodes of the wanted ids, as FrameReader frames."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    conv = reader()
    frames = [conv.from_message(m) for m in parser.parse_buffer(data) or []]
    return [key(f) for f in frames if f is not None and f[3] is not None]


def decoded(data: bytes) -> list:
    return [key(f) for f in reader().read(data) if f[3] is not None]


f32 = st.floats(width=32)
u8 = st.integers(0, 255)
messages = st.one_of(
    st.builds(lambda t, v: mavlink.MAVLink_local_position_ned_message(t, *v),
              st.integers(0, 2**32 - 1), st.lists(f32, min_size=6, max_size=6)),
    st.builds(lambda t, v: mavlink.MAVLink_attitude_message(t, *v),
              st.integers(0, 2**32 - 1), st.lists(f32, min_size=6, max_size=6)),
    st.builds(mavlink.MAVLink_heartbeat_message, u8, u8, u8, st.integers(0, 2**32 - 1), u8,
              u8),
    st.builds(mavlink.MAVLink_command_ack_message, st.integers(0, 65535), u8, u8,
              st.integers(-(2**31), 2**31 - 1), u8, u8),
    st.builds(mavlink.MAVLink_statustext_message, u8,
              st.binary(max_size=50).map(lambda b: b.replace(b"\0", b"x")), st.integers(0, 9),
              u8),
    st.builds(lambda t, q: mavlink.MAVLink_attitude_quaternion_message(t, *q),  # not wanted
              st.integers(0, 2**32 - 1), st.lists(f32, min_size=7, max_size=7)),
    st.builds(lambda v: mavlink.MAVLink_altitude_message(0, *v),  # not wanted
              st.lists(f32, min_size=6, max_size=6)),
)


@st.composite
def chunk(draw) -> bytes:
    """A valid frame (plain, signed or MAVLink 1), or garbage, or a mangled frame."""
    kind = draw(st.sampled_from(["v2", "v2", "v2", "signed", "v1", "junk", "cut", "flip"]))
    if kind == "junk":
        return draw(st.binary(min_size=1, max_size=40))
    msg = draw(messages)
    mav = packer(draw(u8), draw(u8), signed=kind == "signed")
    mav.seq = draw(u8)
    v1 = kind == "v1" and msg.id < 256
    frame = bytes(msg.pack(mav, force_mavlink1=v1))
    if kind == "cut":
        return frame[: draw(st.integers(1, len(frame) - 1))]
    if kind == "flip":
        i = draw(st.integers(0, len(frame) - 1))
        return frame[:i] + bytes([frame[i] ^ draw(st.integers(1, 255))]) + frame[i + 1:]
    return frame


@settings(max_examples=400, deadline=None)
@given(st.lists(chunk(), max_size=12))
def test_same_frames_as_pymavlinks_robust_parser(chunks):
    data = b"".join(chunks)
    assert decoded(data) == pymavlink_frames(data)


@settings(max_examples=300, deadline=None)
@given(st.lists(chunk(), max_size=12), st.lists(st.integers(0, 4000), max_size=8))
def test_a_byte_stream_cut_anywhere_gives_the_frames_of_its_bytes(chunks, cuts):
    """feed: the frames of a stream are those of all its bytes read as one, wherever the reads
    cut it (a frame split between two reads included)."""
    data = b"".join(chunks)
    points = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    r = reader()
    fed = [key(f) for a, b in itertools.pairwise(points) for f in r.feed(data[a:b])
           if f[3] is not None]
    assert fed == decoded(data)


def test_a_frame_split_over_reads_waits_for_its_rest():
    frames = bytes(lpn(1, 2, 3, 4, 5, 6).pack(packer(7))) * 2
    r = reader()
    assert r.feed(frames[:30]) == []  # (the first frame is 48 bytes)
    assert [f[:3] for f in r.feed(frames[30:70])] == [(LPN, 7, 1)]
    assert [f[:3] for f in r.feed(frames[70:])] == [(LPN, 7, 1)]
    r.feed(frames[:30])
    r.forget()  # a new stream: the first one's rest is not a frame's
    assert r.feed(frames[30:48]) == [] and r.bad == 1


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=3000),
                 st.lists(st.sampled_from([0xFD, 0xFE, 0x00, 0x01, 0x0D, 0xFF]), max_size=500)
                 .map(bytes)))
def test_garbage_never_raises(data):
    r = reader()
    frames = r.read(data)
    assert all(len(f) == 4 for f in frames)
    assert decoded(data) == pymavlink_frames(data)


def test_plain_frames_decode_bit_identically_and_the_rest_is_stepped():
    mav = packer(7, 3)
    values = (1.5, -0.0, 3.4028234663852886e38, 1e-45, -2.5, 0.1)
    frames = [
        lpn(*values).pack(mav),
        mavlink.MAVLink_attitude_quaternion_message(5, 1, 0, 0, 0, 0, 0, 0).pack(mav),
        mavlink.MAVLink_command_ack_message(31010, 0, 0, 42, 245, 190).pack(mav),
    ]
    out = reader().read(b"".join(frames))
    assert [f[:3] for f in out] == [(LPN, 7, 3), (31, 7, 3), (ACK, 7, 3)]
    ref = mavlink.MAVLink(None).decode(bytearray(frames[0]))
    assert out[0][3] == (ref.time_boot_ms, ref.x, ref.y, ref.z, ref.vx, ref.vy, ref.vz)
    assert repr(out[0][3][2]) == "-0.0" and out[0][3][4] == 1.401298464324817e-45
    assert out[1][3] is None  # not wanted: stepped over, not decoded
    assert out[2][3].result_param2 == 42 and out[2][3].get_type() == "COMMAND_ACK"


def test_trailing_zero_truncated_payload_is_padded():
    frame = lpn(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, t=9).pack(packer())
    assert frame[1] == 1  # MAVLink 2 keeps one payload byte
    assert reader().read(frame)[0][3] == (9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_longer_payload_than_known_is_truncated_like_pymavlink():
    """A newer dialect may extend a message: the known fields are read, the rest ignored."""
    cls = mavlink.MAVLink_local_position_ned_message
    payload = cls.unpacker.pack(77, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0) + b"\x07\x08"
    head = bytes([0xFD, len(payload), 0, 0, 0, 1, 1, LPN, 0, 0])
    crc = mcrf4xx(bytes([cls.crc_extra]), mcrf4xx(head[1:] + payload))
    frame = head + payload + crc.to_bytes(2, "little")
    assert reader().read(frame)[0][3] == (77, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert decoded(frame) == pymavlink_frames(frame)


def test_bad_crc_wrong_magic_and_truncation_are_dropped():
    mav = packer()
    good = lpn(1.0, 2.0, 3.0, 4.0, 5.0, 6.0).pack(mav)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    r = reader()
    assert r.read(bad_crc) == [] and r.bad == 1
    r = reader()
    out = r.read(b"\x00\x13garbage" + good + b"\xfd\x1c")  # junk, a frame, a cut header
    assert [f[0] for f in out] == [LPN] and r.bad == 2
    r = reader()
    assert r.read(good[:-3]) == [] and r.bad == 1  # truncated: nothing, no error
    assert reader().read(b"\xfe") == [] and reader().read(good + b"\xfe\x30") == reader().read(good)
    assert reader().read(b"") == []
    weird_flags = bytearray(good)
    weird_flags[2] = 0x02  # an incompatibility flag we do not know: dropped, like pymavlink
    assert reader().read(bytes(weird_flags) + good) == reader().read(good)


def test_signed_and_mavlink1_frames_go_through_pymavlink():
    signed = lpn(1.0, 2.0, 3.0, 4.0, 5.0, 6.0).pack(packer(signed=True))
    v1 = lpn(1.0, 2.0, 3.0, 4.0, 5.0, 6.0).pack(packer(), force_mavlink1=True)
    assert signed[2] & 1 and v1[0] == 0xFE
    for frame in (signed, v1):
        assert reader().read(frame)[0][3] == (1234, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def test_a_signing_key_applies_pymavlinks_rules():
    """With a key, unsigned frames are rejected (unless the callback allows them), signed
    frames with the right key accepted; frames of other ids are stepped over regardless."""
    unsigned = lpn(1.0, 2.0, 3.0, 4.0, 5.0, 6.0).pack(packer())
    signed = lpn(1.0, 2.0, 3.0, 4.0, 5.0, 6.0).pack(packer(signed=True))
    r = reader()
    r.parser.signing.secret_key = KEY
    assert r.read(unsigned) == [] and r.bad == 1
    assert r.read(signed)[0][3] == (1234, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    r.parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
    assert len(r.read(unsigned)) == 1


def test_only_scalar_messages_can_be_read_as_fields():
    with pytest.raises(ValueError, match="scalar"):
        FrameReader(fields=[TEXT])

"""The compiled MAVLink 2 signatures (:mod:`common.mavlink.signatures`) against hashlib and
pymavlink: SHA-256 of random inputs, frames pymavlink signs checked, frames the kernel signs
accepted by pymavlink, and what a check refuses."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from common.mavlink.framing import frame_ack
from common.mavlink.signatures import check_frame, sha256, sign_frame
from common.mavlink.signing import LinkSigning

KEY = bytes(range(1, 33))
ACK = m.MAVLink_command_ack_message
FIRST_STAMP = 123_456_789


def _signer(stamp: int = FIRST_STAMP) -> m.MAVLink:
    mav = m.MAVLink(None, srcSystem=245, srcComponent=190)
    mav.signing.secret_key, mav.signing.sign_outgoing = KEY, True
    mav.signing.timestamp, mav.signing.link_id = stamp, 3
    return mav


def _reader() -> m.MAVLink:
    mav = m.MAVLink(None)
    mav.signing.secret_key = KEY
    return mav


def test_sha256_is_hashlib_on_random_inputs():
    rng = np.random.default_rng(7)
    out = np.empty(32, np.uint8)
    for n in [*range(130), 1000, 4096]:
        data = rng.integers(0, 256, n, dtype=np.uint8)
        sha256(data, out)
        assert out.tobytes() == hashlib.sha256(data.tobytes()).digest(), n


def test_a_frame_pymavlink_signs_checks_and_a_changed_one_does_not():
    frame = np.frombuffer(ACK(31010, 0, 0, 77, 245, 190).pack(_signer()), np.uint8).copy()
    key = np.frombuffer(KEY, np.uint8)
    n = frame.shape[0]
    assert check_frame(frame, 0, n, ACK.crc_extra, key, FIRST_STAMP - 1) == FIRST_STAMP
    assert check_frame(frame, 0, n, ACK.crc_extra, key, FIRST_STAMP) == -1  # not newer
    assert check_frame(frame, 0, n, ACK.crc_extra, np.zeros(32, np.uint8), 0) == -1
    for at in (4, n - 14, n - 9, n - 1):  # header, CRC, timestamp, signature
        bad = frame.copy()
        bad[at] ^= 1
        assert check_frame(bad, 0, n, ACK.crc_extra, key, 0) == -1, at
    unsigned = np.frombuffer(ACK(31010, 0, 0, 77, 245, 190).pack(m.MAVLink(None)), np.uint8)
    assert check_frame(unsigned, 0, unsigned.shape[0], ACK.crc_extra, key, 0) == -1


@pytest.mark.parametrize("param2", [0, 1, 123456, -5])
def test_a_frame_the_kernel_signs_is_pymavlinks_and_accepted(param2):
    signing = LinkSigning()
    signing.secret_key, signing.link_id, signing.timestamp = KEY, 3, FIRST_STAMP
    buf = np.zeros(64, np.uint8)
    end = frame_ack(buf, 0, 31010, 0, param2, 245, 190, 0, 245, 190)
    end = sign_frame(buf, 0, end, ACK.crc_extra, signing.record[0])
    assert signing.timestamp == FIRST_STAMP + 1
    assert buf[:end].tobytes() == ACK(31010, 0, 0, param2, 245, 190).pack(_signer())
    reader = _reader()
    msg = reader.decode(bytearray(buf[:end].tobytes()))
    assert msg.result_param2 == param2 and reader.signing.goodsig_count == 1


def test_the_signature_takes_about_a_microsecond_or_two():
    """(Reported, not asserted: the machine may be loaded.)"""
    import time

    from common.mavlink.signatures import signature

    key, data, out = np.frombuffer(KEY, np.uint8), np.zeros(100, np.uint8), np.empty(6, np.uint8)
    signature(key, data, 0, 100, out)
    t = time.perf_counter()
    for _ in range(10_000):
        signature(key, data, 0, 100, out)
    print(f"signature of 100 bytes: {(time.perf_counter() - t) * 100:.2f} us")


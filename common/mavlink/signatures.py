"""MAVLink 2 signatures in compiled code (numba): SHA-256, a frame signed, a frame checked.

A signed MAVLink 2 frame has incompatibility flag 0x01 and 13 bytes after its CRC: the link
id, a 48-bit little-endian timestamp (10 us units since 2015-01-01) and the signature, the
first 6 bytes of SHA-256(key + frame up to and including the timestamp) (:func:`sha256`,
:func:`signature`). :func:`sign_frame` turns an unsigned frame into a signed one in place;
:func:`check_frame` says whether a received frame's CRC and signature hold and its timestamp
is newer than its stream's; :func:`accept_frames` moves the stream and the counters on for
frames it accepted. The state is pymavlink's, in arrays the Python path
(:mod:`common.mavlink.signing`) reads and writes too: a link's :data:`SIGN` record (key, link
id, next timestamp, pymavlink's counters) and the stream table (:data:`STREAM` rows: the last
timestamp per (link id, system, component) stream). The compiled paths only check frames of
streams already in the table and accept only what holds; everything else (a new stream, an
unsigned frame, a bad signature, an old timestamp) they leave to the Python path, which
refuses and counts it (:func:`common.mavlink.signing.signing_counts`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from common.mavlink.framing import CRC_SIZE, crc16

#: A link's signing state: signing on, the key, the link id, the timestamp of the next frame
#: sent, then pymavlink's counters (``MAVLinkSigning``) and frames refused as replayed.
SIGN = np.dtype([("on", np.int64), ("key", np.uint8, 32), ("link_id", np.int64),
                 ("timestamp", np.int64), ("sig_count", np.int64), ("goodsig_count", np.int64),
                 ("badsig_count", np.int64), ("unsigned_count", np.int64),
                 ("reject_count", np.int64), ("replayed", np.int64)])
#: One stream of the stream table: ``link id << 16 | system << 8 | component`` (-1: a free
#: row) and the timestamp of its last accepted frame.
STREAM = np.dtype([("stream", np.int64), ("stamp", np.int64)])
SIGNATURE_SIZE = 13  #: bytes after the CRC of a signed frame: link id, timestamp, signature
_MASK = 0xFFFFFFFF
_K = np.array([
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
    0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
    0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
    0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
    0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
    0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
    0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
    0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
    0xc67178f2], np.int64)
_H0 = np.array([0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c,
                0x1f83d9ab, 0x5be0cd19], np.int64)


@njit(cache=True, error_model="numpy", inline="always")
def _rotr(x: int, n: int) -> int:
    return ((x >> n) | (x << (32 - n))) & _MASK


@njit(cache=True, error_model="numpy")
def _compress(h: np.ndarray, block: np.ndarray, w: np.ndarray) -> None:
    """One 64-byte ``block`` into the state ``h`` (eight 32-bit words in int64; ``w``: 64
    words of scratch)."""
    for t in range(16):
        i = 4 * t
        w[t] = (np.int64(block[i]) << 24) | (np.int64(block[i + 1]) << 16) \
            | (np.int64(block[i + 2]) << 8) | np.int64(block[i + 3])
    for t in range(16, 64):
        x, y = w[t - 15], w[t - 2]
        s0 = _rotr(x, 7) ^ _rotr(x, 18) ^ (x >> 3)
        s1 = _rotr(y, 17) ^ _rotr(y, 19) ^ (y >> 10)
        w[t] = (w[t - 16] + s0 + w[t - 7] + s1) & _MASK
    a, b, c, d, e, f, g, k = h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7]
    for t in range(64):
        s1 = _rotr(e, 6) ^ _rotr(e, 11) ^ _rotr(e, 25)
        ch = (e & f) ^ ((~e & _MASK) & g)
        t1 = (k + s1 + ch + _K[t] + w[t]) & _MASK
        s0 = _rotr(a, 2) ^ _rotr(a, 13) ^ _rotr(a, 22)
        t2 = (s0 + ((a & b) ^ (a & c) ^ (b & c))) & _MASK
        k, g, f, e = g, f, e, (d + t1) & _MASK
        d, c, b, a = c, b, a, (t1 + t2) & _MASK
    h[0] = (h[0] + a) & _MASK
    h[1] = (h[1] + b) & _MASK
    h[2] = (h[2] + c) & _MASK
    h[3] = (h[3] + d) & _MASK
    h[4] = (h[4] + e) & _MASK
    h[5] = (h[5] + f) & _MASK
    h[6] = (h[6] + g) & _MASK
    h[7] = (h[7] + k) & _MASK


@njit(cache=True, error_model="numpy")
def sha256(data: np.ndarray, out: np.ndarray) -> None:
    """SHA-256 (FIPS 180-4) of the bytes ``data`` into ``out`` (32 bytes)."""
    n = data.shape[0]
    blocks = (n + 9 + 63) // 64
    buf = np.zeros(64 * blocks, np.uint8)
    buf[:n] = data
    buf[n] = 0x80
    bits = n * 8
    for k in range(8):
        buf[64 * blocks - 1 - k] = (bits >> (8 * k)) & 0xFF
    h = _H0.copy()
    w = np.empty(64, np.int64)
    for b in range(blocks):
        _compress(h, buf[64 * b:64 * b + 64], w)
    for i in range(8):
        for k in range(4):
            out[4 * i + k] = (h[i] >> (24 - 8 * k)) & 0xFF


@njit(cache=True, error_model="numpy")
def signature(key: np.ndarray, data: np.ndarray, start: int, stop: int,
              out: np.ndarray) -> None:
    """The MAVLink 2 signature of ``data[start:stop]`` (a frame up to and including its
    timestamp) with the 32-byte ``key``: the first 6 bytes of SHA-256(key + bytes), into
    ``out``."""
    n = stop - start
    msg = np.empty(32 + n, np.uint8)
    msg[:32] = key
    msg[32:] = data[start:stop]
    digest = np.empty(32, np.uint8)
    sha256(msg, digest)
    out[:6] = digest[:6]


@njit(cache=True, error_model="numpy")
def sign_frame(buf: np.ndarray, start: int, end: int, extra: int, s) -> int:
    """Sign the unsigned MAVLink 2 frame ``buf[start:end]`` in place with the link's
    :data:`SIGN` record ``s`` (its incompatibility flag set, its CRC with CRC extra ``extra``
    computed again, the link id, timestamp and signature appended; the timestamp moves on);
    the position after it."""
    buf[start + 2] |= 1
    crc = crc16(buf, start + 1, end - CRC_SIZE, extra)
    buf[end - 2], buf[end - 1] = crc & 0xFF, crc >> 8
    ts = s.timestamp
    buf[end] = s.link_id
    for k in range(6):
        buf[end + 1 + k] = (ts >> (8 * k)) & 0xFF
    signature(s.key, buf, start, end + 7, buf[end + 7:end + 13])
    s.timestamp = ts + 1
    return end + SIGNATURE_SIZE


@njit(cache=True, error_model="numpy")
def stream_of(data: np.ndarray, start: int, end: int) -> int:
    """The stream (:data:`STREAM`'s key) of the signed frame ``data[start:end]``."""
    return (np.int64(data[end - SIGNATURE_SIZE]) << 16) | (np.int64(data[start + 5]) << 8) \
        | np.int64(data[start + 6])


@njit(cache=True, error_model="numpy")
def stream_row(streams: np.ndarray, stream: int) -> int:
    """The row of ``stream`` in the stream table ``streams``, -1 if it has none."""
    for i in range(streams.shape[0]):
        if streams[i].stream == stream:
            return i
    return -1


@njit(cache=True, error_model="numpy")
def check_frame(data: np.ndarray, start: int, end: int, extra: int, key: np.ndarray,
                after: int) -> int:
    """The timestamp of the signed MAVLink 2 frame ``data[start:end]`` (message CRC extra
    ``extra``) if its CRC and its signature with ``key`` hold and the timestamp is newer than
    ``after``; -1 otherwise (nothing changes)."""
    if data[start + 2] != 1 or end - start < 12 + SIGNATURE_SIZE:
        return -1
    c = end - SIGNATURE_SIZE - CRC_SIZE
    if crc16(data, start + 1, c, extra) != (data[c] | np.int64(data[c + 1]) << 8):
        return -1
    ts = 0
    for k in range(6):
        ts |= np.int64(data[end - 12 + k]) << (8 * k)
    if ts <= after:
        return -1
    sig = np.empty(6, np.uint8)
    signature(key, data, start, end - 6, sig)
    for k in range(6):
        if sig[k] != data[end - 6 + k]:
            return -1
    return ts


@njit(cache=True, error_model="numpy")
def accept_frames(signs: np.ndarray, link: int, streams: np.ndarray, row: int, stamp: int,
                  n: int) -> None:
    """``n`` frames of the stream in row ``row`` of ``streams`` accepted on the link whose
    :data:`SIGN` record is ``signs[link]``, the last with timestamp ``stamp``: what
    pymavlink's check of each does (the stream's timestamp, the link's signature counters,
    its next timestamp at least ``stamp``)."""
    s = signs[link]
    streams[row].stamp = stamp
    s.sig_count += n
    s.goodsig_count += n
    if stamp > s.timestamp:
        s.timestamp = stamp

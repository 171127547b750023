"""The project's one MAVLink frame reader (numba): a datagram split into frames.

:func:`scan` walks one datagram exactly as pymavlink's robust parser delimits frames: MAVLink 2
(0xFD) and MAVLink 1 (0xFE) magic bytes; bytes up to the next magic byte are garbage, skipped;
a MAVLink 2 frame with an unknown incompatibility flag is dropped whole; a truncated frame ends
the datagram (a UDP datagram carries whole frames: a parser that waited for the rest would only
desynchronise; a byte stream's reader keeps it for the bytes that follow,
:meth:`common.mavlink.reader.FrameReader.feed`). The ids of a table (:func:`table`: id, CRC
extra, payload size) are CRC-checked (CRC-16/MCRF4XX with the message's CRC extra) when they
come as unsigned MAVLink 2; every other frame is only delimited, for pymavlink's ``decode`` to
check (CRC, signature). Each frame, and each run of garbage, gets a row of ``frames``
(:data:`FRAME`): where it starts and ends, its id, source system and component, and its
:data:`status <OK>`; rows with a status from :data:`BAD` on are bad frames, for the caller to
count.

Who reads with it: the vehicle's standard lockstep datagram (:mod:`sitl.mavlink.fastpath`), the
station's lockstep answer (:mod:`gcs.mavlink.wire`) and the general path of both
(:class:`common.mavlink.reader.FrameReader`, which decodes the frames it found).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.framing import CRC_SIZE, HEADER_SIZE, crc16

#: One row of :func:`scan`'s ``frames``: the frame's first byte and the byte after it in the
#: datagram, message id, source system and component, status.
FRAME = np.dtype([("start", np.int64), ("end", np.int64), ("id", np.int64),
                  ("src", np.int64), ("comp", np.int64), ("status", np.int64)])
#: One row of a :func:`table`: message id, CRC extra, payload size (the dialect's, extensions
#: included).
ENTRY = np.dtype([("id", np.int64), ("extra", np.int64), ("size", np.int64)])
#: Statuses: an unsigned MAVLink 2 frame of a table id with a good CRC; an unsigned MAVLink 2
#: frame of another id, a signed MAVLink 2 frame, a MAVLink 1 frame (delimited, not checked);
#: then the bad ones: a table id with a bad CRC, an unknown incompatibility flag (the frame
#: dropped), a truncated frame (the rest of the datagram), garbage (bytes up to a magic byte).
OK, UNCHECKED, SIGNED, V1, BAD_CRC, BAD_FLAGS, TRUNCATED, GARBAGE = range(8)
BAD = BAD_CRC  #: statuses from here on are bad frames
_V2, _V1 = 0xFD, 0xFE
_MIN_V1 = 8  # the shortest frame (MAVLink 1, empty payload)


def table(ids: Iterable[int]) -> np.ndarray:
    """The :data:`ENTRY` rows of message ids ``ids`` (of pymavlink's dialect)."""
    rows = [(mid, mavlink.mavlink_map[mid].crc_extra, mavlink.mavlink_map[mid].unpacker.size)
            for mid in ids]
    return np.array(rows, ENTRY)


def frames_for(size: int) -> np.ndarray:
    """A ``frames`` array with room for every row of a datagram of ``size`` bytes."""
    return np.zeros(size // _MIN_V1 + 2, FRAME)


@njit(cache=True, error_model="numpy", inline="always")
def entry(tab: np.ndarray, mid: int) -> int:
    """The row of ``mid`` in ``tab``, -1 if none."""
    for k in range(tab.shape[0]):
        if tab[k].id == mid:
            return k
    return -1


@njit(cache=True, error_model="numpy")
def scan(data: np.ndarray, tab: np.ndarray, frames: np.ndarray) -> int:
    """The rows (:data:`FRAME`) of the datagram ``data`` (uint8) into ``frames``, in order;
    how many, -1 if ``frames`` has no room for them all (module docstring)."""
    size, i, n = data.shape[0], 0, 0
    cap = frames.shape[0]
    while i < size:
        if n >= cap:
            return -1
        f = frames[n]
        f.start, f.src, f.comp, f.id = i, 0, 0, -1
        magic = data[i]
        if magic == _V2:
            if i + 12 > size:
                f.end, f.status = size, TRUNCATED
                return n + 1
            length, flags = int(data[i + 1]), data[i + 2]
            end = i + length + (25 if flags & 1 else 12)
            if end > size:
                f.end, f.status = size, TRUNCATED
                return n + 1
            f.end, f.src, f.comp = end, data[i + 5], data[i + 6]
            f.id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if flags & 0xFE:
                f.status = BAD_FLAGS
            elif flags:
                f.status = SIGNED
            else:
                k = entry(tab, f.id)
                if k < 0:
                    f.status = UNCHECKED
                elif crc16(data, i + 1, end - CRC_SIZE, tab[k].extra) \
                        != data[end - 2] | data[end - 1] << 8:
                    f.status = BAD_CRC
                else:
                    f.status = OK
            i = end
        elif magic == _V1:
            end = i + (int(data[i + 1]) + _MIN_V1 if i + 1 < size else _MIN_V1)
            if end > size:
                f.end, f.status = size, TRUNCATED
                return n + 1
            f.end, f.id, f.src, f.comp, f.status = end, data[i + 5], data[i + 3], data[i + 4], V1
            i = end
        else:
            i += 1
            while i < size and data[i] != _V2 and data[i] != _V1:
                i += 1
            f.end, f.status = i, GARBAGE
        n += 1
    return n


@njit(cache=True, error_model="numpy", inline="always")
def payload(data: np.ndarray, f, out: np.ndarray) -> None:
    """The payload of the unsigned MAVLink 2 frame ``f`` (a :data:`FRAME` row) of ``data``
    into ``out`` (the message's size): a payload cut at its trailing zeros padded with zeros,
    a longer one (a newer dialect) truncated."""
    a = f.start + HEADER_SIZE
    n = min(f.end - CRC_SIZE - a, out.shape[0])
    out[:n] = data[a:a + n]
    out[n:] = 0

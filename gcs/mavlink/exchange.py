"""The station's per-tick exchange with its vehicles in compiled calls (numba): one send, one
collect step, over the buffers of one factory.

:func:`send_datagrams` frames every link's datagram (setpoint and/or grant,
:func:`gcs.mavlink.wire.frame_datagram`) and sends each at once with the C library's
``sendto``, so vehicle ``j`` runs while datagram ``j + 1`` is framed. :func:`next_answer` is
one step of the wait for the answers: ``poll`` over the links still waiting, then for a
readable link either one ``recvfrom`` and :func:`gcs.mavlink.wire.scan_answer` of its datagram
(with the check that its COMMAND_ACK finishes the link's grant) or, for a link the compiled
reader cannot read (a stream connection, no single peer), only the news that
it is readable, for the link's own reader. It releases the GIL, so the bus's Zenoh callbacks
run while it waits. The buffers: one :data:`LINK` row per link, the ``struct pollfd`` array and
one :data:`IO` record, all made by :func:`buffers` (the group, the warm-up).
"""

from __future__ import annotations

import socket

import numpy as np
from numba import njit
from pymavlink.dialects.v20.common import MAV_RESULT_ACCEPTED

from common.mavlink import libc
from common.mavlink.constants import CMD_LOCKSTEP_GRANT, TICKS_MASK
from gcs.mavlink.wire import (
    ANSWER,
    HAS_ACK,
    OUT_SIZE,
    frame_datagram,
    scan_answer,
)

#: One link of the exchange: the socket; where its vehicle sends from (a ``sockaddr_in``);
#: whether the compiled send may ``sendto`` it (``direct``), frame its datagrams at all
#: (``framed``) and read its answers (``scanned``); the station's own ids, the vehicle's, the
#: next sequence number; the grant's end tick (0: relative) and whether one is waiting for
#: its ACK; whether this datagram carries a setpoint and a grant; the datagram framed and its
#: size; its signing (pymavlink's state of the link, :mod:`common.mavlink.signing`): whether it
#: signs and reads only signed frames, the key, link id and next timestamp, the vehicle's
#: stream (-1: not known) and its last timestamp, the frames of it the last answer held.
#: What the link's vehicle answered is its row of the :data:`gcs.mavlink.wire.ANSWER` rows.
LINK = np.dtype([
    ("fd", np.int64), ("peer", np.uint8, libc.SOCKADDR_IN_SIZE), ("direct", np.int64),
    ("framed", np.int64), ("scanned", np.int64), ("own_system", np.int64),
    ("own_component", np.int64), ("sysid", np.int64), ("compid", np.int64), ("seq", np.int64),
    ("end", np.int64), ("waiting", np.int64), ("setpoint", np.int64), ("grant", np.int64),
    ("size", np.int64),
    ("out", np.uint8, OUT_SIZE),
    ("signed", np.int64), ("key", np.uint8, 32), ("link_id", np.int64), ("timestamp", np.int64),
    ("rx_stream", np.int64), ("rx_stamp", np.int64), ("rx_frames", np.int64),
])
#: The datagram read (:func:`next_answer`): its bytes, size and sender (a ``sockaddr_in``).
BUFFER_SIZE = 65536
IO = np.dtype([("buf", np.uint8, BUFFER_SIZE), ("size", np.int64),
               ("sender", np.uint8, libc.SOCKADDR_IN_SIZE)])
#: :func:`next_answer`'s result for link ``j`` is ``j << SHIFT | code``; the code: the
#: ``gcs.mavlink.wire.HAS_*`` bits of what the scan read (then in the link's answer row),
#: plus ``ANSWERED`` if its COMMAND_ACK finishes the grant; 0 if the scan declined the
#: datagram; ``FOREIGN`` if it came from another address than the link's vehicle (not
#: scanned); ``READABLE`` for a link that is not ``scanned`` (nothing read). The datagram read
#: is in ``io.buf[:io.size]``, its sender in ``io.sender``.
ANSWERED, FOREIGN, READABLE, SHIFT = 8, 16, 32, 6
CODE = (1 << SHIFT) - 1
#: Nothing arrived within the timeout; ``poll`` or ``recvfrom`` failed (e.g. a signal).
NOTHING, FAILED = -1, -2
_PEER_BYTES = 8  # of a sockaddr_in: family, port, IPv4 address (then zero padding)


def buffers(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The exchange's buffers for ``n`` links: the :data:`LINK` rows, the
    :data:`gcs.mavlink.wire.ANSWER` rows, the ``struct pollfd`` rows (fd, events | revents <<
    16; fd -1: not waited for) and the :data:`IO` record."""
    polls = np.full((n, 2), -1, np.int32)
    return np.zeros(n, LINK), np.zeros(n, ANSWER), polls, np.zeros(1, IO)


def sockaddr_in(address: tuple[str, int]) -> np.ndarray:
    """An IPv4 ``(host, port)`` as a ``sockaddr_in``, one byte per item (for ``peer``)."""
    return np.frombuffer(libc.sockaddr_in(*address), np.uint8)


def address_of(io: np.ndarray) -> tuple[str, int]:
    """The sender of the datagram in ``io`` (:func:`next_answer`) as an IPv4 ``(host, port)``."""
    raw = io[0]["sender"].tobytes()
    return socket.inet_ntoa(raw[4:8]), int.from_bytes(raw[2:4], "big")


@njit(cache=True, error_model="numpy")
def send_datagrams(links: np.ndarray, rows: np.ndarray, yaw_ned: np.ndarray,
                   ticks: float) -> None:
    """For each ``framed`` link ``j``: :func:`gcs.mavlink.wire.frame_datagram` of setpoint
    ``rows[j]`` with heading ``yaw_ned[j]`` and the grant of ``ticks`` into its
    ``out`` and ``size`` (-1: not framed); a ``direct`` link's datagram is sent at once with
    ``sendto`` to its ``peer`` (a failed send is dropped, as pymavlink's UDP ``write`` drops
    it)."""
    for j in range(links.shape[0]):
        link = links[j]
        if not link.framed:
            link.size = -1
            continue
        size = link.size = frame_datagram(link, rows[j], yaw_ned[j], ticks)
        if size > 0 and link.direct:
            libc.sendto(link.fd, link.out.ctypes.data, size, 0, link.peer.ctypes.data,
                        libc.SOCKADDR_IN_SIZE)


@njit(cache=True, nogil=True, error_model="numpy")  # (other threads run while it waits)
def next_answer(links: np.ndarray, answers: np.ndarray, polls: np.ndarray, io: np.ndarray,
                timeout_ms: int) -> int:
    """Wait up to ``timeout_ms`` for the links of ``polls`` (fd -1: skipped) and take one
    readable link's datagram (module docstring): a ``scanned`` link's is read and scanned, its
    ACK checked against the link's grant if one is ``waiting`` (31010, ACCEPTED, result_param2
    = ``end`` & 0x7FFFFFFF or any for a relative grant, to the station or to everyone)."""
    n = polls.shape[0]
    for j in range(n):
        polls[j, 1] = libc.POLLIN
    ready = libc.poll(polls.ctypes.data, n, timeout_ms)
    if ready == 0:
        return NOTHING
    if ready < 0:
        return FAILED
    rec = io[0]
    for j in range(n):
        if polls[j, 0] < 0 or polls[j, 1] >> 16 == 0:
            continue
        link = links[j]
        if not link.scanned:
            return j << SHIFT | READABLE
        address = rec.sender.view(np.int32)
        length = np.full(1, libc.SOCKADDR_IN_SIZE, np.int32)
        size = libc.recvfrom(link.fd, rec.buf.ctypes.data, BUFFER_SIZE, libc.MSG_DONTWAIT,
                             address.ctypes.data, length.ctypes.data)
        if size < 0:
            return FAILED
        rec.size = size
        if (rec.sender[:_PEER_BYTES] != link.peer[:_PEER_BYTES]).any():
            return j << SHIFT | FOREIGN
        link.rx_frames = 0
        found = scan_answer(rec.buf[:size], link.sysid, answers, j, links)
        if found < 0:
            return j << SHIFT
        ack = answers[j]
        ts, tc = ack.target_system, ack.target_component
        if (found & HAS_ACK and link.waiting and ack.command == CMD_LOCKSTEP_GRANT
                and ack.result == MAV_RESULT_ACCEPTED
                and (link.end == 0 or ack.result_param2 == link.end & TICKS_MASK)
                and ((ts == link.own_system and tc == link.own_component)
                     or (ts == 0 and tc == 0))):
            found |= ANSWERED
        return j << SHIFT | found
    return NOTHING

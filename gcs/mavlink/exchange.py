"""Lockstep: the station's datagrams to and from its vehicles, in compiled calls (numba).

:func:`send_grant_datagrams` frames every own vehicle's setpoint + grant datagram
(:func:`gcs.mavlink.wire.frame_grant_datagram`) and sends each at once. Then the station waits for
the
answers: each vehicle's telemetry of the interval's end and the grant's COMMAND_ACK, usually
one datagram (:mod:`gcs.mavlink.wire`). :func:`next_answer` is one step of that wait: ``poll`` over
the sockets of the links still waiting, one ``recvfrom`` of a readable one and
:func:`gcs.mavlink.wire.scan_answer` of its datagram. It says whose datagram it was, what it held
and
whether its COMMAND_ACK finishes that link's grant, so the caller
(:class:`gcs.mavlink.client.LinkGroup`) does only the bookkeeping in Python. The C library's
``poll``,
``recvfrom`` and ``sendto`` are called straight from the kernels (numba external functions; a
failure, e.g. a signal in ``poll``, is reported and the caller takes the general path);
:func:`next_answer` releases the GIL, so the bus's Zenoh callbacks run while it waits.
"""

from __future__ import annotations

import socket

import numpy as np
from numba import njit
from pymavlink.dialects.v20.common import MAV_RESULT_ACCEPTED

from gcs.mavlink.wire import HAS_ACK, frame_grant_datagram, scan_answer
from sitl.mavlink import libc
from sitl.mavlink.constants import CMD_LOCKSTEP_GRANT, TICKS_MASK

#: :func:`next_answer`'s result for a datagram on link ``j`` is ``j << SHIFT | code``; the
#: code: the ``gcs.mavlink.wire.HAS_*`` bits of what :func:`gcs.mavlink.wire.scan_answer` read
#: (then in the
#: link's rows of ``ints`` and ``floats``), plus ``ANSWERED`` if its COMMAND_ACK finishes the
#: grant; 0 if it declined the datagram; ``FOREIGN`` if it came from another address than
#: the link's vehicle (not scanned). The datagram is in ``buf[:info[I_SIZE]]``, its sender in
#: ``info[I_ADDRESS:]`` (a ``sockaddr_in``, one byte per item).
ANSWERED, FOREIGN, SHIFT = 8, 16, 5
#: Nothing arrived within the timeout; ``poll`` or ``recvfrom`` failed.
NOTHING, FAILED = -1, -2
#: ``polls`` columns (a ``struct pollfd``: fd, then events and revents as one int32), the
#: datagram buffer's size, and the layout of ``info``.
POLL_FD, POLL_EVENTS = 0, 1
BUFFER_SIZE = 65536
I_SIZE, I_ADDRESS = 0, 1
INFO_SIZE = 1 + libc.SOCKADDR_IN_SIZE
_PEER_BYTES = 8  # of a sockaddr_in: family, port, IPv4 address (then zero padding)


@njit(cache=True, nogil=True, error_model="numpy")  # (other threads run while it waits)
def next_answer(polls: np.ndarray, sysids: np.ndarray, ends: np.ndarray, peers: np.ndarray,
                own_system: int, own_component: int, timeout_ms: int, buf: np.ndarray,
                info: np.ndarray, ints: np.ndarray, floats: np.ndarray) -> int:
    """Wait up to ``timeout_ms`` for a datagram on the links of ``polls`` (``struct pollfd``
    rows; a negative fd is skipped) and read one (module docstring): link ``j``'s vehicle is
    ``sysids[j]``, sends from ``peers[j]`` (a ``sockaddr_in``'s first 8 bytes) and finishes
    its grant with a COMMAND_ACK (31010, ACCEPTED, result_param2 = ``ends[j]`` & 0x7FFFFFFF)
    to ``own_system``/``own_component`` (or to everyone)."""
    n = polls.shape[0]
    for j in range(n):
        polls[j, POLL_EVENTS] = libc.POLLIN
    ready = libc.poll(polls.ctypes.data, n, timeout_ms)
    if ready == 0:
        return NOTHING
    if ready < 0:
        return FAILED
    for j in range(n):
        if polls[j, POLL_FD] < 0 or polls[j, POLL_EVENTS] >> 16 == 0:
            continue
        address = np.zeros(4, np.int32)  # a sockaddr_in (16 bytes)
        length = np.full(1, 16, np.int32)
        size = libc.recvfrom(polls[j, POLL_FD], buf.ctypes.data, buf.size, libc.MSG_DONTWAIT,
                         address.ctypes.data, length.ctypes.data)
        if size < 0:
            return FAILED
        info[I_SIZE] = size
        sender = address.view(np.uint8)
        info[I_ADDRESS:] = sender
        if (sender[:_PEER_BYTES] != peers[j, :_PEER_BYTES]).any():
            return j << SHIFT | FOREIGN
        found = scan_answer(buf[:size], sysids[j], ints[j], floats[j])
        if found < 0:
            return j << SHIFT
        ack = ints[j]
        if (found & HAS_ACK and ack[1] == CMD_LOCKSTEP_GRANT and ack[2] == MAV_RESULT_ACCEPTED
                and ack[4] == ends[j] & TICKS_MASK
                and ((ack[5] == own_system and ack[6] == own_component)
                     or (ack[5] == 0 and ack[6] == 0))):
            found |= ANSWERED
        return j << SHIFT | found
    return NOTHING


def sockaddr_in(address: tuple[str, int]) -> np.ndarray:
    """An IPv4 ``(host, port)`` as a ``sockaddr_in``, one byte per item (for ``peers``)."""
    return np.frombuffer(libc.sockaddr_in(*address), np.uint8)


def address_of(info: np.ndarray) -> tuple[str, int]:
    """The sender in ``info`` (:func:`next_answer`) as an IPv4 ``(host, port)``."""
    raw = info[I_ADDRESS:I_ADDRESS + 8].astype(np.uint8).tobytes()
    return socket.inet_ntoa(raw[4:8]), int.from_bytes(raw[2:4], "big")


@njit(cache=True, error_model="numpy")
def send_grant_datagrams(out: np.ndarray, sizes: np.ndarray, heads: np.ndarray,
                         setpoints: np.ndarray, type_mask: int, yaw_ned: float, command: int,
                         ticks: float, ends: np.ndarray, fds: np.ndarray, peers: np.ndarray,
                         direct: np.ndarray) -> None:
    """For each row ``j`` of ``setpoints``: its :func:`gcs.mavlink.wire.frame_grant_datagram` (with
    ``heads[j]``, ending at ``ends[j]``) into ``out[j]``, its size into ``sizes[j]``; with
    ``direct[j]`` sent at once with ``sendto`` (socket ``fds[j]``, to the ``sockaddr_in``
    ``peers[j]``), so vehicle ``j`` runs while the next datagram is framed. A failed send is
    dropped, as pymavlink's UDP ``write`` drops it."""
    for j in range(sizes.size):
        size = frame_grant_datagram(out[j], heads[j], setpoints[j], type_mask, yaw_ned,
                                    command, ticks, ends[j])
        sizes[j] = size
        if size > 0 and direct[j]:
            libc.sendto(fds[j], out[j].ctypes.data, size, 0, peers[j].ctypes.data,
                        libc.SOCKADDR_IN_SIZE)

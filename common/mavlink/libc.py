"""The C library's socket and clock calls, for compiled loops (numba external functions).

The lockstep loops that handle a datagram without Python (the vehicle's
:func:`sitl.mavlink.fastpath.serve_loop`, the station's :mod:`gcs.mavlink.exchange`) call these
directly.
Linux only (the callers check before they use them). errno is not visible: a negative result
means "let the Python path see to it".
"""

from __future__ import annotations

import select
import socket
import struct

from numba import types
from numba.core.types import ExternalFunction

poll = ExternalFunction("poll", types.intc(types.voidptr, types.uint64, types.intc))
recv = ExternalFunction("recv", types.intp(types.intc, types.voidptr, types.uintp, types.intc))
recvfrom = ExternalFunction("recvfrom", types.intp(types.intc, types.voidptr, types.uintp,
                                                   types.intc, types.voidptr, types.voidptr))
sendto = ExternalFunction("sendto", types.intp(types.intc, types.voidptr, types.uintp,
                                               types.intc, types.voidptr, types.uint32))
clock_gettime = ExternalFunction("clock_gettime", types.intc(types.intc, types.voidptr))
CLOCK_MONOTONIC = 1  #: time.perf_counter's clock on Linux
MSG_DONTWAIT = socket.MSG_DONTWAIT
POLLIN = select.POLLIN
SOCKADDR_IN_SIZE = 16  #: bytes of a ``struct sockaddr_in``


def address_of(sockaddr: bytes) -> tuple[str, int]:
    """The IPv4 (host, port) of a ``struct sockaddr_in`` (Linux), :func:`sockaddr_in`'s
    inverse."""
    return socket.inet_ntoa(sockaddr[4:8]), struct.unpack(">H", sockaddr[2:4])[0]


def sockaddr_in(host: str, port: int) -> bytes:
    """The ``struct sockaddr_in`` (Linux) of an IPv4 ``host`` (dotted) and ``port``."""
    return (struct.pack("<H", socket.AF_INET) + struct.pack(">H", port)
            + socket.inet_aton(host) + bytes(8))

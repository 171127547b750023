"""A minimal pymavlink ground station for talking to one SITL vehicle (tests, benchmarks).

:class:`Client` listens on an OS-chosen UDP port (give it to the vehicle as
``--api-url udpout:127.0.0.1:PORT``), keeps every message it receives, and offers blocking
helpers: wait for a message, send a command and wait for its ACK, grant lockstep ticks.
"""

from __future__ import annotations

import collections
import select
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.constants import CMD_LOCKSTEP_GRANT


class Client:
    """A pymavlink ground station on a UDP socket bound to an OS-chosen port."""

    def __init__(self, sysid: int = 245, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=sysid, source_component=compid, dialect="common"
        )
        self.port = self.conn.port.getsockname()[1]
        self.mav = self.conn.mav
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.log: list = []  # every message received, in order
        self.pending: collections.deque = collections.deque()  # received, not yet waited on

    def recv(self, timeout: float = 1.0) -> list:
        """Messages of the next datagram(s) within ``timeout`` (possibly empty)."""
        r, _, _ = select.select([self.conn.port], [], [], timeout)
        if not r:
            return []
        out = []
        while True:
            try:
                data, addr = self.conn.port.recvfrom(65535)
            except BlockingIOError:
                break
            self.conn.clients.add(addr)
            out.extend(m for m in (self.parser.parse_buffer(data) or [])
                       if m.get_type() != "BAD_DATA")
        self.log.extend(out)
        self.pending.extend(out)
        return out

    def wait(self, mtype: str, timeout: float = 5.0, cond=None):
        """The first message of type ``mtype`` (satisfying ``cond``) within ``timeout``."""
        end = time.monotonic() + timeout
        while True:
            while self.pending:
                m = self.pending.popleft()
                if m.get_type() == mtype and (cond is None or cond(m)):
                    return m
            left = end - time.monotonic()
            if left <= 0:
                break
            self.recv(left)
        raise TimeoutError(f"no {mtype} within {timeout} s")

    def command(self, cmd: int, *params: float, target: int = 1, timeout: float = 5.0):
        """COMMAND_LONG; returns its COMMAND_ACK."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(target, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def drain(self) -> None:
        """Forget what was received but not waited on."""
        self.pending.clear()

    def grant(self, ticks: int, target: int = 1, timeout: float = 5.0):
        """Lockstep: advance ``ticks`` control ticks; returns the done ACK."""
        ack = self.command(CMD_LOCKSTEP_GRANT, float(ticks), target=target, timeout=timeout)
        self.pending.clear()  # the interval's telemetry stays in ``log``
        return ack

    def close(self) -> None:
        self.conn.close()

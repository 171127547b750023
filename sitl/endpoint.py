"""One MAVLink link of the vehicle: a pymavlink connection, a private parser and a ``.tlog``.

Any ``mavutil.mavlink_connection`` string works (``udpout:``, ``udpin:``, ``tcp:``). Sending
goes through pymavlink's sender (sequence numbers, system/component id); receiving through a
parser of our own that is reset per UDP datagram, so a malformed datagram costs only itself.
"""

from __future__ import annotations

import contextlib
import os
import struct
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl.streams import StreamSchedule


class Tlog:
    """pymavlink ``.tlog``: per frame an 8-byte big-endian microsecond stamp + raw bytes."""

    def __init__(self, path: Path) -> None:
        self.file = open(path, "wb", buffering=1 << 16)  # noqa: SIM115 (closed in close())
        self._pack = struct.Struct(">Q").pack

    def write(self, stamp_us: int, frame: bytes) -> None:
        """Append one frame stamped ``stamp_us`` [us since the Unix epoch]."""
        self.file.write(self._pack(stamp_us) + frame)

    def close(self) -> None:
        self.file.flush()
        self.file.close()


class Endpoint:
    """One link: a pymavlink connection, a private parser, a stream schedule, a tlog.

    Parameters
    ----------
    name : str
        ``"api"`` or ``"gcs"`` (stats, logs).
    url : str
        pymavlink connection string.
    sysid : int
        Our system id (component 1).
    streams : StreamSchedule
        The telemetry schedule of this link.
    tlog_path : Path or None
        Write everything sent and every valid frame received there.
    """

    def __init__(self, name: str, url: str, sysid: int, streams: StreamSchedule,
                 tlog_path: Path | None = None) -> None:
        self.name = name
        self.url = url
        self.conn = mavutil.mavlink_connection(
            url, source_system=sysid, source_component=1, dialect="common", autoreconnect=True
        )
        self.mav = self.conn.mav  # sender: sequence numbers, sysid/compid
        self.udp = isinstance(self.conn, mavutil.mavudp)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.streams = streams
        self.tlog = Tlog(tlog_path) if tlog_path else None
        self.received = 0  #: valid frames received
        self.bad = 0  #: datagrams or frames that could not be parsed or handled

    def fileno(self) -> int:
        """The socket to select on (-1 while a TCP link has none)."""
        return self.conn.fd if self.conn.fd is not None else -1

    def reset_parser(self) -> None:
        """Forget any partial frame (one UDP datagram carries whole frames only)."""
        p = self.parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def read(self, max_datagrams: int = 256) -> Iterator[list]:
        """Yield lists of decoded messages, one list per datagram (UDP) or read (TCP)."""
        for _ in range(max_datagrams):
            try:
                data = self.conn.recv()
            except OSError:
                return
            if not data:
                return
            if self.udp:
                self.reset_parser()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:
                self.reset_parser()
                self.bad += 1
                continue
            yield msgs

    def send(self, msg, stamp_us: int) -> None:
        """Send ``msg`` (a send error costs that message only) and log it."""
        try:
            self.mav.send(msg)
        except Exception:
            return
        self.log(msg, stamp_us)

    def log(self, msg, stamp_us: int) -> None:
        """Append a sent or received message to the tlog (if any)."""
        if self.tlog:
            self.tlog.write(stamp_us, bytes(msg.get_msgbuf()))

    def close(self) -> None:
        """Flush the tlog and close the connection (idempotent)."""
        if self.tlog:
            self.tlog.close()
            self.tlog = None
        with contextlib.suppress(OSError):
            self.conn.close()

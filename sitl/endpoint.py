"""One MAVLink link of the vehicle: a pymavlink connection, a private parser and a ``.tlog``.

Any ``mavutil.mavlink_connection`` string works (``udpout:``, ``udpin:``, ``tcp:``). Sending
uses pymavlink's sender state (sequence numbers, system/component id) and its generated
payload packing; the MAVLink 2 framing (header, trailing-zero truncation, CRC) is done here,
byte for byte what pymavlink builds but in a fraction of the time (:func:`fast_pack`). Frames
are queued and leave in as few datagrams as possible (:meth:`Endpoint.flush`, at most
:data:`MAX_DATAGRAM` bytes each, whole frames only): the caller flushes after each received
datagram and after each batch of ticks. Receiving goes through a parser of our own that is
reset per UDP datagram, so a malformed datagram costs only itself.
"""

from __future__ import annotations

import contextlib
import os
import struct
import types
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl.streams import StreamSchedule

try:  # pymavlink's own fast CRC backend (an optional dependency of pymavlink)
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - pymavlink then uses its pure-Python CRC; so do we
    _crc16 = None

#: Largest datagram we build from queued frames [bytes]: a 1500-byte MTU minus IP/UDP headers.
MAX_DATAGRAM = 1472
_V2_HEADER = struct.Struct("<BBBBBBBHB").pack
_CRC_EXTRA = tuple(bytes((i,)) for i in range(256))
_generic_pack = mavlink.MAVLink_message._pack


def fast_pack(msg, mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    """Drop-in for pymavlink's ``MAVLink_message._pack`` (unsigned MAVLink 2): the same bytes.

    pymavlink's generated ``msg.pack(mav)`` computes the payload and hands it to ``_pack``;
    bound to a message as its ``_pack`` (see :func:`install_fast_pack`) this frames it without
    pymavlink's per-frame header object and bytearray copies. Signed or MAVLink 1 frames take
    pymavlink's own path. Unlike pymavlink it does not rewrite ``msg._header`` (nothing in the
    vehicle reads the header of a message it sends).
    """
    if force_mavlink1 or _crc16 is None or mav.signing.sign_outgoing:
        return _generic_pack(msg, mav, crc_extra, payload, force_mavlink1)
    body = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2: trailing zeros stripped, >= 1
    mid = msg._header.msgId
    head = _V2_HEADER(253, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                      mid & 0xFFFF, mid >> 16)
    frame = head + body
    crc = _crc16(_CRC_EXTRA[crc_extra], _crc16(memoryview(frame)[1:]))
    frame += crc.to_bytes(2, "little")
    msg._msgbuf = frame
    return frame


def install_fast_pack(msg):
    """Make ``msg.pack()`` use :func:`fast_pack` (once per message object); returns ``msg``."""
    if "_pack" not in msg.__dict__:
        msg._pack = types.MethodType(fast_pack, msg)
    return msg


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
        self._out: list[bytes] = []  # frames queued for the next datagram
        self._out_len = 0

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
        """Queue ``msg`` for the next datagram (a packing error costs that message only) and
        log it; it leaves at the next :meth:`flush` (or earlier, once a datagram is full)."""
        mav = self.mav
        try:
            if "_pack" not in msg.__dict__:
                install_fast_pack(msg)
            frame = msg.pack(mav)
        except Exception:
            return
        mav.seq = (mav.seq + 1) & 0xFF
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        if self._out_len + len(frame) > MAX_DATAGRAM:
            self.flush()
        self._out.append(frame)
        self._out_len += len(frame)
        if self.tlog:
            self.tlog.write(stamp_us, frame)

    def flush(self) -> None:
        """Send the queued frames as one datagram (a socket error costs that datagram)."""
        out = self._out
        if not out:
            return
        data = out[0] if len(out) == 1 else b"".join(out)
        out.clear()
        self._out_len = 0
        with contextlib.suppress(Exception):
            self.conn.write(data)

    def log(self, msg, stamp_us: int) -> None:
        """Append a received message to the tlog (if any)."""
        if self.tlog:
            self.tlog.write(stamp_us, bytes(msg.get_msgbuf()))

    def close(self) -> None:
        """Send what is queued, flush the tlog and close the connection (idempotent)."""
        self.flush()
        if self.tlog:
            self.tlog.close()
            self.tlog = None
        with contextlib.suppress(OSError):
            self.conn.close()

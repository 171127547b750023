"""One MAVLink link of the vehicle: a pymavlink connection, a frame reader and a ``.tlog``.

Any ``mavutil.mavlink_connection`` string works (``udpout:``, ``udpin:``, ``tcp:``). Sending
uses pymavlink's sender state (sequence numbers, system/component id): a pymavlink message is
packed by pymavlink's generated code and framed by the project's framer
(:func:`common.mavlink.framing.fast_pack`, :meth:`Endpoint.send`); frames built in compiled code
(the hot telemetry, the ACKs) are queued as they are (:meth:`Endpoint.send_framed`), on a
signing link re-packed by pymavlink, which signs. Frames are queued and leave in as few
datagrams as possible (:meth:`Endpoint.flush`, at most :data:`MAX_DATAGRAM` bytes each, whole
frames only): the caller flushes after each received datagram and after each batch of ticks.
Receiving: each UDP datagram is split into frames by :class:`common.mavlink.reader.FrameReader`
(the compiled scanner, then pymavlink's ``decode``) with every message id of the dialect
wanted; the ids given as ``fields`` (the hot ones: setpoints, grants) come as tuples of field
values, the others as pymavlink messages. A malformed datagram costs only itself. TCP links
keep pymavlink's streaming parser.
"""

from __future__ import annotations

import contextlib
import functools
import socket
import struct
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink import libc
from common.mavlink.constants import MAX_DATAGRAM
from common.mavlink.framing import install_fast_pack
from common.mavlink.reader import Frame, FrameReader
from sitl.mavlink.streams import StreamSchedule

#: The .tlog is written in chunks of about this many bytes [bytes].
TLOG_CHUNK = 1 << 16
_TIMESPEC = struct.Struct("@ql")  # struct timespec: seconds, nanoseconds
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; Python's socket module does not name it)
_SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_UNSIGNED = mavlink.MAVLink(None)  # decodes our own unsigned frames for a signing link


class Tlog:
    """pymavlink ``.tlog``: per frame an 8-byte big-endian microsecond stamp + raw bytes.

    Records collect in :attr:`buf` and go to the file once it holds :data:`TLOG_CHUNK`
    bytes (:meth:`drain`, called by the endpoint when it sends a datagram) and at
    :meth:`close`.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.file = open(path, "wb", buffering=0)  # noqa: SIM115 (closed in close())
        self.buf = bytearray()  #: records not yet written
        self.stamp = struct.Struct(">Q").pack  #: the 8-byte stamp of a time [us]
        #: bytes of records not written because the file could not be (a full disk): the
        #: vehicle flies on without its log, says so once and counts them
        self.lost_bytes = 0

    def write(self, stamp_us: int, frame: bytes) -> None:
        """Append one frame stamped ``stamp_us`` [us since the Unix epoch]."""
        buf = self.buf
        buf += self.stamp(stamp_us)
        buf += frame

    def drain(self, at_least: int = TLOG_CHUNK) -> None:
        """Write the collected records if there are ``at_least`` bytes of them."""
        if len(self.buf) >= at_least:
            if not self.lost_bytes:
                try:
                    self.file.write(self.buf)
                except OSError as exc:
                    print(f"sitl: {self.path}: {exc.strerror or exc}; the vehicle flies on "
                          "without this log", file=sys.stderr, flush=True)
                    self.lost_bytes = len(self.buf)
            else:
                self.lost_bytes += len(self.buf)
            self.buf.clear()

    def close(self) -> None:
        self.drain(1)
        with contextlib.suppress(OSError):  # (a full disk: the records were counted lost)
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
    fields : iterable of int
        Message ids (scalar fields only) that :meth:`read` gives as tuples of field values
        (:class:`common.mavlink.reader.FrameReader`); every other id comes as a pymavlink message.
    """

    def __init__(self, name: str, url: str, sysid: int, streams: StreamSchedule,
                 tlog_path: Path | None = None, fields: Iterable[int] = ()) -> None:
        self.name = name
        self.url = url
        self.conn = mavutil.mavlink_connection(
            url, source_system=sysid, source_component=1, dialect="common", autoreconnect=True
        )
        self.mav = self.conn.mav  # sender: sequence numbers, sysid/compid
        self.udp = isinstance(self.conn, mavutil.mavudp)
        #: receive one datagram (b"" if none) and its sender's address: pymavlink's ``recv``
        #: (its peer bookkeeping), or straight from the socket where pymavlink keeps no
        #: per-peer state (udpout without broadcast)
        self._recv = self._pymavlink_recv
        #: where :meth:`flush` sends straight from the socket (udpout without broadcast), else
        #: None (pymavlink's ``write``)
        self._dest: tuple[str, int] | None = None
        if self.udp and not self.conn.udp_server and not self.conn.broadcast:
            self._recv = functools.partial(self.conn.port.recvfrom, mavutil.UDP_MAX_PACKET_LEN)
            host, port = self.conn.destination_addr
            with contextlib.suppress(OSError):  # unresolvable now: pymavlink's write retries
                self._dest = (socket.gethostbyname(host), port)
        self._sendto = self.conn.port.sendto if self.udp else None
        self._direct = self._dest is not None and sys.platform.startswith("linux")
        self.parser = mavlink.MAVLink(None)  # decoder of the reader; TCP: the stream parser
        self.parser.robust_parsing = True
        fields = tuple(fields)
        self.reader = FrameReader(messages=[i for i in mavlink.mavlink_map if i not in fields],
                                  fields=fields, parser=self.parser)
        self.streams = streams
        self.tlog = Tlog(tlog_path) if tlog_path else None
        self.received = 0  #: valid frames received
        self.bad = 0  #: datagrams or frames that could not be parsed or handled
        self.queued: list[bytes] = []  #: frames waiting for the next datagram (:meth:`flush`)
        self.arrival_s = 0.0  #: kernel arrival time of the latest datagram (stamp_arrivals)
        #: the address the latest datagram came from (:meth:`recv`; None on TCP: one peer)
        self.sender: tuple | None = None
        self._out_len = 0

    def _pymavlink_recv(self) -> tuple[bytes, tuple | None]:
        """pymavlink's ``recv`` and where the data came from: on UDP read here with
        ``recvfrom`` and pymavlink's peer bookkeeping kept as its ``recv`` keeps it (a server
        answers every client heard, a broadcast link the last one); a TCP link: None."""
        conn = self.conn
        if not self.udp:
            return conn.recv(), None
        data, sender = conn.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        if conn.udp_server:
            conn.clients.add(sender)
            conn.clients_last_alive[sender] = time.time()
        elif conn.broadcast:
            conn.last_address = sender
        return data, sender

    def stamp_arrivals(self) -> bool:
        """From now on record each datagram's kernel arrival time, :attr:`arrival_s` (epoch
        seconds) of the latest one read (its read time if the kernel gave none); False
        (nothing changes) where that is not possible: links that do not read their socket
        directly (only udpout does), or not Linux (``SO_TIMESTAMPNS``)."""
        if self._dest is None or _SO_TIMESTAMPNS is None:
            return False
        sock = self.conn.port
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            return False
        size, anc_size = mavutil.UDP_MAX_PACKET_LEN, socket.CMSG_SPACE(_TIMESPEC.size)

        def recv() -> tuple[bytes, tuple]:
            data, anc, _, sender = sock.recvmsg(size, anc_size)
            for level, kind, cdata in anc:
                if (level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS
                        and len(cdata) == _TIMESPEC.size):
                    sec, ns = _TIMESPEC.unpack(cdata)
                    self.arrival_s = sec + 1e-9 * ns
                    return data, sender
            self.arrival_s = time.time()
            return data, sender

        self._recv = recv
        self._direct = False
        return True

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

    def read_one(self) -> tuple[list[Frame], list | None] | None:
        """One UDP datagram or TCP read, None if nothing is waiting: its valid frames in order
        (:data:`common.mavlink.reader.Frame`; the body is None for an id outside the dialect) and,
        with a tlog, the raw bytes of each (else None). Bad frames only count in :attr:`bad`."""
        data = self.recv()
        return None if data is None else self.parse(data)

    def recv(self) -> bytes | None:
        """One UDP datagram or TCP read (raw bytes), None if nothing is waiting; its sender's
        address in :attr:`sender`."""
        try:
            data, self.sender = self._recv()
        except OSError:  # nothing waiting (EAGAIN), or a refused earlier send
            return None
        return data or None

    @property
    def direct(self) -> bool:
        """Whether this link sends and receives straight on its socket (udpout without
        broadcast, arrivals not stamped): compiled code may too (:meth:`sockaddr`,
        :meth:`sent_elsewhere`)."""
        return self._direct

    def sockaddr(self) -> bytes:
        """The ``struct sockaddr_in`` (Linux) of where a :attr:`direct` link sends."""
        return libc.sockaddr_in(*self._dest)

    def sent_elsewhere(self, frames: int, size: int, log) -> None:
        """Count ``frames`` whole frames of ``size`` bytes that compiled code sent on this
        link's socket (their sequence numbers already counted) and append their tlog records
        ``log`` (bytes-like, :meth:`log`'s format) if logging, as queueing them and
        :meth:`flush` do."""
        mav = self.mav
        mav.total_packets_sent += frames
        mav.total_bytes_sent += size
        tlog = self.tlog
        if tlog is not None:
            tlog.buf += log
            tlog.drain()

    def parse(self, data: bytes) -> tuple[list[Frame], list | None]:
        """The frames of ``data`` (:meth:`recv`) as :meth:`read_one` gives them."""
        if not self.udp:
            return self._parse_stream(data)
        # One UDP datagram: whole frames only, nothing carried over to the next one.
        raw = None if self.tlog is None else []
        reader = self.reader
        frames = reader.read(data, raw)
        if reader.bad:
            self.bad += reader.bad
            reader.bad = 0
        return frames, raw

    def _parse_stream(self, data: bytes) -> tuple[list[Frame], list | None]:
        """A TCP read: pymavlink's parser, which keeps a partial frame for the next read."""
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception:
            self.reset_parser()
            self.bad += 1
            return [], None
        frames, raw = [], []
        for msg in msgs:
            frame = self.reader.from_message(msg)
            if frame is None:  # BAD_DATA
                self.bad += 1
            else:
                frames.append(frame)
                raw.append(msg.get_msgbuf())
        return frames, raw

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
        self._queue((frame,), self.tlog.stamp(stamp_us) if self.tlog is not None else b"")

    def send_framed(self, data: bytes, ends: list[int], stamp_us: int) -> None:
        """Queue (and log) whole unsigned frames built in compiled code with the next sequence
        numbers (:meth:`sitl.mavlink.telemetry.Telemetry.hot_frames`, the ACKs): ``data`` holds
        them back to back, frame ``k`` ending at ``ends[k]``. A signing link sends their
        messages, decoded, through :meth:`send` (pymavlink signs)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            start = 0
            for end in ends:
                self.send(_UNSIGNED.decode(bytearray(data[start:end])), stamp_us)
                start = end
            return
        mav.seq = (mav.seq + len(ends)) & 0xFF
        if self.tlog is None and self._out_len + len(data) <= MAX_DATAGRAM:
            self.queued.append(data)  # whole frames: one item of the datagram
            self._out_len += len(data)
            mav.total_packets_sent += len(ends)
            mav.total_bytes_sent += len(data)
            return
        starts = [0, *ends]
        self._queue([data[a:b] for a, b in zip(starts, ends, strict=False)],
                    self.tlog.stamp(stamp_us) if self.tlog is not None else b"")

    def _queue(self, frames: Sequence[bytes], stamp: bytes) -> None:
        """Queue ``frames`` (their sequence numbers already counted) and log them with
        ``stamp`` (:attr:`Tlog.stamp` bytes); a full datagram leaves first."""
        total = sum(map(len, frames))
        mav = self.mav  # pymavlink's sender statistics
        mav.total_packets_sent += len(frames)
        mav.total_bytes_sent += total
        if self._out_len + total <= MAX_DATAGRAM:  # the usual case: they all fit
            self.queued += frames
            self._out_len += total
            if self.tlog is not None and frames:  # Tlog.write of each, inlined
                self.tlog.buf += stamp + stamp.join(frames)
            return
        for frame in frames:
            n = len(frame)
            if self._out_len + n > MAX_DATAGRAM:
                self.flush()
            self.queued.append(frame)
            self._out_len += n
            if self.tlog is not None:
                self.tlog.buf += stamp + frame

    def flush(self) -> None:
        """Send the queued frames as one datagram (a socket error costs that datagram)."""
        out = self.queued
        if not out:
            return
        tlog = self.tlog
        if tlog is not None and len(tlog.buf) >= TLOG_CHUNK:
            tlog.drain()
        data = out[0] if len(out) == 1 else b"".join(out)
        out.clear()
        self._out_len = 0
        try:
            if self._dest is not None:
                self._sendto(data, self._dest)
            else:
                self.conn.write(data)
        except Exception:  # a lost datagram, as UDP may lose one anyway
            pass

    def flush_to(self, address: tuple) -> None:
        """Send the queued frames as one datagram to ``address`` (a UDP link; a TCP link's
        one peer: :meth:`flush`), not to where the link sends."""
        if not self.udp:
            self.flush()
            return
        data = b"".join(self.queued)
        self.queued.clear()
        self._out_len = 0
        tlog = self.tlog
        if tlog is not None and len(tlog.buf) >= TLOG_CHUNK:
            tlog.drain()
        with contextlib.suppress(OSError):  # (lost, as a datagram may be)
            self._sendto(data, address)

    def log(self, raw: bytes, stamp_us: int) -> None:
        """Append a received frame's raw bytes to the tlog (if any)."""
        if self.tlog is not None:
            self.tlog.write(stamp_us, raw)  # (drained at the next flush)

    def close(self) -> None:
        """Send what is queued, flush the tlog and close the connection (idempotent)."""
        self.flush()
        if self.tlog:
            self.tlog.close()
            self.tlog = None
        with contextlib.suppress(OSError):
            self.conn.close()

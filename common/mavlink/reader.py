"""Decode the MAVLink frames of one UDP datagram or of a byte stream, only the ones a reader
uses.

:func:`common.mavlink.scan.scan` delimits the frames (exactly as pymavlink's robust parser does)
and CRC-checks the ``fields`` ids; a :class:`FrameReader` then decodes what its caller wants:

* ``fields`` ids (messages made only of scalar fields, e.g. LOCAL_POSITION_NED, ATTITUDE):
  unpacked with pymavlink's own ``struct`` of the message into a tuple in declaration order,
  so the values are those pymavlink decodes, to the bit (a float32 field becomes the Python
  float of it; a MAVLink 2 payload cut at its trailing zeros padded, a longer one truncated);
* ``messages`` ids: decoded by pymavlink's ``MAVLink.decode`` into its message objects.

Signed and MAVLink 1 frames of a wanted id, and every wanted frame while the parser holds a
signing key (so that pymavlink's acceptance rules for unsigned frames apply), go through
pymavlink's ``decode`` whole. Frames of other ids are reported with the body ``None`` (callers
count them). Every bad frame (garbage, a bad CRC, an unknown incompatibility flag, a
truncated frame, a frame pymavlink refuses) counts in :attr:`FrameReader.bad`;
:meth:`FrameReader.read` never raises on its input.

A byte stream (TCP, a serial port) is cut anywhere, a frame may arrive in pieces:
:meth:`FrameReader.feed` reads each chunk after the incomplete frame the last one ended with
(kept, at most one frame's bytes), the same frames and rules as one datagram of all the bytes.
"""

from __future__ import annotations

import operator
from collections.abc import Iterable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.mavutil import UDP_MAX_PACKET_LEN

from common.mavlink import scan

#: One frame of a datagram: (message id, source system, source component, body). The body is
#: a tuple of field values (``fields`` ids), a pymavlink message (``messages`` ids) or None
#: (a frame of another id, stepped over).
Frame = tuple[int, int, int, object]

#: The most bytes :meth:`FrameReader.feed` takes at once (with an incomplete frame before
#: them, still within the scanner's room for one datagram).
STREAM_CHUNK = 16384
_ZEROS = tuple(bytes(k) for k in range(256))  # padding of trailing-zero truncated payloads
_ABSENT = object()  # kind of an id not wanted: stepped over
_MESSAGE = None  # kind of a ``messages`` id: decoded by pymavlink


class FrameReader:
    """Split datagrams into MAVLink frames; decode only the wanted message ids.

    Parameters
    ----------
    messages : iterable of int
        Message ids decoded into pymavlink message objects.
    fields : iterable of int
        Message ids (scalar fields only) decoded into tuples of their field values, in the
        order of the message's ``fieldnames``.
    parser : pymavlink MAVLink or None
        The decoder for ``messages`` ids and the fallback for signed and MAVLink 1 frames; its
        ``signing`` state applies (share a connection's with ``parser.signing = mav.signing``).
        None: a private one.
    """

    def __init__(self, messages: Iterable[int] = (), fields: Iterable[int] = (),
                 parser: mavlink.MAVLink | None = None) -> None:
        if parser is None:
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
        self.parser = parser
        #: frames dropped (bad CRC, flags or signature; truncated) and garbage runs skipped
        self.bad = 0
        self._kind: dict[int, tuple | None] = {mid: _MESSAGE for mid in messages}
        for mid in fields:
            cls = mavlink.mavlink_map[mid]
            if any(n != 1 for n in cls.lengths) or "char" in cls.fieldtypes:
                raise ValueError(f"{cls.msgname}: only scalar fields can be read as a tuple")
            # declaration order from wire order (pymavlink's ``t[orders[i]]``), in one C call
            orders = (None if list(cls.orders) == list(range(len(cls.orders)))
                      else operator.itemgetter(*cls.orders))
            self._kind[mid] = (cls.unpacker, cls.unpacker.size, orders)
        self._fields = {mid: mavlink.mavlink_map[mid].fieldnames for mid in fields}
        self._table = scan.table(fields)  #: the ids the scanner CRC-checks
        self._frames = scan.frames_for(UDP_MAX_PACKET_LEN)
        #: the same rows as plain integers (FRAME's fields in order; a quicker ``tolist``)
        self._rows = self._frames.view(np.int64).reshape(len(self._frames), len(scan.FRAME))
        self._partial = b""  # a byte stream's incomplete last frame (feed)

    def read(self, data: bytes, raw: list[bytes] | None = None) -> list[Frame]:
        """The frames of one datagram (``bytes``), in order (bad frames and garbage left out).

        ``raw``, if given, gets the bytes of each returned frame (e.g. for a ``.tlog``).
        """
        n = scan.scan(np.frombuffer(data, np.uint8), self._table, self._frames)
        return self.decode(data, self._rows[:n].tolist(), raw)

    def feed(self, chunk: bytes, raw: list[bytes] | None = None) -> list[Frame]:
        """The frames completed by ``chunk``, the next bytes of a byte stream (at most
        :data:`STREAM_CHUNK`), as :meth:`read` gives them; a frame ``chunk`` ends in the middle
        of waits for the next chunk."""
        data = self._partial + chunk
        n = scan.scan(np.frombuffer(data, np.uint8), self._table, self._frames)
        rows = self._rows[:n].tolist()
        self._partial = b""
        if rows and rows[-1][5] == scan.TRUNCATED:
            self._partial = data[rows.pop()[0]:]
        return self.decode(data, rows, raw)

    def forget(self) -> None:
        """Drop a byte stream's incomplete frame (the stream ended; another one begins)."""
        self._partial = b""

    def decode(self, data: bytes, rows: list, raw: list[bytes] | None = None) -> list[Frame]:
        """The frames of ``data`` that :func:`common.mavlink.scan.scan` found (``rows``: its
        rows' values in :data:`common.mavlink.scan.FRAME`'s order, with this reader's table), as
        :meth:`read` gives them."""
        out: list[Frame] = []
        kinds, bad, ok = self._kind, scan.BAD, scan.OK
        # With a signing key, pymavlink decides what an unsigned frame is worth: let it decode.
        checked = self.parser.signing.secret_key is None
        for start, end, mid, src, comp, status in rows:
            if status >= bad:
                self.bad += 1
                continue
            kind = kinds.get(mid, _ABSENT)
            if kind is _ABSENT:
                out.append((mid, src, comp, None))
            elif status == ok and checked:  # a ``fields`` id: unpack, declaration order
                unpack, csize, orders = kind
                length = end - start - 12
                if length >= csize:  # longer than we know (newer dialect): truncate
                    body = unpack.unpack_from(data, start + 10)
                else:  # MAVLink 2 trailing-zero truncation: pad
                    body = unpack.unpack(data[start + 10:end - 2] + _ZEROS[csize - length])
                out.append((mid, src, comp, body if orders is None else orders(body)))
            else:  # a pymavlink message, or a signed / MAVLink 1 frame of a ``fields`` id
                self._decode(data[start:end], mid, src, comp, kind, out, raw)
                continue
            if raw is not None:
                raw.append(data[start:end])
        return out

    def _decode(self, frame: bytes, mid: int, src: int, comp: int, kind, out: list[Frame],
                raw: list[bytes] | None) -> None:
        """Decode ``frame`` with pymavlink into ``out`` (and its bytes into ``raw``); a frame
        pymavlink refuses (bad CRC or signature, undecodable payload) only counts as bad."""
        try:
            msg = self.parser.decode(bytearray(frame))
        except Exception:  # MAVError
            self.bad += 1
            return
        out.append(self._frame(msg, mid, src, comp, kind))
        if raw is not None:
            raw.append(frame)

    def from_message(self, msg) -> Frame | None:
        """The frame of a message pymavlink decoded elsewhere (None for BAD_DATA), with the
        body :meth:`read` gives for its id."""
        if msg.get_type() == "BAD_DATA":
            return None
        mid = msg.get_msgId()
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if mid not in self._kind:
            return (mid, src, comp, None)
        return self._frame(msg, mid, src, comp, self._kind[mid])

    def _frame(self, msg, mid: int, src: int, comp: int, kind) -> Frame:
        if kind is None:
            return (mid, src, comp, msg)
        return (mid, src, comp, tuple(getattr(msg, f) for f in self._fields[mid]))

"""Step over the MAVLink frames of one UDP datagram, decoding only the ones a reader uses.

A lockstep ground station receives about five telemetry frames per vehicle per outer tick and
uses two or three of them; pymavlink's parser decodes (and files) every one. A
:class:`FrameReader` walks a datagram by the frames' length bytes instead, exactly as
pymavlink's robust parser delimits them, and decodes only the wanted message ids. The SITL
vehicle reads its links with it too (:class:`sitl.mavlink.endpoint.Endpoint`: every id of the
dialect
wanted, its setpoints and grants as ``fields``):

* ``fields`` ids (messages made only of scalar fields, e.g. LOCAL_POSITION_NED, ATTITUDE):
  CRC checked here (the same CRC-16/MCRF4XX with the message's CRC extra) and unpacked with
  pymavlink's own ``struct`` of the message into a tuple in declaration order, so the values
  are those pymavlink decodes, to the bit (a float32 field becomes the Python float of it);
* ``messages`` ids: decoded by pymavlink's ``MAVLink.decode`` into its message objects.

Signed and MAVLink 1 frames of a wanted id, and every wanted frame while the parser holds a
signing key (so that pymavlink's acceptance rules for unsigned frames apply), go through
pymavlink's ``decode`` whole. Frames of other ids are stepped over without a CRC check and
reported with the body ``None`` (callers count them). Garbage is skipped like pymavlink skips
it: bytes up to the next magic byte (0xFD or 0xFE) are dropped, a frame with a bad CRC or
unknown incompatibility flags is dropped whole, a truncated frame ends the datagram (UDP
datagrams carry whole frames; a parser that waited for the rest would only desynchronise).
:meth:`FrameReader.read` never raises on its input and always moves forward, so it ends.
"""

from __future__ import annotations

import operator
import re
import struct
from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink

try:  # pymavlink's own fast CRC backend (an optional dependency of pymavlink)
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - then every wanted frame is decoded by pymavlink
    _crc16 = None

#: One frame of a datagram: (message id, source system, source component, body). The body is
#: a tuple of field values (``fields`` ids), a pymavlink message (``messages`` ids) or None
#: (a frame of another id, stepped over).
Frame = tuple[int, int, int, object]

_V2, _V1 = 0xFD, 0xFE
_V2_HEADER = struct.Struct("<BBBBBBHB").unpack_from  # after the magic: .. id (low 16, high 8)
_ZEROS = tuple(bytes(k) for k in range(256))  # padding of trailing-zero truncated payloads
_ABSENT = object()  # kind of an id not wanted: stepped over
_MAGIC = re.compile(b"[\xfd\xfe]")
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
            self._kind[mid] = (cls.unpacker, cls.unpacker.size, bytes((cls.crc_extra,)),
                               orders, cls.fieldnames)

    def read(self, data: bytes, raw: list[bytes] | None = None) -> list[Frame]:
        """The frames of one datagram (``bytes``), in order (bad frames and garbage left out).

        ``raw``, if given, gets the bytes of each returned frame (e.g. for a ``.tlog``).
        """
        out: list[Frame] = []
        size = len(data)
        kinds = self._kind
        # With a signing key, pymavlink decides what an unsigned frame is worth: let it decode.
        fast = _crc16 is not None and self.parser.signing.secret_key is None
        i = 0
        while i < size:
            magic = data[i]
            if magic == _V2:
                if i + 12 > size:  # truncated: the rest of the datagram is no frame
                    self.bad += 1
                    break
                length, flags, _, _, src, comp, mid, mid_hi = _V2_HEADER(data, i + 1)
                n = length + (25 if flags & 1 else 12)
                if i + n > size:
                    self.bad += 1
                    break
                if flags & 0xFE:  # unknown incompatibility flag: pymavlink drops the frame
                    self.bad += 1
                    i += n
                    continue
                if mid_hi:
                    mid |= mid_hi << 16
                kind = kinds.get(mid, _ABSENT)
                if kind is not _ABSENT and kind is not None and fast and not flags:
                    # unsigned MAVLink 2 of a ``fields`` id: CRC, unpack, declaration order
                    unpack, csize, extra, orders, _ = kind
                    end = i + n - 2
                    if _crc16(extra, _crc16(data[i + 1:end])) != data[end] | data[end + 1] << 8:
                        self.bad += 1
                        i += n
                        continue
                    if length >= csize:  # longer than we know (newer dialect): truncate
                        body = unpack.unpack_from(data, i + 10)
                    else:  # MAVLink 2 trailing-zero truncation: pad
                        body = unpack.unpack(data[i + 10:end] + _ZEROS[csize - length])
                    out.append((mid, src, comp, body if orders is None else orders(body)))
                    if raw is not None:
                        raw.append(data[i:i + n])
                    i += n
                    continue
            elif magic == _V1:
                n = data[i + 1] + 8 if i + 1 < size else 8
                if i + n > size:
                    self.bad += 1
                    break
                mid, src, comp = data[i + 5], data[i + 3], data[i + 4]
                kind = kinds.get(mid, _ABSENT)
            else:  # garbage: skip to the next magic byte, as pymavlink's robust parser does
                self.bad += 1
                found = _MAGIC.search(data, i + 1)
                i = found.start() if found else size
                continue
            if kind is _ABSENT:
                out.append((mid, src, comp, None))
                if raw is not None:
                    raw.append(data[i:i + n])
            else:  # a pymavlink message, or a signed / MAVLink 1 frame of a ``fields`` id
                self._decode(data[i:i + n], mid, src, comp, kind, out, raw)
            i += n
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

    @staticmethod
    def _frame(msg, mid: int, src: int, comp: int, kind) -> Frame:
        if kind is None:
            return (mid, src, comp, msg)
        return (mid, src, comp, tuple(getattr(msg, f) for f in kind[4]))

"""MAVLink 2 message signing for a swarm: the key file, a link's signing, SETUP_SIGNING.

One secret key per swarm: a file holding the 32 key bytes, raw or as 64 hex digits
(:func:`write_key_file`, ``qswarm keygen FILE``, makes one), given as ``--signing-key FILE`` to
``qswarm sitl``, ``run``, ``gcs`` and ``vehicles``; ``qswarm run`` without it signs with a key
of its own made for the run. With a key every link of every vehicle and station signs what it
sends (pymavlink's signing: SHA-256 over the key, the frame and a 48-bit timestamp in 10 us
units since 2015, its first 6 bytes appended) and accepts only frames signed with the key; an
unsigned frame or a bad signature is refused (counted in the link's ``signing.reject_count``
and ``badsig_count``) except RADIO_STATUS, which the MAVLink signing specification (and PX4)
let a radio inject unsigned. Replays are refused by the per-stream timestamp rule: a frame
must be newer than the last one of its stream (link id, system, component), in one table
that all links of a vehicle share (:func:`sign_link` ``streams``), so a frame captured on one
link is refused on every other; only a frame whose signature holds moves its stream on (a
forged frame with a far-future timestamp cannot lock a stream out).

SETUP_SIGNING (:func:`setup_signing_message`) follows the specification: a vehicle takes a new
key (and its initial timestamp; an all-zero key with a zero timestamp turns signing off) on
every one of its links, but only from a sender allowed to command it, and while it signs only
in a frame signed with its current key.
"""

from __future__ import annotations

import binascii
import os
import secrets
import time
from collections.abc import Iterator, MutableMapping
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from common.errors import ConfigError
from common.mavlink.signatures import SIGN, STREAM, accept_frames, stream_row

KEY_SIZE = 32  #: bytes of a MAVLink 2 signing key
#: unsigned messages a signing link still accepts (the specification's RADIO_STATUS)
UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


def read_key_file(path: str | Path) -> bytes:
    """The key in ``path`` (32 raw bytes or 64 hex digits); :class:`ConfigError` otherwise."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError("--signing-key", str(path), exc.strerror or str(exc)) from None
    if len(data) == KEY_SIZE:
        return data
    text = data.strip()
    try:
        key = binascii.unhexlify(text)
    except (binascii.Error, ValueError):
        key = b""
    if len(key) != KEY_SIZE:
        raise ConfigError("--signing-key", str(path),
                          f"expected {KEY_SIZE} bytes or {2 * KEY_SIZE} hex digits")
    if not any(key):
        raise ConfigError("--signing-key", str(path), "an all-zero key turns signing off")
    return key


def write_key_file(path: str | Path) -> None:
    """A new random key in ``path`` as 64 hex digits, readable by its owner only (mode 0600);
    :class:`ConfigError` if the file exists or cannot be written."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise ConfigError("keygen", str(path), exc.strerror or str(exc)) from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_bytes(KEY_SIZE).hex() + "\n")


def unsigned_line(who: str) -> str:
    """The one line a program says when it runs without a key: what that means."""
    return (f"{who}: MAVLink unsigned: any program that reaches a vehicle's links can command "
            f"it, whatever ids it claims (sign with --signing-key FILE; make one with qswarm "
            f"keygen FILE)")


class StreamTable(MutableMapping):
    """The last timestamp per stream ``(link id, system, component)``: pymavlink's
    ``stream_timestamps`` dict, its values in the :data:`common.mavlink.signatures.STREAM` rows
    :attr:`rows` that the compiled paths read and move on (they add no stream)."""

    def __init__(self, size: int = 8) -> None:
        self.rows = np.zeros(size, STREAM)  #: the table (grows: pass it anew to each call)
        self.rows["stream"] = -1
        self._row: dict[tuple[int, int, int], int] = {}  # stream -> its row

    def __getitem__(self, stream: tuple[int, int, int]) -> int:
        return int(self.rows[self._row[stream]]["stamp"])

    def __setitem__(self, stream: tuple[int, int, int], stamp: int) -> None:
        row = self._row.get(stream)
        if row is None:
            free = np.flatnonzero(self.rows["stream"] < 0)
            if not free.size:
                free = [len(self.rows)]
                self.rows = np.concatenate([self.rows, np.zeros(len(self.rows), STREAM)])
                self.rows["stream"][free[0]:] = -1
            row = self._row[stream] = int(free[0])
            link_id, system, component = stream
            self.rows[row]["stream"] = link_id << 16 | system << 8 | component
        self.rows[row]["stamp"] = stamp

    def __delitem__(self, stream: tuple[int, int, int]) -> None:
        self.rows[self._row.pop(stream)]["stream"] = -1

    def __iter__(self) -> Iterator[tuple[int, int, int]]:
        return iter(list(self._row))

    def __len__(self) -> int:
        return len(self._row)

    def sole(self, system: int, component: int) -> tuple[int, int]:
        """The one stream of ``system``:``component`` (its key in :attr:`rows`, its last
        timestamp); ``(-1, 0)`` if it has none or several."""
        found = None
        for stream, row in self._row.items():
            if stream[1] == system and stream[2] == component:
                if found is not None:
                    return -1, 0
                found = stream, row
        if found is None:
            return -1, 0
        (link_id, _, _), row = found
        return link_id << 16 | system << 8 | component, int(self.rows["stamp"][row])

    def accept(self, signing: LinkSigning, stream: int, stamp: int, frames: int) -> None:
        """``frames`` frames of ``stream`` (a key of :attr:`rows`) that compiled code checked
        accepted on the link of ``signing``, the last with timestamp ``stamp``
        (:func:`common.mavlink.signatures.accept_frames`)."""
        row = stream_row(self.rows, stream)
        if row >= 0:
            accept_frames(signing.record, 0, self.rows, row, stamp, frames)


def _record_field(name: str) -> property:
    return property(lambda self: int(self._rec[name]),
                    lambda self, value: self._rec.__setitem__(name, value))


class LinkSigning(mavlink.MAVLinkSigning):
    """pymavlink's signing state of one link with its key, timestamp and counters in a
    :data:`common.mavlink.signatures.SIGN` record (``record``: an array of one, or one row of a
    larger array, that the compiled paths read and write) and its stream timestamps in a
    :class:`StreamTable`."""

    link_id = _record_field("link_id")
    sig_count = _record_field("sig_count")
    badsig_count = _record_field("badsig_count")
    goodsig_count = _record_field("goodsig_count")
    unsigned_count = _record_field("unsigned_count")
    reject_count = _record_field("reject_count")
    replayed = _record_field("replayed")

    def __init__(self, record: np.ndarray | None = None) -> None:
        self.record = np.zeros(1, SIGN) if record is None else record
        self._rec = self.record[0]  # (a view of the record)
        self._key: bytes | None = None
        #: never sign behind the wall clock (:func:`sign_link`'s ``follow_clock``)
        self.follows_clock = False
        super().__init__()
        self.stream_timestamps = StreamTable()

    @property
    def timestamp(self) -> int:
        """The next frame's timestamp: one more than the last, and on a link that follows the
        clock at least the wall clock's (the signing specification's rule for a sender with
        a clock)."""
        stored = int(self._rec["timestamp"])
        return max(stored, wall_timestamp()) if self.follows_clock else stored

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._rec["timestamp"] = value

    @property
    def secret_key(self) -> bytes | None:
        return self._key

    @secret_key.setter
    def secret_key(self, key: bytes | None) -> None:
        self._key = key
        self._rec["on"] = key is not None
        self._rec["key"] = np.frombuffer(key, np.uint8) if key is not None else 0


#: The signing timestamps' epoch, 2015-01-01 00:00 UTC [s since 1970]; their unit is 10 us.
SIGNING_EPOCH_S = 1420070400


def wall_timestamp() -> int:
    """The wall clock as a signing timestamp."""
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


def _allow_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_OK


def _verified_only(mav) -> None:
    """Make ``mav`` (a pymavlink MAVLink object) refuse a frame not newer than the last of its
    stream (counted in ``signing.replayed``) and move a stream's timestamp on only for a frame
    whose signature holds (pymavlink stores the timestamp before it checks the signature)."""
    check = type(mav).check_signature

    def check_signature(msgbuf, src: int, comp: int) -> bool:
        s = mav.signing
        table = s.stream_timestamps
        stream = (msgbuf[-13], src, comp)
        before = table.get(stream)
        if before is not None and int.from_bytes(msgbuf[-12:-6], "little") <= before:
            s.replayed += 1
            return False
        if check(mav, msgbuf, src, comp):
            return True
        if before is None:
            table.pop(stream, None)
        else:
            table[stream] = before
        return False

    mav.check_signature = check_signature


def sign_link(conn, parser, key: bytes | None, link_id: int,
              initial_timestamp: int | None = None, streams: StreamTable | None = None,
              record: np.ndarray | None = None, follow_clock: bool = False) -> None:
    """Sign everything ``conn`` (a pymavlink connection) sends with ``key`` and accept only
    signed frames in ``parser`` (its reader's decoder, which then shares the connection's
    signing state, a :class:`LinkSigning`); ``key`` None or all zero turns signing off on the
    link. ``streams``: the last timestamp per stream, one table shared by every link of one
    vehicle (None: the link's own); ``record``: where the link's state lives (a
    :data:`common.mavlink.signatures.SIGN` array of one, e.g. a row of the vehicle's array of
    both links; None: its own); ``follow_clock``: never sign behind the wall clock (a
    station: its stream stays current whatever another sender of it did)."""
    if not isinstance(conn.mav.signing, LinkSigning):
        conn.mav.signing = LinkSigning(record)
    if key is None or not any(key):
        conn.disable_signing()
    else:
        conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=_allow_unsigned,
                           initial_timestamp=initial_timestamp or None, link_id=link_id)
        if streams is not None:
            conn.mav.signing.stream_timestamps = streams
        conn.mav.signing.follows_clock = follow_clock
    for mav in (conn.mav, parser):
        if hasattr(mav, "check_signature") and "check_signature" not in mav.__dict__:
            _verified_only(mav)
    if parser is not None:
        parser.signing = conn.mav.signing


def signing_counts(mav) -> dict[str, int]:
    """What a link's signing refused and accepted so far: ``refused`` counts every frame
    refused, ``replayed`` those not newer than their stream's last, ``bad_signature`` the
    others with a signature that does not hold."""
    s = mav.signing
    replayed = getattr(s, "replayed", 0)
    return {"good": s.goodsig_count, "bad_signature": s.badsig_count - replayed,
            "replayed": replayed, "refused": s.reject_count,
            "unsigned_accepted": s.unsigned_count}


def setup_signing_message(msg) -> tuple[bytes | None, int]:
    """The key (None: turn signing off) and initial timestamp of a SETUP_SIGNING message."""
    key = bytes(msg.secret_key)
    if not any(key) and msg.initial_timestamp == 0:
        return None, 0
    if len(key) != KEY_SIZE:
        raise ValueError(f"a signing key is {KEY_SIZE} bytes")
    return key, int(msg.initial_timestamp)

"""MAVLink 2 message signing for a swarm: the key file, a link's signing, SETUP_SIGNING.

One secret key per swarm (``--signing-key FILE`` on ``qswarm sitl``, ``run``, ``gcs`` and
``vehicles``): a file holding the 32 key bytes, raw or as 64 hex digits. With it every link of
every vehicle and station signs what it sends (pymavlink's signing: SHA-256 over the key, the
frame and a 48-bit timestamp in 10 us units since 2015, its first 6 bytes appended) and accepts
only frames signed with the key; an unsigned frame or a bad signature is refused (counted in
the link's ``signing.reject_count`` and ``badsig_count``) except RADIO_STATUS, which the
MAVLink signing specification lets a radio inject unsigned. Replays are refused by the
per-stream timestamp rule (a frame must be newer than the last one of its link id, system and
component).

SETUP_SIGNING (:func:`setup_signing_message`) follows the specification: a vehicle takes a new
key (and its initial timestamp; an all-zero key with a zero timestamp turns signing off) on
every one of its links, but only from a sender allowed to command it, and while it signs only
in a frame signed with its current key.
"""

from __future__ import annotations

import binascii
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from sitl.errors import ConfigError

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


def _allow_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_OK


def sign_link(conn, parser, key: bytes | None, link_id: int,
              initial_timestamp: int | None = None) -> None:
    """Sign everything ``conn`` (a pymavlink connection) sends with ``key`` and accept only
    signed frames in ``parser`` (its reader's decoder, which then shares the connection's
    signing state); ``key`` None or all zero turns signing off on the link."""
    if key is None or not any(key):
        conn.disable_signing()
    else:
        conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=_allow_unsigned,
                           initial_timestamp=initial_timestamp or None, link_id=link_id)
    if parser is not None:
        parser.signing = conn.mav.signing


def signing_counts(mav) -> dict[str, int]:
    """What a link's signing refused and accepted so far."""
    s = mav.signing
    return {"good": s.goodsig_count, "bad_signature": s.badsig_count,
            "refused": s.reject_count, "unsigned_accepted": s.unsigned_count}


def setup_signing_message(msg) -> tuple[bytes | None, int]:
    """The key (None: turn signing off) and initial timestamp of a SETUP_SIGNING message."""
    key = bytes(msg.secret_key)
    if not any(key) and msg.initial_timestamp == 0:
        return None, 0
    if len(key) != KEY_SIZE:
        raise ValueError(f"a signing key is {KEY_SIZE} bytes")
    return key, int(msg.initial_timestamp)

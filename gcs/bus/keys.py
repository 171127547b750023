"""The bus's signatures: every state is signed with its publisher's Ed25519 key.

A bus signs with :class:`SigningKey`: derived from a secret (a station's ``--signing-key``
file, so a station keeps its key across restarts and a layout file can name it), or random
for one session (``qswarm run``'s bus, or a station without a key file). The signed message
binds the key expression (swarm and vehicle), the 72-byte record and the owner's session id
(:func:`message`), so a signature cannot be moved to another vehicle, another payload or
another session. A receiver verifies with the owner's public key (:class:`Verifier`): the
one the station layout pins for the vehicle (:mod:`gcs.bus.stations`), else the one in the
owner's liveliness token.

Ed25519 (RFC 8032) is a signature, not a shared-key tag: verifying a station's states does
not let the verifier sign them. Measured here (``cryptography``, 2 shared cores): about
40 us to sign and 110 us to verify one state on an idle machine, 70-125 us and 260-390 us
under a load of 13.
"""

from __future__ import annotations

import hashlib
import os

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

SIGNATURE_SIZE = 64  #: bytes of an Ed25519 signature
PUBLIC_SIZE = 32  #: bytes of an Ed25519 public key
_DOMAIN = b"qswarm-bus-ed25519\0"  # a bus key is never the MAVLink key itself


class SigningKey:
    """A bus's Ed25519 key: derived from ``secret`` (bytes), or random when None."""

    def __init__(self, secret: bytes | None = None) -> None:
        seed = os.urandom(32) if secret is None else hashlib.sha256(_DOMAIN + secret).digest()
        self._key = Ed25519PrivateKey.from_private_bytes(seed)
        self.public = self._key.public_key().public_bytes_raw()  #: 32 bytes

    def sign(self, message: bytes) -> bytes:
        """The :data:`SIGNATURE_SIZE`-byte signature of ``message``."""
        return self._key.sign(message)


class Verifier:
    """Checks signatures made with the key whose public half is ``public`` (32 bytes; a
    ValueError if it is not one)."""

    def __init__(self, public: bytes) -> None:
        if len(public) != PUBLIC_SIZE:
            raise ValueError(f"an Ed25519 public key is {PUBLIC_SIZE} bytes, got {len(public)}")
        self.public = public
        self._key = Ed25519PublicKey.from_public_bytes(public)

    def verify(self, signature: bytes, message: bytes) -> bool:
        """Whether ``signature`` is this key's signature of ``message``."""
        if len(signature) != SIGNATURE_SIZE:
            return False
        try:
            self._key.verify(signature, message)
        except InvalidSignature:
            return False
        return True


def message(key_expr: str, payload: bytes, owner: bytes) -> bytes:
    """What a state's signature covers: its key expression, its record, its owner's id."""
    return key_expr.encode() + b"\0" + payload + owner

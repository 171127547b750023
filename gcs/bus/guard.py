"""Which received vehicle states the bus accepts: owner, signature, sequence, physics.

A :class:`StateGuard` decides for every decoded state of a neighbour whether it may steer the
swarm, and counts what it drops (:attr:`StateGuard.dropped`, by reason):

* **owner**: vehicle ``S`` is owned by the session whose liveliness token for ``S`` was seen
  first (the token's key ends with the owner's session id and public key, :func:`token_key`);
  with a station layout (``pinned``: the public key each vehicle's station signs with,
  :mod:`gcs.bus.stations`) only a token with that vehicle's key counts. A state is accepted
  only if its attachment names the owner's session (``foreign``); while no token of ``S``
  is seen, none is accepted (``unowned``). When the owner's token goes, the next token's
  session owns ``S`` (a restarted or taking-over station).
* **signature**: the attachment also carries the owner's Ed25519 signature of the key
  expression, the payload and the owner id (:mod:`gcs.bus.keys`); a state without a valid
  one is dropped (``signature``), whoever sends it: a copied attachment signs another record.
* **sequence**: a state must be newer than the last accepted one and at most
  :data:`MAX_SEQ_JUMP` + :data:`MAX_SEQ_RATE_HZ` x the wall time since that one arrived ahead
  of it (``old``, ``seq_jump``: a publisher silent for a while comes back with its count
  moved on, a forged count is far beyond); after the owner changes to another session any
  sequence number starts again (a session that comes back, e.g. through a restarted router,
  goes on in sequence). A state this bus asked its owner for by number (a lockstep
  station's missed tick, :meth:`StateGuard.check_asked`) and older than the last accepted
  one is checked for owner, signature and sane fields alone: it fills the history, never the
  record.
* **physics**: finite fields, ``t_s >= 0``, speed at most ``max_speed_mps``, and a position at
  most ``max_speed_mps`` x the elapsed time (the larger of the states' sim times and their
  arrival times) + :data:`JUMP_MARGIN_M` from the last accepted one (``physics``).

A neighbour whose states are all dropped for the sequence jump or physics rules does not
freeze its record: once :data:`RESYNC_AFTER` signed states in a row from its owner were
dropped and each of them was consistent (by those same rules) with the one before, the latest
is accepted (counted in ``resync``). An old state (a replay of the owner's own signed states)
never counts toward that, nor does a state of another session or with a bad signature.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from gcs.bus.codec import VehicleState
from gcs.bus.keys import PUBLIC_SIZE, SIGNATURE_SIZE, SigningKey, Verifier, message

#: A state more than this many sequence numbers ahead of the last accepted one (plus
#: :data:`MAX_SEQ_RATE_HZ` per wall second since it arrived) is dropped.
MAX_SEQ_JUMP = 500
#: Sequence numbers a publisher may use per wall second (a lockstep station runs ticks many
#: times faster than real time) [1/s].
MAX_SEQ_RATE_HZ = 2000.0
#: Slack added to the reachable distance between two states [m] (telemetry noise, rounding).
JUMP_MARGIN_M = 2.0
#: Default bound on a vehicle's speed [m/s] (a Qdrone cruises at 5 m/s).
MAX_SPEED_MPS = 25.0
#: Dropped states in a row, each consistent with the previous one, before a resync.
RESYNC_AFTER = 25
ZID_SIZE = 16  #: bytes of a session id in an attachment
#: bytes of an attachment: the owner's session id, then its signature
ATTACHMENT_SIZE = ZID_SIZE + SIGNATURE_SIZE
REASONS = ("unowned", "foreign", "signature", "old", "seq_jump", "physics", "resync")


def token_key(alive_key: str, zid: str, public: bytes) -> str:
    """The liveliness token of a vehicle held by session ``zid`` signing with ``public``."""
    return f"{alive_key}/{zid}/{public.hex()}"


def parse_token(key_expr: str) -> tuple[int, bytes, bytes]:
    """``(sysid, zid, public key)`` of a token's key expression; ValueError if it is none."""
    parts = key_expr.split("/")
    if len(parts) != 7 or len(parts[6]) != 2 * PUBLIC_SIZE:
        raise ValueError(f"not a vehicle token: {key_expr}")
    return int(parts[3]), zid_bytes(parts[5]), bytes.fromhex(parts[6])


def zid_bytes(zid: str) -> bytes:
    """A session id (hex text, up to 32 digits) as :data:`ZID_SIZE` bytes."""
    return bytes.fromhex(zid.rjust(2 * ZID_SIZE, "0"))[-ZID_SIZE:]


def attachment(key_expr: str, payload: bytes, owner: bytes, key: SigningKey) -> bytes:
    """What a publisher attaches to a state: its session id and its signature."""
    return owner + key.sign(message(key_expr, payload, owner))


@dataclass(slots=True)
class _Track:
    """What the guard knows of one vehicle."""

    #: token holders (session id, its key), the first owns the vehicle
    owners: list[tuple[bytes, Verifier]] = field(default_factory=list)
    last: VehicleState | None = None  #: the last accepted state
    last_zid: bytes = b""  #: the session that owned the vehicle then
    last_s: float = 0.0  #: its arrival [monotonic s]
    rejected: VehicleState | None = None  #: the last state dropped by the seq/physics rules
    rejected_s: float = 0.0
    run: int = 0  #: consistent dropped states in a row


class StateGuard:
    """The acceptance rules of the module docstring for the vehicles of one bus; ``pinned``:
    the public key that owns each vehicle listed (a station layout), None: the first
    token's."""

    def __init__(self, pinned: Mapping[int, bytes] | None = None,
                 max_speed_mps: float = MAX_SPEED_MPS) -> None:
        self.pinned = dict(pinned or {})
        self.max_speed_mps = max_speed_mps
        self.dropped = dict.fromkeys(REASONS, 0)
        self._tracks: dict[int, _Track] = {}

    def _track(self, sysid: int) -> _Track:
        track = self._tracks.get(sysid)
        if track is None:
            track = self._tracks[sysid] = _Track()
        return track

    # -- owners
    def may_own(self, sysid: int, public: bytes) -> bool:
        """Whether a session signing with ``public`` may own ``sysid`` (the layout's key,
        or any key without a layout)."""
        return not self.pinned or self.pinned.get(sysid) == public

    def token(self, sysid: int, zid: bytes, public: bytes, present: bool) -> bool:
        """A liveliness token of ``sysid`` held by ``zid`` signing with ``public`` appeared
        (``present``) or went; whether the vehicle's owner changed. A token whose key may not
        own the vehicle (:meth:`may_own`) is ignored: False."""
        if not self.may_own(sysid, public):
            return False
        track = self._track(sysid)
        before = self.owner(sysid)
        held = [i for i, (z, v) in enumerate(track.owners) if z == zid and v.public == public]
        if present and not held:
            track.owners.append((zid, Verifier(public)))
        elif not present and held:
            del track.owners[held[0]]
        if self.owner(sysid) != before:
            track.run, track.rejected = 0, None
            return True
        return False

    def owner(self, sysid: int) -> bytes | None:
        """The session that owns ``sysid`` now (None: no token seen)."""
        track = self._tracks.get(sysid)
        return track.owners[0][0] if track is not None and track.owners else None

    def owned(self) -> set[int]:
        """The vehicles some session holds a token of."""
        return {sysid for sysid, track in self._tracks.items() if track.owners}

    def claimants(self, sysid: int) -> int:
        """How many sessions hold a token of ``sysid`` (that may own it)."""
        track = self._tracks.get(sysid)
        return 0 if track is None else len(track.owners)

    # -- states
    def check(self, state: VehicleState, key_expr: str, payload: bytes,
              attached: bytes | None, now_s: float) -> bool:
        """Whether to accept ``state`` (decoded from ``payload`` on ``key_expr``, sent with
        ``attached``) arriving at ``now_s`` [monotonic s]; a drop is counted."""
        track = self._track(state.sysid)
        reason = self._source(track, key_expr, payload, attached)
        if reason is None:
            restarted = track.last_zid != track.owners[0][0]  # another session's count
            reason = self._plausible(track.last, track.last_s, state, now_s, restarted)
        if reason is None:
            self.accepted(state, now_s)
            return True
        if reason in ("seq_jump", "physics"):
            follows = (track.rejected is not None and self._plausible(
                track.rejected, track.rejected_s, state, now_s, False) is None)
            track.run = track.run + 1 if follows else 1
            track.rejected, track.rejected_s = state, now_s
            if track.run >= RESYNC_AFTER and _sane(state, self.max_speed_mps):
                self.dropped["resync"] += 1
                self.accepted(state, now_s)
                return True
        self.dropped[reason] += 1
        return False

    def check_asked(self, state: VehicleState, key_expr: str, payload: bytes,
                    attached: bytes | None) -> bool:
        """Whether to take ``state``, older than the last accepted one, as the answer to a
        query for exactly its number (:meth:`gcs.bus.Bus.wait_seq`): it must come from the
        owner, signed, with sane fields; the sequence and jump rules do not apply (it goes
        into the history alone and does not move the record on). A drop is counted."""
        track = self._track(state.sysid)
        reason = self._source(track, key_expr, payload, attached)
        if reason is None and not _sane(state, self.max_speed_mps):
            reason = "physics"
        if reason is None:
            return True
        self.dropped[reason] += 1
        return False

    def accepted(self, state: VehicleState, now_s: float) -> None:
        """Record ``state`` as the vehicle's last accepted one (own states go here directly)."""
        track = self._track(state.sysid)
        track.last, track.last_s = state, now_s
        track.last_zid = track.owners[0][0] if track.owners else b""
        track.run, track.rejected = 0, None

    def _source(self, track: _Track, key_expr: str, payload: bytes,
                attached: bytes | None) -> str | None:
        """Why the sender may not speak for the vehicle (None: it may)."""
        if not track.owners:
            return "unowned"
        owner, verifier = track.owners[0]
        if attached is None or attached[:ZID_SIZE] != owner:
            return "foreign"
        if len(attached) != ATTACHMENT_SIZE or not verifier.verify(
                attached[ZID_SIZE:], message(key_expr, payload, owner)):
            return "signature"
        return None

    def _plausible(self, last: VehicleState | None, last_s: float, state: VehicleState,
                   now_s: float, restarted: bool) -> str | None:
        """Why ``state`` cannot follow ``last`` (None: it can)."""
        if not _sane(state, self.max_speed_mps):
            return "physics"
        if last is None:
            return None
        if not restarted:
            if state.seq <= last.seq:
                return "old"
            if state.seq - last.seq > MAX_SEQ_JUMP + MAX_SEQ_RATE_HZ * max(now_s - last_s, 0.0):
                return "seq_jump"
        elapsed = max(state.t_s - last.t_s, now_s - last_s, 0.0)
        dx, dy, dz = state.x_m - last.x_m, state.y_m - last.y_m, state.z_m - last.z_m
        if math.sqrt(dx * dx + dy * dy + dz * dz) > self.max_speed_mps * elapsed + JUMP_MARGIN_M:
            return "physics"
        return None


def _sane(state: VehicleState, max_speed_mps: float) -> bool:
    """Finite fields, a non-negative time and a speed within the bound."""
    _, _, t, x, y, z, vx, vy, vz, yaw, _ = state
    if not math.isfinite(t + x + y + z + vx + vy + vz + yaw) or t < 0.0:
        return False
    return vx * vx + vy * vy + vz * vz <= max_speed_mps * max_speed_mps

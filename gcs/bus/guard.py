"""Which received vehicle states the bus accepts: owner, sequence, physics, signature.

A :class:`StateGuard` decides for every decoded state of a neighbour whether it may steer the
swarm, and counts what it drops (:attr:`StateGuard.dropped`, by reason):

* **owner**: vehicle ``S`` is owned by the session whose liveliness token for ``S`` was seen
  first (the token's key ends with the owner's session id, :func:`token_key`); a state is
  accepted only if its attachment names that session (``foreign``); while no token of ``S``
  is seen, none is accepted (``unowned``). When the owner's token goes, the next token's
  session owns ``S`` (a restarted or taking-over station).
* **signature** (a bus key, :func:`bus_key`): the attachment also carries an HMAC-SHA256 tag
  of the key expression, the payload and the owner id; a state without a valid tag is dropped
  (``signature``) whoever sends it.
* **sequence**: a state must be newer than the last accepted one and at most
  :data:`MAX_SEQ_JUMP` + :data:`MAX_SEQ_RATE_HZ` x the wall time since that one arrived ahead
  of it (``old``, ``seq_jump``: a publisher silent for a while comes back with its count
  moved on, a forged count is far beyond); after the owner changes any sequence number starts
  again.
* **physics**: finite fields, ``t_s >= 0``, speed at most ``max_speed_mps``, and a position at
  most ``max_speed_mps`` x the elapsed time (the larger of the states' sim times and their
  arrival times) + :data:`JUMP_MARGIN_M` from the last accepted one (``physics``).

A neighbour whose states are all dropped for the sequence or physics rules does not freeze
its record: once :data:`RESYNC_AFTER` states in a row from its owner were dropped and each of
them was consistent (by those same rules) with the one before, the latest is accepted
(counted in ``resync``). Forged states from another session never count toward that.
"""

from __future__ import annotations

import hashlib
import hmac
import math
from dataclasses import dataclass, field

from gcs.bus.codec import VehicleState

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
TAG_SIZE = 16  #: bytes of the HMAC-SHA256 tag kept
REASONS = ("unowned", "foreign", "signature", "old", "seq_jump", "physics", "resync")


def bus_key(secret: bytes) -> bytes:
    """The bus's HMAC key derived from a swarm's signing key (not the MAVLink key itself)."""
    return hashlib.sha256(b"qswarm-bus\0" + secret).digest()


def token_key(alive_key: str, zid: str) -> str:
    """The liveliness token of a vehicle held by session ``zid``."""
    return f"{alive_key}/{zid}"


def zid_bytes(zid: str) -> bytes:
    """A session id (hex text, up to 32 digits) as :data:`ZID_SIZE` bytes."""
    return bytes.fromhex(zid.rjust(2 * ZID_SIZE, "0"))[-ZID_SIZE:]


def attachment(key_expr: str, payload: bytes, owner: bytes, key: bytes | None) -> bytes:
    """What a publisher attaches to a state: its session id and, with a bus key, the tag."""
    if key is None:
        return owner
    return owner + _tag(key, key_expr, payload, owner)


def _tag(key: bytes, key_expr: str, payload: bytes, owner: bytes) -> bytes:
    return hmac.new(key, key_expr.encode() + b"\0" + payload + owner,
                    hashlib.sha256).digest()[:TAG_SIZE]


@dataclass(slots=True)
class _Track:
    """What the guard knows of one vehicle."""

    owners: list[bytes] = field(default_factory=list)  #: token holders, the first owns it
    last: VehicleState | None = None  #: the last accepted state
    last_s: float = 0.0  #: its arrival [monotonic s]
    rejected: VehicleState | None = None  #: the last state dropped by the seq/physics rules
    rejected_s: float = 0.0
    run: int = 0  #: consistent dropped states in a row
    restarted: bool = False  #: the owner changed: any sequence number is accepted next


class StateGuard:
    """The acceptance rules of the module docstring for the vehicles of one bus."""

    def __init__(self, key: bytes | None = None, max_speed_mps: float = MAX_SPEED_MPS) -> None:
        self.key = key
        self.max_speed_mps = max_speed_mps
        self.dropped = dict.fromkeys(REASONS, 0)
        self._tracks: dict[int, _Track] = {}

    def _track(self, sysid: int) -> _Track:
        track = self._tracks.get(sysid)
        if track is None:
            track = self._tracks[sysid] = _Track()
        return track

    # -- owners
    def token(self, sysid: int, zid: bytes, present: bool) -> bool:
        """A liveliness token of ``sysid`` held by ``zid`` appeared (``present``) or went;
        whether the vehicle's owner changed."""
        track = self._track(sysid)
        before = track.owners[0] if track.owners else None
        if present and zid not in track.owners:
            track.owners.append(zid)
        elif not present and zid in track.owners:
            track.owners.remove(zid)
        after = track.owners[0] if track.owners else None
        if after != before:
            track.restarted = True
            track.run, track.rejected = 0, None
            return True
        return False

    def owner(self, sysid: int) -> bytes | None:
        """The session that owns ``sysid`` now (None: no token seen)."""
        track = self._tracks.get(sysid)
        return track.owners[0] if track is not None and track.owners else None

    def owned(self) -> set[int]:
        """The vehicles some session holds a token of."""
        return {sysid for sysid, track in self._tracks.items() if track.owners}

    def claimants(self, sysid: int) -> int:
        """How many sessions hold a token of ``sysid``."""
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
            reason = self._plausible(track.last, track.last_s, state, now_s, track.restarted)
        if reason is None:
            self.accepted(state, now_s)
            return True
        if reason in ("old", "seq_jump", "physics"):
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

    def accepted(self, state: VehicleState, now_s: float) -> None:
        """Record ``state`` as the vehicle's last accepted one (own states go here directly)."""
        track = self._track(state.sysid)
        track.last, track.last_s, track.restarted = state, now_s, False
        track.run, track.rejected = 0, None

    def _source(self, track: _Track, key_expr: str, payload: bytes,
                attached: bytes | None) -> str | None:
        """Why the sender may not speak for the vehicle (None: it may)."""
        if not track.owners:
            return "unowned"
        if attached is None or len(attached) < ZID_SIZE:
            return "foreign"
        owner = attached[:ZID_SIZE]
        if owner != track.owners[0]:
            return "foreign"
        if self.key is not None:
            tag = attached[ZID_SIZE:]
            if len(tag) != TAG_SIZE or not hmac.compare_digest(
                    tag, _tag(self.key, key_expr, payload, owner)):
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

"""The neighbour-state bus: vehicle states and swarm membership over Eclipse Zenoh.

Every agent publishes its own vehicle's state and subscribes to its guide's and
neighbours' states here, never calling another agent directly, so the same code runs with
all agents in one process, one per process, or one per machine (see ``docs/bus.md``).

The keys and the 72-byte record are in :mod:`gcs.bus.codec`, the Zenoh configuration in
:mod:`gcs.bus.config`.

Semantics:

* **Latest state.** A subscriber keeps only the newest state per vehicle, by ``seq``; an
  older or repeated one is dropped. Every received state passes :class:`gcs.bus.guard.StateGuard`
  first: it must come from the session that owns the vehicle (the first liveliness token
  seen whose key may own it), carry that session's signature (every state is signed,
  :mod:`gcs.bus.keys`), follow the last one in sequence (at most
  :data:`gcs.bus.guard.MAX_SEQ_JUMP` ahead, more after a silence) and be physically
  possible; drops are counted in :attr:`Bus.dropped`. When the owner changes (its token
  went: a restarted publisher counts from 0 again), the next state is accepted whatever its
  ``seq``. An own vehicle's states come from :meth:`Bus.publish` only: one received from
  another session is dropped (``foreign``). The last state of a vanished vehicle is kept
  (its last known position still matters). The last :data:`HISTORY` accepted states per
  vehicle are also kept by ``seq``, so a lockstep station can ask for exactly tick ``k``
  (:meth:`Bus.wait_seq`) even when a faster neighbour has already published ``k + 1``.
* **Staleness** is measured on one of two time bases, chosen per bus: ``"sim"`` (lockstep):
  age = caller's sim time - the state's ``t_s``; ``"wall"`` (realtime): age =
  ``time.monotonic()`` given by the caller - the monotonic time the state was received.
* **Liveliness.** Each own vehicle holds a token; :meth:`Bus.alive` is the set of vehicles
  whose token is seen. A killed process's token vanishes in milliseconds (its socket
  closes); a hung one's after the link lease, set to :data:`LEASE_MS` (about 1 s).
* **No state is lost at start.** Zenoh keeps no history (a put before the subscriber is
  matched is dropped), so each own vehicle also serves its last :data:`HISTORY` states on a
  queryable (the last one, or the one numbered ``seq`` when the query's parameters say
  ``seq=k``); a new subscription queries the last one, :meth:`Bus.wait_for` re-queries
  missing vehicles every 0.1 s and :meth:`Bus.wait_seq` asks for the missing number. A
  lockstep station that starts late needs this: the owner moves on to ``k + 1`` as soon as
  it has the late station's state ``k``, perhaps before the late station had the owner's
  ``k``. A state answering such a question, older than the last one accepted, goes into
  the history alone (the owner's signature checked, not the sequence: it does not move the
  record on, :meth:`gcs.bus.guard.StateGuard.check_asked`).

Concurrency: Zenoh's default (indirect) callbacks on Zenoh's threads, a lock around the
tables; no asyncio. Publishers are *express* (sent at once, not batched with later puts) and
reach other sessions only (on the ``"sim"`` time base, i.e. lockstep, with congestion
control BLOCK: a full queue delays a put instead of dropping a state that a lockstep station
waits for; on ``"wall"`` DROP, the next state supersedes it); a bus that also subscribes to
its own vehicles records their states in :meth:`Bus.publish` itself, decoded from the same
payload, so a station waiting for its own agents' states never waits on a thread hop. A state
goes out (signed and put) only while the session has a link to some router or peer (with
none, a put reaches nobody); the queryable signs such a state when it is asked for it. The
session is always closed by :meth:`Bus.close` / ``with`` (an unclosed session with callbacks
hangs the process at exit).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Literal

import zenoh

from gcs.bus import guard
from gcs.bus.codec import (
    DEFAULT_SWARM,
    KNOWN_FLAGS,
    PROTOCOL_VERSION,
    WIRE,
    DecodeError,
    VehicleState,
    alive_key,
    check_swarm,
    check_sysid,
    state_key,
)
from gcs.bus.config import open_session
from gcs.bus.keys import SigningKey

logger = logging.getLogger(__name__)

_REQUERY_S = 0.1
_QUERY_TIMEOUT_S = 1.0
#: States kept per vehicle by sequence number, for :meth:`Bus.wait_seq` (lockstep).
HISTORY = 16


class Bus:
    """Publish own vehicles' states and track neighbours' latest states and liveliness.

    ``own``: the sysids this process publishes (each gets a publisher, a queryable serving
    its last :data:`HISTORY` states and a liveliness token). ``time_base``: ``"wall"`` or
    ``"sim"``, how :meth:`age_s` and :meth:`is_stale` measure age (module docstring).
    ``on_state``: called as ``on_state(state, received_s)`` for every accepted newer state,
    on a Zenoh thread (an own vehicle's state: in :meth:`publish`'s thread) (keep it quick).
    Use as a context manager; the session is always closed. ``key``: the secret the bus's
    signing key is derived from (a station's ``--signing-key`` file; None: a random key for
    this session, :class:`gcs.bus.keys.SigningKey`); ``pinned``: the public key each listed
    vehicle's states must be signed with (a station layout, :mod:`gcs.bus.stations`; None:
    the key in its owner's liveliness token); ``max_speed_mps``: the physical bound a
    received state must keep.
    """

    def __init__(
        self,
        config: zenoh.Config,
        *,
        swarm: str = DEFAULT_SWARM,
        own: Iterable[int] = (),
        time_base: Literal["wall", "sim"] = "wall",
        on_state: Callable[[VehicleState, float], None] | None = None,
        key: bytes | None = None,
        pinned: Mapping[int, bytes] | None = None,
        max_speed_mps: float = guard.MAX_SPEED_MPS,
    ) -> None:
        if time_base not in ("wall", "sim"):
            raise ValueError(f"time_base is 'wall' or 'sim', got {time_base!r}")
        self.swarm = check_swarm(swarm)
        self.own = frozenset(check_sysid(s) for s in own)
        self.time_base = time_base
        self._congestion = (zenoh.CongestionControl.BLOCK if time_base == "sim"
                            else zenoh.CongestionControl.DROP)
        self.rejected = 0  #: received payloads that did not decode (logged, then dropped)
        self._key = SigningKey(key)
        self.public = self._key.public  #: the public key this bus's states verify with
        self._guard = guard.StateGuard(pinned, max_speed_mps)
        self._on_state = on_state
        self._cond = threading.Condition()
        self._latest: dict[int, tuple[VehicleState, float]] = {}
        #: per vehicle, the last HISTORY accepted states, state k in slot k % HISTORY
        self._history: dict[int, list[VehicleState | None]] = {}
        #: per own vehicle, the last HISTORY published (seq, payload, attachment or None),
        #: state k in slot k % HISTORY: served by the queryable
        self._served: dict[int, list[tuple[int, bytes, bytes | None] | None]] = {}
        self._last_seq: dict[int, int] = {}
        self._subscribers: dict[int, zenoh.Subscriber] = {}
        self._session = open_session(config)
        self.zid = str(self._session.zid())  #: this session's id (owner of its vehicles)
        self._owner = guard.zid_bytes(self.zid)
        try:
            self._declare()
        except BaseException:
            self._session.close()
            raise

    def _declare(self) -> None:
        liveliness = self._session.liveliness()
        self._alive_sub = liveliness.declare_subscriber(
            f"qswarm/{self.swarm}/vehicle/*/alive/*/*", self._on_alive, history=True
        )
        self._publishers = {}
        self._keys: dict[int, str] = {}  # own sysid -> its state's key expression
        self._entities: list[object] = []  # held so that they stay declared
        for sysid in sorted(self.own):
            key = self._keys[sysid] = state_key(self.swarm, sysid)
            self._served[sysid] = [None] * HISTORY
            # express: sent at once, not batched; REMOTE: this session's own subscribers get
            # the state from publish_values directly (no hop through Zenoh's callback thread);
            # sim time (lockstep): BLOCK, a put waits for queue space rather than dropping a
            # state every lockstep station waits for; wall time: DROP, the next state wins
            self._publishers[sysid] = self._session.declare_publisher(
                key, express=True, allowed_destination=zenoh.Locality.REMOTE,
                congestion_control=self._congestion,
            )
            self._entities.append(
                self._session.declare_queryable(
                    key, lambda query, sysid=sysid: self._on_query(sysid, query)
                )
            )
            self._entities.append(liveliness.declare_token(
                guard.token_key(alive_key(self.swarm, sysid), self.zid, self.public)))

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the session (undeclares everything); safe to call twice."""
        if not self._session.is_closed():
            self._session.close()

    # -- publishing

    def publish(self, state: VehicleState) -> None:
        """Put one own vehicle's state; ``seq`` must exceed the last one published."""
        self.publish_values(state.sysid, state.seq, state.t_s, state.x_m, state.y_m, state.z_m,
                            state.vx_mps, state.vy_mps, state.vz_mps, state.yaw_rad,
                            int(state.flags))

    def publish_values(self, sysid: int, seq: int, t_s: float, x_m: float, y_m: float,
                       z_m: float, vx_mps: float, vy_mps: float, vz_mps: float,
                       yaw_rad: float, flags: int) -> VehicleState | None:
        """:meth:`publish` of the fields of a :class:`VehicleState` (in its order), without
        building one for the wire: the station's per-tick path. The same checks: an own
        ``sysid``, ``seq`` above the last one, known ``flags`` bits. Returns the state as
        this bus took it, if it tracks ``sysid`` (:meth:`subscribe`), else None."""
        publisher = self._publishers.get(sysid)
        if publisher is None:
            raise ValueError(f"vehicle {sysid} is not one of this bus's own {set(self.own)}")
        last = self._last_seq.get(sysid, -1)
        if not last < seq < 2**32:
            raise ValueError(f"vehicle {sysid}: seq {seq} after {last}")
        if flags & ~KNOWN_FLAGS:
            raise ValueError(f"unknown flag bits {flags:#x}")
        payload = WIRE.pack(PROTOCOL_VERSION, sysid, seq, t_s, x_m, y_m, z_m, vx_mps, vy_mps,
                             vz_mps, yaw_rad, flags)
        self._last_seq[sysid] = seq
        if self.connected():
            attached = guard.attachment(self._keys[sysid], payload, self._owner, self._key)
            publisher.put(payload, attachment=attached)
        else:  # (no router or peer: a put reaches nobody) signed only if a query asks for it
            attached = None
        self._served[sysid][seq % HISTORY] = (seq, payload, attached)
        if sysid not in self._subscribers:
            return None
        state = VehicleState.checked(sysid, seq, t_s, x_m, y_m, z_m, vx_mps, vy_mps, vz_mps,
                                     yaw_rad, flags)
        self._accept(sysid, state, own=True)  # delivered to this bus as a remote one would be
        return state

    def _on_query(self, sysid: int, query: zenoh.Query) -> None:
        """Serve own ``sysid``'s last state, or the one numbered ``seq`` (the query's
        parameter) while it is among the last :data:`HISTORY`; nothing if it is not."""
        last = self._last_seq.get(sysid)
        if last is None:
            return
        asked = query.parameters.get("seq")
        seq = last if asked is None or not asked.isdigit() else int(asked)
        slot = self._served[sysid][seq % HISTORY]
        if slot is None or slot[0] != seq:
            return
        _, payload, attached = slot
        key = self._keys[sysid]
        if attached is None:
            attached = guard.attachment(key, payload, self._owner, self._key)
        query.reply(key, payload, attachment=attached)

    # -- subscribing

    def subscribe(self, sysids: Iterable[int]) -> None:
        """Track the latest states of ``sysids`` (own ones included: delivered locally)."""
        for sysid in sorted({check_sysid(s) for s in sysids} - self._subscribers.keys()):
            key = state_key(self.swarm, sysid)
            self._subscribers[sysid] = self._session.declare_subscriber(
                key, lambda sample, sysid=sysid: self._on_sample(sysid, sample)
            )
            self._query(sysid)

    def _query(self, sysid: int, seq: int | None = None) -> None:
        """Ask ``sysid``'s owner for its last state, or for the one numbered ``seq``."""
        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                self._on_sample(sysid, reply.ok, asked=seq)

        key = state_key(self.swarm, sysid)
        self._session.get(key if seq is None else f"{key}?seq={seq}", on_reply,
                          timeout=_QUERY_TIMEOUT_S)

    def _on_sample(self, sysid: int, sample: zenoh.Sample, asked: int | None = None) -> None:
        payload = sample.payload.to_bytes()
        try:
            state = VehicleState.decode(payload)
            if state.sysid != sysid:
                raise DecodeError(f"state of vehicle {state.sysid} on vehicle {sysid}'s key")
        except DecodeError as exc:
            with self._cond:
                self.rejected += 1
                rejected = self.rejected
            if rejected == 1 or rejected % 1000 == 0:
                logger.warning("%s: %s (%d rejected so far)", sample.key_expr, exc, rejected)
            return
        attached = None if sample.attachment is None else sample.attachment.to_bytes()
        if sysid in self.own:  # only publish() speaks for an own vehicle
            if attached is None or attached[:guard.ZID_SIZE] != self._owner:
                with self._cond:  # (its own queryable's reply is no news: ignored)
                    self._guard.dropped["foreign"] += 1
            return
        self._accept(sysid, state, payload=payload, key_expr=str(sample.key_expr),
                     attached=attached, asked=asked)

    def _accept(self, sysid: int, state: VehicleState, *, own: bool = False,
                payload: bytes = b"", key_expr: str = "", attached: bytes | None = None,
                asked: int | None = None) -> None:
        """Record a decoded state of ``sysid`` if the guard lets it in (``own``: this bus
        published it; ``asked``: the number this bus queried for, :meth:`_query`)."""
        received_s = time.monotonic()
        with self._cond:
            if asked is not None and state.seq == asked and self._missed(sysid, asked):
                if self._guard.check_asked(state, key_expr, payload, attached):
                    self._history[sysid][asked % HISTORY] = state
                    self._cond.notify_all()
                return
            if own:
                self._guard.accepted(state, received_s)
            elif not self._guard.check(state, key_expr, payload, attached, received_s):
                dropped = sum(self._guard.dropped.values())
                if dropped == 1 or dropped % 1000 == 0:
                    logger.warning("vehicle %d: state %d dropped (%s so far)", sysid, state.seq,
                                   self.dropped)
                return
            self._latest[sysid] = (state, received_s)
            history = self._history.get(sysid)
            if history is None:
                history = self._history[sysid] = [None] * HISTORY
            history[state.seq % HISTORY] = state
            if self._cond._waiters:  # (none, when this thread published it and waits later)
                self._cond.notify_all()
        if self._on_state is not None:
            try:
                self._on_state(state, received_s)
            except Exception:
                logger.exception("on_state callback failed for vehicle %d", sysid)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            sysid, zid, public = guard.parse_token(str(sample.key_expr))
            check_sysid(sysid)
        except ValueError:
            logger.warning("ignoring liveliness token %s", sample.key_expr)
            return
        present = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if not self._guard.may_own(sysid, public):
                if present:
                    logger.warning("vehicle %d: ignoring the claim of session %s: its key "
                                   "is not the vehicle's station's", sysid, zid.hex())
                return
            self._guard.token(sysid, zid, public, present)
            claimants = self._guard.claimants(sysid)
            self._cond.notify_all()
        if present and claimants > 1:
            logger.warning("vehicle %d: %d sessions claim it; the first one's states count",
                           sysid, claimants)

    # -- queries

    def latest(self, sysid: int) -> VehicleState | None:
        """The newest state received from ``sysid``, or None if none yet."""
        with self._cond:
            entry = self._latest.get(sysid)
        return None if entry is None else entry[0]

    def age_s(self, sysid: int, now_s: float) -> float | None:
        """Age of ``sysid``'s latest state [s], None if none; ``now_s`` on the time base.

        ``time_base="sim"``: ``now_s`` is the caller's sim time, age = now_s - state.t_s.
        ``time_base="wall"``: ``now_s`` is ``time.monotonic()``, age = now_s - receive time.
        """
        with self._cond:
            entry = self._latest.get(sysid)
        if entry is None:
            return None
        state, received_s = entry
        return now_s - (state.t_s if self.time_base == "sim" else received_s)

    def is_stale(self, sysid: int, now_s: float, max_age_s: float) -> bool:
        """True if ``sysid`` has no state or its latest is older than ``max_age_s``."""
        age = self.age_s(sysid, now_s)
        return age is None or age > max_age_s

    def alive(self) -> set[int]:
        """The sysids whose liveliness token is currently seen (own ones included)."""
        with self._cond:
            return self._alive_now()

    def _alive_now(self) -> set[int]:
        return self._guard.owned()

    def connected(self) -> bool:
        """Whether this session has a link to some router or peer. While it has none (a
        restarted router, a cut cable) every remote token is gone because this end is cut
        off, not because the vehicles went; a client session reconnects by itself, its
        vehicles' tokens come back and their states go on in sequence."""
        info = self._session.info
        return bool(list(info.routers_zid()) or list(info.peers_zid()))

    @property
    def dropped(self) -> dict[str, int]:
        """Received states the guard dropped, by reason (:data:`gcs.bus.guard.REASONS`)."""
        with self._cond:
            return dict(self._guard.dropped)

    def claimants(self, sysid: int) -> int:
        """How many sessions claim ``sysid`` now (liveliness tokens whose key may own it)."""
        with self._cond:
            return self._guard.claimants(sysid)

    def owner(self, sysid: int) -> str | None:
        """The session id that owns ``sysid`` now (its first liveliness token), or None."""
        with self._cond:
            zid = self._guard.owner(sysid)
        return None if zid is None else zid.hex()

    def wait_for(
        self,
        sysids: Iterable[int],
        timeout_s: float,
        *,
        need: Literal["state", "alive"] = "state",
    ) -> bool:
        """Block until every one of ``sysids`` has a state (or is alive); False on timeout.

        For states the sysids must be subscribed; missing ones are re-queried every 0.1 s,
        so a state put before this bus's subscription was matched is still obtained.
        """
        wanted = {check_sysid(s) for s in sysids}
        if need == "alive":
            return self._wait(lambda: wanted - self._alive_now(), timeout_s)
        self._check_subscribed(wanted)
        return self._wait(lambda: wanted - self._latest.keys(), timeout_s, query=self._query)

    def wait_seq(self, sysids: Sequence[int], seq: int, timeout_s: float) -> list[VehicleState]:
        """The states numbered ``seq`` of ``sysids`` (in that order), waiting for missing
        ones (re-queried every 0.1 s, like :meth:`wait_for`); raise TimeoutError."""
        with self._cond:  # the usual lockstep tick: all there already
            states = [self._numbered(s, seq) for s in sysids]
        if None not in states:
            return states  # type: ignore[return-value]
        wanted = {check_sysid(s) for s in sysids}
        self._check_subscribed(wanted)

        def missing() -> set[int]:
            return {s for s in wanted if self._numbered(s, seq) is None}

        if not self._wait(missing, timeout_s, query=lambda sysid: self._query(sysid, seq)):
            with self._cond:
                late = sorted(missing())
            raise TimeoutError(
                f"neighbour bus: no state {seq} of vehicles {late} within {timeout_s:g} s"
            )
        with self._cond:
            states = [self._numbered(s, seq) for s in sysids]
        if None in states:  # pushed out of the history by HISTORY newer ones meanwhile
            raise TimeoutError(f"neighbour bus: state {seq} is no longer in the history")
        return states  # type: ignore[return-value]

    def _missed(self, sysid: int, seq: int) -> bool:
        """Whether state ``seq`` of ``sysid`` is older than the last one accepted, within
        the history and not in it (call under the lock)."""
        entry, history = self._latest.get(sysid), self._history.get(sysid)
        if entry is None or history is None:
            return False
        last = entry[0].seq
        slot = history[seq % HISTORY]
        return last - HISTORY < seq < last and (slot is None or slot.seq != seq)

    def numbered(self, sysid: int, seq: int) -> VehicleState | None:
        """State ``seq`` of ``sysid`` if the bus holds it (its last :data:`HISTORY`)."""
        with self._cond:
            return self._numbered(sysid, seq)

    def _numbered(self, sysid: int, seq: int) -> VehicleState | None:
        """State ``seq`` of ``sysid`` if it is still in the history (call under the lock)."""
        history = self._history.get(sysid)
        state = None if history is None else history[seq % HISTORY]
        return state if state is not None and state.seq == seq else None

    def _check_subscribed(self, wanted: set[int]) -> None:
        if not wanted <= self._subscribers.keys():
            raise ValueError(
                f"waiting for states of unsubscribed vehicles "
                f"{sorted(wanted - self._subscribers.keys())}"
            )

    def _wait(
        self, missing: Callable[[], set[int]], timeout_s: float, *,
        query: Callable[[int], None] | None = None,
    ) -> bool:
        """Wait until ``missing()`` (evaluated under the lock) is empty, asking for the
        missing vehicles' states every 0.1 s with ``query(sysid)``, and once more when the
        time is up (a caller that waits in short slices keeps asking); False on timeout."""
        start = time.monotonic()
        deadline, next_query = start + timeout_s, start + _REQUERY_S
        while True:
            with self._cond:
                left = missing()
                now = time.monotonic()
                if not left:
                    return True
                due = min(deadline, next_query)
                if now < due:
                    self._cond.wait(due - now)
                    continue
            if query is not None:
                for sysid in left:
                    query(sysid)
            next_query = now + _REQUERY_S
            if now >= deadline:
                return False

"""The station's per-tick exchange with its vehicles: :class:`LinkGroup`.

A lockstep station sends every vehicle its setpoint and grant before it waits for any answer,
so the vehicle processes run in parallel; a single link is a group of one
(:meth:`gcs.mavlink.client.VehicleLink.grant`). :meth:`LinkGroup.send` is the one send route:
the compiled one (:func:`gcs.mavlink.exchange.send_datagrams`: frame and ``sendto``) for every
link it can frame (signed or not), pymavlink's packing (a send callback, a value that is not
finite or does not fit float32) for the rest, both datagrams in one write.
:meth:`LinkGroup.finish` is the one collector: :func:`gcs.mavlink.exchange.next_answer` over
every link still waiting, the compiled reader for the lockstep answers, the link's own reader
for whatever the scan declines or cannot read (a heartbeat, a STATUSTEXT, another sender, a
new signed stream, a stream connection), unanswered grants resent.
The group uses only the links' public surface (:class:`Exchanged`).

Resends: a grant with an end tick is resent after ``link.grant_resend_s``; an ``adaptive``
group (the station's) resends sooner, after :data:`RESEND_FACTOR` times its typical answer
time (a running mean of the grants answered at the first try), at least
:data:`RESEND_MIN_S`, so a lost datagram costs milliseconds, not a quarter second. A repeat
runs no tick twice, so resending early changes nothing but the wall time. :meth:`LinkGroup.finish`
can give up on a link (``give_up``: e.g. its process died or it has not answered for a minute):
that link's grant is abandoned and the link listed in :attr:`LinkGroup.given_up`, the others
are collected as usual.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from common.frames import yaw_enu_to_ned
from common.mavlink.constants import CMD_LOCKSTEP_GRANT, MAX_GRANT_TICKS
from common.mavlink.signing import LinkSigning
from gcs.mavlink import exchange
from gcs.mavlink.errors import LinkError, LinkTimeoutError, command_name
from gcs.mavlink.wire import ACK_FIELDS, HAS_ACK, ned_row, ned_rows
from sitl.model.control import SP_VX

GRANT_RESEND_S = 0.25  #: lockstep: an unanswered grant is resent after this [wall s]
RESEND_MIN_S = 0.002  #: adaptive resends: never sooner than this [wall s]
RESEND_FACTOR = 4.0  #: adaptive resends: after this many typical answer times
GIVE_UP_CHECK_S = 0.05  #: finish(give_up=...): how often the callback is asked [wall s]


@dataclass(slots=True)
class Grant:
    """A lockstep grant in flight on a link."""

    n_ticks: int
    end: int  #: T, the vehicle's tick count at the grant's end; 0 = none (a relative grant)
    row: tuple | None  #: the setpoint sent with it (position, velocity NED), None: none
    yaw_ned: float  #: its heading (NaN: kept)
    enu: tuple | None  #: the setpoint as given: ``(pos_enu, vel_enu, yaw_enu)``
    resendable: bool  #: a repeat runs no tick twice (T known, or n = 0)
    resend_at: float = math.inf  #: time.monotonic() of the next resend
    ack: tuple | None = None  #: the COMMAND_ACK that finished it (fields), once read
    sent_at: float = 0.0  #: time.monotonic() of its first send
    resent: int = 0  #: how many times it was resent


class Exchanged(Protocol):
    """What a link shows the group (:class:`gcs.mavlink.client.VehicleLink`)."""

    mav: object
    sysid: int
    compid: int
    own_ids: tuple[int, int]
    ticks: int | None
    pending: Grant | None
    last_setpoint: tuple | None
    grant_resend_s: float
    offset: tuple[float, float, float]  #: the vehicle's origin in the scenario frame

    def fileno(self) -> int: ...
    def peer(self) -> tuple[str, int] | None: ...
    def framed(self) -> bool: ...
    def scanned(self) -> bool: ...
    def counted(self, frames: int, size: int, data: bytes | None) -> None: ...
    def send_packed(self, row, yaw_ned: float, grant: Grant | None) -> None: ...
    def take_answer(self, found: int, answer: tuple) -> int: ...
    def read_bytes(self, data: bytes, sender: tuple[str, int] | None = None) -> int: ...
    def read_once(self) -> int | None: ...
    def grant_answered(self) -> bool: ...
    def finish_grant(self) -> int: ...
    def abandon_grant(self) -> None: ...


def whole(x) -> bool:
    """Whether ``x`` is a finite whole number."""
    if x.__class__ is int:
        return True
    try:
        return float(x).is_integer()
    except (TypeError, ValueError, OverflowError):
        return False


def heading_ned(yaw_enu: float) -> float:
    """The NED heading of ``yaw_enu`` (NaN stays NaN: keep the heading)."""
    return math.nan if math.isnan(yaw_enu) else yaw_enu_to_ned(yaw_enu)


class LinkGroup:
    """The lockstep exchange with ``links`` (module docstring)."""

    def __init__(self, links: Sequence[Exchanged], adaptive: bool = False) -> None:
        self.links = list(links)
        self.adaptive = adaptive
        self.typical_s = math.nan  #: adaptive: running mean of first-try answer times [s]
        self.resends = 0  #: grants resent
        self.given_up: list[Exchanged] = []  #: links the last finish() gave up on
        n = len(self.links)
        self._rows, self._yaws = np.zeros((n, 6)), np.zeros(n)
        self._offsets = np.zeros((n, 3))  # each link's offset (the vehicle's own frame)
        self._links, self._answers, self._polls, self._io = exchange.buffers(n)
        links = self._links  # (views of its columns)
        self._size, self._direct, self._fds = links["size"], links["direct"], links["fd"]
        self._peer_of: list[tuple | None] = [None] * n  # the address _links[j].peer holds
        self._ids: list[tuple | None] = [None] * n  # the ids _identify wrote

    # ------------------------------------------------------------------ sending
    def send(self, setpoints: np.ndarray | None, yaw_enu: float, n_ticks: int | None) -> None:
        """Row ``j`` of ``setpoints`` (position and velocity ENU, :mod:`sitl.model.control`'s
        layout; None: no setpoint) and the grant of ``n_ticks`` ticks (None: no grant) to
        ``links[j]``, for every ``j``; one datagram each. Raises :class:`LinkError` if a grant
        is still in flight on a link (nothing sent then)."""
        if setpoints is not None:
            self._offsets[:] = [link.offset for link in self.links]
            ned_rows(setpoints, self._offsets, self._rows)
            enu = [(row[:3], row[SP_VX:SP_VX + 3], yaw_enu) for row in setpoints.tolist()]
        self._yaws[:] = heading_ned(yaw_enu)
        self._send(range(len(self.links)), setpoints is not None, n_ticks,
                   enu if setpoints is not None else None)

    def send_one(self, j: int, enu: tuple | None, n_ticks: int | None) -> None:
        """:meth:`send` to ``links[j]`` alone: the setpoint ``enu`` = ``(pos_enu, vel_enu,
        yaw_enu)`` (``vel_enu`` None: not given; None: no setpoint) and the grant."""
        if enu is not None:
            pos, vel, yaw = enu
            self._rows[j] = ned_row(pos, vel, self.links[j].offset)
            self._yaws[j] = heading_ned(float(yaw))
        self._send((j,), enu is not None, n_ticks, None if enu is None else {j: enu})

    def _send(self, which, with_setpoint: bool, n_ticks: int | None, enu,
              again: Grant | None = None) -> None:
        """Frame and send the datagrams of ``links[j]`` for ``j`` in ``which`` (``again``: the
        resend of that grant, whose setpoint is in the rows)."""
        links, rows, group = self._links, self._rows, self.links
        grant = n_ticks is not None
        chosen = [group[j] for j in which]
        if grant and again is None:
            for link in chosen:
                if link.pending is not None:
                    raise LinkError(f"send_grant: the grant of {link.pending.n_ticks} ticks to "
                                    f"system {link.sysid} is still in flight (wait_grant "
                                    "first)")
        if again is not None:
            ends = [again.end]
        elif grant and whole(n_ticks) and 0 <= n_ticks <= MAX_GRANT_TICKS:
            n = int(n_ticks)  # (relative, 0, while the tick count is unknown)
            ends = [0 if link.ticks is None else link.ticks + n for link in chosen]
        else:  # a bad count: relative (the vehicle refuses it)
            ends = [0] * len(chosen)
        framed = [link.framed() for link in chosen]
        self._identify(which, chosen)
        sel = list(which) if len(which) < len(group) else slice(None)
        links["framed"] = 0
        links["framed"][sel] = framed
        links["direct"][sel] = [f and self._one_peer(j, link)
                                for j, link, f in zip(which, chosen, framed, strict=True)]
        links["seq"][sel] = [link.mav.seq for link in chosen]
        links["end"][sel] = ends
        links["setpoint"], links["grant"] = with_setpoint, grant
        signing = [link.mav.signing for link in chosen]
        links["timestamp"][sel] = [s.timestamp for s in signing]
        exchange.send_datagrams(links, rows, self._yaws, float(n_ticks) if grant else 0.0)
        for j, s in zip(which, signing, strict=True):
            if s.secret_key is not None:
                s.timestamp = int(links[j]["timestamp"])
        now = time.monotonic()
        frames = int(with_setpoint) + int(grant)
        for j, link, end, size, direct in zip(which, chosen, ends, self._size[sel].tolist(),
                                              self._direct[sel].tolist(), strict=True):
            g = again
            if grant and g is None:
                g = Grant(n_ticks, end, tuple(rows[j].tolist()) if with_setpoint else None,
                          float(self._yaws[j]), None if enu is None else enu[j],
                          resendable=end > 0 or n_ticks == 0)
            if size >= 0:
                link.counted(frames, size, None if direct else links[j]["out"][:size].tobytes())
            else:  # (raises, before anything is sent, what pymavlink cannot pack)
                link.send_packed(rows[j] if with_setpoint else None, float(self._yaws[j]), g)
            if enu is not None:
                link.last_setpoint = enu[j]
            if g is not None:
                if g.resendable:
                    g.resend_at = now + self._resend_after(link)
                if again is None:
                    g.sent_at = now
                link.pending = g

    def _resend_after(self, link: Exchanged) -> float:
        """How long to wait for an answer before resending [s]."""
        typical = self.typical_s
        if not self.adaptive or typical != typical:  # (NaN: no answer timed yet)
            return link.grant_resend_s
        return min(link.grant_resend_s, max(RESEND_MIN_S, RESEND_FACTOR * typical))

    def _answered(self, g: Grant | None, now: float) -> None:
        """Time a grant answered at the first try (adaptive resends)."""
        if self.adaptive and g is not None and not g.resent:
            dt = now - g.sent_at
            typical = self.typical_s
            self.typical_s = dt if typical != typical else typical + 0.05 * (dt - typical)

    def _identify(self, which, chosen: list) -> None:
        """The rows' ids and sockets of the links ``chosen`` (indices ``which``): they change
        when a link learns its vehicle."""
        ids = [(link.fileno(), link.sysid, link.compid, *link.own_ids,
                link.mav.signing.secret_key, link.mav.signing.link_id) for link in chosen]
        if ids != [self._ids[j] for j in which]:
            links = self._links
            for j, key in zip(which, ids, strict=True):
                (links["fd"][j], links["sysid"][j], links["compid"][j], links["own_system"][j],
                 links["own_component"][j], secret, links["link_id"][j]) = key
                links["signed"][j] = secret is not None
                links["key"][j] = 0 if secret is None else np.frombuffer(secret, np.uint8)
                self._ids[j] = key

    def _resend(self, j: int, now: float) -> float:
        """Resend ``links[j]``'s grant if its resend time has come (the very same setpoint and
        grant, new sequence numbers); when to look again."""
        g = self.links[j].pending
        if g is None or not g.resendable:
            return math.inf
        if now >= g.resend_at:
            if g.row is not None:
                self._rows[j], self._yaws[j] = g.row, g.yaw_ned
            g.resent += 1
            self.resends += 1
            self._send((j,), g.row is not None, g.n_ticks, None, again=g)
        return g.resend_at

    def _one_peer(self, j: int, link: Exchanged) -> bool:
        """Whether ``link`` has exactly one IPv4 peer (the vehicle), whose ``sockaddr_in`` is
        then in its row's ``peer``."""
        peer = link.peer()
        if peer is None:
            return False
        if peer != self._peer_of[j]:
            self._links[j]["peer"] = exchange.sockaddr_in(peer)
            self._peer_of[j] = peer
        return True

    # ------------------------------------------------------------------ collecting
    def finish(self, timeout: float = 10.0,
               give_up: Callable[[Exchanged, float], bool] | None = None,
               ) -> Iterator[tuple[Exchanged, int]]:
        """Collect the grants in flight on the links, yielding ``(link, ticks)`` for each as
        soon as its ACK is read (in arrival order). Unanswered grants are resent as
        :meth:`gcs.mavlink.client.VehicleLink.send_grant` says. Raises
        :class:`gcs.mavlink.errors.CommandRejectedError` for a refused grant and
        :class:`LinkTimeoutError` if they are not all answered within ``timeout`` s; whatever
        ends the iteration early abandons the grants still in flight. ``give_up(link,
        waited_s)``, asked every :data:`GIVE_UP_CHECK_S` for each link still waiting and once
        more at the timeout: True abandons that link's grant and lists it in :attr:`given_up`
        instead."""
        links, polls = self.links, self._polls
        for link in links:
            if link.pending is None:
                raise LinkError(f"finish_grants: no grant to system {link.sysid} in flight")
        started = time.monotonic()
        deadline = started + timeout
        check_at = started + GIVE_UP_CHECK_S if give_up is not None else math.inf
        self.given_up = []
        waiting = set(range(len(links)))
        try:
            self._watch()
            for j, link in enumerate(links):
                if link.grant_answered():  # (its ACK was read before: by another link's wait)
                    polls[j, 0] = -1
                    waiting.discard(j)
                    yield link, link.finish_grant()
            wake = min([deadline, check_at] + [links[j].pending.resend_at for j in waiting])
            while waiting:
                now = time.monotonic()
                if now >= wake:
                    if now >= check_at or (give_up is not None and now >= deadline):
                        for j in sorted(waiting):
                            if give_up(links[j], now - started):
                                links[j].abandon_grant()
                                polls[j, 0] = -1
                                waiting.discard(j)
                                self.given_up.append(links[j])
                        check_at = now + GIVE_UP_CHECK_S
                        if not waiting:
                            break
                    if now >= deadline:
                        late = sorted(links[j].sysid for j in waiting)
                        raise LinkTimeoutError(f"{command_name(CMD_LOCKSTEP_GRANT)}: no "
                                               f"COMMAND_ACK from systems {late} within "
                                               f"{timeout:g} s")
                    wake = min(deadline, check_at)
                    for j in sorted(waiting):
                        wake = min(wake, self._resend(j, now))
                j, answered = self._next(max(0, math.ceil((wake - now) * 1000.0)))
                if j < 0 or not (answered or links[j].grant_answered()):
                    continue
                polls[j, 0] = -1
                waiting.discard(j)
                self._answered(links[j].pending, time.monotonic())
                yield links[j], links[j].finish_grant()
        finally:
            for j in waiting:
                if links[j].pending is not None:
                    links[j].abandon_grant()
            polls[:, 0] = -1

    def poll(self) -> None:
        """Read what has arrived on every link, without waiting (one datagram per readable
        link per round, until none is readable)."""
        self._watch()
        try:
            while self._next(0)[0] != exchange.NOTHING:
                pass
        finally:
            self._polls[:, 0] = -1

    def _watch(self) -> None:
        """Wait for every link in :meth:`_next` (the rows: socket, how to read it, its grant)."""
        links, group = self._links, self.links
        self._identify(range(len(group)), group)
        self._polls[:, 0] = self._fds
        links["scanned"] = [link.scanned() and self._one_peer(j, link)
                            for j, link in enumerate(group)]
        pending = [link.pending for link in group]
        links["waiting"] = [g is not None for g in pending]
        links["end"] = [0 if g is None else g.end for g in pending]
        for j, link in enumerate(group):
            self._sign_in(j, link)

    def _sign_in(self, j: int, link: Exchanged) -> None:
        """The vehicle's stream and its last timestamp (the link's stream table) into row
        ``j``, for the compiled check of its signed answers."""
        s = link.mav.signing
        if s.secret_key is not None and isinstance(s, LinkSigning):
            row = self._links[j]
            row["rx_stream"], row["rx_stamp"] = s.stream_timestamps.sole(link.sysid,
                                                                         link.compid)

    def _next(self, timeout_ms: int) -> tuple[int, bool]:
        """One step of the wait (:func:`gcs.mavlink.exchange.next_answer`): the index of the
        link that read something (-1 if none, :data:`gcs.mavlink.exchange.NOTHING` if nothing
        arrived) and whether that was the ACK that finishes its grant."""
        got = exchange.next_answer(self._links, self._answers, self._polls, self._io,
                                   timeout_ms)
        if got == exchange.NOTHING:
            return got, False
        if got == exchange.FAILED:  # (a signal, say: its handler has run; wait again)
            return -1, False
        j, code = got >> exchange.SHIFT, got & exchange.CODE
        link = self.links[j]
        row = self._links[j]
        if row["rx_frames"]:  # a signed answer the compiled reader checked: accepted
            s = link.mav.signing
            s.stream_timestamps.accept(s, int(row["rx_stream"]), int(row["rx_stamp"]),
                                       int(row["rx_frames"]))
            row["rx_frames"] = 0
        if code & exchange.READABLE:
            link.read_once()
        elif code & exchange.ANSWERED:
            answer = self._answers[j].tolist()
            link.take_answer(code & ~HAS_ACK, answer)
            link.pending.ack = answer[ACK_FIELDS:]
            return j, True
        elif code == exchange.FOREIGN or not code:
            io = self._io[0]
            data = io["buf"][:int(io["size"])].tobytes()
            link.read_bytes(data, exchange.address_of(self._io) if code else None)
        else:
            link.take_answer(code, self._answers[j].tolist())
            return j, False
        self._sign_in(j, link)  # (the general reader read it: the stream may have moved on)
        return j, False


def finish_grants(links: Sequence[Exchanged],
                  timeout: float = 10.0) -> Iterator[tuple[Exchanged, int]]:
    """Lockstep: :meth:`LinkGroup.finish` of ``links``."""
    yield from LinkGroup(links).finish(timeout)


def grant_all(links: Sequence[Exchanged], n_ticks: int, timeout: float = 10.0) -> list[int]:
    """Lockstep: grant ``n_ticks`` to every vehicle at once (:meth:`LinkGroup.send`, then
    :meth:`LinkGroup.finish`); their total tick counts. If the send or the wait raises, the
    grants still in flight are abandoned and the error propagates."""
    group = LinkGroup(links)
    try:
        group.send(None, math.nan, n_ticks)
    except BaseException:
        for link in links:
            if link.pending is not None:
                link.abandon_grant()
        raise
    totals = dict(group.finish(timeout))
    return [totals[link] for link in links]


def poll_all(links: Sequence[Exchanged]) -> None:
    """Read what has arrived on every link, without waiting (:meth:`LinkGroup.poll`)."""
    LinkGroup(links).poll()



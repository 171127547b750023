"""Watching a vehicle in flight: the events that end its part in the mission.

Once a vehicle flies the mission (:meth:`gcs.mavlink.state.LinkReader.watch`), its link
turns what it reads into :class:`LinkEvent` s: the vehicle **disarmed**; its **mode** changed
to one the station did not set (a pilot or the autopilot's failsafe switched it to LOITER,
LAND, RTL ...), or **resumed** the one the station set (an operator handing the vehicle back);
its telemetry stopped (**lost**: nothing heard for ``lost_after_s``, 1 s by
default, so it is said within 1.5 s); its connection was **reset** (a TCP link closed, a
serial port gone). Each event is said once, in one line (:meth:`LinkEvent.line`), and the link's
:attr:`Watch.health` says the worst state it is in. The station's loop takes them with
:meth:`gcs.mavlink.state.LinkReader.events` every tick.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

DISARMED, MODE, RESUMED, LOST, RESET = "disarmed", "mode", "resumed", "lost", "reset"
EVENT_KINDS = (DISARMED, MODE, RESUMED, LOST, RESET)
OK = "ok"  #: :attr:`Watch.health` of a vehicle flying as asked
LOST_AFTER_S = 1.0  #: default: a vehicle not heard from for this long is lost [wall s]


@dataclass(frozen=True)
class LinkEvent:
    """Something that happened to a vehicle in flight (module docstring)."""

    kind: str  #: one of :data:`EVENT_KINDS`
    sysid: int
    wall_s: float  #: ``time.monotonic()`` when the link noticed it
    text: str  #: what happened, in words

    def line(self) -> str:
        """The one line that says it."""
        return f"vehicle {self.sysid}: {self.text}"

    def as_dict(self, since_s: float = 0.0) -> dict:
        """For summary.json: kind, sysid, the wall time after ``since_s`` and the text."""
        return {"kind": self.kind, "sysid": self.sysid,
                "wall_s": round(self.wall_s - since_s, 3), "text": self.text}


class Watch:
    """The in-flight watch of one link: off until :meth:`start`."""

    def __init__(self) -> None:
        self.active = False
        self.health = OK  #: :data:`OK` or the kind of the first event
        self.lost_after_s: float | None = LOST_AFTER_S
        self.mode = -1  #: the mode the vehicle was last seen in (HEARTBEAT custom_mode)
        self.station_mode = -1  #: the mode the station set when the watch started
        self._pending: list[LinkEvent] = []
        self._lost = False

    def start(self, mode: int, lost_after_s: float | None) -> None:
        """Watch from now on: ``mode`` is the one the station set; ``lost_after_s`` None does
        not time the telemetry (lockstep: the grants' timeouts do)."""
        self.active, self.mode, self.lost_after_s = True, mode, lost_after_s
        self.station_mode = mode
        self._lost = False

    def stop(self) -> None:
        self.active = False

    def add(self, kind: str, sysid: int, text: str) -> None:
        """Record an event (also when not watching: a reset is always news)."""
        if self.health == OK and kind != RESUMED:
            self.health = kind
        self._pending.append(LinkEvent(kind, sysid, time.monotonic(), text))

    def on_heartbeat(self, sysid: int, armed: bool, was_armed: bool, mode: int,
                     name: str) -> None:
        """A heartbeat of the vehicle: a disarm or a mode the station did not set."""
        if not self.active:
            return
        if was_armed and not armed:
            self.add(DISARMED, sysid, f"disarmed in flight (mode {name})")
        if mode != self.mode:  # (said once per change)
            if mode == self.station_mode:
                self.add(RESUMED, sysid, f"mode back to {name}, the station's")
            else:
                self.add(MODE, sysid, f"mode changed to {name} by someone else")
            self.mode = mode

    def take(self, sysid: int, last_heard_s: float, now: float | None = None) -> list[LinkEvent]:
        """The events since the last call; first checks how long ago the vehicle was heard
        (``last_heard_s``, ``time.monotonic()``)."""
        if self.active and self.lost_after_s is not None:
            now = time.monotonic() if now is None else now
            quiet = now - last_heard_s
            if quiet > self.lost_after_s and not self._lost:
                self._lost = True
                self.add(LOST, sysid, f"lost: nothing heard for {quiet:.1f} s")
            elif quiet <= self.lost_after_s:
                self._lost = False
        if not self._pending:
            return []
        out, self._pending = self._pending, []
        return out

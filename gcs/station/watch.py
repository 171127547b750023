"""Whether a station's own vehicle is still there and flying for it: its process and its link.

:class:`LinkWatch` looks at one own vehicle: where the station started the process itself
(``qswarm run``) a process that exited is lost at once. Realtime: the link's in-flight events
(:mod:`gcs.mavlink.watch`) say what became of it: nothing heard for ``lost_after_s`` of wall
time, a disarm or a reset connection make the vehicle lost, with the event's text as the
cause; a mode the station did not set while its telemetry flows makes it **held** by an
operator, and the station's own mode again **resumed** (handed back); every event is kept
(:attr:`LinkWatch.events`) for ``summary.json``.
Lockstep: a live vehicle that is slow is waited for (a loaded machine, a kernel being
compiled, a paused container or process all look alike on the link: nothing comes back), so
a vehicle is lost only when its process exits (where the station owns it) or when the
tick's grant, resent meanwhile, stays unanswered for ``lockstep_lost_after_s``
(:data:`LOCKSTEP_LOST_AFTER_S` by default, ``--lockstep-lost-after``).
"""

from __future__ import annotations

import subprocess

from gcs.mavlink.watch import LOST_AFTER_S, MODE, RESUMED, LinkEvent

LOST, HELD = "lost", "held"  #: what :meth:`LinkWatch.realtime` finds (and :data:`RESUMED`)

#: Lockstep: a vehicle whose tick grant stays unanswered this long is lost [wall s]
LOCKSTEP_LOST_AFTER_S = 60.0


class LinkWatch:
    """Loss detection of one own vehicle (module docstring)."""

    def __init__(self, link, proc: subprocess.Popen | None = None,
                 lost_after_s: float = LOST_AFTER_S,
                 lockstep_lost_after_s: float = LOCKSTEP_LOST_AFTER_S) -> None:
        self.link, self.proc, self.lost_after_s = link, proc, lost_after_s
        self.lockstep_lost_after_s = lockstep_lost_after_s
        self.events: list[LinkEvent] = []  #: the link's in-flight events so far

    def exited(self) -> str | None:
        """The cause if the vehicle's process (if this station owns it) has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            return f"process exited (code {self.proc.returncode})"
        return None

    def realtime(self) -> tuple[str, str] | None:
        """Realtime, once per tick after the links were read: ``(what, text)`` if something
        became of the vehicle, else None. ``what`` is :data:`LOST` (its process exited, or a
        new event other than a mode change: the first one's text is the cause), else
        :data:`HELD` or :data:`RESUMED` as the latest of its new mode changes says."""
        cause = self.exited()
        new = self.link.events()  # (also sends the station's heartbeat when due)
        self.events += new
        if cause is not None:
            return LOST, cause
        found = None
        for event in new:
            if event.kind not in (MODE, RESUMED):
                return LOST, event.text
            found = (HELD if event.kind == MODE else RESUMED), event.text
        return found

    def lockstep(self, waited_s: float) -> str | None:
        """Lockstep, while the tick's grant is unanswered for ``waited_s``: the cause if the
        vehicle is lost, else None."""
        cause = self.exited()
        if cause is not None:
            return cause
        if waited_s >= self.lockstep_lost_after_s:
            return f"no answer to the tick grant for {waited_s:.1f} s"
        return None

"""Whether a station's own vehicle is still there and flying for it: its process and its link.

:class:`LinkWatch` looks at one own vehicle: where the station started the process itself
(``qswarm run``) a process that exited is lost at once. Realtime: the link's in-flight events
(:mod:`gcs.mavlink.watch`: nothing heard for ``lost_after_s`` of wall time, a disarm, a mode
the station did not set, a reset connection) each make the vehicle lost, with the event's
text as the cause; every event is kept (:attr:`LinkWatch.events`) for ``summary.json``.
Lockstep: no answer to the tick's grant (resent meanwhile) for ``lost_after_s``. A lockstep
vehicle whose process the station owns and sees running is given :data:`OWNED_SILENT_S`
instead: on a busy machine a live vehicle can take longer than a second over a tick (its first
ticks load kernels), and losing a live vehicle would change a deterministic run.
"""

from __future__ import annotations

import subprocess

from gcs.mavlink.watch import LOST_AFTER_S, LinkEvent

#: Lockstep, a running process the station owns: lost after this long without an answer [s].
OWNED_SILENT_S = 10.0


class LinkWatch:
    """Loss detection of one own vehicle (module docstring)."""

    def __init__(self, link, proc: subprocess.Popen | None = None,
                 lost_after_s: float = LOST_AFTER_S) -> None:
        self.link, self.proc, self.lost_after_s = link, proc, lost_after_s
        self.events: list[LinkEvent] = []  #: the link's in-flight events so far

    def exited(self) -> str | None:
        """The cause if the vehicle's process (if this station owns it) has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            return f"process exited (code {self.proc.returncode})"
        return None

    def realtime(self) -> str | None:
        """Realtime, once per tick after the links were read: the cause if the vehicle is
        lost now (its process exited, or the first of the link's new events), else None."""
        cause = self.exited()
        new = self.link.events()  # (also sends the station's heartbeat when due)
        self.events += new
        if cause is not None:
            return cause
        return new[0].text if new else None

    def lockstep(self, waited_s: float) -> str | None:
        """Lockstep, while the tick's grant is unanswered for ``waited_s``: the cause if the
        vehicle is lost, else None."""
        cause = self.exited()
        if cause is not None:
            return cause
        limit = self.lost_after_s if self.proc is None else max(self.lost_after_s,
                                                                OWNED_SILENT_S)
        if waited_s >= limit:
            return f"no answer to the tick grant for {waited_s:.1f} s"
        return None

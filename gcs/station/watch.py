"""Whether a station's own vehicle is still there: its process and its link.

:class:`LinkWatch` looks at one own vehicle: where the station started the process itself
(``qswarm run``) a process that exited is lost at once; otherwise, and besides, a link that
has been silent for ``lost_after_s`` of wall time is lost. Realtime: silent means no new
telemetry (LOCAL_POSITION_NED streams at the outer-loop rate, the heartbeat at 1 Hz); lockstep:
no answer to the tick's grant (resent meanwhile) for that long. A lockstep vehicle whose
process the station owns and sees running is given :data:`OWNED_SILENT_S` instead: on a busy
machine a live vehicle can take longer than a second over a tick (its first ticks load
kernels), and losing a live vehicle would change a deterministic run. The cause is one short
text for the station's line and ``summary.json``.
"""

from __future__ import annotations

import subprocess
import time

#: A vehicle whose link is silent this long (wall time) is lost [s].
LOST_AFTER_S = 1.0
#: Lockstep, a running process the station owns: lost after this long without an answer [s].
OWNED_SILENT_S = 10.0


class LinkWatch:
    """Loss detection of one own vehicle (module docstring)."""

    def __init__(self, link, proc: subprocess.Popen | None = None,
                 lost_after_s: float = LOST_AFTER_S) -> None:
        self.link, self.proc, self.lost_after_s = link, proc, lost_after_s
        self._seen = None  # the kinematics tuple last seen (a new one per telemetry message)
        self._heard_s = time.monotonic()

    def exited(self) -> str | None:
        """The cause if the vehicle's process (if this station owns it) has exited."""
        if self.proc is not None and self.proc.poll() is not None:
            return f"process exited (code {self.proc.returncode})"
        return None

    def realtime(self, now_s: float) -> str | None:
        """Realtime, once per tick after the links were read: the cause if the vehicle is
        lost now, else None."""
        cause = self.exited()
        if cause is not None:
            return cause
        pos = self.link.kinematics()[0]
        if pos is not self._seen:
            self._seen, self._heard_s = pos, now_s
        elif now_s - self._heard_s >= self.lost_after_s:
            return f"no telemetry for {now_s - self._heard_s:.1f} s"
        return None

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

"""Sim-time sources for the SITL process: realtime (wall clock x speed) and lockstep.

Sim time is always ``ticks / control_hz`` (counted by :class:`sitl.vehicle.vehicle.Vehicle`); a
clock
only says how many control ticks are due and how long the loop may sleep.

* :class:`RealtimeClock`: tick ``k`` is due at wall time ``t0 + k * tick_s / speed``. If the
  process falls more than :attr:`max_lag_s` (sim) behind, the clock slips (sim time runs
  slower than requested) instead of bursting through the backlog; :attr:`slips` counts it.
* :class:`LockstepClock`: nothing is ever due on its own; ticks are granted over MAVLink
  (MAV_CMD_USER_1, docs/sitl.md) and run synchronously by the grant handler.
"""

from __future__ import annotations

import time


class RealtimeClock:
    """Wall clock x ``speed``; ``tick_s`` is the control period [sim s]."""

    lockstep = False

    def __init__(self, tick_s: float, speed: float = 1.0, max_lag_s: float = 0.25,
                 min_wake_s: float = 0.02) -> None:
        if not speed > 0.0:
            raise ValueError("speed must be > 0")
        self.tick_s = tick_s
        self.speed = speed
        #: the serving loop wakes at most this often [s of wall time] (sitl.app._select_loop)
        self.min_wake_s = min_wake_s
        self.max_lag_ticks = max(1, int(max_lag_s / tick_s))
        self.t0 = time.perf_counter()
        self.slips = 0

    def wall_of(self, tick: int) -> float:
        """The ``perf_counter()`` time at which tick ``tick`` (1-based) is due."""
        return self.t0 + tick * self.tick_s / self.speed

    def due(self, ticks_done: int) -> int:
        """Control ticks due now, given ``ticks_done`` so far (slips if far behind)."""
        return self.due_at(ticks_done, time.perf_counter())

    def due_at(self, ticks_done: int, wall_s: float) -> int:
        """Control ticks due by ``perf_counter()`` time ``wall_s`` (slips if far behind)."""
        target = int((wall_s - self.t0) * self.speed / self.tick_s)
        n = target - ticks_done
        if n > self.max_lag_ticks:
            self.t0 += (n - self.max_lag_ticks) * self.tick_s / self.speed
            self.slips += 1
            n = self.max_lag_ticks
        return max(n, 0)

    def wait_s(self, tick: int) -> float:
        """Wall seconds until tick ``tick`` (1-based: the one that makes ``ticks_done ==
        tick``) is due; 0 if it already is."""
        return max(0.0, self.wall_of(tick) - time.perf_counter())

    def ahead(self, ticks_done: int) -> bool:
        """Whether tick ``ticks_done`` (the latest one run) is not due yet: the vehicle ran
        ahead of the wall clock (by at most one tick: :func:`sitl.app._select_loop` runs the
        tick that first uses a setpoint at once)."""
        return self.wall_of(ticks_done) > time.perf_counter()


class LockstepClock:
    """Time advances only by grants; the loop just waits for packets."""

    lockstep = True

    def __init__(self, tick_s: float, idle_s: float = 1.0) -> None:
        self.tick_s = tick_s
        self.idle_s = idle_s

    def due(self, ticks_done: int) -> int:
        return 0

    def wait_s(self, tick: int) -> float:
        """Nothing falls due by itself: wait up to the idle period for a grant."""
        return self.idle_s

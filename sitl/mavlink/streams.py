"""Telemetry schedules: which message falls due on a link at which sim time.

Each link has a :class:`StreamSchedule` (message id -> interval), scheduled on sim time and
checked after every control tick; SET_MESSAGE_INTERVAL changes it per link (docs/sitl.md).
The schedule lives in one array, :attr:`StreamSchedule.table`, so that the compiled stretch
runner (:func:`sitl.mavlink.stretches.run_stretches`) reads and updates it with the same kernels
(:func:`due_ids`, :func:`first_due_tick`) as :meth:`StreamSchedule.due` does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

# Telemetry streams: message id -> (API link Hz, GCS link Hz); 0 = off by default.
DEFAULT_RATES_HZ: dict[int, tuple[float, float]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: (2.0, 1.0),
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: (0.5, 0.5),
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (10.0, 5.0),
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (50.0, 10.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE: (20.0, 10.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (50.0, 0.0),
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_VFR_HUD: (4.0, 4.0),
    mavlink.MAVLINK_MSG_ID_ALTITUDE: (10.0, 1.0),
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: (1.0, 1.0),
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: (1.0, 1.0),
}
API, GCS = 0, 1  #: column of DEFAULT_RATES_HZ
#: Streams a schedule can hold (every message the vehicle can send).
CAPACITY = 32
#: One link's schedule (a record; :attr:`StreamSchedule.table` is an array of one): the
#: message ids in schedule order, their intervals [us] and next due times [us], how many
#: stream, the earliest due time [us] and the first tick at or after it (both inf if nothing
#: streams).
SCHEDULE = np.dtype([("ids", np.int64, CAPACITY), ("interval", np.float64, CAPACITY),
                     ("next_due", np.float64, CAPACITY), ("count", np.int64),
                     ("next_any_us", np.float64), ("next_tick", np.float64)])


@njit(cache=True, error_model="numpy")
def first_due_tick(next_any_us: float, tick_us: float) -> float:
    """The first ``k >= 0`` with ``round(k * tick_us) >= next_any_us`` (the vehicle's
    ``time_us`` of tick ``k``), inf for inf."""
    if next_any_us == math.inf:
        return math.inf
    k = next_any_us // tick_us  # no earlier tick qualifies (tick_us >= 1)
    while np.rint(k * tick_us) < next_any_us:  # rint: Python's round, half to even
        k += 1.0
    return k


@njit(cache=True, error_model="numpy")
def set_next(table: np.ndarray, tick_us: float) -> None:
    """Refresh the earliest next due time and its tick of the schedule ``table[0]``."""
    t = table[0]
    nxt = math.inf
    for i in range(t.count):
        if t.next_due[i] < nxt:
            nxt = t.next_due[i]
    t.next_any_us = nxt
    t.next_tick = first_due_tick(nxt, tick_us)


@njit(cache=True, error_model="numpy")
def peek_due(table: np.ndarray, now_us: float, out: np.ndarray) -> int:
    """The ids of the schedule ``table[0]`` due at ``now_us`` into ``out`` (schedule order);
    how many. Changes nothing."""
    t = table[0]
    if now_us < t.next_any_us:
        return 0
    c = 0
    for i in range(t.count):
        if now_us >= t.next_due[i]:
            out[c] = t.ids[i]
            c += 1
    return c


@njit(cache=True, error_model="numpy")
def due_ids(table: np.ndarray, now_us: float, tick_us: float, out: np.ndarray) -> int:
    """:func:`peek_due`, and each due id rescheduled one interval later (or one interval
    after ``now_us`` if it fell behind)."""
    c = peek_due(table, now_us, out)
    if c == 0:
        return 0
    t = table[0]
    for i in range(t.count):
        due = t.next_due[i]
        if now_us >= due:
            iv = t.interval[i]
            nxt = due + iv
            t.next_due[i] = nxt if nxt > now_us else now_us + iv
    set_next(table, tick_us)
    return c


class StreamSchedule:
    """Message id -> interval [sim us] of one link, and when each falls due next.

    Parameters
    ----------
    link : int
        :data:`API` or :data:`GCS`: the column of :data:`DEFAULT_RATES_HZ` to start from.
    tick_us : float
        The control period [us]: no stream is faster than one message per tick.
    table : array of one :data:`SCHEDULE` record, or None
        Where to keep the schedule (e.g. a slice of an array of both links' schedules, for
        :func:`sitl.mavlink.stretches.run_stretches`); None: an array of its own.
    """

    def __init__(self, link: int, tick_us: float, table: np.ndarray | None = None) -> None:
        self.tick_us = tick_us
        #: the schedule (:data:`SCHEDULE`, an array of one)
        self.table = np.zeros(1, SCHEDULE) if table is None else table
        self._t = t = self.table[0]  # (a view)
        for name in ("ids", "interval", "next_due", "count"):
            t[name] = 0
        t["next_any_us"] = t["next_tick"] = math.inf
        #: The earliest due time (inf if nothing streams).
        self.next_any_us = math.inf
        #: The first tick whose sim time is >= ``next_any_us`` (inf if nothing streams): one
        #: compare per batch of ticks.
        self.next_tick: float = math.inf
        self._out = np.empty(CAPACITY, np.int64)
        for msg_id, hz in DEFAULT_RATES_HZ.items():
            self.set_interval(msg_id, 1e6 / hz[link] if hz[link] > 0 else -1.0, 0.0)
        self.default_interval_us = {mid: self.interval_of(mid) for mid in self.ids()}

    def ids(self) -> list[int]:
        """The streamed message ids, in schedule order."""
        return self._t["ids"][:int(self._t["count"])].tolist()

    def _index(self, msg_id: int) -> int:
        """Column of ``msg_id`` in :attr:`table`, -1 if it does not stream."""
        ids = self.ids()
        return ids.index(msg_id) if msg_id in ids else -1

    def interval_of(self, msg_id: int) -> float:
        """The interval of ``msg_id`` [us], -1 if it does not stream."""
        i = self._index(msg_id)
        return float(self._t["interval"][i]) if i >= 0 else -1.0

    def set_interval(self, msg_id: int, interval_us: float, now_us: float) -> None:
        """Stream ``msg_id`` every ``interval_us`` from ``now_us`` (<= 0: off); 0 is not
        special here (see :meth:`default_of`). A new stream goes last in the schedule order
        (the order of the messages of one tick), a changed one keeps its place."""
        t, i = self._t, self._index(msg_id)
        n = int(t["count"])
        ids, interval, next_due = t["ids"], t["interval"], t["next_due"]
        if interval_us > 0:
            if i < 0:
                i, t["count"] = n, n + 1
            ids[i], interval[i] = msg_id, max(interval_us, self.tick_us)
            next_due[i] = now_us
        elif i >= 0:  # off: the later ones move up
            for column in (ids, interval, next_due):
                column[i:n - 1] = column[i + 1:n].copy()
            t["count"] = n - 1
        n = int(t["count"])
        self._set_next(float(next_due[:n].min()) if n else math.inf)

    def _set_next(self, next_any_us: float) -> None:
        """Set the earliest due time to ``next_any_us`` and its tick (:func:`first_due_tick`)."""
        self._t["next_any_us"] = next_any_us
        self._t["next_tick"] = first_due_tick(next_any_us, self.tick_us)
        self.sync()

    def sync(self) -> None:
        """Copy the schedule's earliest due time and tick to :attr:`next_any_us` and
        :attr:`next_tick` (after a kernel changed :attr:`table`)."""
        t = self._t
        self.next_any_us = float(t["next_any_us"])
        k = float(t["next_tick"])
        self.next_tick = int(k) if k != math.inf else math.inf

    def restore_defaults(self, now_us: float) -> None:
        """Every stream at its default interval again, from ``now_us`` (a reboot)."""
        for msg_id in self.ids():
            self.set_interval(msg_id, -1.0, now_us)
        for msg_id, interval_us in self.default_interval_us.items():
            self.set_interval(msg_id, interval_us, now_us)

    def default_of(self, msg_id: int) -> float:
        """The default interval of ``msg_id`` [us], -1 if it is off by default."""
        return self.default_interval_us.get(msg_id, -1.0)

    def due(self, now_us: float) -> list[int]:
        """Message ids due at ``now_us``; each is rescheduled one interval later."""
        if now_us < self.next_any_us:
            return []
        c = due_ids(self.table, now_us, self.tick_us, self._out)
        self.sync()
        return self._out[:c].tolist()

"""Telemetry schedules: which message falls due on a link at which sim time.

Each link has a :class:`StreamSchedule` (message id -> interval), scheduled on sim time and
checked after every control tick; SET_MESSAGE_INTERVAL changes it per link (docs/sitl.md).
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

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
}
API, GCS = 0, 1  #: column of DEFAULT_RATES_HZ


class StreamSchedule:
    """Message id -> interval [sim us] of one link, and when each falls due next.

    Parameters
    ----------
    link : int
        :data:`API` or :data:`GCS`: the column of :data:`DEFAULT_RATES_HZ` to start from.
    tick_us : float
        The control period [us]: no stream is faster than one message per tick.
    """

    def __init__(self, link: int, tick_us: float) -> None:
        self.tick_us = tick_us
        self.interval_us: dict[int, float] = {}
        self.next_due_us: dict[int, float] = {}
        #: The earliest of ``next_due_us`` (inf if nothing streams).
        self.next_any_us = math.inf
        #: The first tick whose sim time is >= ``next_any_us`` (inf if nothing streams): one
        #: compare per batch of ticks.
        self.next_tick: float = math.inf
        for msg_id, hz in DEFAULT_RATES_HZ.items():
            self.set_interval(msg_id, 1e6 / hz[link] if hz[link] > 0 else -1.0, 0.0)
        self.default_interval_us = dict(self.interval_us)

    def set_interval(self, msg_id: int, interval_us: float, now_us: float) -> None:
        """Stream ``msg_id`` every ``interval_us`` from ``now_us`` (<= 0: off); 0 is not
        special here (see :meth:`default_of`)."""
        if interval_us > 0:
            self.interval_us[msg_id] = max(interval_us, self.tick_us)
            self.next_due_us[msg_id] = now_us
        else:
            self.interval_us.pop(msg_id, None)
            self.next_due_us.pop(msg_id, None)
        self._set_next(min(self.next_due_us.values(), default=math.inf))

    def _set_next(self, next_any_us: float) -> None:
        """Set :attr:`next_any_us` and :attr:`next_tick` (the first ``k >= 0`` with
        ``round(k * tick_us) >= next_any_us``, the vehicle's ``time_us`` of tick ``k``)."""
        self.next_any_us = next_any_us
        if next_any_us == math.inf:
            self.next_tick = math.inf
            return
        tick_us = self.tick_us
        k = int(next_any_us // tick_us)  # no earlier tick qualifies (tick_us >= 1)
        while round(k * tick_us) < next_any_us:
            k += 1
        self.next_tick = k

    def default_of(self, msg_id: int) -> float:
        """The default interval of ``msg_id`` [us], -1 if it is off by default."""
        return self.default_interval_us.get(msg_id, -1.0)

    def due(self, now_us: float) -> list[int]:
        """Message ids due at ``now_us``; each is rescheduled one interval later."""
        if now_us < self.next_any_us:
            return []
        out = []
        nd, iv = self.next_due_us, self.interval_us
        for msg_id, due in nd.items():
            if now_us >= due:
                out.append(msg_id)
                nxt = due + iv[msg_id]
                nd[msg_id] = nxt if nxt > now_us else now_us + iv[msg_id]
        self._set_next(min(nd.values()))
        return out

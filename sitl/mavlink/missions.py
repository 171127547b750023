"""The mission protocol, vehicle side, for mission, geofence and rally items.

Uploads (MISSION_COUNT, or MISSION_WRITE_PARTIAL_LIST for a range of stored items): the
vehicle requests item after item with MISSION_REQUEST_INT, checks each one as it arrives
(:func:`sitl.mavlink.plans.check`) and answers the last one with MISSION_ACK; an error
(unsupported command or frame, invalid parameter, too many items, an item beyond the count,
another mission type, inconsistent fence polygons) ends the upload with that MISSION_ACK and
keeps what was stored. An out-of-order item inside the range is dropped and the expected one
requested again; a request that gets no item within :data:`ITEM_TIMEOUT_S` (wall time) is
sent again, until the uploader has been silent for :data:`UPLOAD_TIMEOUT_S`; then the
upload ends with MISSION_ACK OPERATION_CANCELLED (PX4's timeouts). One upload at a time per
link: another partner on that link gets MISSION_ACK ERROR, the same partner restarts it with
a MISSION_COUNT before its first item.
A completed upload replaces the stored list at once (a mission flown in AUTO.MISSION goes on
with the new one, as PX4 does).

Downloads: MISSION_REQUEST_LIST -> MISSION_COUNT, then each MISSION_REQUEST_INT (or legacy
MISSION_REQUEST) is answered with MISSION_ITEM_INT (or MISSION_ITEM), an index out of range
with MISSION_ACK INVALID_SEQUENCE; MISSION_REQUEST_PARTIAL_LIST sends the items of its range.
MISSION_CLEAR_ALL clears a type (or all), MISSION_SET_CURRENT picks the current mission item
(MISSION_CURRENT to all on success, a STATUSTEXT otherwise). The vehicle's progress
(:attr:`sitl.vehicle.mission.Mission.events`) leaves as MISSION_ITEM_REACHED and
MISSION_CURRENT on both links; MISSION_CURRENT also streams (:meth:`MissionService.current`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import plans
from sitl.mavlink.plans import FENCE, MISSION, TYPES, Item
from sitl.vehicle import mission as ms
from sitl.vehicle import vehicle as vh
from sitl.vehicle.fence import Zones

if TYPE_CHECKING:
    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.services import Server

#: An upload request not answered within this is sent again [s of wall time] (the MAVLink
#: mission protocol's item timeout, PX4's retry timeout) ...
ITEM_TIMEOUT_S = 0.25
#: ... until the uploader has sent nothing of the upload for this long [s of wall time]; then
#: it is cancelled (PX4's mission protocol timeout).
UPLOAD_TIMEOUT_S = 5.0
_ALL = mavlink.MAV_MISSION_TYPE_ALL
R = mavlink  # MAV_MISSION_RESULT values


@dataclass(slots=True)
class _Upload:
    """One upload in progress on a link."""

    partner: tuple[int, int]  #: (sysid, compid) of the uploader
    mission_type: int
    start: int  #: the first index it writes
    end: int  #: one past the last
    seq: int  #: the index requested next
    replace: bool  #: the whole list (MISSION_COUNT), else a range of it (a partial write)
    deadline: float = 0.0  #: perf_counter() time after which the request is sent again
    heard: float = 0.0  #: perf_counter() time of the uploader's latest message of it
    items: list[Item] = field(default_factory=list)


class MissionService:
    """Mission protocol handlers for a server (:class:`sitl.mavlink.services.Server`)."""

    def __init__(self, server: Server) -> None:
        self.server = server
        #: the stored items of each type
        self.store: dict[int, list[Item]] = {t: [] for t in TYPES}
        #: the stored fence is the scenario's obstacles, shown and not enforced
        #: (:meth:`show_obstacles`) until a fence is uploaded or cleared
        self.fence_informational = False
        self._uploads: dict[int, tuple[Endpoint, _Upload]] = {}  # id(link) -> its upload
        #: id(link) -> (partner, type, last seq) of its latest completed upload (a repeated
        #: last item is acknowledged again: the uploader lost the ACK)
        self._done: dict[int, tuple] = {}

    def handlers(self) -> dict:
        """Message type -> handler(ep, msg)."""
        return {
            "MISSION_REQUEST_LIST": self.on_list,
            "MISSION_COUNT": self.on_count,
            "MISSION_WRITE_PARTIAL_LIST": self.on_write_partial,
            "MISSION_ITEM_INT": self.on_item,
            "MISSION_ITEM": self.on_item,
            "MISSION_REQUEST_INT": self.on_request,
            "MISSION_REQUEST": self.on_request,
            "MISSION_REQUEST_PARTIAL_LIST": self.on_request_partial,
            "MISSION_CLEAR_ALL": self.on_clear,
            "MISSION_SET_CURRENT": self.on_set_current,
            "MISSION_ACK": self.on_ack,
        }

    # ------------------------------------------------------------------ obstacles, events
    def show_obstacles(self, obstacles) -> None:
        """Offer ``obstacles`` (rows ``x, y, height, radius`` [m; world ENU]) as the fence's
        exclusion circles, for ground-control tools to show; not enforced."""
        self.store[FENCE] = plans.obstacle_circles(obstacles, self.server.origin)
        self.fence_informational = True

    def vehicle_events(self, events: list) -> None:
        """The vehicle's mission progress as MISSION_ITEM_REACHED / MISSION_CURRENT on both
        links."""
        srv = self.server
        for kind, seq in events:
            if kind == ms.REACHED:
                srv.send_all(mavlink.MAVLink_mission_item_reached_message(seq))
            else:
                srv.send_all(mavlink.MAVLink_mission_current_message(*self.current()))

    def current(self) -> tuple:
        """MISSION_CURRENT's fields: seq, total (UINT16_MAX: no mission), mission_state,
        mission_mode (1 in AUTO.MISSION, else 2)."""
        v = self.server.v
        n = len(v.mission.steps)
        flying = v.mode == vh.Mode.MISSION
        if not n:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif v.mission.done:
            state = mavlink.MISSION_STATE_COMPLETE
        elif v.mission.started:
            state = mavlink.MISSION_STATE_ACTIVE if flying else mavlink.MISSION_STATE_PAUSED
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        return (v.mission.seq if n else 0, n if n else 0xFFFF, state, 1 if flying else 2)

    # ------------------------------------------------------------------ replies
    def _send(self, ep: Endpoint, msg) -> None:
        self.server.send(ep, msg)

    def _ack(self, ep: Endpoint, to: tuple[int, int], result: int, mission_type: int) -> None:
        self._send(ep, mavlink.MAVLink_mission_ack_message(*to, result, mission_type))

    @staticmethod
    def _src(msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    # ------------------------------------------------------------------ uploads
    def on_count(self, ep: Endpoint, msg) -> None:
        self._begin(ep, msg, 0, msg.count, replace=True)

    def on_write_partial(self, ep: Endpoint, msg) -> None:
        start, end = msg.start_index, msg.end_index
        stored = self.store.get(msg.mission_type, ())
        if not 0 <= start <= end < len(stored):
            self._ack(ep, self._src(msg), R.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        self._begin(ep, msg, start, end + 1, replace=False)

    def _begin(self, ep: Endpoint, msg, start: int, end: int, replace: bool) -> None:
        """An upload of indices ``start`` .. ``end - 1`` (``replace``: the whole list)."""
        src, mtype = self._src(msg), msg.mission_type
        if mtype not in TYPES:
            self._ack(ep, src, R.MAV_MISSION_INVALID, mtype)
            return
        busy = self._uploads.get(id(ep))
        if busy is not None:
            up = busy[1]
            if up.partner != src or up.items:  # another partner, or items already in
                self.server.statustext(vh.SEV_WARNING, "Mission upload busy", throttle=True)
                self._ack(ep, src, R.MAV_MISSION_ERROR, mtype)
                return
        if end - start > plans.CAPACITY[mtype]:
            self._uploads.pop(id(ep), None)
            self._ack(ep, src, R.MAV_MISSION_NO_SPACE, mtype)
            return
        if replace and end == 0:  # an empty upload: the same as a clear
            self._uploads.pop(id(ep), None)
            self._store(mtype, [])
            self._ack(ep, src, R.MAV_MISSION_ACCEPTED, mtype)
            return
        up = _Upload(src, mtype, start, end, start, replace, heard=time.perf_counter())
        self._uploads[id(ep)] = (ep, up)
        self._request(ep, up)

    def _request(self, ep: Endpoint, up: _Upload) -> None:
        self._send(ep, mavlink.MAVLink_mission_request_int_message(*up.partner, up.seq,
                                                                   up.mission_type))
        up.deadline = time.perf_counter() + ITEM_TIMEOUT_S

    def _cancel(self, ep: Endpoint, up: _Upload, result: int | None) -> None:
        """End the upload (with a MISSION_ACK of ``result`` unless None); nothing changes."""
        self._uploads.pop(id(ep), None)
        if result is not None:
            self._ack(ep, up.partner, result, up.mission_type)

    def on_item(self, ep: Endpoint, msg) -> None:
        src, entry = self._src(msg), self._uploads.get(id(ep))
        up = entry[1] if entry is not None else None
        if up is None or up.partner != src:
            if self._done.get(id(ep)) == (src, msg.mission_type, msg.seq):
                self._ack(ep, src, R.MAV_MISSION_ACCEPTED, msg.mission_type)
            else:
                self._ack(ep, src, R.MAV_MISSION_ERROR, msg.mission_type)
            return
        if msg.mission_type != up.mission_type:
            self._cancel(ep, up, R.MAV_MISSION_ERROR)
            return
        if not up.start <= msg.seq < up.end:  # beyond the count: never part of this upload
            self._cancel(ep, up, R.MAV_MISSION_INVALID_SEQUENCE)
            return
        up.heard = time.perf_counter()
        if msg.seq != up.seq:  # out of order: dropped, the expected one asked for again
            if msg.seq > up.seq:
                self._request(ep, up)
            return
        item = Item.of(msg)
        result = plans.check(up.mission_type, item)
        if result != R.MAV_MISSION_ACCEPTED:
            self.server.statustext(vh.SEV_WARNING, f"Mission item {msg.seq} rejected")
            self._cancel(ep, up, result)
            return
        up.items.append(item)
        up.seq += 1
        if up.seq < up.end:
            self._request(ep, up)
            return
        self._uploads.pop(id(ep), None)
        new = up.items
        if not up.replace:  # a partial write: the rest of the stored list stays
            old = self.store[up.mission_type]
            new = old[:up.start] + new + old[up.end:]
        result = plans.check_plan(up.mission_type, new)
        if result == R.MAV_MISSION_ACCEPTED:
            self._store(up.mission_type, new)
            self._done[id(ep)] = (src, up.mission_type, msg.seq)
        self._ack(ep, src, result, up.mission_type)

    def on_ack(self, ep: Endpoint, msg) -> None:
        """The uploader cancels (MISSION_ACK OPERATION_CANCELLED); other ACKs end a
        download, which keeps no state."""
        entry = self._uploads.get(id(ep))
        if (entry is not None and entry[1].partner == self._src(msg)
                and msg.type == R.MAV_MISSION_OPERATION_CANCELLED):
            self._cancel(ep, entry[1], None)

    def cancel_uploads(self) -> None:
        """End every upload in progress without a MISSION_ACK (a reboot)."""
        self._uploads.clear()

    def check_timeouts(self, now: float) -> None:
        """Send again the requests unanswered since :data:`ITEM_TIMEOUT_S`; cancel the
        uploads whose uploader was silent for :data:`UPLOAD_TIMEOUT_S` (``now``:
        ``perf_counter()``)."""
        for ep, up in list(self._uploads.values()):
            if now < up.deadline:
                continue
            if now - up.heard >= UPLOAD_TIMEOUT_S:
                self.server.statustext(vh.SEV_WARNING, "Mission upload timed out")
                self._cancel(ep, up, R.MAV_MISSION_OPERATION_CANCELLED)
            else:
                self._request(ep, up)
        if self._uploads:
            self.server.flush()

    def _store(self, mission_type: int, items: list[Item]) -> None:
        """Keep ``items`` and hand them to the vehicle."""
        srv = self.server
        v, origin, home_z = srv.v, srv.origin, float(srv.v.home_enu[2])
        self.store[mission_type] = items
        if mission_type == MISSION:
            current = next((k for k, it in enumerate(items) if it.current), 0)
            v.mission.load(plans.steps(items, origin, home_z), current)
        elif mission_type == FENCE:
            self.fence_informational = False
            v.fence.zones = plans.zones(items, origin)
        else:
            v.mission.rally = plans.rally_points(items, origin, home_z)
        srv.flush_vehicle_messages()

    # ------------------------------------------------------------------ downloads, clear
    def on_list(self, ep: Endpoint, msg) -> None:
        mtype = msg.mission_type
        if mtype not in TYPES:
            self._ack(ep, self._src(msg), R.MAV_MISSION_INVALID, mtype)
            return
        self._send(ep, mavlink.MAVLink_mission_count_message(*self._src(msg),
                                                             len(self.store[mtype]), mtype))

    def _item(self, ep: Endpoint, to, mtype: int, seq: int, as_int: bool) -> None:
        current = mtype == MISSION and seq == self.server.v.mission.seq
        self._send(ep, self.store[mtype][seq].message(seq, mtype, to, current, as_int))

    def on_request(self, ep: Endpoint, msg) -> None:
        src, mtype, seq = self._src(msg), msg.mission_type, msg.seq
        if mtype not in TYPES or not 0 <= seq < len(self.store[mtype]):
            self._ack(ep, src, R.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        self._item(ep, src, mtype, seq, msg.get_type() == "MISSION_REQUEST_INT")

    def on_request_partial(self, ep: Endpoint, msg) -> None:
        src, mtype = self._src(msg), msg.mission_type
        n = len(self.store[mtype]) if mtype in TYPES else 0
        start, end = msg.start_index, msg.end_index
        end = n - 1 if end == -1 else end
        if not 0 <= start <= end < n:
            self._ack(ep, src, R.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        for seq in range(start, end + 1):
            self._item(ep, src, mtype, seq, True)

    def on_clear(self, ep: Endpoint, msg) -> None:
        src, mtype = self._src(msg), msg.mission_type
        if mtype not in (*TYPES, _ALL):
            self._ack(ep, src, R.MAV_MISSION_INVALID, mtype)
            return
        if id(ep) in self._uploads:
            self._ack(ep, src, R.MAV_MISSION_ERROR, mtype)
            return
        for t in (TYPES if mtype == _ALL else (mtype,)):
            self._store(t, [])
        if mtype in (FENCE, _ALL):
            self.server.v.fence.zones = Zones()
        self._ack(ep, src, R.MAV_MISSION_ACCEPTED, mtype)

    def on_set_current(self, ep: Endpoint, msg) -> None:
        self.server.v.mission.set_current(msg.seq)
        self.server.flush_vehicle_messages()

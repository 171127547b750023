"""The mission protocol, as a stub: the vehicle flies no missions but answers like one.

Downloads report zero items; uploads are requested item by item (MISSION_REQUEST_INT) and
acknowledged, but not stored; MISSION_CLEAR_ALL is acknowledged. Enough for QGroundControl's
connect sequence and MAVSDK's mission plugin.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.services import Server


class MissionStub:
    """Mission handlers for a server (:class:`sitl.mavlink.services.Server`); one upload in
    progress per link."""

    def __init__(self, server: Server) -> None:
        self.server = server
        #: id(link) -> (item count, next expected seq, mission type)
        self._upload: dict[int, tuple[int, int, int]] = {}

    def handlers(self) -> dict:
        """Message type -> handler(ep, msg)."""
        return {
            "MISSION_REQUEST_LIST": self.on_list,
            "MISSION_COUNT": self.on_count,
            "MISSION_ITEM_INT": self.on_item,
            "MISSION_ITEM": self.on_item,
            "MISSION_CLEAR_ALL": self.on_clear,
            "MISSION_REQUEST_INT": self.on_request,
            "MISSION_REQUEST": self.on_request,
        }

    def _reply(self, ep: Endpoint, reply) -> None:
        self.server.send(ep, reply)

    def _ack(self, ep: Endpoint, msg, result: int, mission_type: int) -> None:
        self._reply(ep, mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))

    def _request_item(self, ep: Endpoint, msg, seq: int, mission_type: int) -> None:
        self._reply(ep, mavlink.MAVLink_mission_request_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), seq, mission_type))

    def on_list(self, ep: Endpoint, msg) -> None:
        self._reply(ep, mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))

    def on_count(self, ep: Endpoint, msg) -> None:
        if msg.count == 0:
            self._ack(ep, msg, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)
            self._upload.pop(id(ep), None)
            return
        self._upload[id(ep)] = (msg.count, 0, msg.mission_type)
        self._request_item(ep, msg, 0, msg.mission_type)

    def on_item(self, ep: Endpoint, msg) -> None:
        up = self._upload.get(id(ep))
        if up is None:
            return
        count, expected, mtype = up
        if msg.seq != expected:
            self._request_item(ep, msg, expected, mtype)
            return
        if expected + 1 >= count:
            self._upload.pop(id(ep), None)
            self._ack(ep, msg, mavlink.MAV_MISSION_ACCEPTED, mtype)
        else:
            self._upload[id(ep)] = (count, expected + 1, mtype)
            self._request_item(ep, msg, expected + 1, mtype)

    def on_clear(self, ep: Endpoint, msg) -> None:
        """MISSION_CLEAR_ALL: nothing stored, nothing to clear."""
        self._ack(ep, msg, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)

    def on_request(self, ep: Endpoint, msg) -> None:
        """A request for an item we do not have (the count was 0)."""
        self._ack(ep, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)

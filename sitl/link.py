"""The vehicle's MAVLink 2 server: two links, message dispatch, ticks and their telemetry.

:class:`MavlinkServer` serves a :class:`sitl.vehicle.Vehicle` over two
:class:`sitl.endpoint.Endpoint` links (the API link and the ground-control link) and answers
like a PX4 SITL vehicle (docs/mavlink-notes.md, docs/sitl.md). It ties together the parts that
each do one job: :mod:`sitl.telemetry` (messages), :mod:`sitl.streams` (their schedule),
:mod:`sitl.commands`, :mod:`sitl.setpoints`, :mod:`sitl.mavparams`, :mod:`sitl.missions`.
MAVLink's NED becomes the vehicle's ENU in those modules only (:mod:`sitl.frames`).

Single-threaded: the caller's select loop hands it readable endpoints (:meth:`poll`) and asks
it to run due ticks (:meth:`run_ticks`); :meth:`next_event_tick` says when it next has
something to send, so the loop can sleep until then. Every received datagram is handled
inside ``try``: a malformed frame, a field out of range or a bug in one handler costs that
datagram, never the process.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink.dialects.v20 import common as mavlink

from sitl import setpoints as sp
from sitl import vehicle as vh
from sitl.commands import CommandService
from sitl.endpoint import Endpoint
from sitl.mavparams import ParamService
from sitl.missions import MissionStub
from sitl.streams import API, GCS, StreamSchedule
from sitl.telemetry import Telemetry

#: Sim epoch of SYSTEM_TIME and the .tlog when no wall epoch is wanted (2026-01-01T00:00Z).
SIM_EPOCH_US = 1767225600 * 1_000_000
#: The hot messages, read as tuples of field values (no pymavlink message objects): the
#: station's setpoint and lockstep grant of every outer tick.
_FIELD_IDS = (mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
              mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED)


def _target_indices(msg_id: int) -> tuple[int, int]:
    """Indices of target_system and target_component in the fields of ``msg_id``."""
    names = mavlink.mavlink_map[msg_id].fieldnames
    return names.index("target_system"), names.index("target_component")


def _type_name(frame) -> str:
    """The message type of a frame (pymavlink's ``get_type()``)."""
    mid, body = frame[0], frame[3]
    if body is not None and body.__class__ is not tuple:
        return body.get_type()
    cls = mavlink.mavlink_map.get(mid)
    return cls.msgname if cls is not None else f"UNKNOWN_{mid}"


class MavlinkServer:
    """A :class:`Vehicle` on two MAVLink links (API first, GCS second).

    Parameters
    ----------
    vehicle : Vehicle
    sysid : int
        Our system id (component 1).
    origin : (lat_deg, lon_deg, alt_m)
        Geodetic position of the world ENU origin (``--home``), shared by all vehicles.
    api_url, gcs_url : str
        pymavlink connection strings.
    lockstep : bool
        Accept MAV_CMD_USER_1 time grants on the API link.
    log_dir : Path or None
        Write ``sitl-<sysid>-api.tlog`` and ``sitl-<sysid>-gcs.tlog`` there.
    wall_epoch : bool
        SYSTEM_TIME and tlog stamps from the wall clock at start (else :data:`SIM_EPOCH_US`).
    """

    def __init__(self, vehicle: vh.Vehicle, sysid: int, origin, api_url: str, gcs_url: str,
                 lockstep: bool = False, log_dir: Path | None = None,
                 wall_epoch: bool = True) -> None:
        self.v = vehicle
        self.sysid = sysid
        self._for_us = (0, sysid)  # target_system values addressed to us
        self.origin = tuple(float(x) for x in origin)
        self.lockstep = lockstep
        log = Path(log_dir) if log_dir else None
        if log:
            log.mkdir(parents=True, exist_ok=True)

        def link(name: str, url: str, column: int) -> Endpoint:
            return Endpoint(name, url, sysid, StreamSchedule(column, vehicle.tick_us),
                            log / f"sitl-{sysid}-{name}.tlog" if log else None,
                            fields=_FIELD_IDS)

        self.api = link("api", api_url, API)
        self.gcs = link("gcs", gcs_url, GCS)
        self.links = (self.api, self.gcs)
        #: SYSTEM_TIME / tlog stamps: epoch + sim time (wall epoch of the start, or fixed).
        self.epoch_us = int(time.time() * 1e6) if wall_epoch else SIM_EPOCH_US
        self.telemetry = Telemetry(vehicle, sysid, self.origin, self.epoch_us)
        self._throttle: dict[str, int] = {}
        self.grants = 0
        self.last_grant_wall = 0.0
        self.setpoint_wall = 0.0  # perf_counter() of the first unapplied setpoint, 0 if none
        self.latencies_s: list[float] = []
        self.commands = CommandService(self)
        #: message type -> handler(ep, msg), for the ids read as pymavlink messages
        self._handlers = {
            **self.commands.handlers(),
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            **ParamService(self).handlers(),
            **MissionStub(self).handlers(),
            "TIMESYNC": self._on_timesync,
        }
        #: message id -> (handler(ep, src, comp, fields), index of target_system, of
        #: target_component in the fields), for the ids read as field tuples (_FIELD_IDS)
        self._field_handlers = {
            mid: (handler, *_target_indices(mid)) for mid, handler in (
                (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, self.commands.on_command_long),
                (mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, self._on_sp_local),
            )
        }

    # ------------------------------------------------------------------ output
    def stamp_us(self) -> int:
        """tlog stamp of now: epoch + sim time [us]."""
        return self.epoch_us + self.v.time_us

    def send(self, ep: Endpoint, msg) -> None:
        ep.send(msg, self.stamp_us())

    def send_values(self, ep: Endpoint, cls, values) -> None:
        """Send ``cls(*values)`` on ``ep`` (:meth:`Endpoint.send_values`)."""
        ep.send_batch(((cls, values),), self.epoch_us + self.v.time_us)

    def send_all(self, msg) -> None:
        for ep in self.links:
            ep.send(msg, self.stamp_us())

    def statustext(self, severity: int, text: str, throttle: bool = False) -> None:
        """STATUSTEXT on both links; ``throttle``: a repeated text at most once per sim s."""
        if throttle:
            last = self._throttle.get(text)
            if last is not None and self.v.ticks - last < self.v.control_hz:
                return
            self._throttle[text] = self.v.ticks
        msg = mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)
        self.send_all(msg)

    def flush_vehicle_messages(self) -> None:
        """Send the vehicle's pending notes as STATUSTEXT."""
        msgs = self.v.messages
        if msgs:
            self.v.messages = []
            for severity, text in msgs:
                self.statustext(severity, text)

    def flush(self) -> None:
        """Send what both links have queued (one datagram each, if it fits)."""
        if self.api.queued:
            self.api.flush()
        if self.gcs.queued:
            self.gcs.flush()

    def presence_heartbeat(self) -> None:
        """Lockstep idle: a heartbeat off the sim schedule so stations can find us."""
        self.send_all(self.telemetry.message(mavlink.MAVLINK_MSG_ID_HEARTBEAT))

    # ------------------------------------------------------------------ time
    def run_ticks(self, n: int) -> None:
        """Advance ``n`` control ticks; after each, send the streams that fell due.

        Ticks run in stretches up to the next tick at which a stream falls due (or a vehicle
        note is queued), which :meth:`Vehicle.run` may run as one kernel call; the messages,
        their order and their sim-time stamps are those of ticking one by one.
        """
        if self.setpoint_wall:
            self.latencies_s.append(time.perf_counter() - self.setpoint_wall)
            self.setpoint_wall = 0.0
        v, epoch = self.v, self.epoch_us
        api, gcs = self.api, self.gcs
        sa, sg = api.streams, gcs.streams
        end = v.ticks + n
        while v.ticks < end:
            due = sa.next_any_us if sa.next_any_us < sg.next_any_us else sg.next_any_us
            stop = end if due == math.inf else min(end, self._tick_at(due))
            v.run(stop - v.ticks, stop_on_note=True)
            if v.messages:
                self.flush_vehicle_messages()
            now = v.time_us
            if now >= sa.next_any_us:
                self._send_streams(api, sa.due(now), epoch + now)
            if now >= sg.next_any_us:
                self._send_streams(gcs, sg.due(now), epoch + now)

    def _send_streams(self, ep: Endpoint, msg_ids: list[int], stamp_us: int) -> None:
        """Send the telemetry messages ``msg_ids`` of this tick on ``ep``; each one's values
        are computed as it is packed (one that fails leaves the earlier ones sent)."""
        classes, values = self.telemetry.classes, self.telemetry.values
        ep.send_batch(zip(map(classes.get, msg_ids), map(values, msg_ids), strict=True),
                      stamp_us)

    def _tick_at(self, due_us: float) -> int:
        """The first tick after the current one whose sim time [us] is >= ``due_us``."""
        tick_us, k = self.v.tick_us, self.v.ticks + 1
        k = max(k, math.floor(due_us / tick_us))
        while round(k * tick_us) < due_us:
            k += 1
        return k

    def next_event_tick(self) -> int:
        """The first tick after which a stream falls due (at least the next tick)."""
        due_us = min(ep.streams.next_any_us for ep in self.links)
        if due_us == math.inf:
            return self.v.ticks + 1 + round(self.v.control_hz)  # nothing streams: a second
        return self._tick_at(due_us)

    # ------------------------------------------------------------------ input
    def poll(self, ep: Endpoint) -> int:
        """Read and handle everything waiting on ``ep``; returns how many messages."""
        handled = 0
        for frames, raw in ep.read():
            handled += len(frames)
            for k, frame in enumerate(frames):
                try:
                    self._handle(ep, frame, raw[k] if raw is not None else None)
                except Exception as exc:
                    ep.bad += 1
                    with contextlib.suppress(Exception):
                        self.statustext(vh.SEV_WARNING,
                                        f"Rejected {_type_name(frame)}: {type(exc).__name__}",
                                        throttle=True)
            if frames:
                self.flush()  # the replies to one datagram leave together, before the next
        return handled

    def _handle(self, ep: Endpoint, frame, raw) -> None:
        """One valid frame: count it, log it, hand it to its handler if it is for us."""
        mid, src, comp, body = frame
        ep.received += 1
        if raw is not None:
            ep.log(raw, self.epoch_us + self.v.time_us)
        if body.__class__ is tuple:
            handler, i_sys, i_comp = self._field_handlers[mid]
            if body[i_sys] in self._for_us and body[i_comp] in (0, 1):
                handler(ep, src, comp, body)
            return
        if body is None:  # an id outside the dialect: logged, nothing to do
            return
        handler = self._handlers.get(body.get_type())
        if handler is None:
            return
        ts = getattr(body, "target_system", 0)
        tc = getattr(body, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, 1):
            return  # addressed to another vehicle or component
        handler(ep, body)

    # ------------------------------------------------------------------ setpoints, time sync
    def _apply_setpoint(self, target: sp.Setpoint | str) -> None:
        if isinstance(target, str):
            self.statustext(vh.SEV_WARNING, f"Setpoint rejected: {target}", throttle=True)
        elif self.v.offboard_setpoint(*target):
            if not self.setpoint_wall:
                self.setpoint_wall = time.perf_counter()
        else:
            self.flush_vehicle_messages()

    def _on_sp_local(self, ep: Endpoint, src: int, comp: int, fields: tuple) -> None:
        target = sp.from_local_ned_fields(fields, self.v.state[0], self.telemetry.yaw_ned)
        self._apply_setpoint(target)

    def _on_sp_global(self, ep: Endpoint, msg) -> None:
        self._apply_setpoint(sp.from_global_int(msg, self.origin, self.v.home_enu[2]))

    def _on_timesync(self, ep: Endpoint, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our (sim) time in ns, echo ts1
            self.send(ep, mavlink.MAVLink_timesync_message(self.v.time_us * 1000, msg.ts1))

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        for ep in self.links:
            ep.close()

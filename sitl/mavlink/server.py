"""The vehicle's MAVLink 2 server: two links, message dispatch, ticks and their telemetry.

:class:`MavlinkServer` serves a :class:`sitl.vehicle.vehicle.Vehicle` over two
:class:`sitl.mavlink.endpoint.Endpoint` links (the API link and the ground-control link) and
answers
like a PX4 SITL vehicle (docs/sitl.md). It dispatches what arrives to the parts that each do
one job: :mod:`sitl.mavlink.commands`, :mod:`sitl.mavlink.setpoints`,
:mod:`sitl.mavlink.parameters`, :mod:`sitl.mavlink.missions`, :mod:`sitl.mavlink.ftp` (which see it
through
:class:`sitl.mavlink.services.Server`); it sends on its links itself, runs ticks through its
:class:`sitl.mavlink.ticks.TickRunner` (:mod:`sitl.mavlink.telemetry` messages on the
:mod:`sitl.mavlink.streams` schedule) and serves the lockstep API link in compiled code through
its :class:`sitl.mavlink.serving.SteadyServing`.
MAVLink's NED becomes the vehicle's ENU in those modules only (:mod:`common.frames`).

Single-threaded: the caller's select loop hands it readable endpoints (:meth:`poll`) and asks
it to run due ticks (:meth:`run_ticks`); :meth:`next_event_tick` says when it next has
something to send, so the loop can sleep until then. Every received datagram is handled
inside ``try``: a malformed frame, a field out of range or a bug in one handler costs that
datagram, never the process.

Who may command it is :class:`sitl.mavlink.admission.Admission`'s to say (refused senders are
counted, commands answered DENIED); with a signing key (:mod:`common.mavlink.signing`) both links
sign and accept only signed frames (the compiled paths check the standard datagram's,
:mod:`common.mavlink.signatures`, the general reader the rest), newer than the last of their
stream in one timestamp table of both links (a frame replayed on the other link is refused),
and SETUP_SIGNING changes the key of both links.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink import signing
from common.mavlink.framing import MAX_FRAME, frame_ack
from common.mavlink.signatures import SIGN
from sitl.mavlink import fastpath as fast
from sitl.mavlink import setpoints as sp
from sitl.mavlink.admission import COMMANDING, Admission
from sitl.mavlink.commands import CommandService
from sitl.mavlink.endpoint import Endpoint
from sitl.mavlink.ftp import FtpService
from sitl.mavlink.hotframes import HOT_IDS
from sitl.mavlink.missions import MissionService
from sitl.mavlink.modes import NAMES
from sitl.mavlink.parameters import ParamService
from sitl.mavlink.serving import SteadyServing
from sitl.mavlink.streams import API, GCS, SCHEDULE, StreamSchedule
from sitl.mavlink.telemetry import Telemetry
from sitl.mavlink.ticks import TickRunner
from sitl.vehicle import vehicle as vh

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
    admission : Admission or None
        Who may command the vehicle (None: everyone).
    signing_key : bytes or None
        Sign both links with this key and accept only signed frames.
    """

    def __init__(self, vehicle: vh.Vehicle, sysid: int, origin, api_url: str, gcs_url: str,
                 lockstep: bool = False, log_dir: Path | None = None,
                 wall_epoch: bool = True, admission: Admission | None = None,
                 signing_key: bytes | None = None) -> None:
        self.v = vehicle
        vehicle.mode_names = NAMES  # (its notes name the modes as PX4 does)
        self.sysid = sysid
        self._for_us = (0, sysid)  # target_system values addressed to us
        self.origin = tuple(float(x) for x in origin)
        self.lockstep = lockstep
        log = Path(log_dir) if log_dir else None
        if log:
            log.mkdir(parents=True, exist_ok=True)

        #: both links' stream schedules in one array (sitl.mavlink.stretches.run_stretches reads it)
        self.tables = np.zeros(2, SCHEDULE)

        def link(name: str, url: str, column: int) -> Endpoint:
            streams = StreamSchedule(column, vehicle.tick_us,
                                     self.tables[column:column + 1])
            return Endpoint(name, url, sysid, streams,
                            log / f"sitl-{sysid}-{name}.tlog" if log else None,
                            fields=_FIELD_IDS)

        self.api = link("api", api_url, API)
        self.gcs = link("gcs", gcs_url, GCS)
        self.links = (self.api, self.gcs)
        #: the last signed timestamp per stream (link id, system, component), of both links
        self.signed_streams = signing.StreamTable()
        #: both links' signing state (common.mavlink.signatures.SIGN), API first
        self.signs = np.zeros(2, SIGN)
        self.admission = admission or Admission()
        if lockstep:
            self.admission.hold_s = None  # (sitl.mavlink.admission: held while flown)
        self.set_signing(signing_key)
        #: SYSTEM_TIME / tlog stamps: epoch + sim time (wall epoch of the start, or fixed).
        self.epoch_us = int(time.time() * 1e6) if wall_epoch else SIM_EPOCH_US
        self.telemetry = Telemetry(vehicle, sysid, self.origin, self.epoch_us)
        self._throttle: dict[str, int] = {}
        self.grants = 0
        self.last_grant_wall = 0.0
        #: keep :attr:`latencies_s` (setpoint received -> start of the tick that uses it)
        self.track_latency = log is not None
        self.setpoint_wall = 0.0  # perf_counter() of the first unapplied setpoint, 0 if none
        self.setpoint_new = False  #: a setpoint was stored that no tick has used yet
        self.latencies_s: list[float] = []
        self.received_s = 0.0  # perf_counter() arrival of the datagram being handled, 0: now
        self.commands = CommandService(self)
        self.missions = MissionService(self)
        tm, mc = self.telemetry, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT  # it streams too
        tm.fill[mc], tm.classes[mc], tm.ids = self.missions.current, mavlink.mavlink_map[mc], (
            tm.ids | {mc})
        self._ack = np.zeros(MAX_FRAME, np.uint8)  # send_ack's frame
        # the compiled runners' buffers: the serving record, the stretch runner's parameters,
        # frame records and frames, the record of the latest API telemetry
        self.serve_rec, self.run_rec, self.frame_recs, self.frames_out, self.api_last = (
            fast.buffers())
        self.ticker = TickRunner(self)
        #: the link whose standard lockstep datagrams are read in compiled code (None: none)
        self._fast_ep = self.api if lockstep and self.api.udp else None
        #: the API link's datagrams go through the steady-grant kernel
        #: (sitl.mavlink.fastpath.serve_loop)
        self.serves_steady = lockstep and self.api.direct and self.gcs.direct
        self.serving = SteadyServing(self, log is not None)
        self.fast_datagrams = 0  #: standard datagrams read by the fast path
        self.fast_ticks = 0  #: ticks run by sitl.mavlink.stretches.run_stretches
        #: message type -> handler(ep, msg), for the ids read as pymavlink messages
        self._handlers = {
            **self.commands.handlers(),
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            **ParamService(self).handlers(),
            **self.missions.handlers(),
            **FtpService(self).handlers(),
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        #: message id -> (handler(ep, src, comp, fields), index of target_system, of
        #: target_component in the fields), for the ids read as field tuples (_FIELD_IDS)
        self._field_handlers = {
            mid: (handler, *_target_indices(mid)) for mid, handler in (
                (mavlink.MAVLINK_MSG_ID_COMMAND_LONG, self.commands.on_command_long),
                (mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, self._on_sp_local),
            )
        }

    # ------------------------------------------------------------------ input
    def poll(self, ep: Endpoint, max_datagrams: int = 256) -> int:
        """Read and handle what is waiting on ``ep`` (up to ``max_datagrams``); returns how
        many messages."""
        handled = 0
        for _ in range(max_datagrams):
            n = self.poll_one(ep)
            if n is None:
                break
            handled += n
        return handled

    def poll_one(self, ep: Endpoint) -> int | None:
        """Read and handle one datagram (UDP) or read (TCP) waiting on ``ep``; how many
        messages it held, None if nothing was waiting."""
        if ep is self._fast_ep:
            if self.serves_steady:
                return self.serving.after_serve(self.serving.serve_steady(0, 0.0))
            data = ep.recv()
            if data is None:
                return None
            if (self.admission.everyone or self.admission.holds(ep.sender, time.monotonic())) \
                    and fast.read_standard(np.frombuffer(data, np.uint8), self.sysid,
                                           self.serve_rec, self.signs, self.signed_streams.rows):
                return self.serving.handle_standard(ep, data)
            return self.handle_datagram(ep, *ep.parse(data))
        data = ep.recv()
        if data is None:
            return None
        return self.handle_datagram(ep, *ep.parse(data))

    def handle_datagram(self, ep: Endpoint, frames: list, raw: list | None,
                        received_s: float = 0.0) -> int:
        """Handle the frames of one datagram read from ``ep`` (``raw``: their bytes for the
        tlog, or None), received at ``perf_counter()`` time ``received_s`` (0: now); how many.
        The replies leave together (one datagram if they fit) before the next is handled."""
        self.received_s = received_s
        for k, frame in enumerate(frames):
            try:
                self._handle(ep, frame, raw[k] if raw is not None else None)
            except Exception:
                self.rejected(ep, _type_name(frame))
        if frames:
            self.flush()
        return len(frames)

    def rejected(self, ep: Endpoint, type_name: str) -> None:
        """A frame of ``type_name`` whose handler raised: count it, say so (one text per
        message type, so the throttle's table stays as small as the dialect)."""
        ep.bad += 1
        with contextlib.suppress(Exception):
            self.statustext(vh.SEV_WARNING, f"Rejected {type_name}: its fields are unusable",
                            throttle=True)

    def _handle(self, ep: Endpoint, frame, raw) -> None:
        """One valid frame: count it, log it, hand it to its handler if it is for us."""
        mid, src, comp, body = frame
        ep.received += 1
        if raw is not None:
            ep.log(raw, self.epoch_us + self.v.time_us)
        if body.__class__ is tuple:
            handler, i_sys, i_comp = self._field_handlers[mid]
            if body[i_sys] in self._for_us and body[i_comp] in (0, 1) and (
                    self.admission.everyone or self._admitted(ep, mid, src, comp, body)):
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
        if not self.admission.everyone and not self._admitted(ep, mid, src, comp, body):
            return
        handler(ep, body)

    # ------------------------------------------------------------------ who may command
    def _admitted(self, ep: Endpoint, mid: int, src: int, comp: int, body) -> bool:
        """Whether ``src``:``comp`` may send this message (a field tuple or a pymavlink
        message) from :attr:`Endpoint.sender`; a refusal is counted, a command answered
        DENIED (:mod:`sitl.mavlink.admission`)."""
        adm = self.admission
        allowed = adm.allows(src, comp)
        if allowed and not adm.is_station(src, comp):
            return True  # an operator
        if mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            command = body[2]
        elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            command = body.command
        elif body.__class__ is tuple or body.get_type() in COMMANDING:
            command = None
        else:
            return True  # reads and requests: served to everyone
        if command is not None and adm.command_is_read_only(command):
            return True
        if allowed:
            before = adm.holder
            if adm.hold(ep.sender, src, comp, time.monotonic()):
                if adm.holder != before:
                    self.serving.held_by(adm.holder)
                return True
            self._refuse_held(ep, command, src, comp)
            return False
        adm.refuse(src, comp)
        if command is not None:
            self.send_ack(ep, command, mavlink.MAV_RESULT_DENIED, 0, src, comp)
        self.statustext(vh.SEV_WARNING, f"Refused commands from {src}:{comp}", throttle=True)
        return False

    def _refuse_held(self, ep: Endpoint, command: int | None, src: int, comp: int) -> None:
        """The station's ids from another address than the holder's: counted; a command
        answered DENIED and, at most every ``TELL_EVERY_S``, a STATUSTEXT naming the holder,
        both sent to that address alone."""
        sender = ep.sender
        text = self.admission.refuse_held(sender, time.monotonic())
        if command is None and text is None:
            return
        ep.flush()  # (what was queued goes where the link sends)
        if command is not None:
            self.send_ack(ep, command, mavlink.MAV_RESULT_DENIED, 0, src, comp)
        if text is not None:
            self.send(ep, mavlink.MAVLink_statustext_message(vh.SEV_WARNING, text.encode(), 0, 0))
        ep.flush_to(sender)

    # ------------------------------------------------------------------ signing
    def set_signing(self, key: bytes | None, initial_timestamp: int | None = None) -> None:
        """Sign both links with ``key`` (None: no signing) from ``initial_timestamp``, their
        streams' timestamps in one table (:attr:`signed_streams`)."""
        for link_id, ep in enumerate(self.links):
            signing.sign_link(ep.conn, ep.parser, key, link_id, initial_timestamp,
                              self.signed_streams, self.signs[link_id:link_id + 1])
        self.signing_key = key

    def _on_setup_signing(self, ep: Endpoint, msg) -> None:
        """SETUP_SIGNING (:mod:`common.mavlink.signing`): the admission check has passed; while
        signing, pymavlink has verified the frame's signature with the current key."""
        key, stamp = signing.setup_signing_message(msg)
        self.set_signing(key, stamp)
        self.statustext(vh.SEV_WARNING, "Signing on" if key is not None else "Signing off")

    # ------------------------------------------------------------------ setpoints, time sync
    def apply_setpoint(self, target: sp.Setpoint | str) -> None:
        if isinstance(target, str):
            self.statustext(vh.SEV_WARNING, f"Setpoint rejected: {target}", throttle=True)
        else:
            self.setpoint_stored(self.v.offboard_setpoint(*target))

    def setpoint_stored(self, ok: bool) -> None:
        """After the vehicle took (``ok``) or refused an offboard setpoint."""
        if ok:
            self.setpoint_new = True
            if self.track_latency and not self.setpoint_wall:
                self.setpoint_wall = self.received_s or time.perf_counter()
        else:
            self.flush_vehicle_messages()

    def _on_sp_local(self, ep: Endpoint, src: int, comp: int, fields: tuple) -> None:
        target = sp.from_local_ned_fields(fields, self.v.state[0], self.telemetry.yaw_ned)
        self.apply_setpoint(target)

    def _on_sp_global(self, ep: Endpoint, msg) -> None:
        self.apply_setpoint(sp.from_global_int(msg, self.origin, self.v.home_enu[2]))

    def _on_timesync(self, ep: Endpoint, msg) -> None:
        if msg.tc1 == 0:  # a request: answer with our (sim) time in ns, echo ts1
            self.send(ep, mavlink.MAVLink_timesync_message(self.v.time_us * 1000, msg.ts1))

    def _on_ping(self, ep: Endpoint, msg) -> None:
        if msg.target_system == 0 and msg.target_component == 0:  # a request: answer it
            self.send(ep, mavlink.MAVLink_ping_message(msg.time_usec, msg.seq,
                                                       msg.get_srcSystem(),
                                                       msg.get_srcComponent()))

    # ------------------------------------------------------------------ output
    def stamp_us(self) -> int:
        """tlog stamp of now: epoch + sim time [us]."""
        return self.epoch_us + self.v.time_us

    def send(self, ep: Endpoint, msg) -> None:
        ep.send(msg, self.stamp_us())

    def send_ack(self, ep: Endpoint, command: int, result: int, param2: int, src: int,
                 comp: int) -> None:
        """COMMAND_ACK of ``command`` to ``src``/``comp`` on ``ep``
        (:func:`common.mavlink.framing.frame_ack`)."""
        mav = ep.mav
        end = frame_ack(self._ack, 0, command, result, param2, src, comp, mav.seq,
                        mav.srcSystem, mav.srcComponent)
        ep.send_framed(self._ack[:end].tobytes(), [end], self.stamp_us())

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
        """Send the vehicle's pending notes as STATUSTEXT and its mission events
        (:meth:`sitl.mavlink.missions.MissionService.vehicle_events`)."""
        v = self.v
        msgs = v.messages
        if msgs:
            v.messages = []
            for severity, text in msgs:
                self.statustext(severity, text)
        if v.mission.events:
            events, v.mission.events = v.mission.events, []
            self.missions.vehicle_events(events)

    def flush(self) -> None:
        """Send what both links have queued (one datagram each, if it fits)."""
        if self.api.queued:
            self.api.flush()
        if self.gcs.queued:
            self.gcs.flush()

    def presence_heartbeat(self) -> None:
        """Lockstep idle: a heartbeat off the sim schedule so stations can find us."""
        self.send_all(self.telemetry.message(mavlink.MAVLINK_MSG_ID_HEARTBEAT))

    def send_hot(self, ep: Endpoint, msg_ids, stamp_us: int) -> None:
        """Send the hot messages ``msg_ids`` of this tick, produced in one compiled call."""
        mav = ep.mav
        data, ends, _ = self.telemetry.hot_frames(msg_ids, mav.seq, mav.srcSystem,
                                                  mav.srcComponent)
        if ends:
            ep.send_framed(data, ends, stamp_us)

    def send_telemetry(self, ep: Endpoint, msg_id: int) -> None:
        """Send the message ``msg_id`` of now on ``ep`` (a request: its values computed anew)."""
        if msg_id in HOT_IDS:
            self.send_hot(ep, (msg_id,), self.stamp_us())
        else:
            self.send(ep, self.telemetry.message(msg_id, refill=True))

    # ------------------------------------------------------------------ time
    def run_ticks(self, n: int) -> None:
        """Advance ``n`` control ticks with the telemetry due in them
        (:meth:`sitl.mavlink.ticks.TickRunner.run_ticks`)."""
        self.ticker.run_ticks(n)

    def resend_api_telemetry(self) -> None:
        """:meth:`sitl.mavlink.ticks.TickRunner.resend_api_telemetry`."""
        self.ticker.resend_api_telemetry()

    def next_event_tick(self) -> int:
        """:meth:`sitl.mavlink.ticks.TickRunner.next_event_tick`."""
        return self.ticker.next_event_tick()

    def serve_lockstep(self, until_s: float, wait_ms: float) -> bool:
        """:meth:`sitl.mavlink.serving.SteadyServing.serve_lockstep`."""
        return self.serving.serve_lockstep(until_s, wait_ms)

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        for ep in self.links:
            ep.close()

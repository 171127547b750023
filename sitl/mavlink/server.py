"""The vehicle's MAVLink 2 server: two links, message dispatch, ticks and their telemetry.

:class:`MavlinkServer` serves a :class:`sitl.vehicle.vehicle.Vehicle` over two
:class:`sitl.mavlink.endpoint.Endpoint` links (the API link and the ground-control link) and answers
like a PX4 SITL vehicle (docs/mavlink-notes.md, docs/sitl.md). It ties together the parts that
each do one job: :mod:`sitl.mavlink.telemetry` (messages), :mod:`sitl.mavlink.streams` (their
schedule),
:mod:`sitl.mavlink.commands`, :mod:`sitl.mavlink.setpoints`, :mod:`sitl.mavlink.parameters`,
:mod:`sitl.mavlink.missions`.
MAVLink's NED becomes the vehicle's ENU in those modules only (:mod:`sitl.model.frames`).

Single-threaded: the caller's select loop hands it readable endpoints (:meth:`poll`) and asks
it to run due ticks (:meth:`run_ticks`); :meth:`next_event_tick` says when it next has
something to send, so the loop can sleep until then. Every received datagram is handled
inside ``try``: a malformed frame, a field out of range or a bug in one handler costs that
datagram, never the process.
"""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.mavutil import UDP_MAX_PACKET_LEN

from sitl.mavlink import fastpath as fast
from sitl.mavlink import libc, stretches
from sitl.mavlink import setpoints as sp
from sitl.mavlink.commands import CommandService
from sitl.mavlink.endpoint import Endpoint
from sitl.mavlink.framing import MAX_FRAME, frame_ack
from sitl.mavlink.hotframes import HOT_IDS
from sitl.mavlink.missions import MissionStub
from sitl.mavlink.parameters import ParamService
from sitl.mavlink.streams import API, CAPACITY, GCS, StreamSchedule
from sitl.mavlink.telemetry import Telemetry
from sitl.vehicle import kernels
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

        #: both links' stream schedules in one array (sitl.mavlink.stretches.run_stretches reads it)
        self._tables = np.zeros((2, 4, CAPACITY))

        def link(name: str, url: str, column: int) -> Endpoint:
            streams = StreamSchedule(column, vehicle.tick_us, self._tables[column])
            return Endpoint(name, url, sysid, streams,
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
        #: keep :attr:`latencies_s` (setpoint received -> start of the tick that uses it)
        self.track_latency = log is not None
        self.setpoint_wall = 0.0  # perf_counter() of the first unapplied setpoint, 0 if none
        self.latencies_s: list[float] = []
        self.received_s = 0.0  # perf_counter() arrival of the datagram being handled, 0: now
        #: (tick, runs of _send_streams) of the latest telemetry streamed on the API link; None:
        #: the record in _api_last (the steady-grant kernel sent it)
        self._api_sent: tuple[int, list] | None = (-1, [])
        self._api_last = np.zeros(stretches.REC_SIZE, np.int64)
        self.commands = CommandService(self)
        self._ack = np.zeros(MAX_FRAME, np.uint8)  # send_ack's frame
        # run_stretches: its parameters, setpoint row, frames and their records
        self._ip = np.zeros(stretches.IP_SIZE, np.int64)
        x, a, g = stretches, self.api.mav, self.gcs.mav
        self._ip[x.I_PPC:] = (vehicle.physics_per_control, a.srcSystem, g.srcSystem,
                              a.srcComponent, g.srcComponent)
        self._fp = np.array([vehicle.physics_dt_s, vehicle.tick_us])
        self._out = np.empty(stretches.OUT_BYTES, np.uint8)
        self._rec = np.zeros((stretches.MAX_RECORDS, stretches.REC_SIZE), np.int64)
        #: the link whose standard lockstep datagrams are read in compiled code (None: none)
        self._fast_ep = self.api if lockstep and self.api.udp else None
        self._std = np.zeros(fast.OUT_SIZE)  # read_standard's values
        #: the API link's datagrams go through the steady-grant kernel
        #: (sitl.mavlink.fastpath.serve_loop)
        self.serves_steady = lockstep and self.api.direct and self.gcs.direct
        self._init_steady(log is not None)
        self.fast_datagrams = 0  #: standard datagrams read by the fast path
        self.fast_ticks = 0  #: ticks run by sitl.mavlink.stretches.run_stretches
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

    def _init_steady(self, logging: bool) -> None:
        """The arrays of :func:`sitl.mavlink.fastpath.serve_loop` (the received datagram,
        parameters,
        both links' sockets and datagrams, results, what the served datagrams changed)."""
        x = fast
        self._buf = np.zeros(UDP_MAX_PACKET_LEN, np.uint8)
        self._kp = np.zeros(x.LOOP_KP_SIZE, np.int64)
        self._kp[[x.I_SYSID, x.I_LOG, x.I_EPOCH, x.I_LATENCY]] = (
            self.sysid, logging, self.epoch_us, self.track_latency)
        self._pollfd = np.zeros(4, np.int32)  # struct pollfd of each link
        self._addr = np.zeros((2, libc.SOCKADDR_IN_SIZE), np.uint8)
        if self.serves_steady:
            for k, ep in enumerate(self.links):
                self._kp[x.I_API_FD + k] = self._pollfd[2 * k] = ep.fileno()
                self._addr[k] = np.frombuffer(ep.sockaddr(), np.uint8)
        self._res = np.zeros(x.LOOP_RES_SIZE, np.int64)
        self._wire = np.zeros((2, x.WIRE_BYTES), np.uint8)
        self._tl = np.zeros((2, x.TLOG_BYTES), np.uint8)
        self._acc = np.zeros(x.ACC_SIZE, np.int64)
        self._logs = np.zeros((2, x.LOG_BYTES if logging else 0), np.uint8)
        self._lats = np.zeros(x.LATENCIES)

    # ------------------------------------------------------------------ output
    def stamp_us(self) -> int:
        """tlog stamp of now: epoch + sim time [us]."""
        return self.epoch_us + self.v.time_us

    def send(self, ep: Endpoint, msg) -> None:
        ep.send(msg, self.stamp_us())

    def send_ack(self, ep: Endpoint, command: int, result: int, param2: int, src: int,
                 comp: int) -> None:
        """COMMAND_ACK of ``command`` to ``src``/``comp`` on ``ep``
        (:func:`sitl.mavlink.framing.frame_ack`)."""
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
    def run_ticks(self, n: int, ran: tuple[int, int, int] | None = None) -> None:
        """Advance ``n`` control ticks; after each, send the streams that fell due.

        Ticks run in stretches up to the next tick at which a stream falls due (or a vehicle
        note is queued), which :meth:`Vehicle.run` may run as one kernel call; the messages,
        their order and their sim-time stamps are those of ticking one by one. ``ran``: the
        steady-grant kernel already ran the first of them (:meth:`_resume`): ``(tick reached,
        records, status)`` of its :func:`sitl.mavlink.stretches.run_stretches`.
        """
        if self.setpoint_wall:
            self.latencies_s.append(time.perf_counter() - self.setpoint_wall)
            self.setpoint_wall = 0.0
        v, sa, sg = self.v, self.api.streams, self.gcs.streams
        t = v.ticks
        end = t + n
        if ran is not None:
            t = self._stretches_ran(t, *ran)
        while t < end:
            write_row = v.stretch_row()
            if write_row is not None:
                t = self._run_stretches(end, write_row)
                if t >= end:
                    break
            stop = stretches.stretch_end(float(sa.next_tick), float(sg.next_tick), t, end)
            v.run(stop - t, stop_on_note=True)
            if v.messages:
                self.flush_vehicle_messages()
            t = v.ticks
            if t >= sa.next_tick or t >= sg.next_tick:
                self._send_due(t)

    def _run_stretches(self, end: int, write_row: bool) -> int:
        """The ticks up to ``end`` that :func:`sitl.mavlink.stretches.run_stretches` can run, with
        the
        telemetry that falls due in them (the vehicle is :meth:`Vehicle.stretch_row`:
        ``write_row``, the row of ``Vehicle.ob`` each stretch writes); returns the tick
        reached."""
        v, ip, x = self.v, self._ip, stretches
        t0 = v.ticks
        a, g = self.api.mav, self.gcs.mav
        ip[:x.I_PPC] = (t0, end, v.idle_end(), v.geofence_breached, write_row, a.seq, g.seq,
                        not a.signing.sign_outgoing, not g.signing.sign_outgoing)
        row = v.ob[kernels.OB_ROW:kernels.OB_REF_VEL]
        t, n_rec, status = x.run_stretches(v.state, v.setpoint, row,
                                           v.air, v.gains, v.clear_params, ip, self._fp,
                                           self.telemetry.geo, self._tables, self._out,
                                           self._rec)
        return self._stretches_ran(t0, t, n_rec, status)

    def _stretches_ran(self, t0: int, t: int, n_rec: int, status: int) -> int:
        """After :func:`sitl.mavlink.stretches.run_stretches` ran from tick ``t0`` to ``t`` and
        wrote
        ``n_rec`` records: the vehicle's and the links' part; returns ``t``."""
        if t > t0:
            self.fast_ticks += t - t0
            self.v.stretches_ran(t)
        if n_rec:
            self._send_records(n_rec)
        if status == stretches.SEND_DUE:
            self._send_due(t)
        return t

    def _send_records(self, n_rec: int) -> None:
        """Queue the frames of the first ``n_rec`` records of :func:`run_stretches`, then
        sync the stream schedules of their links (which it advanced)."""
        x, tick_us, epoch, links = stretches, self.v.tick_us, self.epoch_us, self.links
        recs = self._rec[:n_rec].tolist()
        data = self._out[:recs[-1][x.R_STOP]].tobytes()
        sent = [False, False]
        for r in recs:
            link, tick, count = r[x.R_LINK], r[x.R_TICK], r[x.R_COUNT]
            links[link].send_framed(data[r[x.R_START]:r[x.R_STOP]],
                                    r[x.R_ENDS:x.R_ENDS + count], epoch + round(tick * tick_us))
            if link == API:
                self._api_sent = (tick, [tuple(r[x.R_IDS:x.R_IDS + count])])
            sent[link] = True
        for link, ep in enumerate(links):
            if sent[link]:
                ep.streams.sync()

    def _send_due(self, tick: int) -> None:
        """Send the streams that fell due at ``tick`` (the current one) on each link."""
        now = self.v.time_us
        stamp = self.epoch_us + now
        api, gcs = self.api, self.gcs
        if tick >= api.streams.next_tick:
            self._api_sent = (tick, self._send_streams(api, api.streams.due(now), stamp))
        if tick >= gcs.streams.next_tick:
            self._send_streams(gcs, gcs.streams.due(now), stamp)

    def _send_streams(self, ep: Endpoint, msg_ids: list[int], stamp_us: int) -> list:
        """Send the telemetry messages ``msg_ids`` of this tick on ``ep``, in order; returns
        them as runs (:meth:`_send_runs`): tuples of hot ids (framed in one compiled call,
        :meth:`send_hot`) and lists of the other ids (pymavlink messages of
        :meth:`Telemetry.values`). If computing one's values fails, the ones before it are
        sent and the error propagates."""
        if HOT_IDS.issuperset(msg_ids):
            self.send_hot(ep, msg_ids, stamp_us)  # the usual case: one run of hot ids
            return [tuple(msg_ids)]
        runs: list = []
        for msg_id in msg_ids:
            hot = msg_id in HOT_IDS
            if runs and (runs[-1].__class__ is tuple) == hot:
                runs[-1] += (msg_id,) if hot else [msg_id]
            else:
                runs.append((msg_id,) if hot else [msg_id])
        self._send_runs(ep, runs, stamp_us)
        return runs

    def send_hot(self, ep: Endpoint, msg_ids, stamp_us: int) -> None:
        """Send the hot messages ``msg_ids`` of this tick, produced in one compiled call."""
        mav = ep.mav
        data, ends, _ = self.telemetry.hot_frames(msg_ids, mav.seq, mav.srcSystem,
                                                  mav.srcComponent)
        if ends:
            ep.send_framed(data, ends, stamp_us)

    def _send_runs(self, ep: Endpoint, runs: list, stamp_us: int) -> None:
        """Send the telemetry of ``runs`` (:meth:`_send_streams`) of this tick on ``ep``."""
        message = self.telemetry.message
        for run in runs:
            if run.__class__ is tuple:
                self.send_hot(ep, run, stamp_us)
            else:
                for msg_id in run:
                    ep.send(message(msg_id), stamp_us)

    def send_telemetry(self, ep: Endpoint, msg_id: int) -> None:
        """Send the message ``msg_id`` of now on ``ep`` (a request: its values computed anew)."""
        if msg_id in HOT_IDS:
            self.send_hot(ep, (msg_id,), self.stamp_us())
        else:
            self.send(ep, self.telemetry.message(msg_id, refill=True))

    def resend_api_telemetry(self) -> None:
        """Send again, on the API link, the telemetry that fell due there at the current tick
        (same values and stamps, new sequence numbers): a repeated lockstep grant."""
        if self._api_sent is None:  # the steady-grant kernel's record
            r = self._api_last.tolist()
            x = stretches
            self._api_sent = (r[x.R_TICK], [tuple(r[x.R_IDS:x.R_IDS + r[x.R_COUNT]])])
        tick, runs = self._api_sent
        if tick == self.v.ticks:
            self._send_runs(self.api, runs, self.stamp_us())

    def next_event_tick(self) -> int:
        """The first tick after which a stream falls due (at least the next tick)."""
        t = self.v.ticks
        due = min(self.api.streams.next_tick, self.gcs.streams.next_tick)
        if due == math.inf:
            return t + 1 + round(self.v.control_hz)  # nothing streams: a second
        return due if due > t else t + 1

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
        if ep is self._fast_ep and ep.parser.signing.secret_key is None:
            if self.serves_steady:
                return self._after_serve(self._serve_steady(0, 0.0))
            data = ep.recv()
            if data is None:
                return None
            if fast.read_standard(np.frombuffer(data, np.uint8), self.sysid, self._std):
                return self._handle_standard(ep, data)
            return self.handle_datagram(ep, *ep.parse(data))
        data = ep.recv()
        if data is None:
            return None
        return self.handle_datagram(ep, *ep.parse(data))

    def serve_lockstep(self, until_s: float, wait_ms: float) -> bool:
        """Lockstep: wait for datagrams (at most ``wait_ms`` at a time, until ``perf_counter()``
        time ``until_s``) and handle them; the API link's in the compiled loop of the
        steady-grant kernel (:func:`sitl.mavlink.fastpath.serve_loop`) as long as it serves them,
        the
        rest here. False (nothing done) where the loop cannot read the API link (not
        :attr:`serves_steady`, an incoming signing key)."""
        if not self.serves_steady or self.api.parser.signing.secret_key is not None:
            return False
        status = self._serve_steady(max(1, round(wait_ms)), until_s)
        if status == fast.GCS_READY:
            self.poll_one(self.gcs)
        else:
            self._after_serve(status)
        return True

    def _serve_steady(self, wait_ms: int, until_s: float) -> int:
        """:func:`sitl.mavlink.fastpath.serve_loop` (``wait_ms`` 0: one datagram waiting on the API
        link, no wait), then the Python state of what it served (:meth:`_sync_served`);
        returns its status."""
        v, ip, kp, x = self.v, self._ip, self._kp, stretches
        a, g = self.api.mav, self.gcs.mav
        idle_end = v.grant_idle_end()
        if a.signing.sign_outgoing or g.signing.sign_outgoing or self.api.queued or self.gcs.queued:
            idle_end = -1  # (not steady: declined)
        offboard = v.mode == vh.MODE_OFFBOARD
        ip[:x.I_PPC] = (v.ticks, 0, idle_end, v.geofence_breached, offboard, a.seq, g.seq, 1, 1)
        kp[fast.I_WAIT_MS], kp[fast.I_UNTIL_NS] = wait_ms, int(until_s * 1e9)
        kp[fast.I_LOSS] = idle_end - v.ticks if offboard and idle_end >= 0 else -1
        status = fast.serve_loop(self._buf, kp, self._pollfd, self._addr, self._std, v.ob,
                                 v.state, v.setpoint, v.air, v.gains, v.clear_params, ip,
                                 self._fp, self.telemetry.geo, self._tables, self._out,
                                 self._rec, self._wire, self._tl, self._api_last, self._res,
                                 self._acc, self._logs, self._lats)
        if self._acc.item(fast.A_SERVED):
            self._sync_served()
        return status

    def _sync_served(self) -> None:
        """After :func:`sitl.mavlink.fastpath.serve_loop` served datagrams: the Python state they
        changed that the kernels do not keep (the tick count, the setpoint bookkeeping, the
        counters, sequence numbers, tlog records, stream schedules, the resend record,
        latencies), from its sums ``self._acc``; zeroes them."""
        x = fast
        acc = self._acc.tolist()
        self._acc[:] = 0
        n, v = acc[x.A_SERVED], self.v
        v.ticks = acc[x.A_TICK]  # (clear of the ground: the rest of Vehicle.stretches_ran holds)
        v.took_whole_row(acc[x.A_T0], n)
        self.fast_datagrams += n
        self.fast_ticks += acc[x.A_TICKS]
        self.grants += n
        self.last_grant_wall = 1e-9 * acc[x.A_WALL_NS]
        self.api.received += 2 * n
        for k, ep in enumerate(self.links):
            ep.mav.seq = acc[x.A_SEQ + k]
            ep.sent_elsewhere(acc[x.A_FRAMES + k], acc[x.A_BYTES + k],
                              self._logs[k, :acc[x.A_LOGGED + k]].data)
            if acc[x.A_STREAMED + k]:
                ep.streams.sync()
        if acc[x.A_STREAMED]:
            self._api_sent = None
        if self.track_latency:
            self.latencies_s += self._lats[:acc[x.A_LATENCIES]].tolist()
            self.setpoint_wall = 0.0

    def _after_serve(self, status: int) -> int | None:
        """What :meth:`poll_one` returns after :func:`sitl.mavlink.fastpath.serve_loop` returned
        ``status``: the API link's datagram it stopped at handled here (None: none)."""
        x = fast
        if status == x.SERVED:
            return 2
        if status not in (x.NOT_STANDARD, x.DECLINED, x.PARTIAL):
            return None
        ep = self.api
        if status == x.PARTIAL:
            return self._resume(ep)
        data = self._buf[:self._res.item(x.S_SIZE)].tobytes()
        if status == x.DECLINED:
            return self._handle_standard(ep, data)
        return self.handle_datagram(ep, *ep.parse(data))

    def _resume(self, ep: Endpoint) -> int:
        """The steady-grant kernel stored the setpoint of a standard datagram, logged both
        frames and ran the grant's ticks in stretches up to where it stopped (``self._res``):
        what :meth:`_handle_standard` does from there."""
        t0, t, end, n_rec, status, *_ = self._res.tolist()
        tl = self._res.item(fast.S_TLOG)
        self.v.took_whole_row(t0)
        self.fast_datagrams += 1
        self.received_s = 0.0
        ep.received += 2
        if ep.tlog is not None:
            ep.tlog.buf += self._tl[0, :tl].data
        self._setpoint_stored(True)
        std = self._std
        try:
            self.run_ticks(end - t0, (t, n_rec, status))
            self.commands.granted(ep, int(std[fast.O_GRANT_SRC]), int(std[fast.O_GRANT_COMP]))
        except Exception as exc:
            self._rejected(ep, "COMMAND_LONG", exc)
        self.flush()
        return 2

    def _handle_standard(self, ep: Endpoint, data: bytes) -> int:
        """The standard lockstep datagram (:func:`sitl.mavlink.fastpath.read_standard` read it into
        ``self._std``): what :meth:`handle_datagram` does with its two frames, without
        reading them again."""
        o = self._std.tolist()
        split = int(o[fast.O_SPLIT])
        self.fast_datagrams += 1
        self.received_s = 0.0
        ep.received += 1
        if ep.tlog is not None:
            ep.log(data[:split], self.stamp_us())
        try:
            frame = int(o[fast.O_FRAME])
            if frame == fast.LOCAL_NED:  # converted in compiled code
                self._setpoint_stored(self.v.offboard_target(self._std[:11]))
            else:
                self._apply_setpoint(sp.from_local_ned_target(
                    frame, self._std[:11].copy(), self.v.state[0], self.telemetry.yaw_ned))
        except Exception as exc:
            self._rejected(ep, "SET_POSITION_TARGET_LOCAL_NED", exc)
        ep.received += 1
        if ep.tlog is not None:
            ep.log(data[split:], self.stamp_us())
        try:
            p = fast.O_PARAMS
            self.commands.grant(ep, int(o[fast.O_GRANT_SRC]), int(o[fast.O_GRANT_COMP]),
                                o[p], o[p + 1], o[p + 2])
        except Exception as exc:
            self._rejected(ep, "COMMAND_LONG", exc)
        self.flush()
        return 2

    def handle_datagram(self, ep: Endpoint, frames: list, raw: list | None,
                        received_s: float = 0.0) -> int:
        """Handle the frames of one datagram read from ``ep`` (``raw``: their bytes for the
        tlog, or None), received at ``perf_counter()`` time ``received_s`` (0: now); how many.
        The replies leave together (one datagram if they fit) before the next is handled."""
        self.received_s = received_s
        for k, frame in enumerate(frames):
            try:
                self._handle(ep, frame, raw[k] if raw is not None else None)
            except Exception as exc:
                self._rejected(ep, _type_name(frame), exc)
        if frames:
            self.flush()
        return len(frames)

    def _rejected(self, ep: Endpoint, type_name: str, exc: Exception) -> None:
        """A frame of ``type_name`` whose handler raised ``exc``: count it, say so."""
        ep.bad += 1
        with contextlib.suppress(Exception):
            self.statustext(vh.SEV_WARNING, f"Rejected {type_name}: {type(exc).__name__}",
                            throttle=True)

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
        else:
            self._setpoint_stored(self.v.offboard_setpoint(*target))

    def _setpoint_stored(self, ok: bool) -> None:
        """After the vehicle took (``ok``) or refused an offboard setpoint."""
        if ok:
            if self.track_latency and not self.setpoint_wall:
                self.setpoint_wall = self.received_s or time.perf_counter()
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

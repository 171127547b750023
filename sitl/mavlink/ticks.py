"""The vehicle's output: what it sends on its links, and the control ticks with the telemetry
that falls due in them.

:class:`TickRunner` is the part of :class:`sitl.mavlink.server.MavlinkServer` that sends
(frames queued per link, :class:`sitl.mavlink.endpoint.Endpoint`) and runs ticks
(:meth:`TickRunner.run_ticks`): stretches up to the next tick at which a stream falls due, in
compiled code where the vehicle flies steadily (:func:`sitl.mavlink.stretches.run_stretches`),
else through :meth:`sitl.vehicle.vehicle.Vehicle.run`; the hot telemetry from its one compiled
producer (:meth:`sitl.mavlink.telemetry.Telemetry.hot_frames`), the rest as pymavlink messages.
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.framing import frame_ack
from sitl.mavlink import stretches
from sitl.mavlink.endpoint import Endpoint
from sitl.mavlink.hotframes import HOT_IDS
from sitl.mavlink.streams import API
from sitl.vehicle import kernels


class TickRunner:
    """Sending and ticking for a :class:`sitl.mavlink.server.MavlinkServer` (its links, vehicle,
    telemetry and buffers)."""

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
        if v.events:
            events, v.events = v.events, []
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

    # ------------------------------------------------------------------ time
    def run_ticks(self, n: int, ran: tuple[int, int, int] | None = None) -> None:
        """Advance ``n`` control ticks; after each, send the streams that fell due.

        Ticks run in stretches up to the next tick at which a stream falls due (or a vehicle
        note is queued), which :meth:`Vehicle.run` may run as one kernel call; the messages,
        their order and their sim-time stamps are those of ticking one by one. ``ran``: the
        steady-grant kernel already ran the first of them (:meth:`_resume`): ``(tick reached,
        records, status)`` of its :func:`sitl.mavlink.stretches.run_stretches`.
        """
        self.setpoint_new = False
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
            if v.messages or v.events:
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
        v = self.v
        t0 = v.ticks
        a, g = self.api.mav, self.gcs.mav
        self.set_run(t0, end, v.idle_end(), write_row,
                     (not a.signing.sign_outgoing, not g.signing.sign_outgoing))
        row = v.ob[kernels.OB_ROW:kernels.OB_REF_VEL]
        t, n_rec, status = stretches.run_stretches(v.state, v.setpoint, row, v.air, v.gains,
                                                   v.clear_params, self._run,
                                                   self.telemetry.geo, self._tables, self._out,
                                                   self._rec)
        return self._stretches_ran(t0, t, n_rec, status)

    def set_run(self, tick: int, end: int, idle_end: int, write_row: bool, pack: tuple) -> None:
        """The :data:`sitl.mavlink.stretches.RUN` record of the next compiled ticks (from
        ``tick`` to ``end``, idle up to ``idle_end``, ``write_row`` in Offboard, ``pack`` per
        link: hot frames may be packed), in one write."""
        self._run[0] = (tick, end, idle_end, self.v.geofence_breached, write_row,
                        (self.api.mav.seq, self.gcs.mav.seq), pack, *self._run_fixed)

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
        tick_us, epoch, links = self.v.tick_us, self.epoch_us, self.links
        recs = self._rec[:n_rec]
        data = self._out[:int(recs[-1]["stop"])].tobytes()
        sent = [False, False]
        for r in recs:
            link, tick, start, stop, count, ids, ends = r.tolist()
            links[link].send_framed(data[start:stop], ends[:count].tolist(),
                                    epoch + round(tick * tick_us))
            if link == API:
                self._api_sent = (tick, [tuple(ids[:count].tolist())])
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
            _, tick, _, _, count, ids, _ = self._api_last[0].tolist()
            self._api_sent = (tick, [tuple(ids[:count].tolist())])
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

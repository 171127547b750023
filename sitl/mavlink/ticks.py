"""The control ticks of a :class:`sitl.mavlink.server.MavlinkServer` and the telemetry that
falls due in them (:class:`TickRunner`).

:meth:`TickRunner.run_ticks` runs stretches up to the next tick at which a stream falls due,
in compiled code where the vehicle flies steadily (:func:`sitl.mavlink.stretches.run_stretches`),
else through :meth:`sitl.vehicle.vehicle.Vehicle.run`; the hot telemetry from its one compiled
producer (:meth:`sitl.mavlink.telemetry.Telemetry.hot_frames`), the rest as pymavlink messages,
sent on the server's links.
"""

from __future__ import annotations

import math
import time

from sitl.mavlink import stretches
from sitl.mavlink.endpoint import Endpoint
from sitl.mavlink.hotframes import HOT_IDS
from sitl.mavlink.streams import API
from sitl.vehicle import kernels


class TickRunner:
    """Runs a server's vehicle in ticks and sends the streams due in them; keeps what it last
    streamed on the API link (:meth:`resend_api_telemetry`)."""

    def __init__(self, server) -> None:
        self.srv = server
        v, a, g = server.v, server.api.mav, server.gcs.mav
        #: (tick, runs of _send_streams) of the latest telemetry streamed on the API link;
        #: None: the record in the server's ``api_last`` (the steady-grant kernel sent it)
        self.api_sent: tuple[int, list] | None = (-1, [])
        #: the fields of the RUN record that do not change (:meth:`set_run`)
        self._run_fixed = (v.physics_per_control, (a.srcSystem, g.srcSystem),
                           (a.srcComponent, g.srcComponent), v.physics_dt_s, v.tick_us)

    def run_ticks(self, n: int, ran: tuple[int, int, int] | None = None) -> None:
        """Advance ``n`` control ticks; after each, send the streams that fell due.

        Ticks run in stretches up to the next tick at which a stream falls due (or a vehicle
        note is queued), which :meth:`Vehicle.run` may run as one kernel call; the messages,
        their order and their sim-time stamps are those of ticking one by one. ``ran``: the
        steady-grant kernel already ran the first of them
        (:meth:`sitl.mavlink.serving.SteadyServing.resume`): ``(tick reached,
        records, status)`` of its :func:`sitl.mavlink.stretches.run_stretches`.
        """
        srv = self.srv
        srv.setpoint_new = False
        if srv.setpoint_wall:
            srv.latencies_s.append(time.perf_counter() - srv.setpoint_wall)
            srv.setpoint_wall = 0.0
        v, sa, sg = srv.v, srv.api.streams, srv.gcs.streams
        t = v.ticks
        end = t + n
        if ran is not None:
            t = self.stretches_ran(t, *ran)
        while t < end:
            write_row = v.batching.stretch_row()
            if write_row is not None:
                t = self._run_stretches(end, write_row)
                if t >= end:
                    break
            stop = stretches.stretch_end(float(sa.next_tick), float(sg.next_tick), t, end)
            v.run(stop - t, stop_on_note=True)
            if v.messages or v.mission.events:
                srv.flush_vehicle_messages()
            t = v.ticks
            if t >= sa.next_tick or t >= sg.next_tick:
                self._send_due(t)

    def _run_stretches(self, end: int, write_row: bool) -> int:
        """The ticks up to ``end`` that :func:`sitl.mavlink.stretches.run_stretches` can run, with
        the telemetry that falls due in them (the vehicle's
        :meth:`sitl.vehicle.batching.Batching.stretch_row` is ``write_row``: the row of
        ``Vehicle.ob`` each stretch writes); returns the tick reached."""
        srv = self.srv
        v = srv.v
        t0 = v.ticks
        a, g = srv.api.mav, srv.gcs.mav
        self.set_run(t0, end, v.batching.idle_end(), write_row,
                     (not a.signing.sign_outgoing, not g.signing.sign_outgoing))
        row = v.ob[kernels.OB_ROW:kernels.OB_REF_VEL]
        t, n_rec, status = stretches.run_stretches(v.state, v.setpoint, row, v.air, v.gains,
                                                   v.clear_params, srv.run_rec,
                                                   srv.telemetry.geo, srv.tables, srv.frames_out,
                                                   srv.frame_recs)
        return self.stretches_ran(t0, t, n_rec, status)

    def set_run(self, tick: int, end: int, idle_end: int, write_row: bool, pack: tuple) -> None:
        """The :data:`sitl.mavlink.stretches.RUN` record of the next compiled ticks (from
        ``tick`` to ``end``, idle up to ``idle_end``, ``write_row`` in Offboard, ``pack`` per
        link: hot frames may be packed), in one write."""
        srv = self.srv
        srv.run_rec[0] = (tick, end, idle_end, srv.v.fence.breached, write_row,
                          (srv.api.mav.seq, srv.gcs.mav.seq), pack, *self._run_fixed)

    def stretches_ran(self, t0: int, t: int, n_rec: int, status: int) -> int:
        """After :func:`sitl.mavlink.stretches.run_stretches` ran from tick ``t0`` to ``t`` and
        wrote ``n_rec`` records: the vehicle's and the links' part; returns ``t``."""
        if t > t0:
            self.srv.fast_ticks += t - t0
            self.srv.v.batching.stretches_ran(t)
        if n_rec:
            self._send_records(n_rec)
        if status == stretches.SEND_DUE:
            self._send_due(t)
        return t

    def _send_records(self, n_rec: int) -> None:
        """Queue the frames of the first ``n_rec`` records of :func:`run_stretches`, then
        sync the stream schedules of their links (which it advanced)."""
        srv = self.srv
        tick_us, epoch, links = srv.v.tick_us, srv.epoch_us, srv.links
        recs = srv.frame_recs[:n_rec]
        data = srv.frames_out[:int(recs[-1]["stop"])].tobytes()
        sent = [False, False]
        for r in recs:
            link, tick, start, stop, count, ids, ends = r.tolist()
            links[link].send_framed(data[start:stop], ends[:count].tolist(),
                                    epoch + round(tick * tick_us))
            if link == API:
                self.api_sent = (tick, [tuple(ids[:count].tolist())])
            sent[link] = True
        for link, ep in enumerate(links):
            if sent[link]:
                ep.streams.sync()

    def _send_due(self, tick: int) -> None:
        """Send the streams that fell due at ``tick`` (the current one) on each link."""
        srv = self.srv
        now = srv.v.time_us
        stamp = srv.epoch_us + now
        api, gcs = srv.api, srv.gcs
        if tick >= api.streams.next_tick:
            self.api_sent = (tick, self._send_streams(api, api.streams.due(now), stamp))
        if tick >= gcs.streams.next_tick:
            self._send_streams(gcs, gcs.streams.due(now), stamp)

    def _send_streams(self, ep: Endpoint, msg_ids: list[int], stamp_us: int) -> list:
        """Send the telemetry messages ``msg_ids`` of this tick on ``ep``, in order; returns
        them as runs (:meth:`_send_runs`): tuples of hot ids (framed in one compiled call,
        :meth:`sitl.mavlink.server.MavlinkServer.send_hot`) and lists of the other ids
        (pymavlink messages of :meth:`Telemetry.values`). If computing one's values fails, the
        ones before it are sent and the error propagates."""
        if HOT_IDS.issuperset(msg_ids):
            self.srv.send_hot(ep, msg_ids, stamp_us)  # the usual case: one run of hot ids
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

    def _send_runs(self, ep: Endpoint, runs: list, stamp_us: int) -> None:
        """Send the telemetry of ``runs`` (:meth:`_send_streams`) of this tick on ``ep``."""
        message = self.srv.telemetry.message
        for run in runs:
            if run.__class__ is tuple:
                self.srv.send_hot(ep, run, stamp_us)
            else:
                for msg_id in run:
                    ep.send(message(msg_id), stamp_us)

    def resend_api_telemetry(self) -> None:
        """Send again, on the API link, the telemetry that fell due there at the current tick
        (same values and stamps, new sequence numbers): a repeated lockstep grant."""
        if self.api_sent is None:  # the steady-grant kernel's record
            _, tick, _, _, count, ids, _ = self.srv.api_last[0].tolist()
            self.api_sent = (tick, [tuple(ids[:count].tolist())])
        tick, runs = self.api_sent
        if tick == self.srv.v.ticks:
            self._send_runs(self.srv.api, runs, self.srv.stamp_us())

    def next_event_tick(self) -> int:
        """The first tick after which a stream falls due (at least the next tick)."""
        srv = self.srv
        t = srv.v.ticks
        due = min(srv.api.streams.next_tick, srv.gcs.streams.next_tick)
        if due == math.inf:
            return t + 1 + round(srv.v.control_hz)  # nothing streams: a second
        return due if due > t else t + 1

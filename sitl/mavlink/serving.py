"""The lockstep API link served in compiled code: the steady-grant loop and the Python path's
resumption from where it stopped.

:class:`SteadyServing`, owned by a :class:`sitl.mavlink.server.MavlinkServer`, hands its
API link's datagrams to :func:`sitl.mavlink.fastpath.serve_loop` (lockstep, ``udpout``
links), syncs what it served back into the Python state, and handles the datagram it stopped
at: declined (the standard datagram read once, :meth:`SteadyServing.handle_standard`), served
in part (:meth:`SteadyServing.resume`) or not the standard datagram (the general path).
"""

from __future__ import annotations

import numpy as np

from common.mavlink import libc
from sitl.mavlink import fastpath as fast
from sitl.mavlink import setpoints as sp
from sitl.mavlink.endpoint import Endpoint
from sitl.vehicle import vehicle as vh


class SteadyServing:
    """Compiled serving of a :class:`sitl.mavlink.server.MavlinkServer`'s API link."""

    def __init__(self, server, logging: bool) -> None:
        """The serving record's parameters (:data:`sitl.mavlink.fastpath.SERVE`): our ids,
        logging, both links' sockets and addresses."""
        self.srv = srv = server
        sv = srv.serve_rec[0]
        self._sums = srv.serve_rec[list(fast.SUMS)]  # (a view)
        sv["sysid"], sv["log"], sv["epoch"] = srv.sysid, logging, srv.epoch_us
        sv["latency"] = srv.track_latency
        adm = srv.admission  # the compiled paths serve the station alone (or anyone)
        sv["station"] = (-1, -1) if adm.everyone else adm.station
        sv["held"] = -1 if adm.everyone else 0  # (held_by: the holder's address alone)
        if srv.serves_steady:
            for k, ep in enumerate(srv.links):
                sv["fd"][k] = sv["pollfd"][2 * k] = ep.fileno()
                sv["addr"][k] = np.frombuffer(ep.sockaddr(), np.uint8)

    def held_by(self, holder: tuple | None) -> None:
        """From now on the compiled paths serve datagrams of the address ``holder`` alone
        (:mod:`sitl.mavlink.admission`; one that is not an IPv4 (host, port): none)."""
        sv = self.srv.serve_rec[0]
        try:
            sv["holder"] = np.frombuffer(libc.sockaddr_in(*holder)[:8], np.uint8)
        except (TypeError, ValueError, OSError):
            sv["held"] = 0
        else:
            sv["held"] = 1

    def serve_lockstep(self, until_s: float, wait_ms: float) -> bool:
        """Lockstep: wait for datagrams (at most ``wait_ms`` at a time, until ``perf_counter()``
        time ``until_s``) and handle them; the API link's in the compiled loop of the
        steady-grant kernel (:func:`sitl.mavlink.fastpath.serve_loop`) as long as it serves them,
        the rest in the server. False (nothing done) where the loop cannot read the API link
        (not the server's ``serves_steady``)."""
        if not self.srv.serves_steady:
            return False
        status = self.serve_steady(max(1, round(wait_ms)), until_s)
        if status == fast.GCS_READY:
            self.srv.poll_one(self.srv.gcs)
        else:
            self.after_serve(status)
        return True

    def serve_steady(self, wait_ms: int, until_s: float) -> int:
        """:func:`sitl.mavlink.fastpath.serve_loop` (``wait_ms`` 0: one datagram waiting on the
        API link, no wait), then the Python state of what it served (:meth:`_sync_served`);
        returns its status."""
        srv = self.srv
        v, sv = srv.v, srv.serve_rec[0]
        idle_end = v.batching.grant_idle_end()
        if srv.api.queued or srv.gcs.queued:
            idle_end = -1  # (not steady: declined)
        offboard = v.mode == vh.Mode.OFFBOARD
        srv.ticker.set_run(v.ticks, 0, idle_end, offboard, (1, 1))
        sv["wait_ms"], sv["until_ns"] = wait_ms, int(until_s * 1e9)
        sv["loss"] = idle_end - v.ticks if offboard and idle_end >= 0 else -1
        status = fast.serve_loop(srv.serve_rec, srv.run_rec, srv.frame_recs, srv.frames_out,
                                 srv.api_last, v.ob, v.state, v.setpoint, v.air, v.gains,
                                 v.clear_params, srv.telemetry.geo, srv.tables, srv.signs,
                                 srv.signed_streams.rows)
        if sv["served"]:
            self._sync_served()
        return status

    def _sync_served(self) -> None:
        """After :func:`sitl.mavlink.fastpath.serve_loop` served datagrams: the Python state they
        changed that the kernels do not keep (the tick count, the setpoint bookkeeping, the
        counters, sequence numbers, tlog records, stream schedules, the resend record,
        latencies), from its sums (:data:`sitl.mavlink.fastpath.SUMS`); zeroes them."""
        srv = self.srv
        sums = self._sums  # (a view of the SUMS fields of the serving record)
        n, ran, last_tick, last_t0, wall_ns, *pairs, lats = sums[0].tolist()
        frames, sizes, logged, streamed, seqs = (x.tolist() for x in pairs)  # (views: copy first)
        sums[0] = 0
        v = srv.v
        v.ticks = last_tick  # (clear of the ground: the rest of Batching.stretches_ran holds)
        v.took_whole_row(last_t0, n)
        srv.fast_datagrams += n
        srv.fast_ticks += ran
        srv.grants += n
        srv.last_grant_wall = 1e-9 * wall_ns
        srv.api.received += 2 * n
        logs = srv.serve_rec[0]["logs"] if srv.api.tlog is not None else None
        for k, ep, seq, count, size, used, changed in zip(
                (0, 1), srv.links, seqs, frames, sizes, logged, streamed, strict=True):
            ep.mav.seq = seq
            ep.sent_elsewhere(count, size, b"" if logs is None else logs[k, :used].data)
            if changed:
                ep.streams.sync()
        if streamed[0]:
            srv.ticker.api_sent = None
        if srv.track_latency:
            srv.latencies_s += srv.serve_rec[0]["lats"][:lats].tolist()
            srv.setpoint_wall = 0.0

    def after_serve(self, status: int) -> int | None:
        """What the server's ``poll_one`` returns after
        :func:`sitl.mavlink.fastpath.serve_loop` returned ``status``: the API link's datagram
        it stopped at handled here (None: none)."""
        srv = self.srv
        x = fast
        if status == x.SERVED:
            return 2
        if status not in (x.NOT_STANDARD, x.DECLINED, x.PARTIAL):
            return None
        ep, sv = srv.api, srv.serve_rec[0]
        ep.sender = libc.address_of(sv["sender"].tobytes())  # (the datagram's, recvfrom)
        if status == x.PARTIAL:
            return self.resume(ep)
        data = sv["buf"][:int(sv["size"])].tobytes()
        if status == x.DECLINED:
            return self.handle_standard(ep, data)
        return srv.handle_datagram(ep, *ep.parse(data))

    def resume(self, ep: Endpoint) -> int:
        """The steady-grant kernel stored the setpoint of a standard datagram, logged both
        frames and ran the grant's ticks in stretches up to where it stopped (the serving
        record): what :meth:`handle_standard` does from there."""
        srv = self.srv
        sv = srv.serve_rec[0]
        t0, t, end, n_rec, status = (int(sv[name]) for name in
                                     ("t0", "reached", "end", "records", "status"))
        tl = int(sv["tlog_size"][0])
        srv.v.took_whole_row(t0)
        srv.fast_datagrams += 1
        srv.received_s = 0.0
        ep.received += 2
        if ep.tlog is not None:
            ep.tlog.buf += sv["tlog"][0, :tl].data
        srv.setpoint_stored(True)
        try:
            srv.ticker.run_ticks(end - t0, (t, n_rec, status))
            srv.commands.granted(ep, int(sv["grant_src"]), int(sv["grant_comp"]))
        except Exception:
            srv.rejected(ep, "COMMAND_LONG")
        srv.flush()
        return 2

    def handle_standard(self, ep: Endpoint, data: bytes) -> int:
        """The standard lockstep datagram (:func:`sitl.mavlink.fastpath.read_standard` read it
        into the serving record): what the server's ``handle_datagram`` does with its two frames,
        without reading them again."""
        srv = self.srv
        sv = srv.serve_rec[0]
        split, target = int(sv["split"]), sv["target"]
        srv.fast_datagrams += 1
        srv.received_s = 0.0
        ep.received += 1
        if ep.tlog is not None:
            ep.log(data[:split], srv.stamp_us())
        try:
            frame = int(sv["frame"])
            if frame == fast.LOCAL_NED:  # converted in compiled code
                srv.setpoint_stored(srv.v.offboard_target(target.copy()))
            else:
                srv.apply_setpoint(sp.from_local_ned_target(
                    frame, target.copy(), srv.v.state[0], srv.telemetry.yaw_ned))
        except Exception:
            srv.rejected(ep, "SET_POSITION_TARGET_LOCAL_NED")
        ep.received += 1
        if ep.tlog is not None:
            ep.log(data[split:], srv.stamp_us())
        try:
            srv.commands.grant(ep, int(sv["grant_src"]), int(sv["grant_comp"]),
                               *sv["params"].tolist())
        except Exception:
            srv.rejected(ep, "COMMAND_LONG")
        srv.flush()
        return 2

"""The lockstep API link served in compiled code: the steady-grant loop and the Python path's
resumption from where it stopped.

:class:`SteadyServing` is the part of :class:`sitl.mavlink.server.MavlinkServer` that hands
the API link's datagrams to :func:`sitl.mavlink.fastpath.serve_loop` (lockstep, ``udpout``
links), syncs what it served back into the Python state, and handles the datagram it stopped
at: declined (the standard datagram read once, :meth:`SteadyServing._handle_standard`), served
in part (:meth:`SteadyServing._resume`) or not the standard datagram (the general path).
"""

from __future__ import annotations

import numpy as np
from pymavlink.mavutil import UDP_MAX_PACKET_LEN

from sitl.mavlink import fastpath as fast
from sitl.mavlink import libc, stretches
from sitl.mavlink import setpoints as sp
from sitl.mavlink.endpoint import Endpoint
from sitl.vehicle import vehicle as vh


class SteadyServing:
    """Compiled serving for a :class:`sitl.mavlink.server.MavlinkServer`."""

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

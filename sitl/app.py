"""``qswarm sitl``: one simulated Qdrone as a MAVLink 2 SITL vehicle (one process each).

Concurrency model: a single thread running one loop over the two link sockets (lockstep:
:func:`_lockstep_loop`, realtime: :func:`_select_loop`); the physics, the mode logic and every
MAVLink handler run in that thread, in order. Signals only set a flag (the loop wakes at least
every 50 ms), so SIGINT/SIGTERM stop within that time: the tlogs are flushed and the sockets
closed on the way out.

Ports follow PX4 SITL: instance ``I`` gets system id ``I + 1`` and sends its API link to
``127.0.0.1:14540 + I`` and its ground-control link to ``127.0.0.1:14550``.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import select
import signal
import sys
import time
from pathlib import Path

from common.errors import ConfigError
from common.flags import (
    add_allow_commands_arguments,
    add_clock_arguments,
    add_signing_arguments,
    check_positive,
)
from common.launch import API_BASE_PORT, GCS_PORT
from sitl.claim import claim_link
from sitl.warmups import VEHICLE

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  #: PX4's SITL default (Zurich), never 0/0
SELECT_MAX_S = 0.05  #: the loop wakes at least this often (stop latency)
HOUSEKEEPING_S = 0.05  #: presence heartbeat and parent checks at most this often
MAX_DATAGRAMS = 256  #: at most this many datagrams of one link are read per wake-up
PARENT_CHECK_S = 0.5  #: --exit-with-parent: how often the parent is checked


def floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--instance", type=int, default=0, help="vehicle index I (ports, default sysid I+1)")
    a("--sysid", type=int, default=None, help="MAVLink system id (default: instance + 1)")
    a("--vehicle", default="qdrone", help="vehicle config name or path (configs/vehicle/)")
    a("--home", type=lambda s: floats(s, 3, "--home"), default=DEFAULT_HOME,
      metavar="LAT,LON,ALT", help="geodetic origin of the ENU frame of --start (deg, deg, "
      "m AMSL)")
    a("--start", type=lambda s: floats(s, 3, "--start"), default=(0.0, 0.0, 0.0),
      metavar="X,Y,Z", help="start position in the --home ENU frame [m] (also home)")
    a("--local-origin", choices=("start", "home"), default="start",
      help="where LOCAL_POSITION_NED is measured from: start (default), the vehicle's own "
      "start, like a real autopilot's EKF origin (reported as GPS_GLOBAL_ORIGIN); home, "
      "the --home point shared by every vehicle started with it")
    a("--yaw-deg", type=float, default=0.0, help="initial ENU heading [deg]")
    a("--gcs-url", default=f"udpout:127.0.0.1:{GCS_PORT}", help="ground-control link")
    a("--api-url", default=None, help="API link (default udpout:127.0.0.1:14540+I)")
    add_clock_arguments(parser, default="realtime")
    a("--min-wake-ms", type=float, default=20.0,
      help="realtime: wake at most every this many ms of wall time (telemetry leaves then)")
    a("--log-dir", default=None, help="write .tlog files and a stats JSON here")
    a("--exit-with-parent", action="store_true",
      help="stop when the process that started this one dies (launchers use it)")
    a("--param", action="append", default=[], metavar="NAME=VALUE",
      help="set a vehicle parameter at start (e.g. COM_OF_LOSS_T=0.5); repeatable")
    a("--obstacle", action="append", default=[], metavar="X,Y,HEIGHT,RADIUS",
      type=lambda s: floats(s, 4, "--obstacle"),
      help="a scenario obstacle (world ENU [m]), offered as a geofence exclusion circle for "
           "ground-control tools to show, not enforced; repeatable")
    a("--station", default=None, metavar="SYSID:COMPID",
      help="take commands only from this ground station (and --allow-commands-from); "
      "default: from everyone")
    add_allow_commands_arguments(parser)
    add_signing_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from sitl.mavlink.parameters import PARAM_INDEX, ParamError, set_param
    from sitl.mavlink.server import MavlinkServer
    from sitl.model.params import load_vehicle
    from sitl.vehicle.clock import LockstepClock, RealtimeClock
    from sitl.vehicle.vehicle import Vehicle
    from sitl.warming import compile_kernels

    if not 0 <= args.instance < 10000:
        raise ConfigError("--instance", str(args.instance), "must be in 0..9999")
    sysid = args.instance + 1 if args.sysid is None else args.sysid
    if not 1 <= sysid <= 255:
        raise ConfigError("--sysid", str(sysid), "must be in 1..255")
    check_positive("--speed", args.speed)
    if not 0.0 <= args.min_wake_ms <= 1000.0:
        raise ConfigError("--min-wake-ms", str(args.min_wake_ms), "must be in 0..1000")
    admission, key = _security(args)
    if key is None:
        from common.mavlink.signing import unsigned_line

        print(unsigned_line(f"vehicle {sysid}"), file=sys.stderr, flush=True)
    api_url = args.api_url or f"udpout:127.0.0.1:{API_BASE_PORT + args.instance}"
    claim = claim_link(api_url)  # (held open while the vehicle runs)
    cfg = load_vehicle(args.vehicle)
    origin, start = local_frame(args.home, args.start, args.local_origin)
    vehicle = Vehicle(cfg, start, yaw_enu_rad=math.radians(args.yaw_deg))
    for item in args.param:
        name, _, raw = item.partition("=")
        if name not in PARAM_INDEX:
            raise ConfigError("--param", name, "unknown parameter")
        try:
            set_param(vehicle, PARAM_INDEX[name], float(raw))
        except (ValueError, ParamError) as exc:
            raise ConfigError("--param", name, str(exc)) from None
    compile_kernels((VEHICLE,))  # loaded now (compiled if need be), not at the first grant
    lockstep = args.clock == "lockstep"
    log_dir = Path(args.log_dir) if args.log_dir else None
    server = MavlinkServer(vehicle, sysid, origin, api_url, args.gcs_url,
                           lockstep=lockstep, log_dir=log_dir, wall_epoch=not lockstep,
                           admission=admission, signing_key=key)
    server.missions.show_obstacles(args.obstacle)
    clock = (LockstepClock(vehicle.tick_s) if lockstep
             else RealtimeClock(vehicle.tick_s, args.speed, min_wake_s=args.min_wake_ms / 1e3))
    stop = []

    def _on_signal(signum, _frame):
        stop.append(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    gc.freeze()  # the ~10^5 start-up objects (numba, pymavlink) out of the collector's scans
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    try:
        _loop(server, clock, stop, os.getppid() if args.exit_with_parent else None)
    finally:  # (a second SIGINT/SIGTERM still only sets the flag: the tlogs and stats are
        if log_dir:  # written whole)
            _write_stats(log_dir / f"sitl-{sysid}-stats.json", server, clock,
                         time.process_time() - cpu0, time.perf_counter() - wall0)
        server.close()
        if claim is not None:
            claim.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def _security(args: argparse.Namespace):
    """The :class:`sitl.mavlink.admission.Admission` and signing key the flags ask for."""
    from common.mavlink.signing import read_key_file
    from sitl.mavlink.admission import Admission, parse_sender

    try:
        station = None if args.station is None else parse_sender(args.station)
        allowed = [parse_sender(x) for x in args.allow_commands_from]
    except ValueError as exc:
        raise ConfigError("--station/--allow-commands-from", "", str(exc)) from None
    key = None if args.signing_key is None else read_key_file(args.signing_key)
    return Admission(station, allowed), key


def local_frame(home, start, local_origin: str = "start") -> tuple[tuple, tuple]:
    """The geodetic origin of the vehicle's local frame and its start in that frame.

    ``start``: the vehicle's origin is the geodetic point of ``start`` in the frame of
    ``home``, quantised as GPS_GLOBAL_ORIGIN carries it (:func:`common.origin.vehicle_origin`),
    and its start is ``start`` minus that origin's offset (a few millimetres at most);
    ``home``: the frame of ``home`` itself."""
    if local_origin == "home":
        return tuple(home), tuple(start)
    from common.origin import origin_offset, origin_point, vehicle_origin

    ints = vehicle_origin(home, start)
    offset = origin_offset(ints, home).tolist()
    return origin_point(ints), tuple(s - o for s, o in zip(start, offset, strict=True))


def _loop(server, clock, stop: list, parent: int | None = None) -> None:
    """Serve until ``stop`` is not empty: :func:`_lockstep_loop` for lockstep with UDP links,
    else :func:`_select_loop`."""
    if clock.lockstep and all(ep.udp for ep in server.links):
        _lockstep_loop(server, clock, stop, parent)
    else:
        _select_loop(server, clock, stop, parent)


def _lockstep_loop(server, clock, stop: list, parent: int | None) -> None:
    """Lockstep over UDP links: wait (``poll``, at most :data:`SELECT_MAX_S`) for a datagram
    on either socket and handle it; the grants in them run the ticks. The steady grants of
    the API link are served in compiled code (:meth:`MavlinkServer.serve_lockstep`: poll,
    recv, the grant, sendto, datagram after datagram); it returns here for anything else, a
    signal (EINTR) and the housekeeping of :func:`_housekeeping` (presence heartbeat, parent
    check) at least every :data:`HOUSEKEEPING_S`."""
    by_fd = {ep.fileno(): ep for ep in server.links}
    poller = select.poll()
    for fd in by_fd:
        poller.register(fd, select.POLLIN)
    wait, poll_one, wait_ms = poller.poll, server.poll_one, SELECT_MAX_S * 1000.0
    serve = server.serve_lockstep
    house = _Housekeeping(server, clock, parent)
    while not stop:
        if time.perf_counter() >= house.next_s and not house.run():
            return
        if serve(house.next_s, wait_ms):
            continue
        for fd, _ in wait(wait_ms):
            poll_one(by_fd[fd])


class _Housekeeping:
    """What the loops check now and then: the parent process (``--exit-with-parent``) every
    :data:`PARENT_CHECK_S`, and in lockstep the presence heartbeat (:attr:`LockstepClock.idle_s`
    of wall time without a grant: one per idle period on both links)."""

    def __init__(self, server, clock, parent: int | None) -> None:
        self.server, self.clock, self.parent = server, clock, parent
        self.next_s = -math.inf  #: perf_counter() time of the next :meth:`run`
        self._last_presence = self._last_parent_check = -math.inf

    def run(self) -> bool:
        """Check now; False if the parent is gone (stop)."""
        now = time.perf_counter()
        if self.parent is not None and now - self._last_parent_check >= PARENT_CHECK_S:
            if os.getppid() != self.parent:
                return False
            self._last_parent_check = now
        clock, server = self.clock, self.server
        server.missions.check_timeouts(now)
        if clock.lockstep and now - self._last_presence >= clock.idle_s:
            if now - server.last_grant_wall >= clock.idle_s:
                server.presence_heartbeat()
                server.flush()
            self._last_presence = now
        self.next_s = now + HOUSEKEEPING_S
        return True


def _select_loop(server, clock, stop: list, parent: int | None) -> None:
    """Realtime (and lockstep over TCP): run due ticks, sleep until the next one that sends
    something, handle packets.

    Realtime: ticks without output are run in a batch when the next output (a stream, see
    :meth:`MavlinkServer.next_event_tick`) falls due, but the loop wakes for that at most every
    :attr:`RealtimeClock.min_wake_s` of wall time (``--min-wake-ms``, 20 ms): then it sends
    what fell due meanwhile, each message with its own sim time and values; about 50 wake-ups
    per second at default rates, whatever the stream rates and the speed. A datagram on any
    link wakes it at once (whichever comes first, the datagram or the deadline). UDP links
    that read their socket directly (udpout) stamp their datagrams with the kernel arrival
    time: each is handled after the ticks due before it arrived. A stored setpoint is used by
    the next tick, run at once if none fell due since (the vehicle then runs up to one tick
    ahead of the wall clock), or, if it already runs ahead, as soon as it no longer does.
    Packets on the other links: the ticks due by then run first, then the packets are
    handled.
    """
    vehicle = server.v
    ticking = not clock.lockstep  # lockstep: nothing is ever due by itself (clock.due is 0)
    stamped = [ep for ep in server.links if ticking and ep.stamp_arrivals()]
    ready = select.poll()  # which stamped links have datagrams waiting
    for ep in stamped:
        ready.register(ep.fileno(), select.POLLIN)
    stamped_fds = [ep.fileno() for ep in stamped]
    waking = [ep for ep in server.links if ep not in stamped]
    fixed_fds = all(ep.udp for ep in waking)  # a TCP link's socket changes on reconnects
    fds = [ep.fileno() for ep in waking]
    house = _Housekeeping(server, clock, parent)
    woke = -math.inf
    while not stop:
        if stamped:
            _read_stamped(server, clock, stamped, ready)
        if ticking:
            n = clock.due(vehicle.ticks)
            if n:
                server.run_ticks(n)
            if server.setpoint_new and not clock.ahead(vehicle.ticks):
                server.run_ticks(1)  # the tick that first uses it, now (at most 1 tick early)
        if time.perf_counter() >= house.next_s and not house.run():
            return
        server.flush()
        timeout = min(clock.wait_s(server.next_event_tick()), SELECT_MAX_S)
        if server.setpoint_new:  # one tick ahead: the next one uses it when that is over
            timeout = min(timeout, clock.wait_s(vehicle.ticks))
        elif stamped:
            timeout = max(timeout, woke + clock.min_wake_s - time.perf_counter())
        if not fixed_fds:
            fds = [ep.fileno() for ep in waking]
        try:
            readable, _, _ = select.select([f for f in fds if f >= 0] + stamped_fds, [], [],
                                           timeout)
        except (InterruptedError, ValueError, OSError):
            readable = []
        woke = time.perf_counter()
        for ep, fd in zip(waking, fds, strict=True):
            if fd in readable or not ep.udp:
                if ticking:
                    n = clock.due(vehicle.ticks)  # catch up first
                    if n:
                        server.run_ticks(n)
                        server.flush()
                server.poll(ep)


def _read_stamped(server, clock, links: list, ready: select.poll) -> None:
    """Handle the datagrams waiting on ``links`` (``ready`` polls them) in order of arrival,
    each after the ticks due before it arrived (:meth:`Endpoint.stamp_arrivals`)."""
    got = []
    by_fd = {ep.fileno(): ep for ep in links}
    for fd, _ in ready.poll(0):
        ep = by_fd[fd]
        for _ in range(MAX_DATAGRAMS):
            datagram = ep.read_one()
            if datagram is None:
                break
            got.append((ep.arrival_s, len(got), ep, datagram))
    if not got:
        return
    got.sort()  # by arrival (then as read: the order of one link is kept)
    to_perf = time.perf_counter() - time.time()  # arrival stamps are epoch times
    for arrival_s, _, ep, (frames, raw) in got:
        received = arrival_s + to_perf
        n = clock.due_at(server.v.ticks, received)
        if n:
            server.run_ticks(n)  # (its telemetry leaves with the datagram's replies)
        server.handle_datagram(ep, frames, raw, received)


def _write_stats(path: Path, server, clock, cpu_s: float, wall_s: float) -> None:
    from common.mavlink.signing import signing_counts

    lat = sorted(server.latencies_s)

    def pct(p: float) -> float | None:
        return lat[min(len(lat) - 1, int(p * len(lat)))] if lat else None

    stats = {
        "sysid": server.sysid,
        "ticks": server.v.ticks,
        "sim_time_s": server.v.time_s,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "grants": server.grants,
        "fast_path": {"datagrams": server.fast_datagrams, "ticks": server.fast_ticks},
        "clock_slips": getattr(clock, "slips", 0),
        "received": {ep.name: ep.received for ep in server.links},
        "bad": {ep.name: ep.bad for ep in server.links},
        "setpoint_latency_s": {"n": len(lat), "p50": pct(0.5), "p99": pct(0.99)},
        "refused_commands": server.admission.refused,
        "refused_held": server.admission.held_refused,
        "signing": {ep.name: signing_counts(ep.mav) for ep in server.links},
        "tlog_lost_bytes": {ep.name: ep.tlog.lost_bytes for ep in server.links if ep.tlog},
    }
    with contextlib.suppress(OSError):
        path.write_text(json.dumps(stats, indent=1))


def main() -> int:
    """``python -m sitl``: the vehicle without the ``qswarm`` command around it (its parser is
    :func:`add_arguments`, as ``qswarm sitl``'s; it may not import the ground station)."""
    parser = argparse.ArgumentParser(prog="python -m sitl", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args()
    try:
        return run(args)
    except ConfigError as exc:
        print(f"sitl: {exc}", flush=True, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130

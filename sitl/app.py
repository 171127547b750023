"""``qswarm sitl``: one simulated Qdrone as a MAVLink 2 SITL vehicle (one process each).

Concurrency model: a single thread running one ``select`` loop over the two link sockets; the
physics, the mode logic and every MAVLink handler run in that thread, in order. Signals only
set a flag (the loop wakes at least every 50 ms), so SIGINT/SIGTERM stop within that time:
the tlogs are flushed and the sockets closed on the way out.

Ports follow PX4 SITL: instance ``I`` gets system id ``I + 1`` and sends its API link to
``127.0.0.1:14540 + I`` and its ground-control link to ``127.0.0.1:14550``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import signal
import sys
import time
from pathlib import Path

from sitl.errors import ConfigError

API_BASE_PORT = 14540  #: API link remote port = API_BASE_PORT + instance (PX4 convention)
GCS_PORT = 14550  #: ground-control link remote port, shared by all vehicles
DEFAULT_HOME = (47.397742, 8.545594, 488.0)  #: PX4's SITL default (Zurich), never 0/0
SELECT_MAX_S = 0.05  #: the loop wakes at least this often (stop latency)
PARENT_CHECK_S = 0.5  #: --exit-with-parent: how often the parent is checked


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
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
    a("--home", type=lambda s: _floats(s, 3, "--home"), default=DEFAULT_HOME,
      metavar="LAT,LON,ALT", help="geodetic origin of the world ENU frame (deg, deg, m AMSL)")
    a("--start", type=lambda s: _floats(s, 3, "--start"), default=(0.0, 0.0, 0.0),
      metavar="X,Y,Z", help="start position in the world ENU frame [m] (also home)")
    a("--yaw-deg", type=float, default=0.0, help="initial ENU heading [deg]")
    a("--gcs-url", default=f"udpout:127.0.0.1:{GCS_PORT}", help="ground-control link")
    a("--api-url", default=None, help="API link (default udpout:127.0.0.1:14540+I)")
    a("--clock", choices=("realtime", "lockstep"), default="realtime")
    a("--speed", type=float, default=1.0, help="realtime speed factor")
    a("--log-dir", default=None, help="write .tlog files and a stats JSON here")
    a("--exit-with-parent", action="store_true",
      help="stop when the process that started this one dies (launchers use it)")
    a("--param", action="append", default=[], metavar="NAME=VALUE",
      help="set a vehicle parameter at start (e.g. COM_OF_LOSS_T=0.5); repeatable")


def run(args: argparse.Namespace) -> int:
    from sitl.clock import LockstepClock, RealtimeClock
    from sitl.link import MavlinkServer
    from sitl.mavparams import PARAM_INDEX, ParamError, set_param
    from sitl.params import load_vehicle
    from sitl.vehicle import Vehicle

    if not 0 <= args.instance < 10000:
        raise ConfigError("--instance", str(args.instance), "must be in 0..9999")
    sysid = args.instance + 1 if args.sysid is None else args.sysid
    if not 1 <= sysid <= 255:
        raise ConfigError("--sysid", str(sysid), "must be in 1..255")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ConfigError("--speed", str(args.speed), "must be > 0")
    cfg = load_vehicle(args.vehicle)
    vehicle = Vehicle(cfg, args.start, yaw_enu_rad=math.radians(args.yaw_deg))
    for item in args.param:
        name, _, raw = item.partition("=")
        if name not in PARAM_INDEX:
            raise ConfigError("--param", name, "unknown parameter")
        try:
            set_param(vehicle, PARAM_INDEX[name], float(raw))
        except (ValueError, ParamError) as exc:
            raise ConfigError("--param", name, str(exc)) from None
    api_url = args.api_url or f"udpout:127.0.0.1:{API_BASE_PORT + args.instance}"
    lockstep = args.clock == "lockstep"
    log_dir = Path(args.log_dir) if args.log_dir else None
    server = MavlinkServer(vehicle, sysid, args.home, api_url, args.gcs_url,
                           lockstep=lockstep, log_dir=log_dir, wall_epoch=not lockstep)
    clock = (LockstepClock(vehicle.tick_s) if lockstep
             else RealtimeClock(vehicle.tick_s, args.speed))
    stop = []

    def _on_signal(signum, _frame):
        stop.append(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    try:
        _loop(server, clock, stop, os.getppid() if args.exit_with_parent else None)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if log_dir:
            _write_stats(log_dir / f"sitl-{sysid}-stats.json", server, clock,
                         time.process_time() - cpu0, time.perf_counter() - wall0)
        server.close()
    return 0


def _loop(server, clock, stop: list, parent: int | None = None) -> None:
    """Run due ticks, sleep until the next one that sends something, handle packets.

    With ``parent`` (a pid) it also stops, within about a second, once that process is gone
    (this one is then re-parented), so a launcher killed with SIGKILL leaves no vehicle behind.

    Realtime: ticks without output are run in a batch when the next output (a stream, see
    :meth:`MavlinkServer.next_event_tick`) falls due, so the loop wakes about 60 times per
    sim second instead of 500. Arriving packets wake it at once: it first runs the ticks due
    by then (a packet never reaches a tick due before it arrived), then handles them, then
    wakes for the next tick (the one that first uses them) at its due time.
    """
    vehicle = server.v
    links = server.links
    ticking = not clock.lockstep  # lockstep: nothing is ever due by itself (clock.due is 0)
    fixed_fds = all(ep.udp for ep in links)  # a TCP link's socket changes on reconnects
    fds = [ep.fileno() for ep in links]
    last_presence = last_parent_check = -math.inf
    handled = 0
    while not stop:
        if ticking:
            n = clock.due(vehicle.ticks)
            if n:
                server.run_ticks(n)
        now = time.perf_counter()
        if parent is not None and now - last_parent_check >= PARENT_CHECK_S:
            if os.getppid() != parent:
                return
            last_parent_check = now
        if not ticking and now - last_presence >= clock.idle_s:
            if now - server.last_grant_wall >= clock.idle_s:
                server.presence_heartbeat()
            last_presence = now
        server.flush()
        wake = vehicle.ticks + 1 if handled else server.next_event_tick()
        timeout = min(clock.wait_s(wake), SELECT_MAX_S)
        if not fixed_fds:
            fds = [ep.fileno() for ep in links]
        try:
            readable, _, _ = select.select([f for f in fds if f >= 0], [], [], timeout)
        except (InterruptedError, ValueError, OSError):
            readable = []
        handled = 0
        for ep, fd in zip(links, fds, strict=True):
            if fd in readable or not ep.udp:
                if ticking:
                    n = clock.due(vehicle.ticks)  # catch up first
                    if n:
                        server.run_ticks(n)
                        server.flush()
                handled += server.poll(ep)


def _write_stats(path: Path, server, clock, cpu_s: float, wall_s: float) -> None:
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
        "clock_slips": getattr(clock, "slips", 0),
        "received": {ep.name: ep.received for ep in server.links},
        "bad": {ep.name: ep.bad for ep in server.links},
        "setpoint_latency_s": {"n": len(lat), "p50": pct(0.5), "p99": pct(0.99)},
    }
    with contextlib.suppress(OSError):
        path.write_text(json.dumps(stats, indent=1))


def main() -> int:  # ``python -m sitl``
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


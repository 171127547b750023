"""``qswarm run SCENARIO`` and ``qswarm gcs SCENARIO``: fly a scenario, show progress, print
and write the results.

``run`` flies every vehicle: by default through one ``qswarm sitl`` process per vehicle and a
ground station in this process (``--engine sitl``), or all in this process
(``--engine inprocess``). ``gcs`` runs only the ground-station agents of ``--vehicles``, for
vehicles that run elsewhere (our SITL, PX4 or ArduPilot, simulated or real), sharing states
with the other agents over Zenoh.

Both check ``--out`` before they fly, and whatever ends a flight early (Ctrl-C, SIGTERM, a
failed link) still writes the run folder of what was flown, with ``completed: false`` and the
reason (:func:`gcs.sim.run_folder.write_partial`).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

from common.errors import ConfigError
from common.flags import add_allow_commands_arguments, add_clock_arguments, add_signing_arguments
from common.launch import API_BASE_PORT, GCS_PORT
from gcs.bus import add_zenoh_arguments
from gcs.bus.codec import DEFAULT_SWARM
from gcs.cli.args import (
    add_scenario_arguments,
    add_scheduling_arguments,
    default_folder,
    parse_sysid_urls,
    resolve,
    sysid_list,
)
from gcs.sim.scenario import ResolvedScenario, check_mavlink_fleet
from gcs.sim.studies import STRATEGIES
from gcs.station.options import Options
from sitl.warming import compile_kernels
from sitl.warmups import ENGINE, METRICS, STATION, VEHICLE


def add_flight_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``run`` and ``gcs``: the scenario, its strategy, the clock, the bus, lost
    vehicles, taking over and signing (each flag's ``dest`` an :class:`Options` field)."""
    from gcs.station.membership import LEADER_POLICIES
    from gcs.station.watch import LOCKSTEP_LOST_AFTER_S, LOST_AFTER_S

    add_scenario_arguments(parser)
    parser.add_argument("--strategy", choices=STRATEGIES, help="override the scenario's strategy")
    add_clock_arguments(parser)
    parser.add_argument(
        "--swarm", default=DEFAULT_SWARM,
        help=f"swarm id: the bus key prefix (default {DEFAULT_SWARM})"
    )
    add_zenoh_arguments(parser)
    parser.add_argument(
        "--on-leader-lost", dest="leader_policy", choices=LEADER_POLICIES, default="continue",
        help="when the leader is lost: continue (the next vehicle of the tree leads; "
        "default), hold (everyone holds where it is) or land (everyone lands)")
    parser.add_argument(
        "--lost-after", dest="lost_after_s", type=float, default=LOST_AFTER_S, metavar="S",
        help=f"a vehicle whose link is silent this long [wall s] is lost (default "
        f"{LOST_AFTER_S:g}; lockstep: --lockstep-lost-after)")
    parser.add_argument(
        "--lockstep-lost-after", dest="lockstep_lost_after_s", type=float,
        default=LOCKSTEP_LOST_AFTER_S, metavar="S",
        help="lockstep: a vehicle whose tick grant stays unanswered this long [wall s] is "
        f"lost; a slower one is waited for (default {LOCKSTEP_LOST_AFTER_S:g}; the same "
        "on every station of a swarm)")
    add_signing_arguments(parser)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_flight_arguments(parser)
    parser.add_argument(
        "--engine",
        choices=("sitl", "inprocess"),
        default="sitl",
        help="sitl: one qswarm sitl process per vehicle, agents sharing states over Zenoh "
        "(default); inprocess: every vehicle in this process (the reference; lockstep only)",
    )
    parser.add_argument(
        "--autopilot", choices=("qswarm", "px4", "ardupilot"), default="qswarm",
        help="qswarm: our own SITL vehicles (default); px4, ardupilot: the Qdrone flown by "
        "that firmware, found through PX4_SITL_BUNDLE / ARDUPILOT_SITL (either clock; "
        "docs/firmware-faces.md)")
    parser.add_argument(
        "--gcs-port",
        type=int,
        default=GCS_PORT,
        help=f"UDP port every vehicle's ground-control link sends to (default {GCS_PORT}, "
        "QGroundControl's)",
    )
    add_scheduling_arguments(parser)
    add_allow_commands_arguments(parser)


def add_gcs_arguments(parser: argparse.ArgumentParser) -> None:
    add_flight_arguments(parser)
    parser.add_argument(
        "--vehicles",
        type=sysid_list,
        default=None,
        metavar="1,2,3",
        help="system ids of the vehicles this station flies (default: all)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="SYSID=URL",
        help="pymavlink connection string of a vehicle, repeatable (default: the scenario's "
        "connections, else udpin:0.0.0.0:14540+SYSID-1, PX4's SITL convention)",
    )
    parser.add_argument(
        "--stations", metavar="FILE", default=None,
        help="station layout (qswarm stations): a vehicle's bus states count only when "
        "signed with its station's key; default --vehicles: this station's (docs/safety.md)")
    parser.add_argument(
        "--rearm", action="store_true",
        help="arm and fly vehicles found on the ground farther than start_tolerance_m from "
        "their starts (a mission flown before) from where they stand, without asking")


class Progress:
    """Sim time, leader distance to target and ETA on stderr: a refreshing line on a terminal
    (at most 5 per second), a plain line every 10 s of wall time otherwise."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.start = time.perf_counter()
        self.last_print = -1e9
        self.first: tuple[float, float] | None = None

    def __call__(self, sim_s: float, distance_m: float) -> None:
        wall = time.perf_counter() - self.start
        if self.first is None:
            self.first = (wall, distance_m)
        if self.quiet or wall - self.last_print < (0.2 if self.tty else 10.0):
            return
        self.last_print = wall
        gone = self.first[1] - distance_m
        eta = f"{(wall - self.first[0]) / gone * distance_m:5.1f} s" if gone > 1.0 else "    ?"
        line = f"  sim {sim_s:7.1f} s   leader to target {distance_m:7.1f} m   ETA {eta}"
        print(
            f"\r{line} " if self.tty else line,
            end="" if self.tty else "\n",
            file=sys.stderr,
            flush=True,
        )

    def done(self) -> None:
        if self.tty and not self.quiet:
            print(file=sys.stderr)


def _check_out(folder) -> None:
    """``--out`` (or the default folder) must be writable before anything flies."""
    from gcs.sim.run_folder import check_folder

    why = check_folder(folder)
    if why is not None:
        raise ConfigError("--out", str(folder), f"cannot write the run folder there: {why}")


def describe(res: ResolvedScenario, engine: str, clock: str, folder) -> str:
    """``qswarm run``'s first line: what it flies, how, and where the results go."""
    how = (f"{res.n_vehicles} SITL vehicles in {clock}" if engine == "sitl"
           else f"{res.n_vehicles} vehicles in this process (in-process engine)")
    return (f"qswarm run: {res.scenario.name}, {res.scenario.apf.strategy} avoidance, {how}; "
            f"run folder {folder}")


def run(args: argparse.Namespace) -> int:
    res = resolve(args, args.strategy)
    if args.engine == "sitl":
        check_mavlink_fleet(res)
    if args.autopilot != "qswarm":
        from gcs.station.firmware import check_fleet
        from gcs.station.fleet import fly_fleet

        check_fleet(args.autopilot, args.engine)
    folder = args.out or default_folder(res)
    options = Options.from_args(args, log_dir=folder)
    _check_out(folder)
    print(describe(res, args.engine, options.clock, folder), file=sys.stderr, flush=True)
    progress = Progress(args.quiet)
    if args.autopilot != "qswarm":
        compile_kernels((STATION, METRICS), res=res)  # the faces' in fly_fleet
        with _partial_on_exit(folder, res, "sitl", progress) as trajectory:
            flight, report, extra = fly_fleet(res, args.autopilot, options, progress,
                                              trajectory=trajectory)
        return _finish(folder, res, flight, args, "sitl", extra | report.as_dict(), progress,
                       trajectory)
    if args.engine == "inprocess":
        if not options.lockstep:
            raise ConfigError("--clock", options.clock, "the in-process engine runs lockstep only")
        compile_kernels((ENGINE,), (METRICS,), res)  # the engine's here, the metrics' in a child
        from gcs.sim.engine import fly

        return _finish(folder, res, fly(res, progress), args, "inprocess", {}, progress)
    compile_kernels((STATION, METRICS), (VEHICLE,), res)  # the vehicles' in a child
    from gcs.station.launcher import fly_sitl

    with _partial_on_exit(folder, res, "sitl", progress) as trajectory:
        flight, report = fly_sitl(res, options, progress, trajectory=trajectory)
    return _finish(folder, res, flight, args, "sitl", report.as_dict(), progress, trajectory)


def run_gcs(args: argparse.Namespace) -> int:
    from gcs.station.launcher import fly_gcs

    res = resolve(args, args.strategy)
    check_mavlink_fleet(res)
    options = Options.from_args(args, signed=args.signing_key is not None)
    compile_kernels((STATION, METRICS), res=res)
    sysids = list(range(1, res.n_vehicles + 1))
    key = read_key(args.signing_key)
    own, pinned = bus_owners(args, key, sysids)
    if not set(own) <= set(sysids):
        raise ConfigError("--vehicles", ",".join(map(str, own)), f"scenario has {sysids}")
    urls = vehicle_urls(res, args.connect)
    folder = args.out or default_folder(res, "gcs-" + "-".join(map(str, own)))
    _check_out(folder)
    if key is None:
        from common.mavlink.signing import unsigned_line

        print(unsigned_line("qswarm gcs"), file=sys.stderr, flush=True)
    progress = Progress(args.quiet)
    with _partial_on_exit(folder, res, "gcs", progress, {"own_vehicles": own}) as trajectory:
        flight, report = fly_gcs(res, options, urls, own, key, pinned=pinned, rearm=args.rearm,
                                 progress=progress, trajectory=trajectory)
    extra = report.as_dict() | {"own_vehicles": own}
    return _finish(folder, res, flight, args, "gcs", extra, progress, trajectory)


def vehicle_urls(res: ResolvedScenario, connect: list[str]) -> dict[int, str]:
    """Connection string per system id: ``--connect SYSID=URL``, else the scenario's
    ``connections`` (one per vehicle, in order), else PX4's SITL port convention."""
    sysids = range(1, res.n_vehicles + 1)
    urls = {s: f"udpin:0.0.0.0:{API_BASE_PORT + s - 1}" for s in sysids}
    urls |= dict(enumerate(res.scenario.connections, start=1))
    return urls | parse_sysid_urls(connect, "--connect", sysids)


@contextlib.contextmanager
def _partial_on_exit(folder, res, engine: str, progress: Progress,
                     extra: dict | None = None):
    """The flight's trajectory file (:class:`gcs.sim.run_folder.TrajectoryFile`, written
    while flying); whatever ends the flight early: the run folder of what was flown
    (``completed: false``, the reason), one line, then the exit code it calls for."""
    from gcs.mavlink.errors import LinkError
    from gcs.sim.run_folder import TrajectoryFile, write_partial
    from gcs.station.loop import FlightInterruptedError

    trajectory = TrajectoryFile(folder)
    try:
        yield trajectory
    except FlightInterruptedError as exc:
        progress.done()
        write_partial(folder, res, exc.flight, engine, exc.reason,
                      exc.report.as_dict() | exc.extra | (extra or {}), trajectory=trajectory)
        print(f"qswarm: flight ended early ({exc.reason}); partial run folder: {folder}",
              file=sys.stderr, flush=True)
        raise SystemExit(exc.exit_code) from None
    except LinkError as exc:  # a vehicle that cannot start: one line (gcs.cli.main), exit 3
        progress.done()
        write_partial(folder, res, None, engine, f"start-up: {exc}", extra)
        raise
    except (KeyboardInterrupt, SystemExit) as exc:  # before the first tick
        code = 130 if isinstance(exc, KeyboardInterrupt) else exc.code
        reason = "interrupted (SIGINT)" if code == 130 else "terminated (SIGTERM)" \
            if code == 143 else f"exit {code}"
        write_partial(folder, res, None, engine, f"{reason} before the flight", extra)
        raise


def bus_owners(args: argparse.Namespace, key: bytes | None,
               sysids: list[int]) -> tuple[list[int], dict[int, bytes] | None]:
    """``qswarm gcs``'s own vehicles and the bus key pinned to each vehicle, from
    ``--stations`` (:mod:`gcs.bus.stations`); without it none pinned, said in one line when
    other stations fly some of the vehicles."""
    if args.stations is None:
        own = args.vehicles or sysids
        if set(own) != set(sysids):
            print("qswarm gcs: bus owners not pinned (no --stations FILE): the first session "
                  "to claim a vehicle speaks for it (docs/safety.md)", file=sys.stderr)
        return own, None
    from gcs.bus.stations import load_layout, pinned, station_vehicles

    stations = load_layout(args.stations)
    own = station_vehicles(args.stations, stations, key, args.signing_key, args.vehicles)
    return own, pinned(stations)


def read_key(path: str | None) -> bytes | None:
    """The swarm's signing key from ``--signing-key FILE`` (None without the flag)."""
    if path is None:
        return None
    from common.mavlink.signing import read_key_file

    return read_key_file(path)


def _finish(folder, res, flight, args, engine: str, extra: dict, progress: Progress,
            trajectory=None) -> int:
    from gcs.sim.run_folder import RunFolderError, flight_metrics, summary, write_run

    progress.done()
    try:
        result = write_run(folder, res, flight, engine, plots=not args.no_plots, extra=extra,
                           trajectory=trajectory)
    except RunFolderError:  # what was flown is still shown (one line follows, exit 4)
        if len(flight.t_s):
            print_summary(summary(res, flight, flight_metrics(res, flight), engine))
        raise
    if not result["completed"]:  # (no tick flown)
        print(f"qswarm: {result['reason']}; partial run folder: {folder}", file=sys.stderr)
        return 1
    print_summary(result)
    print(f"run folder: {folder}")
    return 0 if result["reached_target"] and result["collisions"] == 0 else 1


def print_summary(s: dict) -> None:
    def num(v, fmt=".3f"):
        return "-" if v is None else format(v, fmt)

    rows = [
        ("scenario / strategy / engine", f"{s['scenario']} / {s['strategy']} / {s['engine']}"),
        ("reached target", f"{s['reached_target']} (t = {num(s['time_to_target_s'], '.1f')} s)"),
        (
            "sim / wall time",
            f"{s['sim_time_s']:.1f} s / {s['wall_time_s']:.2f} s "
            f"({num(s['real_time_factor'], '.0f')}x real time)",
        ),
        (
            "formation index (eq. 33) mean / |mean|",
            f"{s['performance_index_mean']:.4f} / {s['performance_index_abs_mean']:.4f} m",
        ),
        ("min obstacle clearance", f"{num(s['min_obstacle_clearance_m'])} m"),
        ("min separation", f"{num(s['min_separation_m'])} m"),
        ("collisions", str(s["collisions"])),
        ("path length per vehicle", " ".join(f"{p:.1f}" for p in s["path_length_m"]) + " m"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k.ljust(width)}  {v}")

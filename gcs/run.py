"""``qswarm run SCENARIO``: fly a scenario, show progress, print and write the results."""

from __future__ import annotations

import argparse
import sys
import time
from datetime import datetime
from pathlib import Path

from gcs.scenario import ResolvedScenario, load_scenario

STRATEGIES = ("total", "minimal", "combined")


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario flags shared by ``run``, ``compare`` and ``sweep``."""
    parser.add_argument(
        "scenario",
        nargs="?",
        default="case1_big_obstacle",
        help="configs/scenarios/NAME.yaml or a path (default: case I)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a scenario value (repeatable)",
    )
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/...)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--strategy", choices=STRATEGIES, help="override the scenario's strategy")
    parser.add_argument(
        "--engine",
        choices=("inprocess", "sitl"),
        default="inprocess",
        help="inprocess: every vehicle in this process; sitl: one lockstep qswarm sitl process "
        "per vehicle, agents sharing states over Zenoh",
    )


def resolve(args: argparse.Namespace, strategy: str | None = None) -> ResolvedScenario:
    overrides = list(args.overrides)
    if strategy:
        overrides.append(f"apf.strategy={strategy}")
    return load_scenario(args.scenario, overrides)


def default_folder(res: ResolvedScenario, label: str | None = None) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{res.scenario.name}-{label or res.scenario.apf.strategy}"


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


def run(args: argparse.Namespace) -> int:
    from gcs.engine import fly
    from gcs.report import write_run

    res = resolve(args, args.strategy)
    folder = args.out or default_folder(res)
    progress = Progress(args.quiet)
    if args.engine == "sitl":
        from gcs.swarm import fly_sitl

        flight = fly_sitl(res, progress, log_dir=folder)
    else:
        flight = fly(res, progress)
    progress.done()
    result = write_run(folder, res, flight, args.engine, plots=not args.no_plots)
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

"""``qswarm compare``, ``qswarm sweep``, ``qswarm study`` and ``qswarm departures``: the
studies of :mod:`gcs.sim.studies`, flown by :func:`gcs.sim.runner.run_points` (a Dask
``LocalCluster`` by default, ``--scheduler tcp://HOST:8786`` for a cluster).

``sweep`` and ``study`` write one JSON line per finished point to ``OUT/results.jsonl``;
their default ``OUT`` is named after what decides the points (scenario, overrides,
strategies, grids or seed and ranges, not the sample count), so running the same command
again resumes a study that was stopped, and a larger ``--samples`` adds to it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

from common.errors import ConfigError
from gcs.cli.args import add_scenario_arguments, default_folder, resolve
from gcs.sim import study_report
from gcs.sim.montecarlo import Ranges
from gcs.sim.runner import run_points
from gcs.sim.studies import (
    PAPER_TABLE_X,
    STRATEGIES,
    compare_points,
    departure_points,
    departure_rows,
    departures_markdown,
    grid_points,
    study_points,
    table_xi_rows,
    window_figures,
)


class StudyProgress:
    """``points done/total, failed, ETA`` on stderr: at once, then a refreshing line on a
    terminal (twice a second) or a plain line every 10 s otherwise, and at the end."""

    def __init__(self, total: int, quiet: bool = False, stream=None) -> None:
        self.total, self.quiet = total, quiet
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self.done = self.failed = 0
        self.before: int | None = None  # points found finished by an earlier run
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._ticker = threading.Thread(target=self._tick, daemon=True)

    def __enter__(self) -> StudyProgress:
        self.show()
        self._ticker.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._ticker.join()
        self.show(final=True)

    def __call__(self, done: int, failed: int) -> None:
        with self._lock:
            if self.before is None:
                self.before, self.start = done, time.perf_counter()
            self.done, self.failed = done, failed

    def _tick(self) -> None:
        while not self._stop.wait(0.5 if self.tty else 10.0):
            self.show()

    def line(self) -> str:
        with self._lock:
            done, failed, before = self.done, self.failed, self.before or 0
            wall = time.perf_counter() - self.start
        flown = done - before
        eta = "?" if flown == 0 else _duration(wall / flown * (self.total - done))
        earlier = f" ({before} from an earlier run)" if before else ""
        return (f"  points {done}/{self.total}{earlier}, {failed} failed, "
                f"{_duration(wall)} elapsed, ETA {eta}")

    def show(self, final: bool = False) -> None:
        if self.quiet:
            return
        if self.tty:
            print(f"\r{self.line()}   ", end="\n" if final else "", file=self.stream,
                  flush=True)
        else:
            print(self.line(), file=self.stream, flush=True)


def _duration(seconds: float) -> str:
    seconds = max(0, round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


# ------------------------------------------------------------------ arguments


def add_runner_arguments(parser: argparse.ArgumentParser) -> None:
    """Where the points are flown."""
    parser.add_argument(
        "--scheduler", default="local", metavar="local|inprocess|tcp://HOST:8786",
        help="local: a Dask LocalCluster on this machine (default); inprocess: one point "
        "after the other in this process; tcp://HOST:PORT: a running Dask scheduler",
    )
    parser.add_argument("--workers", type=int, default=None,
                        help="local: worker processes (default: the cores)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="fly again the points a previous run recorded as failed")


def _strategies(text: str) -> list[str]:
    names = text.split(",")
    bad = [s for s in names if s not in STRATEGIES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"comma-separated, each of {', '.join(STRATEGIES)}")
    return names


def add_compare_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    add_runner_arguments(parser)


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    add_compare_arguments(parser)
    parser.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                        help="values of one scenario key (repeatable)")
    parser.add_argument("--zip", action="store_true",
                        help="pair the grids element by element instead of all combinations")
    parser.add_argument("--strategies", type=_strategies, default=["total", "minimal"],
                        help="comma-separated (default total,minimal)")


def add_study_arguments(parser: argparse.ArgumentParser) -> None:
    add_compare_arguments(parser)
    default = Ranges()
    parser.add_argument("--samples", type=int, default=100, help="samples (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="study seed (default 0)")
    parser.add_argument("--strategies", type=_strategies, default=["total", "minimal"],
                        help="each sample is flown with each (default total,minimal)")
    parser.add_argument("--obstacle-shift", type=float, default=default.obstacle_shift_m,
                        metavar="M", help="obstacle centres move up to M in x and in y "
                        f"(default {default.obstacle_shift_m:g})")
    parser.add_argument("--radius", default=",".join(f"{r:g}" for r in default.radius_m),
                        metavar="LO,HI", help="obstacle radius range [m] (default "
                        f"{default.radius_m[0]:g},{default.radius_m[1]:g})")
    parser.add_argument("--start-jitter", type=float, default=default.start_jitter_m,
                        metavar="M", help="start points move up to M in x and in y "
                        f"(default {default.start_jitter_m:g})")
    parser.add_argument("--clearance", type=float, default=default.clearance_m, metavar="M",
                        help="no obstacle edge within M of a start point or the target "
                        f"(default {default.clearance_m:g})")


def add_departures_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY.PATH=VALUE", help="an override for every run (repeatable)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    add_runner_arguments(parser)


def _run(points, args, results: Path | None) -> list[dict]:
    with StudyProgress(len(points), args.quiet) as progress:
        return run_points(points, results=results, scheduler=args.scheduler,
                          workers=args.workers, retry_failed=args.retry_failed,
                          progress=progress)


def _named_folder(kind: str, args: argparse.Namespace, *decisive) -> Path:
    """``runs/KIND-SCENARIO-DIGEST``: the same command, the same folder (resumable)."""
    digest = hashlib.sha256(json.dumps([args.overrides, *decisive]).encode()).hexdigest()[:8]
    return Path("runs") / f"{kind}-{Path(args.scenario).stem}-{digest}"


def _report(folder: Path, records: list[dict], title: str, args, grid_keys=()) -> None:
    rows = study_report.strategy_rows(records)
    print(study_report.format_rows(rows))
    for rec in records:
        if rec["error"] is not None:
            print(f"point {rec['index']} {rec['params']}: {rec['error']}", file=sys.stderr)
    (folder / "table.json").write_text(json.dumps(rows, indent=2) + "\n")
    if not args.no_plots:
        for path in study_report.write_plots(folder, records, title, grid_keys):
            print(f"plot: {path}")
    print(f"results: {folder / 'results.jsonl'}")


# ------------------------------------------------------------------ compare


def run_compare(args: argparse.Namespace) -> int:
    base = resolve(args)
    folder = args.out or default_folder(base, "compare")
    points = compare_points(args.scenario, args.overrides, folder, not args.no_plots)
    records = _run(points, args, folder / "results.jsonl")
    print(f"Table XI for {base.scenario.name} (our runs)")
    print(f"{'criterion':34}" + "".join(f"{s:>12}" for s in STRATEGIES))
    rows = table_xi_rows()
    failed = [r for r in records if r["error"] is not None]
    for rec in failed:
        print(f"{rec['params']['strategy']}: {rec['error']}", file=sys.stderr)
    if failed:
        return 1
    for name, get in rows:
        print(f"{name:34}" + "".join(f"{get(r['summary']):12.4g}" for r in records))
    if not args.no_plots:
        _overlay(folder / "overlay.png", base, [folder / s for s in STRATEGIES])
        print(f"overlay plot: {folder / 'overlay.png'}")
    return 0


def leader_xy(run_folder: Path) -> np.ndarray:
    """(T, 2) the leader's x, y of a run folder's ``trajectory.csv``."""
    with (run_folder / "trajectory.csv").open() as f:
        return np.array([(float(r["x_m"]), float(r["y_m"])) for r in csv.DictReader(f)
                         if r["vehicle"] == "1"])


def _overlay(path: Path, base, folders: list[Path]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    for strategy, folder in zip(STRATEGIES, folders, strict=True):
        xy = leader_xy(folder)
        ax.plot(xy[:, 0], xy[:, 1], label=f"leader, {strategy}")
    for o in base.scenario.obstacles:
        ax.add_patch(plt.Circle((o.x_m, o.y_m), o.radius_m, color="grey", alpha=0.6))
    ax.set(xlabel="X east [m]", ylabel="Y north [m]", aspect="equal",
           title=f"{base.scenario.name}: strategies compared")
    ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------ sweep


def parse_grids(items: list[str], paired: bool) -> dict[str, list[str]]:
    """``--grid KEY=V1,V2,...`` items; ConfigError for a malformed one."""
    grids: dict[str, list[str]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not raw:
            raise ConfigError("--grid", item, "a grid is written KEY=V1,V2,...")
        grids[key] = raw.split(",")
    if not grids:
        raise ConfigError("--grid", "(none)", "give at least one --grid KEY=V1,V2,...")
    if paired and len({len(v) for v in grids.values()}) != 1:
        raise ConfigError("--grid", ",".join(grids), "--zip needs grids of equal length")
    return grids


def run_sweep(args: argparse.Namespace) -> int:
    grids = parse_grids(args.grid, args.zip)
    strategies = args.strategies
    resolve(args)  # the scenario and overrides, checked before any worker starts
    points = grid_points(args.scenario, args.overrides, grids, args.zip, strategies)
    folder = args.out or _named_folder("sweep", args, grids, args.zip, strategies)
    print(f"qswarm sweep: {len(points)} points; results in {folder}", file=sys.stderr)
    records = _run(points, args, folder / "results.jsonl")
    keys = list(grids)
    print("".join(f"{k:>14}" for k in keys) + "".join(f"{s:>40}" for s in strategies))
    print(" " * 14 * len(keys) + "".join(f"{'whole / form-up / fixed, reached/coll.':>40}"
                                         for _ in strategies))
    rows = []
    for at in range(0, len(records), len(strategies)):
        got = records[at:at + len(strategies)]
        values = [str(got[0]["params"][k]) for k in keys]
        rows.append({"point": dict(zip(keys, values, strict=True)),
                     **{s: g["summary"] for s, g in zip(strategies, got, strict=True)}})
        print("".join(f"{v:>14}" for v in values) + "".join(f"{_sweep_cell(g):>40}"
                                                            for g in got))
    print(f"paper (Table X): {PAPER_TABLE_X}")
    (folder / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
    _report(folder, records, f"sweep of {Path(args.scenario).stem}", args, keys)
    return 0


def _sweep_cell(rec: dict) -> str:
    if rec["error"] is not None:
        return "failed"
    g = window_figures(rec["summary"])
    index = " / ".join("-" if g[k] is None else f"{g[k]:.3f}"
                       for k in ("whole", "after_form_up", "fixed"))
    return f"{index}, {g['reached']!s:.1}/{g['collisions']}"


# ------------------------------------------------------------------ study


def study_ranges(args: argparse.Namespace) -> Ranges:
    try:
        lo, hi = (float(v) for v in args.radius.split(","))
        return Ranges(obstacle_shift_m=args.obstacle_shift, radius_m=(lo, hi),
                      start_jitter_m=args.start_jitter, clearance_m=args.clearance)
    except ValueError as exc:
        raise ConfigError("qswarm study", "ranges", str(exc)) from None


def run_study(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise ConfigError("--samples", str(args.samples), "must be >= 1")
    ranges = study_ranges(args)
    resolve(args)
    try:
        points = study_points(args.scenario, args.overrides, args.samples, args.seed,
                              args.strategies, ranges)
    except ValueError as exc:
        raise ConfigError("qswarm study", "ranges", str(exc)) from None
    folder = args.out or _named_folder(f"study-seed{args.seed}", args, args.strategies,
                                       ranges.__dict__)
    print(f"qswarm study: {args.samples} samples x {len(args.strategies)} strategies of "
          f"{Path(args.scenario).stem}, seed {args.seed}; results in {folder}",
          file=sys.stderr)
    records = _run(points, args, folder / "results.jsonl")
    _report(folder, records, f"{Path(args.scenario).stem}, {args.samples} samples, seed "
            f"{args.seed}", args)
    return 0 if all(r["error"] is None for r in records) else 1


# ------------------------------------------------------------------ departures


def run_departures(args: argparse.Namespace) -> int:
    points = departure_points(args.overrides)
    rows = departure_rows(_run(points, args, None))
    print(departures_markdown(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0

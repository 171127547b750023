"""``qswarm compare`` (every strategy, the paper's Table XI), ``qswarm sweep`` (gain grids,
the paper's Table X) and the departure study (``python -m gcs.sim.studies departures``: each
designer's choice switched to the paper's setting alone, on the paper's seven runs), run in
parallel worker processes (spawn, never fork)."""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing
import os
import sys
from pathlib import Path

import numpy as np
import yaml

from gcs.cli.run import STRATEGIES, add_scenario_arguments, default_folder, resolve

PAPER_TABLE_X = (
    "k_att, k_rep: (1, 40) 1.0009 / 4.4143; (1, 10) 1.0009 / 1.0009; "
    "(1, 1) 0.9714 / 0.9714; (0.01, 0.4) 0.8616 / 0.8616 (total / minimal)"
)


def _fly_one(job: tuple[str, list[str], str | None, bool]) -> dict:
    """Worker: fly one scenario variant; return its summary (and keep the run folder)."""
    scenario, overrides, folder, plots = job
    from gcs.sim.engine import fly
    from gcs.sim.run_folder import flight_metrics, summary, write_run
    from gcs.sim.scenario import load_scenario

    res = load_scenario(scenario, overrides)
    flight = fly(res)
    if folder is None:
        return summary(res, flight, flight_metrics(res, flight), "inprocess") | {
            "scenario_arg": scenario, "overrides": overrides}
    out = write_run(Path(folder), res, flight, "inprocess", plots=plots)
    out["leader_xy"] = flight.states[:, 0, :2].tolist()
    return out


def _pool_map(jobs: list, workers: int | None) -> list[dict]:
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    if workers <= 1:
        return [_fly_one(j) for j in jobs]
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        return pool.map(_fly_one, jobs)


def _nan(value: float | None) -> float:
    return float("nan") if value is None else value


def add_compare_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--workers", type=int, default=None, help="processes (default: cores)")


def run_compare(args: argparse.Namespace) -> int:
    base = resolve(args)
    folder = args.out or default_folder(base, "compare")
    jobs = [
        (args.scenario, [*args.overrides, f"apf.strategy={s}"], str(folder / s), not args.no_plots)
        for s in STRATEGIES
    ]
    results = _pool_map(jobs, args.workers)
    print(f"Table XI for {base.scenario.name} (our runs)")
    print(f"{'criterion':34}" + "".join(f"{s:>12}" for s in STRATEGIES))
    rows = [
        ("path length, mean per vehicle [m]", lambda r: np.mean(r["path_length_m"])),
        ("formation RMS error, mean [m]", lambda r: np.mean(r["rms_guidance_error_m"])),
        ("index mean, eq. 33 [m]", lambda r: r["performance_index_mean"]),
        ("index |mean| [m]", lambda r: r["performance_index_abs_mean"]),
        ("index after form-up [m]", lambda r: _nan(window_figures(r)["after_form_up"])),
        ("index, fixed window [m]", lambda r: _nan(window_figures(r)["fixed"])),
        ("index in cruise, max |I| [m]", lambda r: _nan(window_figures(r)["cruise_max_abs"])),
        ("time to target [s]", lambda r: r["time_to_target_s"] or float("nan")),
        ("collisions", lambda r: r["collisions"]),
    ]
    for name, get in rows:
        print(f"{name:34}" + "".join(f"{get(r):12.4g}" for r in results))
    if not args.no_plots:
        _overlay(folder / "overlay.png", base, results)
        print(f"overlay plot: {folder / 'overlay.png'}")
    return 0


def _overlay(path: Path, base, results: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    for strategy, r in zip(STRATEGIES, results, strict=True):
        xy = np.array(r["leader_xy"])
        ax.plot(xy[:, 0], xy[:, 1], label=f"leader, {strategy}")
    for o in base.scenario.obstacles:
        ax.add_patch(plt.Circle((o.x_m, o.y_m), o.radius_m, color="grey", alpha=0.6))
    ax.set(
        xlabel="X east [m]",
        ylabel="Y north [m]",
        aspect="equal",
        title=f"{base.scenario.name}: strategies compared",
    )
    ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    add_compare_arguments(parser)
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="values of one scenario key (repeatable)",
    )
    parser.add_argument(
        "--zip",
        action="store_true",
        help="pair the grids element by element instead of all combinations",
    )
    parser.add_argument("--strategies", default="total,minimal", help="comma-separated")


def run_sweep(args: argparse.Namespace) -> int:
    from sitl.errors import ConfigError

    keys, values = [], []
    for item in args.grid:
        key, sep, raw = item.partition("=")
        if not sep or not raw:
            raise ConfigError("--grid", item, "a grid is written KEY=V1,V2,...")
        keys.append(key)
        values.append(raw.split(","))
    if not keys:
        raise ConfigError("--grid", "(none)", "give at least one --grid KEY=V1,V2,...")
    if args.zip and len({len(v) for v in values}) != 1:
        raise ConfigError("--grid", ",".join(keys), "--zip needs grids of equal length")
    points = list(zip(*values, strict=True)) if args.zip else list(itertools.product(*values))
    strategies = args.strategies.split(",")
    resolve(args)  # validate the scenario and overrides before starting workers
    jobs = [
        (
            args.scenario,
            [
                *args.overrides,
                *(f"{k}={v}" for k, v in zip(keys, p, strict=True)),
                f"apf.strategy={s}",
            ],
            None,
            False,
        )
        for p in points
        for s in strategies
    ]
    results = iter(_pool_map(jobs, args.workers))
    rows = []
    print("".join(f"{k:>14}" for k in keys) + "".join(f"{s:>40}" for s in strategies))
    print(" " * 14 * len(keys) + "".join(f"{'whole / form-up / fixed, reached/coll.':>40}"
                                         for _ in strategies))
    for p in points:
        got = [next(results) for _ in strategies]
        rows.append(
            {
                "point": dict(zip(keys, p, strict=True)),
                **{s: g for s, g in zip(strategies, got, strict=True)},
            }
        )
        cells = []
        for g in map(window_figures, got):
            index = " / ".join(_number(g[k], 3) for k in ("whole", "after_form_up", "fixed"))
            cells.append(f"{index}, {g['reached']!s:.1}/{g['collisions']}")
        print("".join(f"{v:>14}" for v in p) + "".join(f"{c:>40}" for c in cells))
    print(f"paper (Table X): {PAPER_TABLE_X}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


def window_figures(result: dict) -> dict:
    """The figures of one run a study prints: arrival, collisions, eq. 33 per window."""
    w = result["index_windows"]

    def get(window: str, key: str):
        return (w.get(window) or {}).get(key)

    return {
        "reached": result["reached_target"],
        "time_to_target_s": result["time_to_target_s"],
        "collisions": result["collisions"],
        "min_clearance_m": result["min_obstacle_clearance_m"],
        "min_separation_m": result["min_separation_m"],
        "whole": get("whole", "mean"),
        "after_form_up": get("after_form_up", "mean"),
        "fixed": get("fixed", "mean"),
        "cruise_max_abs": get("cruise", "max_abs"),
        "reformed": w["reformed_within_settle"],
    }


def profile_settings(name: str) -> list[str]:
    """The ``key.path=value`` overrides of ``configs/profiles/NAME.yaml``, in file order."""
    from sitl import config

    data = config.read_yaml(config.resolve_config_path(name, "profiles"))
    out = []
    for section, values in data.items():
        for key, value in values.items():
            out.append(f"{section}.{key}={yaml.safe_dump(value).splitlines()[0]}")
    return out


def departure_rows(workers: int | None = None, extra: list[str] | None = None) -> list[dict]:
    """The designer's choices one at a time: for the default, each setting of the ``paper``
    profile alone, and the whole profile, the seven paper runs' :func:`window_figures`."""
    from gcs.sim.scenario import PAPER_RUNS

    variants = [("designer (default)", []), *((o, [o]) for o in profile_settings("paper")),
                ("profile=paper", ["profile=paper"])]
    jobs = [(case, [*(extra or []), f"apf.strategy={strategy}", *overrides], None, False)
            for _, overrides in variants for case, strategy in PAPER_RUNS]
    results = iter(_pool_map(jobs, workers))
    return [{"variant": name,
             "runs": [window_figures(next(results)) for _ in PAPER_RUNS]}
            for name, _ in variants]


def _number(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _cell(r: dict) -> str:
    arrival = f"{r['time_to_target_s']:.0f}" if r["reached"] else "no"
    return (f"{r['collisions']} / {arrival} / {_number(r['min_clearance_m'], 1)} / "
            f"{_number(r['whole'], 2)} / {_number(r['after_form_up'], 3)}")


def departures_markdown(rows: list[dict]) -> str:
    """One line per variant: per run ``collisions / arrival [s] / min clearance [m] / index
    whole / index after form-up`` (``no``: not arrived; ``-``: never formed up)."""
    from gcs.sim.scenario import PAPER_RUNS

    head = "| variant | " + " | ".join(f"{c.split('_')[0]} {s}" for c, s in PAPER_RUNS) + " |"
    lines = [head, "|---" * (len(PAPER_RUNS) + 1) + "|"]
    for row in rows:
        lines.append(f"| `{row['variant']}` | " + " | ".join(_cell(r) for r in row["runs"])
                     + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs.sim.studies")
    parser.add_argument("study", choices=("departures",))
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    rows = departure_rows(args.workers, args.overrides)
    print(departures_markdown(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The studies' points and tables: ``qswarm compare`` (every strategy on one scenario, the
paper's Table XI), ``qswarm sweep`` (a grid of scenario values, the paper's Table X),
``qswarm study`` (Monte-Carlo samples, :mod:`gcs.sim.montecarlo`) and ``qswarm departures``
(each designer's choice switched to the paper's setting alone, on the paper's seven runs).
Every study is a list of :class:`gcs.sim.runner.Point` flown by :func:`gcs.sim.runner.run_points`.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np
import yaml

from common.config import parse_yaml
from gcs.sim.montecarlo import Ranges, draw, overrides, sample_seed
from gcs.sim.runner import Point
from gcs.sim.scenario import PAPER_RUNS, load_scenario

STRATEGIES = ("total", "minimal", "combined")

PAPER_TABLE_X = (
    "k_att, k_rep: (1, 40) 1.0009 / 4.4143; (1, 10) 1.0009 / 1.0009; "
    "(1, 1) 0.9714 / 0.9714; (0.01, 0.4) 0.8616 / 0.8616 (total / minimal)"
)


def compare_points(scenario: str, extra: Sequence[str], folder, plots: bool) -> list[Point]:
    """One point per strategy, each writing its run folder ``folder/STRATEGY``."""
    return [Point(i, scenario, (*extra, f"apf.strategy={s}"), {"strategy": s},
                  folder=str(folder / s), plots=plots)
            for i, s in enumerate(STRATEGIES)]


def table_xi_rows() -> list[tuple[str, Callable[[dict], float]]]:
    """The criteria of ``qswarm compare``'s Table XI: (name, value of a run's summary; NaN
    where the run has none)."""
    def nan(value: float | None) -> float:
        return float("nan") if value is None else value

    return [
        ("path length, mean per vehicle [m]", lambda r: float(np.mean(r["path_length_m"]))),
        ("formation RMS error, mean [m]", lambda r: float(np.mean(r["rms_guidance_error_m"]))),
        ("index mean, eq. 33 [m]", lambda r: r["performance_index_mean"]),
        ("index |mean| [m]", lambda r: r["performance_index_abs_mean"]),
        ("index after form-up [m]", lambda r: nan(window_figures(r)["after_form_up"])),
        ("index, fixed window [m]", lambda r: nan(window_figures(r)["fixed"])),
        ("index in cruise, max |I| [m]", lambda r: nan(window_figures(r)["cruise_max_abs"])),
        ("time to target [s]", lambda r: nan(r["time_to_target_s"])),
        ("collisions", lambda r: r["collisions"]),
    ]


def grid_points(scenario: str, extra: Sequence[str], grids: dict[str, list[str]],
                paired: bool, strategies: Sequence[str]) -> list[Point]:
    """Every combination of the ``grids`` values (``paired``: element by element) with every
    strategy; a point's ``params`` hold its values (as YAML reads them) and its strategy."""
    keys = list(grids)
    combos = (zip(*grids.values(), strict=True) if paired
              else itertools.product(*grids.values()))
    points = []
    for combo in combos:
        for strategy in strategies:
            params = {k: _grid_value(v) for k, v in zip(keys, combo, strict=True)}
            sets = [f"{k}={v}" for k, v in zip(keys, combo, strict=True)]
            points.append(Point(len(points), scenario,
                                (*extra, *sets, f"apf.strategy={strategy}"),
                                params | {"strategy": strategy}))
    return points


def _grid_value(text: str) -> object:
    """A grid value as a point's ``params`` record it: as YAML reads it, else (malformed, or an
    integer too long to use) its text; such a point then fails alone, with ``--set``'s one
    line naming the key."""
    try:
        value = parse_yaml(text)
    except yaml.YAMLError:
        return text
    plain = (str, int, float, bool, list, dict, type(None))
    return value if isinstance(value, plain) else text


def study_points(scenario: str, extra: Sequence[str], samples: int, seed: int,
                 strategies: Sequence[str], ranges: Ranges | None = None) -> list[Point]:
    """``samples`` Monte-Carlo samples of ``scenario`` (with ``extra`` overrides), each flown
    with every strategy (the same sample for each: paired). Point ``i * len(strategies) + j``
    is sample ``i`` with strategy ``j``; its seed is :func:`sample_seed` ``(seed, i)``."""
    res = load_scenario(scenario, list(extra))
    ranges = ranges or Ranges()
    points = []
    for i in range(samples):
        sample_s = sample_seed(seed, i)
        sample = draw(res, sample_s, ranges)
        for strategy in strategies:
            points.append(Point(len(points), scenario,
                                (*extra, *overrides(sample), f"apf.strategy={strategy}"),
                                {"sample": i, "strategy": strategy, **sample}, seed=sample_s))
    return points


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
    from common import config

    data = config.read_yaml(config.resolve_config_path(name, "profiles"))
    out = []
    for section, values in data.items():
        for key, value in values.items():
            out.append(f"{section}.{key}={yaml.safe_dump(value).splitlines()[0]}")
    return out


def departure_variants() -> list[tuple[str, list[str]]]:
    """The designer's default, each setting of the ``paper`` profile alone, the profile."""
    return [("designer (default)", []), *((o, [o]) for o in profile_settings("paper")),
            ("profile=paper", ["profile=paper"])]


def departure_points(extra: Sequence[str] = ()) -> list[Point]:
    """Every variant of :func:`departure_variants` on each of the paper's seven runs."""
    points = []
    for name, sets in departure_variants():
        for case, strategy in PAPER_RUNS:
            points.append(Point(len(points), case,
                                (*extra, f"apf.strategy={strategy}", *sets),
                                {"variant": name, "strategy": strategy}))
    return points


def departure_rows(records: Sequence[dict]) -> list[dict]:
    """The records of :func:`departure_points` as one row per variant with the seven runs'
    :func:`window_figures` (a failed run: its error)."""
    runs = iter(records)
    return [{"variant": name,
             "runs": [_figures_or_error(next(runs)) for _ in PAPER_RUNS]}
            for name, _ in departure_variants()]


def _figures_or_error(rec: dict) -> dict:
    return window_figures(rec["summary"]) if rec["error"] is None else {"error": rec["error"]}


def _number(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _cell(r: dict) -> str:
    if "error" in r:
        return "failed"
    arrival = f"{r['time_to_target_s']:.0f}" if r["reached"] else "no"
    return (f"{r['collisions']} / {arrival} / {_number(r['min_clearance_m'], 1)} / "
            f"{_number(r['whole'], 2)} / {_number(r['after_form_up'], 3)}")


def departures_markdown(rows: list[dict]) -> str:
    """One line per variant: per run ``collisions / arrival [s] / min clearance [m] / index
    whole / index after form-up`` (``no``: not arrived; ``-``: never formed up)."""
    head = "| variant | " + " | ".join(f"{c.split('_')[0]} {s}" for c, s in PAPER_RUNS) + " |"
    lines = [head, "|---" * (len(PAPER_RUNS) + 1) + "|"]
    for row in rows:
        lines.append(f"| `{row['variant']}` | " + " | ".join(_cell(r) for r in row["runs"])
                     + " |")
    return "\n".join(lines)

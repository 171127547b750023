"""The generated blocks of the docs (:data:`GENERATORS`): each re-flies what its table shows
with the in-process engine (deterministic: the same text on any machine) through the
studies' own points and tables (:mod:`gcs.sim.studies`, :mod:`gcs.sim.study_report`), one
point after the other in this process (no Dask, no process, no socket).

A :class:`Runs` flies each distinct point once, so the blocks that show the same run (the
seven paper runs, the departures' default row, the fidelity list) share its flight.
Timing figures are never generated here: they depend on the machine (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Callable, Sequence

import numpy as np

from gcs.sim.runner import Point, record, run_points
from gcs.sim.scenario import PAPER_RUNS, load_scenario
from gcs.sim.studies import (
    STRATEGIES,
    departure_points,
    departure_rows,
    departures_markdown,
    grid_points,
    study_points,
    table_xi_rows,
    window_figures,
)
from gcs.sim.study_report import PERCENTILES, strategy_rows

#: The paper's formation index per run (its Table XI; case IV: none given).
PAPER_INDEX = {
    ("case1_big_obstacle", "total"): "0.2310", ("case1_big_obstacle", "minimal"): "0.2122",
    ("case2_small_obstacle", "total"): "0.2164", ("case2_small_obstacle", "minimal"): "0.2033",
    ("case3_various_obstacles", "total"): "0.23", ("case3_various_obstacles", "minimal"): "0.23",
    ("case4_combined", "combined"): "-",
}
#: Table X: ``qswarm sweep case1_big_obstacle --grid apf.k_att=... --grid apf.k_rep=... --zip``
TABLE_X_GRIDS = {"apf.k_att": ["1", "1", "1", "0.01"], "apf.k_rep": ["40", "10", "1", "0.4"]}
#: the paper's Table X per (k_att, k_rep): total / minimal
PAPER_TABLE_X = {("1", "40"): "1.0009 / 4.4143", ("1", "10"): "1.0009 / 1.0009",
                 ("1", "1"): "0.9714 / 0.9714", ("0.01", "0.4"): "0.8616 / 0.8616"}
#: the paper's method has no setpoint envelope: Table X as the paper ran it
NO_ENVELOPE = "envelope.enabled=false"
#: the Monte-Carlo summary: scenarios, samples, seed (``qswarm study S --samples N --seed 1
#: --strategies total,minimal,combined``)
MONTE_CARLO = (("case1_big_obstacle", "case I (one obstacle)"),
               ("case3_various_obstacles", "case III (various obstacles)"),
               ("case4_combined", "case IV (four obstacles)"))
MONTE_CARLO_SAMPLES, MONTE_CARLO_SEED = 10, 1
#: the paper profile flown long enough to arrive
PAPER_PROFILE_LONG = ("profile=paper", "mission.max_time_s=4000")


class Runs:
    """Points flown by the in-process engine, each distinct (scenario, overrides) once.

    A record's summary is the run folder's (``summary.json``: :func:`gcs.sim.run_folder.
    summary` with the envelope's clamps) plus ``docs``: :func:`figures` of the flight."""

    def __init__(self) -> None:
        self._summaries: dict[tuple, dict] = {}

    def __len__(self) -> int:
        return len(self._summaries)

    def records(self, points: Sequence[Point]) -> list[dict]:
        return run_points(points, scheduler="inprocess", fly=self._fly)

    def run(self, scenario: str, *overrides: str) -> dict:
        """One run's summary."""
        return self.records([Point(0, scenario, overrides)])[0]["summary"]

    def paper_runs(self, *overrides: str) -> list[dict]:
        """The summaries of the seven paper runs (:data:`PAPER_RUNS`)."""
        return [self.run(case, f"apf.strategy={s}", *overrides) for case, s in PAPER_RUNS]

    def _fly(self, point: Point) -> dict:
        key = (point.scenario, point.overrides)
        if key not in self._summaries:
            from gcs.sim.engine import fly
            from gcs.sim.run_folder import flight_metrics, safety, summary
            from gcs.sim.scenario import load_scenario

            res = load_scenario(point.scenario, list(point.overrides))
            flight = fly(res)
            s = summary(res, flight, flight_metrics(res, flight), "inprocess") | safety(flight)
            self._summaries[key] = s | {"docs": figures(res, flight, s)}
        return record(point, self._summaries[key], None)


def figures(res, flight, s: dict) -> dict:
    """What the docs quote of a flight beyond summary.json: each follower's largest distance
    from its guidance point after form-up, the followers' median and largest distance in
    cruise, the largest |I(t)| (eq. 33) from form-up to the approach (obstacle passes
    included) and from the approach on (the leader braking to the target), and each vehicle's
    smallest horizontal distance to each obstacle's surface."""
    from gcs.sim.metrics import formation_index
    from gcs.sim.run_folder import window_inputs
    from gcs.sim.windows import window_masks

    inputs = window_inputs(res, flight)
    positions, guidance = inputs[1], inputs[2]
    error = np.linalg.norm(positions[:, 1:] - guidance[:, 1:], axis=2)
    index = np.abs(formation_index(positions, guidance))
    _, after, cruise, approach, _ = window_masks(*inputs)
    dodging = after & (np.arange(len(after)) < approach)
    braking = after & (np.arange(len(after)) >= approach)
    return {
        "max_error_after_form_up_m": error[after].max(axis=0).tolist() if after.any() else None,
        "cruise_error_median_m": float(np.median(error[cruise])) if cruise.any() else None,
        "cruise_error_max_m": float(error[cruise].max()) if cruise.any() else None,
        "dodging_max_abs_m": float(index[dodging].max()) if dodging.any() else None,
        "approach_max_abs_m": float(index[braking].max()) if braking.any() else None,
        "clearance_m": [(np.hypot(*(positions[:, :, :2] - (o.x_m, o.y_m)).transpose(2, 0, 1))
                         - o.radius_m).min(axis=0).tolist() for o in res.scenario.obstacles],
    }


def largest_error(s: dict) -> float | None:
    """The largest distance of any follower from its guidance point after form-up [m]."""
    worst = s["docs"]["max_error_after_form_up_m"]
    return max(worst) if worst else None


def _num(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _run_name(case: str, strategy: str) -> str:
    return f"{_ROMAN[case]} {strategy}"


_ROMAN = {"case1_big_obstacle": "I", "case2_small_obstacle": "II",
          "case3_various_obstacles": "III", "case4_combined": "IV"}


def _reformed(s: dict) -> str:
    """The re-form times after every obstacle pass followed by ``index.settle_s`` clear."""
    got = [p["reformed_after_s"] for p in s["obstacle_passes"] if p["clear_s"] >= 20.0]
    return ", ".join("no" if t is None else f"{t:.1f}" for t in got) or "-"


# ------------------------------------------------------------------ the blocks


def paper_runs(runs: Runs) -> str:
    """The seven paper runs: arrival, eq. 33 per window, clearances, paths, collisions."""
    lines = ["| case / strategy | reached (t s) | whole / abs | after form-up | fixed 180 s | "
             "cruise max | re-formed [s] | paper | min clearance [m] | min separation [m] | "
             "mean path [m] | collisions |", "|---" * 12 + "|"]
    for (case, strategy), s in zip(PAPER_RUNS, runs.paper_runs(), strict=True):
        g, w = window_figures(s), s["index_windows"]
        form_up = w["after_form_up"]
        lines.append(
            f"| {_run_name(case, strategy)} | {g['reached']} ({_num(g['time_to_target_s'], 1)}) "
            f"| {g['whole']:.3f} / {w['whole']['abs_mean']:.3f} "
            f"| {_num(g['after_form_up'], 3)} (from {_num(form_up['start_s'], 1)} s) "
            f"| {_num(g['fixed'], 3)} | {_num(g['cruise_max_abs'], 2)} | {_reformed(s)} "
            f"| {PAPER_INDEX[case, strategy]} | {g['min_clearance_m']:.2f} "
            f"| {g['min_separation_m']:.2f} | {np.mean(s['path_length_m']):.1f} "
            f"| {g['collisions']} |")
    return "\n".join(lines)


def _table_x_cell(s: dict) -> str:
    g = window_figures(s)
    arrival = (f"{g['time_to_target_s']:.0f} s" if g["reached"]
               else f"not in {s['sim_time_s']:.0f} s")
    return (f"{_num(g['whole'], 3)} / {_num(g['after_form_up'], 3)} / {_num(g['fixed'], 3)}; "
            f"{arrival}, {g['collisions']}")


def table_x_runs(runs: Runs, *extra: str) -> list[tuple[tuple[str, str], dict, dict]]:
    """Per (k_att, k_rep): the total and the minimal summary."""
    records = runs.records(grid_points("case1_big_obstacle", extra, TABLE_X_GRIDS, True,
                                       ["total", "minimal"]))
    keys = list(zip(*TABLE_X_GRIDS.values(), strict=True))
    return [(k, records[2 * i]["summary"], records[2 * i + 1]["summary"])
            for i, k in enumerate(keys)]


def table_x(runs: Runs) -> str:
    """Table X both ways: as the paper ran it (no envelope) and with the default envelope."""
    bare, kept = table_x_runs(runs, NO_ENVELOPE), table_x_runs(runs)
    lines = ["| k_att, k_rep | total, no envelope | minimal, no envelope | total, envelope "
             "| minimal, envelope | clamped (total / minimal) | paper (total / minimal) |",
             "|---" * 7 + "|"]
    for (k, total0, minimal0), (_, total, minimal) in zip(bare, kept, strict=True):
        clamped = " / ".join(str(sum(s["envelope_clamps"].values())) for s in (total, minimal))
        lines.append(f"| ({', '.join(k)}) | {_table_x_cell(total0)} | {_table_x_cell(minimal0)} "
                     f"| {_table_x_cell(total)} | {_table_x_cell(minimal)} | {clamped} "
                     f"| {PAPER_TABLE_X[k]} |")
    return "\n".join(lines)


def table_x_drift(runs: Runs) -> str:
    """Table X's largest follower distance from its guidance point after form-up."""
    bare, kept = table_x_runs(runs, NO_ENVELOPE), table_x_runs(runs)
    lines = ["| k_att, k_rep | total, no envelope | minimal, no envelope | total, envelope "
             "| minimal, envelope |", "|---" * 5 + "|"]
    for (k, *no), (_, *yes) in zip(bare, kept, strict=True):
        cells = [_num(largest_error(s), 1) for s in (*no, *yes)]
        lines.append(f"| ({', '.join(k)}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_xi(runs: Runs) -> str:
    """``qswarm compare`` on cases I and II: the criteria of its Table XI per strategy."""
    cases = ("case1_big_obstacle", "case2_small_obstacle")
    runs_of = [(c, s, runs.run(c, f"apf.strategy={s}")) for c in cases for s in STRATEGIES]
    lines = ["| criterion | " + " | ".join(_run_name(c, s) for c, s, _ in runs_of) + " |",
             "|---" * (len(runs_of) + 1) + "|"]
    for name, get in table_xi_rows():
        lines.append(f"| {name} | " + " | ".join(f"{get(s):.4g}" for *_, s in runs_of) + " |")
    return "\n".join(lines)


def departures(runs: Runs) -> str:
    """``qswarm departures``: each designer's choice switched to the paper's alone."""
    return departures_markdown(departure_rows(runs.records(departure_points())))


def departure_effects(runs: Runs) -> str:
    """Each designer's choice switched to the paper's alone against the default, over the
    seven paper runs of :func:`departures`: collisions (which runs), the change of arrival
    and of minimum clearance (least to most), the index after form-up (lowest to highest)."""
    rows = departure_rows(runs.records(departure_points()))
    default = rows[0]["runs"]
    names = [f"{c.split('_')[0]} {s}" for c, s in PAPER_RUNS]
    lines = ["| switched to the paper's | collisions | arrival vs default [s] "
             "| min clearance vs default [m] | index after form-up [m] |", "|---" * 5 + "|"]
    for row in rows[1:]:
        pairs = [(n, d, r) for n, d, r in zip(names, default, row["runs"], strict=True)
                 if "error" not in r and "error" not in d]
        hit = [f"{r['collisions']} ({n})" for n, _, r in pairs if r["collisions"]]
        late = [r["time_to_target_s"] - d["time_to_target_s"] for _, d, r in pairs
                if r["reached"] and d["reached"]]
        missed = sum(1 for _, _, r in pairs if not r["reached"])
        arrival = _spread(late, 0, signed=True) + (f"; {missed} not arrived" if missed else "")
        clearance = _spread([r["min_clearance_m"] - d["min_clearance_m"] for _, d, r in pairs],
                            1, signed=True)
        formed = [r["after_form_up"] for _, _, r in pairs if r["after_form_up"] is not None]
        index = _spread(formed, 3) + (f"; {len(pairs) - len(formed)} never formed up"
                                      if len(formed) < len(pairs) else "")
        lines.append(f"| `{row['variant']}` | {', '.join(hit) or '0'} | {arrival} "
                     f"| {clearance} | {index} |")
    return "\n".join(lines)


#: the keeping values of docs/outer-loop.md's table against the alternatives its reasons
#: name, each alone on case I (total avoidance)
KEEPING_VALUES = ((), ("keeping.leader_braking_mps2=0.25",), ("keeping.leader_braking_mps2=0.0",),
                  ("keeping.leader_anticipation_s=0.0",), ("keeping.leader_anticipation_s=1.0",),
                  ("keeping.follower_gain_per_s=0.0",))


def keeping_values(runs: Runs) -> str:
    """Case I (total) with each keeping value of :data:`KEEPING_VALUES` changed alone: the
    arrival, the mean path, the largest |I(t)| in cruise, dodging and braking to the target,
    and the largest follower distance from its guidance point after form-up."""
    lines = ["| changed | arrival [s] | mean path [m] | cruise max abs I [m] "
             "| dodging max abs I [m] | braking max abs I [m] | largest follower error [m] |",
             "|---" * 7 + "|"]
    for overrides in KEEPING_VALUES:
        s = runs.run("case1_big_obstacle", "apf.strategy=total", *overrides)
        g, d = window_figures(s), s["docs"]
        arrival = _num(g["time_to_target_s"], 0) if g["reached"] else "not arrived"
        lines.append(f"| {', '.join(f'`{o}`' for o in overrides) or 'none (default)'} "
                     f"| {arrival} | {np.mean(s['path_length_m']):.1f} "
                     f"| {_num(g['cruise_max_abs'], 2)} | {_num(d['dodging_max_abs_m'], 2)} "
                     f"| {_num(d['approach_max_abs_m'], 2)} | {_num(largest_error(s), 2)} |")
    return "\n".join(lines)


def _spread(values: Sequence[float], digits: int, signed: bool = False) -> str:
    """``least .. most`` of ``values`` (one value alone; ``-`` for none)."""
    if not values:
        return "-"
    fmt = f"{{:{'+' if signed else ''}.{digits}f}}"
    low, high = (fmt.format(round(v, digits) + 0.0) for v in (min(values), max(values)))
    return low if low == high else f"{low} .. {high}"


def paper_profile(runs: Runs) -> str:
    """The paper profile flown until it arrives, and with our reference velocity kept."""
    variants = (PAPER_PROFILE_LONG,
                ("profile=paper", "keeping.follower_guide_velocity=true"))
    rows = [{"variant": " ".join(v), "runs": [window_figures(s) for s in runs.paper_runs(*v)]}
            for v in variants]
    return departures_markdown(rows)


def monte_carlo(runs: Runs) -> str:
    """``qswarm study`` on three cases at a small sample count: success and the index."""
    lines = ["| scenario | strategy | success | reached | collided | index p"
             + " / p".join(map(str, PERCENTILES)) + " |", "|---" * 6 + "|"]
    for scenario, title in MONTE_CARLO:
        points = study_points(scenario, (), MONTE_CARLO_SAMPLES, MONTE_CARLO_SEED, STRATEGIES)
        for i, row in enumerate(strategy_rows(runs.records(points))):
            pcts = " / ".join(_num(row[f"index_p{p}"], 3) for p in PERCENTILES)
            lines.append(f"| {title if i == 0 else ''} | {row['strategy']} "
                         f"| {row['success_pct']:.0f} % | {row['reached_pct']:.0f} % "
                         f"| {row['collision_pct']:.0f} % | {pcts} |")
    return "\n".join(lines)


def first_run(runs: Runs) -> str:
    """What ``qswarm run`` prints after its progress line: the summary of case I (total) as
    the in-process engine flies it, which the lockstep SITL run equals to the bit; the wall
    time and its real-time factor, which depend on the machine, shown as ``...``."""
    from gcs.cli.run import describe, print_summary
    from gcs.sim.scenario import load_scenario

    res = load_scenario("case1_big_obstacle")
    s = runs.run("case1_big_obstacle", "apf.strategy=total") | {"engine": "sitl"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        print_summary(s)
    summary = re.sub(r"/ [\d.]+ s \([\d]+x real time\)", "/ ... s (...x real time)",
                     out.getvalue())
    folder = "runs/YYYYmmdd-HHMMSS-case1_big_obstacle-total"
    return "\n".join(["```", describe(res, "sitl", "lockstep", folder), "...",
                      summary.rstrip("\n"), f"run folder: {folder}", "```"])


def fidelity(runs: Runs) -> str:
    """The paper's claims, each reproduced / not / only by a designer's choice, with the
    numbers of the runs that decide it (:mod:`gcs.docs.fidelity`)."""
    from gcs.docs.fidelity import claims

    return claims(runs)


def link_plans(_runs: Runs) -> str:
    """The table of docs/ground-station.md: the traffic per vehicle each way the station plans
    (:mod:`gcs.mavlink.budget`) for case I on the outer-loop rates (loopback) and on
    :data:`~gcs.mavlink.budget.RADIO_57600`, realtime and lockstep, unsigned and signed."""
    from gcs.mavlink.budget import RADIO_57600, scenario_plan

    budget = load_scenario("case1_big_obstacle", list(RADIO_57600)).scenario.link.budget_bytes_s
    lines = ["| plan | clock | signed | telemetry, setpoints | up B/s | down B/s "
             f"| within {budget:g} B/s |", "|---|---|---|---|---|---|---|"]
    for title, overrides in (("outer rate (default)", ()), ("radio", RADIO_57600)):
        sc = load_scenario("case1_big_obstacle", list(overrides)).scenario
        rates = (f"{sc.link.rate_of('telemetry_hz', sc.outer_hz):g} Hz, "
                 f"{sc.link.rate_of('setpoint_hz', sc.outer_hz):g} Hz")
        for lockstep in (False, True):
            for signed in (False, True):
                p = scenario_plan(sc, lockstep, signed)
                fits = "yes" if max(p.up_bytes_s, p.down_bytes_s) <= budget else "no"
                lines.append(f"| {title} | {'lockstep' if lockstep else 'realtime'} "
                             f"| {'yes' if signed else 'no'} | {rates} | {p.up_bytes_s:.0f} "
                             f"| {p.down_bytes_s:.0f} | {fits} |")
    return "\n".join(lines)


#: PX4's world magnetic model tables (``geo_magnetic_tables.hpp``, WMM on a 10 degree grid)
#: at two places: strength [gauss], inclination, declination [deg] (None: not quoted)
PX4_FIELD = (("the default origin (47.398 N 8.546 E)", (47.397742, 8.545594), (0.482, 63.2, 3.3)),
             ("the South Atlantic anomaly (30 S 60 W)", (-30.0, -60.0), (0.22, None, None)))


def face_figures(_runs: Runs) -> str:
    """docs/firmware-faces.md: what the Qdrone's rotor values imply (thrust/weight, hover,
    the thrust and torque coefficients), and the faces' dipole field against PX4's tables."""
    from sitl.faces.px4 import declination_deg, magnetic_field_ned
    from sitl.model.params import load_vehicle

    cfg = load_vehicle("qdrone")
    r, weight = cfg.rotors, cfg.airframe.mass_kg * cfg.airframe.gravity_mps2
    rpm = r.speed_max_rad_s * 60.0 / (2.0 * np.pi)
    lines = ["| figure | value |", "|---|---|",
             f"| thrust / weight | {4.0 * r.thrust_max_n / weight:.2f} |",
             "| hover: share of full thrust, rotor command "
             f"| {weight / (4.0 * r.thrust_max_n):.0%}, {r.hover_command(cfg.airframe):.2f} |",
             f"| thrust coefficient `k` | {r.thrust_max_n / r.speed_max_rad_s ** 2:.2g} N s^2 |",
             f"| rotor speed at full command | {rpm:,.0f} rpm |",
             f"| yaw torque per newton of thrust | {r.torque_max_nm / r.thrust_max_n:.3f} m |",
             "", "| place | PX4's tables: gauss / inclination / declination | the dipole |",
             "|---|---|---|"]
    for place, (lat, lon), table in PX4_FIELD:
        n, e, d = magnetic_field_ned(lat, lon)
        dipole = (float(np.sqrt(n * n + e * e + d * d)),
                  float(np.degrees(np.arctan2(d, np.hypot(n, e)))), declination_deg(lat, lon))
        shown = [f"{v:.3f}" if i == 0 else f"{v:+.1f} deg" for i, v in enumerate(dipole)]
        quoted = " / ".join("-" if v is None else (f"{v:.3f}" if i == 0 else f"{v:+.1f} deg")
                            for i, v in enumerate(table))
        lines.append(f"| {place} | {quoted} | {' / '.join(shown)} |")
    return "\n".join(lines)


#: block name -> generator
GENERATORS: dict[str, Callable[[Runs], str]] = {
    "first-run": first_run,
    "paper-runs": paper_runs,
    "fidelity": fidelity,
    "table-x": table_x,
    "table-x-drift": table_x_drift,
    "table-xi": table_xi,
    "departures": departures,
    "departure-effects": departure_effects,
    "keeping-values": keeping_values,
    "paper-profile": paper_profile,
    "monte-carlo": monte_carlo,
    "link-plans": link_plans,
    "face-figures": face_figures,
}

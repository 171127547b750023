"""The fidelity list of docs/paper.md: each claim of the paper with its verdict (reproduced,
not reproduced, or reproduced only by a designer's choice, named) and the numbers of the runs
that decide it, every number computed here from the in-process engine's flights."""

from __future__ import annotations

from gcs.docs.tables import NO_ENVELOPE, Runs, largest_error, table_x_runs
from gcs.sim.runner import TIMING_KEYS
from gcs.sim.scenario import PAPER_RUNS
from gcs.sim.studies import window_figures

_E2E = "tests/e2e/test_paper_cases.py"
_TURNS_OFF = "apf.leader_turns_at_rho0=false"


def _span(values, digits: int = 2) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:.{digits}f}" if f"{lo:.{digits}f}" == f"{hi:.{digits}f}" \
        else f"{lo:.{digits}f}-{hi:.{digits}f}"


def _order(a: float, b: float) -> str:
    return "<" if a < b else (">" if a > b else "=")


def claims(runs: Runs) -> str:
    seven = runs.paper_runs()
    by_run = dict(zip(PAPER_RUNS, seven, strict=True))
    figs = [window_figures(s) for s in seven]
    docs = [s["docs"] for s in seven]
    out = []

    # formation keeping in cruise
    reformed = [p["reformed_after_s"] for s in seven for p in s["obstacle_passes"]
                if p["clear_s"] >= 20.0]
    speed_off = runs.paper_runs("keeping.leader_speed_fraction=0")
    out.append(
        "- **Formation keeping in cruise** (the index close to 0 once formed): *reproduced "
        "only by the designer's choices* `keeping.leader_speed_fraction`, "
        "`keeping.follower_gain_per_s` and `keeping.follower_guide_velocity` "
        "(docs/outer-loop.md). In cruise `|I(t)|` stays within "
        f"{_span([f['cruise_max_abs'] for f in figs])} m in all seven runs; each follower's "
        "distance to its point has a median of "
        f"{_span([d['cruise_error_median_m'] for d in docs])} m and a maximum of "
        f"{_span([d['cruise_error_max_m'] for d in docs])} m; every pass followed by 20 s "
        f"clear re-forms within 0.5 m in {_span(reformed, 1)} s. "
        "With the leader at its followers' speed limit (`keeping.leader_speed_fraction=0`) "
        f"{sum(not window_figures(s)['reformed'] for s in speed_off)} of the seven runs do not "
        f"re-form within 20 s (`{_E2E}`: "
        "`test_the_formation_keeps_its_shape_in_cruise_and_reforms_after_each_obstacle`, "
        "`test_without_the_leader_speed_margin_followers_trail_their_points`).")

    # close to 0 especially when dodging
    out.append(
        "- **\"Close to 0, especially when dodging obstacles\"**: *not reproduced*. Dodging is "
        "where our index is largest: from form-up to the approach `|I(t)|` reaches "
        f"{_span([d['dodging_max_abs_m'] for d in docs], 1)} m, against "
        f"{_span([f['cruise_max_abs'] for f in figs])} m in cruise.")

    # the paper's index values
    after = [f["after_form_up"] for f in figs]
    whole = [f["whole"] for f in figs] + [f["fixed"] for f in figs]
    out.append(
        "- **The index values (0.20-0.23)**: *not reproduced as numbers*: the paper gives no "
        "step size or time base for its \"iterations\". Our means lie on both sides of its: "
        f"{_span(after, 3)} m after form-up, {_span(whole, 2)} m over the whole run or the "
        "first 180 s (dominated by the form-up from starts up to 47 m from the guidance "
        "points).")

    # ordering total vs minimal
    def compare(case: str, key: str) -> str:
        t, m = by_run[case, "total"], by_run[case, "minimal"]
        get = (lambda s: s["index_windows"]["whole"]["abs_mean"]) if key == "abs" \
            else (lambda s: window_figures(s)[key])
        return f"{get(t):.3f} {_order(get(t), get(m))} {get(m):.3f}"

    rows = "; ".join(
        f"case {roman}: whole {compare(case, 'whole')}, after form-up "
        f"{compare(case, 'after_form_up')}, fixed {compare(case, 'fixed')}, |I| "
        f"{compare(case, 'abs')}"
        for case, roman in (("case1_big_obstacle", "I"), ("case2_small_obstacle", "II")))
    out.append(
        "- **Ordering** (the paper: total > minimal in cases I and II): *not reproduced* for "
        f"the signed index, total against minimal ({rows}). By the absolute mean the order "
        "differs between the cases, so no single reason (a wider turn, a split formation) "
        "explains the paper's order.")

    # case III
    t3, m3 = (by_run["case3_various_obstacles", s] for s in ("total", "minimal"))
    skip = ("strategy", *TIMING_KEYS)
    same = ({k: v for k, v in t3.items() if k not in skip}
            == {k: v for k, v in m3.items() if k not in skip})
    out.append(
        "- **Case III, \"identical results\"**: *reproduced*: both `rho0` are "
        f"{t3['rho0_m'][0]:.0f} m and the two runs' summaries are "
        f"{'equal' if same else 'NOT equal'} (the trajectories equal to the bit: `{_E2E}`: "
        "`test_case3_total_and_minimal_fly_alike`).")

    # turn distances
    own = runs.paper_runs(_TURNS_OFF)
    lead = [s["docs"]["clearance_m"][0][0] for s in seven[:2]]
    bare = [s["docs"]["clearance_m"][0][0] for s in own[:2]]
    out.append(
        "- **Turn distances** (the leader turns about 20 m from the big obstacle with total "
        "avoidance, 40 m with minimal): *reproduced only by the designer's choice* "
        f"`apf.leader_turns_at_rho0`: {lead[0]:.1f} / {lead[1]:.1f} m (case I total / "
        f"minimal); with the paper's own field (`{_TURNS_OFF}`) the leader turns "
        f"{bare[0]:.1f} / {bare[1]:.1f} m from the surface (`{_E2E}`: "
        "`test_without_leader_turns_at_rho0_the_leader_skims_the_obstacle_and_followers_hit`).")

    # path lengths and arrival
    def path(case, s):
        return sum(by_run[case, s]["path_length_m"]) / len(by_run[case, s]["path_length_m"])

    c1t, c1m = by_run["case1_big_obstacle", "total"], by_run["case1_big_obstacle", "minimal"]
    out.append(
        "- **Path lengths (Table XI)**: minimal longer around the big obstacle, total longer "
        "around the small one; case I minimal arrives later: *reproduced*: mean path case I "
        f"total {path('case1_big_obstacle', 'total'):.1f} m, minimal "
        f"{path('case1_big_obstacle', 'minimal'):.1f} m; case II total "
        f"{path('case2_small_obstacle', 'total'):.1f} m, minimal "
        f"{path('case2_small_obstacle', 'minimal'):.1f} m; case I arrival total "
        f"{c1t['time_to_target_s']:.1f} s, minimal {c1m['time_to_target_s']:.1f} s.")

    # case II split
    out.append(
        "- **Case II** (Fig. 13-14: with minimal avoidance the small obstacle passes between "
        "the followers, with total every vehicle passes on one side): *reproduced* (`"
        f"{_E2E}`: `test_case2_minimal_splits_and_total_keeps_one_side`).")

    # case IV slips through
    c4 = by_run["case4_combined", "combined"]["docs"]["clearance_m"][1]
    right = runs.run("case4_combined", "apf.strategy=combined", "apf.escape_tie_turn=right")
    out.append(
        "- **Case IV** (Fig. 22: total avoidance at the big obstacle, followers 2 and 4 slip "
        "past the small one): *reproduced only by the designer's choice* "
        "`apf.escape_tie_turn: left` (the side the escape turns when an obstacle is dead "
        f"ahead): the paper's followers 2 and 4 pass {c4[1]:.2f} and {c4[3]:.2f} m from the "
        "small obstacle, one on each side; with `right` no vehicle comes within "
        f"{min(right['docs']['clearance_m'][1]):.1f} m of it (`{_E2E}`: "
        "`test_case4_avoids_the_big_obstacle_totally_and_slips_past_the_small_one`).")

    # Table X
    bare_x, kept_x = table_x_runs(runs, NO_ENVELOPE), table_x_runs(runs)
    thrown = [e for e in bare_x[1][1]["docs"]["max_error_after_form_up_m"] if e > 5.0]
    slow_t, slow_m = bare_x[3][1], bare_x[3][2]
    out.append(
        "- **Table X, large repulsive gains break the formation** (\"2 quadcopters out of "
        "formation during avoidance\" at (1, 10)): *reproduced as the paper ran it*, without "
        f"the envelope (`{NO_ENVELOPE}`): at (1, 10) with total avoidance {len(thrown)} "
        f"followers leave their points by {_span(thrown, 0)} m; *not with the default "
        "envelope*, which bounds each setpoint: there no follower leaves its point by more "
        f"than {largest_error(kept_x[1][1]):.1f} m. (0.01, 0.4) is the slowest, as in the "
        f"paper: total {'does not arrive' if not slow_t['reached_target'] else 'arrives'} "
        f"within {slow_t['sim_time_s']:.0f} s, minimal arrives after "
        f"{slow_m['time_to_target_s']:.0f} s. The figures themselves are not reproduced "
        "(the paper's vary only from 0.86 to 4.41).")

    # the paper's literal method
    paper = runs.paper_runs("profile=paper")
    long = runs.paper_runs("profile=paper", "mission.max_time_s=4000")
    arrivals = [s["time_to_target_s"] for s in long if s["reached_target"]]
    out.append(
        "- **The paper's literal method** (`--set profile=paper`, every choice at the "
        f"paper's setting and no envelope): {sum(s['reached_target'] for s in paper)} of the "
        f"seven runs arrive within {paper[0]['sim_time_s']:.0f} s; given 4000 s "
        f"{len(arrivals)} arrive, after {_span(arrivals, 0)} s, with "
        f"{sum(s['collisions'] for s in long)} collisions, passing "
        f"{_span([s['min_obstacle_clearance_m'] for s in long], 2)} m from the obstacles "
        "(docs/outer-loop.md).")
    return "\n".join(out)

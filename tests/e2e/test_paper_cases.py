"""The paper's four cases flown by the in-process engine: safety, formation keeping, the
paper's qualitative claims, and what each designer's choice does when switched off alone."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gcs.sim.engine import fly
from gcs.sim.metrics import formation_index
from gcs.sim.run_folder import flight_metrics, flight_windows
from gcs.sim.scenario import PAPER_RUNS as CASES
from gcs.sim.scenario import load_scenario

pytestmark = pytest.mark.e2e

_flights: dict = {}


def flight(case: str, strategy: str, *overrides: str):
    key = (case, strategy, *overrides)
    if key not in _flights:
        res = load_scenario(case, [f"apf.strategy={strategy}", *overrides])
        _flights[key] = res, fly(res)
    return _flights[key]


def windows(case: str, strategy: str, *overrides: str) -> dict:
    return flight_windows(*flight(case, strategy, *overrides))


def clearances(case: str, strategy: str, *overrides: str, m: int = 0) -> np.ndarray:
    """(N,) each vehicle's smallest horizontal clearance to obstacle ``m``'s surface [m]."""
    res, f = flight(case, strategy, *overrides)
    ob = res.scenario.obstacles[m]
    d = np.hypot(f.states[:, :, 0] - ob.x_m, f.states[:, :, 1] - ob.y_m) - ob.radius_m
    return d.min(axis=0)


@pytest.mark.parametrize(("case", "strategy"), CASES)
def test_case_reaches_the_target_safely(case, strategy):
    res, f = flight(case, strategy)
    m = flight_metrics(res, f)
    assert f.reached_target
    assert m.collisions == 0
    assert m.min_clearance_m > 0.3
    assert m.min_separation_m > 1.0


@pytest.mark.parametrize(("case", "strategy"), CASES)
def test_the_formation_keeps_its_shape_in_cruise_and_reforms_after_each_obstacle(case, strategy):
    """Cruise (formed up, no obstacle in range for 20 s, not yet braking for the target):
    |I(t)| <= 0.3 m. After the leader passes an obstacle (its axis no longer ahead): |I(t)|
    back within 0.5 m within 20 s, judged where the next avoidance leaves it 20 s."""
    w = windows(case, strategy)
    assert w["form_up_s"] is not None and w["form_up_s"] < 30.0
    assert w["cruise"]["seconds"] > 60.0
    assert w["cruise"]["max_abs"] <= 0.3
    judged = [p for p in w["passes"] if p["clear_s"] >= 20.0]
    assert judged, w["passes"]
    assert all(p["reformed_after_s"] is not None and p["reformed_after_s"] <= 20.0
               for p in judged), w["passes"]
    assert w["reformed_within_settle"]


def test_a_straight_flight_keeps_the_formation_after_form_up():
    """No obstacles: from form-up (every follower within 0.3 m of its point) to the arrival,
    braking included, |I(t)| <= 0.3 m."""
    res, f = flight("case1_big_obstacle", "total", "obstacles=[]")
    w = flight_windows(res, f)
    index = formation_index(f.states[:, :, :3], f.guidance)
    assert f.reached_target and w["form_up_s"] is not None
    assert np.abs(index[f.t_s >= w["form_up_s"]]).max() <= 0.3


def sides_of_obstacle(case: str, strategy: str, m: int = 0) -> dict[int, int]:
    """For each vehicle, on which side of obstacle ``m`` it passes: the sign of the obstacle
    axis's offset across the route (from the axis to the target) when the vehicle comes
    abeam of it (+1: the vehicle passes left of it, -1: right)."""
    res, f = flight(case, strategy)
    ob = res.scenario.obstacles[m]
    route = np.subtract(res.scenario.mission.target_m[:2], (ob.x_m, ob.y_m))
    route /= np.linalg.norm(route)
    sides = {}
    for i in range(res.n_vehicles):
        rel = f.states[:, i, :2] - (ob.x_m, ob.y_m)
        k = int(np.flatnonzero(rel @ route >= 0.0)[0])
        sides[i] = int(np.sign(route[0] * rel[k, 1] - route[1] * rel[k, 0]))
    return sides


def test_case2_minimal_splits_and_total_keeps_one_side():
    """Fig. 14 (minimal): the small obstacle passes between the followers; Fig. 13 (total):
    every vehicle passes on the same side."""
    assert set(sides_of_obstacle("case2_small_obstacle", "minimal").values()) == {-1, 1}
    assert len(set(sides_of_obstacle("case2_small_obstacle", "total").values())) == 1


def test_case3_total_and_minimal_fly_alike():
    """Section III.C: with r = 10 both strategies have rho0 = 20, "so that the resulting
    behavior is also the same" (Fig. 19): the same trajectory, to the bit."""
    (_, total), (_, minimal) = flight(*CASES[4]), flight(*CASES[5])
    assert CASES[4][0] == CASES[5][0] == "case3_various_obstacles"
    assert np.array_equal(total.states, minimal.states)
    assert np.array_equal(total.rho0_m, minimal.rho0_m)


def test_case4_avoids_the_big_obstacle_totally_and_slips_past_the_small_one():
    """Fig. 22: total avoidance at the biggest obstacle (the leader turns about 20 m from
    it, no follower comes within 6 m), minimal at the smallest: followers fly within its
    rho0 (2 r, floored at 6 m) of it and it passes between two of them (paper's Q2, Q4)."""
    res, f = flight("case4_combined", "combined")
    assert list(f.rho0_m[:2]) == [20.0, 6.0]
    big = clearances("case4_combined", "combined")
    assert big[0] > 15.0 and big.min() > 6.0
    small = res.scenario.obstacles[1]
    d = np.hypot(f.states[:, :, 0] - small.x_m, f.states[:, :, 1] - small.y_m)
    near = d.min(axis=0) - small.radius_m
    assert (near < f.rho0_m[1]).sum() >= 2 and near.min() > 0.3
    sides = sides_of_obstacle("case4_combined", "combined", 1)
    assert sides[1] != sides[3]


@pytest.mark.integration
def test_engine_is_deterministic(tmp_path):
    args = [sys.executable, "-m", "gcs", "run", "case2_small_obstacle", "--no-plots", "--quiet"]
    args += ["--engine", "inprocess"]
    for name in ("a", "b"):
        subprocess.run(
            [*args, "--out", str(tmp_path / name)], check=True, capture_output=True, timeout=300
        )
    assert (tmp_path / "a/trajectory.csv").read_bytes() == (
        tmp_path / "b/trajectory.csv"
    ).read_bytes()
    summary = json.loads((tmp_path / "a/summary.json").read_text())
    for key in (
        "schema_version",
        "scenario",
        "strategy",
        "engine",
        "reached_target",
        "time_to_target_s",
        "sim_time_s",
        "wall_time_s",
        "real_time_factor",
        "performance_index_mean",
        "performance_index_abs_mean",
        "min_obstacle_clearance_m",
        "min_separation_m",
        "collisions",
        "path_length_m",
        "vehicles",
    ):
        assert key in summary, key
    header = (tmp_path / "a/trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["t_s", "vehicle", "phase", "x_m", "y_m", "z_m"]


@pytest.mark.integration
def test_run_writes_plots_and_config(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "run",
            "case1_big_obstacle",
            "--engine",
            "inprocess",
            "--quiet",
            "--set",
            "mission.max_time_s=20",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1  # 20 s is too short to arrive: reported, not hidden
    assert "reached target" in proc.stdout
    for name in (
        "summary.json",
        "trajectory.csv",
        "config.yaml",
        "paths_3d.png",
        "top_view.png",
        "distances.png",
        "index.png",
    ):
        assert (out / name).stat().st_size > 0, name


@pytest.mark.integration
@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("apf.k_atr=1", "apf.k_atr"),
        ("apf.strategy=best", "apf.strategy"),
        ("mission.target_m=[1, 2]", "mission.target_m"),
    ],
)
def test_bad_scenario_value_names_file_and_key(override, key):
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "run", "case1_big_obstacle", "--quiet", "--set", override],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "case1_big_obstacle.yaml" in proc.stderr and key in proc.stderr
    assert "Traceback" not in proc.stderr


# --- each designer's choice switched to the paper's setting alone (docs/outer-loop.md) -------


def collisions(case: str, strategy: str, *overrides: str) -> int:
    return flight_metrics(*flight(case, strategy, *overrides)).collisions


def test_without_leader_turns_at_rho0_the_leader_skims_the_obstacle_and_followers_hit():
    """Off, the leader sees eq. 26 as written and turns a few metres from the surface
    instead of at rho0 (20 m for total); its followers then meet the obstacle (case IV)."""
    off = "apf.leader_turns_at_rho0=false"
    assert clearances("case1_big_obstacle", "total")[0] > 15.0
    assert clearances("case1_big_obstacle", "total", off)[0] < 8.0
    assert collisions("case4_combined", "combined") == 0
    assert collisions("case4_combined", "combined", off) >= 1


def test_without_the_goal_floor_a_follower_flies_into_an_obstacle():
    """Off, a follower's repulsion vanishes near its own guidance point: it flies into the
    small obstacle (cases II minimal, IV)."""
    assert collisions("case2_small_obstacle", "minimal") == 0
    assert collisions("case2_small_obstacle", "minimal", "apf.goal_floor_m=0") >= 1


def test_without_the_minimal_floor_vehicles_pass_closer_to_the_small_obstacle():
    """Off, rho0 = 2 r = 3 m for r = 1.5: the vehicles react later and pass closer (case
    IV's small obstacle)."""
    on = clearances("case4_combined", "combined", m=1).min()
    off = clearances("case4_combined", "combined", "apf.minimal_floor_m=0", m=1).min()
    assert off < on - 1.0


def test_without_the_escape_the_leader_stalls_in_front_of_an_obstacle_on_its_route():
    """Off, eq. 31 pushes straight back against the attraction (a saddle of the field): the
    leader waits until rounding lets it slide off, and arrives more than a minute later."""
    _, on = flight("case1_big_obstacle", "total")
    _, off = flight("case1_big_obstacle", "total", "apf.escape_gain=0")
    assert off.time_to_target_s > on.time_to_target_s + 60.0


STRAIGHT = ("case1_big_obstacle", "total", "obstacles=[]")


def test_without_the_leader_speed_margin_followers_trail_their_points():
    """Off, the leader flies X + F at the vehicles' speed limit, as fast as its followers:
    a follower that fell behind cannot catch up (the formation forms up only as the leader
    brakes at the end) and |I(t)| averages metres."""
    _, f = flight(*STRAIGHT, "keeping.leader_speed_fraction=0")
    index = np.abs(formation_index(f.states[:, :, :3], f.guidance))[f.t_s >= 30.0]
    assert index.mean() > 1.0
    _, on = flight(*STRAIGHT)
    assert np.abs(formation_index(on.states[:, :, :3], on.guidance))[on.t_s >= 30.0].mean() < 0.3


def test_without_the_follower_feed_forward_the_formation_lags_more():
    """Off, a follower's velocity reference is its guide's alone: the position loop of the
    fuzzy controller closes the gap slowly, |I(t)| exceeds 0.3 m after form-up."""
    w_off = windows(*STRAIGHT, "keeping.follower_gain_per_s=0")
    _, f = flight(*STRAIGHT, "keeping.follower_gain_per_s=0")
    index = np.abs(formation_index(f.states[:, :, :3], f.guidance))
    assert index[f.t_s >= w_off["form_up_s"]].max() > 0.3
    assert windows(*STRAIGHT)["form_up_s"] < w_off["form_up_s"]


def test_without_the_guide_velocity_followers_never_form_up():
    """Off, a follower's setpoint is its position reference at rest: it holds a steady
    error of metres behind its moving guidance point and never comes within 0.3 m."""
    assert windows(*STRAIGHT, "keeping.follower_guide_velocity=false")["form_up_s"] is None

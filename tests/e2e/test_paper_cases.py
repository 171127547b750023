"""The paper's four cases flown by the in-process engine: safety and behaviour."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gcs.sim.engine import fly
from gcs.sim.run_folder import flight_metrics
from gcs.sim.scenario import PAPER_RUNS as CASES
from gcs.sim.scenario import load_scenario

pytestmark = pytest.mark.e2e

_flights: dict = {}


def flight(case: str, strategy: str):
    if (case, strategy) not in _flights:
        res = load_scenario(case, [f"apf.strategy={strategy}"])
        _flights[case, strategy] = res, fly(res)
    return _flights[case, strategy]


@pytest.mark.parametrize(("case", "strategy"), CASES)
def test_case_reaches_the_target_safely(case, strategy):
    res, f = flight(case, strategy)
    m = flight_metrics(res, f)
    assert f.reached_target
    assert m.collisions == 0
    assert m.min_clearance_m > 0.3
    assert m.min_separation_m > 1.0


def sides_of_obstacle(case: str, strategy: str) -> set[int]:
    """For each vehicle, on which side of the route (+1 left, -1 right) it passes the obstacle."""
    res, f = flight(case, strategy)
    ob = res.scenario.obstacles[0]
    course = np.array([1.0, 1.0]) / math.sqrt(2.0)
    sides = set()
    for i in range(res.n_vehicles):
        rel = f.states[:, i, :2] - (ob.x_m, ob.y_m)
        k = int(np.argmin(np.linalg.norm(rel, axis=1)))
        sides.add(int(np.sign(course[0] * rel[k, 1] - course[1] * rel[k, 0])))
    return sides


def test_case2_minimal_splits_and_total_keeps_one_side():
    """Fig. 14 (minimal): the small obstacle passes between the followers; Fig. 13 (total):
    every vehicle passes on the same side."""
    assert sides_of_obstacle("case2_small_obstacle", "minimal") == {-1, 1}
    assert len(sides_of_obstacle("case2_small_obstacle", "total")) == 1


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

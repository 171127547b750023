"""Issue 5 (first part): the paper's case I flown by five lockstep SITL processes and a
ground station whose agents share states over Zenoh matches the in-process engine."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gcs.engine import fly
from gcs.mission import wire
from gcs.scenario import load_scenario
from gcs.swarm import fly_sitl

pytestmark = pytest.mark.integration


def children() -> set[int]:
    out = subprocess.run(
        ["pgrep", "-f", "-P", str(__import__("os").getpid()), "sitl"],
        capture_output=True,
        text=True,
    )
    return {int(p) for p in out.stdout.split()}


def test_lockstep_sitl_run_equals_the_engine_to_the_bit(tmp_path):
    """30 s of case I (take-off, form-up, cruise): every position and velocity the station sees
    equals the engine's, rounded as the wire rounds it (float32), at every outer-loop tick."""
    res = load_scenario("case1_big_obstacle", ["mission.max_time_s=30"])
    engine = fly(res)
    sitl = fly_sitl(res, log_dir=tmp_path)
    assert sitl.t_s.shape == engine.t_s.shape
    difference = np.abs(sitl.states[:, :, :6] - wire(engine.states[:, :, :6]))
    assert difference.max() == 0.0
    assert np.array_equal(sitl.references, engine.references)
    assert np.array_equal(sitl.phases, engine.phases)
    assert sorted(p.name for p in tmp_path.glob("*.tlog"))[:2] == [
        "sitl-1-api.tlog",
        "sitl-1-gcs.tlog",
    ]
    assert not children()  # every vehicle process was stopped


def test_run_cli_with_the_sitl_engine(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "run",
            "case2_small_obstacle",
            "--engine",
            "sitl",
            "--quiet",
            "--no-plots",
            "--set",
            "mission.max_time_s=6",
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 1, proc.stderr  # 6 s is too short to arrive: reported
    assert "/ sitl" in proc.stdout
    assert (tmp_path / "run/trajectory.csv").stat().st_size > 0
    assert len(list((tmp_path / "run").glob("sitl-*-api.tlog"))) == 5

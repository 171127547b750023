"""The swarm over five hosts: the compose layout (a Zenoh router, two vehicle hosts, two ground
stations) run with its own commands (``qswarm router``, ``qswarm vehicles``, ``qswarm gcs``) in
network namespaces on one bridge, real addresses (:mod:`gcs.bench.layout`).

* lockstep: case I completes and each station's view equals the in-process engine, every
  vehicle, every tick;
* realtime (speed 3): case I completes with no collision although the router is stopped
  mid-flight and started again 1 s later.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from gcs.bench.hosts import compose_commands, unavailable
from gcs.bench.layout import STATIONS, fly_layout
from gcs.sim.engine import fly
from gcs.sim.scenario import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.e2e]

#: realtime speed of the router-restart run: at 4 on 2 loaded cores a station stalled past
#: the vehicles' offboard-loss time (1 s of sim time = 0.25 s of wall time) now and then
REALTIME_SPEED = "3"


@pytest.fixture(autouse=True)
def _namespaces(warm_kernels):
    why = unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces: {why}")


def _positions(path: Path) -> np.ndarray:
    """(T, N, 3) positions of ``trajectory.csv`` (9 significant digits)."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    n = 1 + max(int(r["vehicle"]) for r in rows) - min(int(r["vehicle"]) for r in rows)
    xyz = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
    return xyz.reshape(-1, n, 3)


def _landed(path: Path) -> list[int]:
    """The vehicles a station last saw on the ground while their reference was in the air
    (a vehicle that left OFFBOARD: its failsafe landed it)."""
    xyz = _positions(path)
    with path.open() as f:
        rows = list(csv.DictReader(f))[-xyz.shape[1]:]
    return [int(r["vehicle"]) for r in rows
            if float(r["z_m"]) < 0.5 and float(r["z_ref_m"] or "nan") > 1.0]


def test_case1_lockstep_over_five_hosts_equals_the_engine(tmp_path):
    run = fly_layout(tmp_path, compose_commands({"CLOCK": "lockstep"}), timeout_s=240.0)
    assert run.failure() is None, run.failure()
    engine = fly(load_scenario("case1_big_obstacle"))
    expected = engine.observed[:, :, :3]  # what a station observes
    for station in STATIONS:
        seen = _positions(tmp_path / "runs" / f"compose-{station}" / "trajectory.csv")
        assert seen.shape == expected.shape
        assert np.abs(seen - expected).max() < 1e-6, station  # every vehicle, tick (csv 9 digits)


def test_case1_realtime_survives_a_router_restart(tmp_path):
    commands = compose_commands({"CLOCK": "realtime", "SPEED": REALTIME_SPEED})
    run = fly_layout(tmp_path, commands, timeout_s=300.0, kill_router_after_sim_s=60.0)
    assert run.router_starts == 2, run.logs["gcs-a"]
    assert run.logs["router"].count("ready") == 2, run.logs["router"]
    landed = {s: _landed(tmp_path / "runs" / f"compose-{s}" / "trajectory.csv")
              for s in STATIONS if (tmp_path / "runs" / f"compose-{s}").is_dir()}
    assert run.failure() is None, f"{run.failure()}; vehicles landed by failsafe: {landed}"
    for station in STATIONS:
        summary = run.summaries[station]
        assert summary["reached_target"] and summary["collisions"] == 0, summary
        assert summary["sim_time_s"] < 400.0  # flown, not timed out

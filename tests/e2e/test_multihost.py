"""The swarm over five hosts: the compose layout (a Zenoh router, two vehicle hosts, two ground
stations) run with its own commands in network namespaces on one bridge, real addresses."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.bench.hosts import VirtualHosts, compose_commands, stop, unavailable
from gcs.sim.engine import fly
from gcs.sim.scenario import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.e2e]

HOSTS = ("router", "vehicles-a", "vehicles-b", "gcs-a", "gcs-b")
STATIONS = ("gcs-a", "gcs-b")


def _positions(path: Path) -> np.ndarray:
    """(T, N, 3) positions of ``trajectory.csv`` (9 significant digits)."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    n = 1 + max(int(r["vehicle"]) for r in rows) - min(int(r["vehicle"]) for r in rows)
    xyz = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows])
    return xyz.reshape(-1, n, 3)


def _fly_layout(tmp_path: Path, env: dict[str, str], *, timeout_s: float,
                kill_router_at_s: float | None = None) -> dict[str, dict]:
    """Start every compose service in its own namespace (cwd ``tmp_path``: the run folders
    land there), wait for both stations; their summaries by station."""
    commands = compose_commands(env)
    logs = {}
    with VirtualHosts(HOSTS) as hosts:
        procs = {}
        for name in HOSTS:  # the router first, the stations before their vehicles
            logs[name] = (tmp_path / f"{name}.log").open("w")
            procs[name] = hosts.qswarm(name, commands[name], cwd=tmp_path, stdout=logs[name],
                                       stderr=logs[name])
        deadline = time.monotonic() + timeout_s
        started = time.monotonic()
        killed = False
        while any(procs[s].poll() is None for s in STATIONS) and time.monotonic() < deadline:
            if (kill_router_at_s is not None and not killed
                    and time.monotonic() - started > kill_router_at_s):
                stop(procs["router"])
                time.sleep(1.0)
                procs["router"] = hosts.qswarm("router", commands["router"], cwd=tmp_path,
                                               stdout=logs["router"], stderr=logs["router"])
                killed = True
            time.sleep(0.2)
        codes = {s: procs[s].poll() for s in STATIONS}
    for log in logs.values():
        log.close()
    text = {name: (tmp_path / f"{name}.log").read_text()[-2000:] for name in HOSTS}
    assert all(c is not None for c in codes.values()), f"stations still running: {text}"
    out = {}
    for station in STATIONS:
        summary = tmp_path / "runs" / f"compose-{station}" / "summary.json"
        assert summary.is_file(), text[station]
        out[station] = json.loads(summary.read_text()) | {"exit": codes[station]}
    return out


def test_case1_lockstep_over_five_hosts_equals_the_engine(tmp_path):
    why = unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces: {why}")
    summaries = _fly_layout(tmp_path, {"CLOCK": "lockstep"}, timeout_s=240.0)
    engine = fly(load_scenario("case1_big_obstacle"))
    expected = engine.observed[:, :, :3]  # what a station observes
    for station, summary in summaries.items():
        assert summary["exit"] == 0, summary
        assert summary["reached_target"] and summary["collisions"] == 0
        seen = _positions(tmp_path / "runs" / f"compose-{station}" / "trajectory.csv")
        assert seen.shape == expected.shape
        assert np.abs(seen - expected).max() < 1e-5, station  # every vehicle, every tick

"""Case I flown by five real autopilots with ``qswarm gcs --clock realtime --speed N``: five
ArduCopter SITL instances (``--speedup N``), then five PX4 SIH instances
(``PX4_SIM_SPEED_FACTOR=N``), each started at its case I start point (its own geodetic home
from the scenario's origin) with system ids 1-5 and its own local frame. The station maps
every vehicle into the scenario frame, waits until each can arm, takes off per flavour and
flies the mission; the trajectory is the autopilots' own telemetry. tests/autopilots.py finds
the autopilots (skipped, saying which variable to set, where absent)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
from autopilots import arducopter, needs_ardupilot, needs_px4, px4, px4_bundle

from gcs.sim.scenario import load_scenario
from sitl.launch import REPO, free_tcp_port, free_udp_ports
from sitl.model.origin import origin_point, vehicle_origin

pytestmark = [pytest.mark.integration, pytest.mark.e2e, pytest.mark.timeout(900)]

CASE = "case1_big_obstacle"


def _fly_case1(tmp_path: Path, flavour: str, speed: float) -> dict:
    """Start five ``flavour`` autopilots at case I's starts, fly ``qswarm gcs`` against them;
    its summary.json with its exit code, stderr and wall time."""
    sc = load_scenario(CASE).scenario
    ports = free_udp_ports(len(sc.starts_m))
    began = time.monotonic()
    with ExitStack() as stack:
        root = stack.enter_context(px4_bundle()) if flavour == "px4" else None
        for i, (port, start) in enumerate(zip(ports, sc.starts_m, strict=True)):
            home = origin_point(vehicle_origin(sc.origin, start))
            workdir = tmp_path / f"vehicle{i + 1}"
            stack.enter_context(
                px4(root, workdir, i + 1, home, port, speed) if flavour == "px4"
                else arducopter(workdir, i + 1, (*home, 0.0), port, speed))
        out = tmp_path / "run"
        cmd = [sys.executable, "-m", "gcs", "gcs", CASE, "--clock", "realtime", "--speed",
               f"{speed:g}", "--no-plots", "--quiet", "--out", str(out), "--swarm",
               f"autopilots-{flavour}", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}",
               *[f"--connect={i + 1}=udpin:127.0.0.1:{p}" for i, p in enumerate(ports)]]
        station = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=800)
    wall = time.monotonic() - began
    assert (out / "summary.json").is_file(), station.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    print(f"{flavour} x5 case I at speed {speed:g}: exit {station.returncode}, arrival "
          f"{summary['time_to_target_s']} s, index {summary['performance_index_abs_mean']:.3f}"
          f", clearance {summary['min_obstacle_clearance_m']:.2f} m, separation "
          f"{summary['min_separation_m']:.2f} m, paths "
          f"{[round(p) for p in summary['path_length_m']]} m, wall {wall:.0f} s "
          f"(flight {summary['wall_time_s']:.0f} s)")
    return summary | {"exit": station.returncode, "stderr": station.stderr[-3000:]}


def _assert_flew_case1(summary: dict) -> None:
    assert summary["reached_target"], summary["stderr"]
    assert summary["collisions"] == 0
    assert summary["min_separation_m"] > 1.0
    assert not summary["link_events"], summary["link_events"]
    assert summary["exit"] == 0, summary["stderr"]


@needs_ardupilot
def test_five_arducopters_fly_case1(tmp_path: Path):
    _assert_flew_case1(_fly_case1(tmp_path, "ardupilot", speed=3.0))


@needs_px4
def test_five_px4_vehicles_fly_case1(tmp_path: Path):
    _assert_flew_case1(_fly_case1(tmp_path, "px4", speed=2.0))

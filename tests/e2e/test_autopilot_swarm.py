"""Case I flown by five real autopilots with ``qswarm gcs --clock realtime --speed N``: five
ArduCopter SITL instances (``--speedup N``), then five PX4 SIH instances
(``PX4_SIM_SPEED_FACTOR=N``), each started at its case I start point (its own geodetic home
from the scenario's origin) with system ids 1-5 and its own local frame. The station maps
every vehicle into the scenario frame, waits until each can arm, takes off per flavour and
flies the mission; the trajectory is the autopilots' own telemetry. tests/autopilots.py finds
the autopilots (skipped, saying which variable to set, where absent)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
from autopilots import (
    ARDUPILOT_TCP_BASE,
    arducopter,
    ardupilot_instance_number,
    needs_ardupilot,
    needs_px4,
    px4,
    px4_bundle,
    wait_for,
)

from common.launch import REPO, free_tcp_port, port_is_free, reserve_udp_ports
from common.origin import origin_point, vehicle_origin
from gcs.sim.scenario import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.e2e, pytest.mark.timeout(900)]

CASE = "case1_big_obstacle"


def _fly_case1(tmp_path: Path, flavour: str, speed: float,
               kill: tuple[int, float] | None = None, extra: tuple[str, ...] = ()) -> dict:
    """Start five ``flavour`` autopilots at case I's starts, fly ``qswarm gcs`` against them;
    its summary.json with its exit code, stderr and wall time. ``kill`` ``(sysid, s)``: kill
    that vehicle's process ``s`` wall seconds after every vehicle was ready to arm; ``extra``:
    more ``qswarm gcs`` arguments."""
    sc = load_scenario(CASE).scenario
    began = time.monotonic()
    out, log = tmp_path / "run", tmp_path / "station.log"
    with ExitStack() as stack:
        # the station's ports held while the autopilots start: a port each of them is told to
        # bind for itself (PX4's local port) is then never one of the station's
        reserved = reserve_udp_ports(len(sc.starts_m))
        for sock in reserved:
            stack.callback(sock.close)
        ports = [sock.getsockname()[1] for sock in reserved]
        root = stack.enter_context(px4_bundle()) if flavour == "px4" else None
        procs = []
        for i, (port, start) in enumerate(zip(ports, sc.starts_m, strict=True)):
            home = origin_point(vehicle_origin(sc.origin, start))
            workdir = tmp_path / f"vehicle{i + 1}"
            procs.append(stack.enter_context(
                px4(root, workdir, i + 1, home, port, speed) if flavour == "px4"
                else arducopter(workdir, i + 1, (*home, 0.0), port, speed)))
        cmd = [sys.executable, "-m", "gcs", "gcs", CASE, "--clock", "realtime", "--speed",
               f"{speed:g}", "--no-plots", "--quiet", "--out", str(out), "--swarm",
               f"autopilots-{flavour}", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}",
               *[f"--connect={i + 1}=udpin:127.0.0.1:{p}" for i, p in enumerate(ports)], *extra]
        for sock in reserved:
            sock.close()
        with log.open("w") as err:
            station = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
        try:
            ready_at = None
            while station.poll() is None and time.monotonic() - began < 800:
                time.sleep(0.2)
                if ready_at is None and log.read_text().count("ready to arm") == len(ports):
                    ready_at = time.monotonic()
                if kill and ready_at and time.monotonic() - ready_at > kill[1]:
                    procs[kill[0] - 1].kill()
                    kill = None
        finally:
            if station.poll() is None:
                station.kill()
            station.wait()
    wall = time.monotonic() - began
    stderr = log.read_text()[-3000:]
    assert (out / "summary.json").is_file(), stderr
    summary = json.loads((out / "summary.json").read_text())
    print(f"{flavour} x5 case I at speed {speed:g}: exit {station.returncode}, arrival "
          f"{summary['time_to_target_s']} s, index {summary['performance_index_abs_mean']:.3f}"
          f", clearance {summary['min_obstacle_clearance_m']:.2f} m, separation "
          f"{summary['min_separation_m']:.2f} m, paths "
          f"{[round(p) for p in summary['path_length_m']]} m, wall {wall:.0f} s "
          f"(flight {summary['wall_time_s']:.0f} s)")
    return summary | {"exit": station.returncode, "stderr": stderr}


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


@needs_ardupilot
def test_qswarm_gcs_flies_an_arducopter_on_its_default_tcp_server(tmp_path: Path):
    """The command a MAVProxy or Mission Planner user has at hand: ``qswarm gcs --vehicles 1
    --connect 1=tcp:127.0.0.1:5760+10i`` against ArduCopter's default SERIAL0 (a TCP server),
    case I's vehicle 1 at its start: ready, armed, flown to the time limit, no link event."""
    sc = load_scenario(CASE).scenario
    instance = ardupilot_instance_number()
    tcp = ARDUPILOT_TCP_BASE + 10 * instance
    home = origin_point(vehicle_origin(sc.origin, sc.starts_m[0]))
    out, speed = tmp_path / "run", 4.0
    with arducopter(tmp_path / "vehicle1", 1, (*home, 0.0), None, speed,
                    instance=instance) as proc:
        assert wait_for(lambda: not port_is_free(tcp, socket.SOCK_STREAM)
                        or proc.poll() is not None, 120.0, step=0.1), "no TCP server"
        done = subprocess.run(
            [sys.executable, "-m", "gcs", "gcs", CASE, "--vehicles", "1", "--clock",
             "realtime", "--speed", f"{speed:g}", "--no-plots", "--quiet", "--out", str(out),
             "--swarm", "autopilots-tcp", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}",
             "--connect", f"1=tcp:127.0.0.1:{tcp}", "--set", "mission.max_time_s=30"],
            cwd=REPO, capture_output=True, text=True, timeout=600)
    assert "ready to arm" in done.stderr, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["sim_time_s"] >= 29.9, (summary, done.stderr)
    assert not summary["link_events"] and not summary["lost_vehicles"], summary
    assert done.returncode == 1, done.stderr[-3000:]  # (30 s is too short to arrive)


@needs_ardupilot
def test_an_arducopter_lost_mid_flight_is_detected_and_the_rest_fly_on(tmp_path: Path):
    """Vehicle 3 (a follower) killed in flight: said and recorded as lost (silence), the
    others re-parented fly on (the run is cut at 90 s of sim time) and are left holding."""
    summary = _fly_case1(tmp_path, "ardupilot", speed=3.0, kill=(3, 16.0),
                         extra=("--set", "mission.max_time_s=90"))
    assert [(e["kind"], e["sysid"]) for e in summary["link_events"]] == [("lost", 3)]
    lost = summary["lost_vehicles"]
    assert [x["sysid"] for x in lost] == [3], lost
    assert "nothing heard for" in lost[0]["cause"], lost
    assert "vehicle 3 lost at sim" in summary["stderr"]
    assert "ended_early" not in summary, summary  # (the others flew on)
    assert summary["collisions"] == 0
    assert summary["sim_time_s"] >= 89.0, summary["sim_time_s"]
    for sysid in (1, 2, 4, 5):
        assert f"vehicle {sysid} (ardupilot): left in hold (BRAKE)" in summary["stderr"]

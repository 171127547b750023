"""``qswarm run --autopilot px4|ardupilot``: the paper's Qdrone flown by real firmware, one
PX4 SITL (airframe 10016 through ``sitl.faces.px4``) or ArduCopter SITL (JSON physics
through ``sitl.faces.ardupilot``) per vehicle, started by ``qswarm run`` itself. A pair of
Qdrones (a scenario and a two-vehicle formation the test writes) flies 30 m east on the wall
clock at speed 2 and reaches the target with 0 collisions; summary.json records the
autopilot and the firmware's version (its AUTOPILOT_VERSION); the run folder holds the
firmware's own logs (PX4 ULog, ArduPilot dataflash), the faces' true trajectories and the
leader's step response. In lockstep (the default clock: the station's fleet clock grants
each face its sim time) the pair reaches the target with 0 collisions too, and the same
command run twice flies the same trajectory to within :data:`REPEAT_TOLERANCE_M` (the
bring-up runs on the wall clock and the firmware's own threads are scheduled by the OS:
docs/firmware-faces.md); a follower whose firmware is killed mid-flight is lost and the
leader flies on to the target. tests/autopilots.py finds the firmware (skipped, saying which
variable to set, where absent); a missing firmware is one line, exit 2."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from autopilots import needs_ardupilot, needs_px4

from common.launch import REPO, free_tcp_port
from sitl.faces.step_response import PNG_NAME

pytestmark = [pytest.mark.integration, pytest.mark.e2e, pytest.mark.timeout(1200)]
#: lockstep: two runs of the same command fly within this of each other, every vehicle at
#: every tick both recorded [m] (measured at most 2.4 m, PX4, and 2.6 m, ArduCopter:
#: docs/firmware-faces.md, "The fleet clock")
REPEAT_TOLERANCE_M = 5.0

FORMATION = """\
rotate_with_course: false
reference_course_deg: 0.0
course_hold_m: 5.0
vehicles:
  - {guide: -1, offset_m: [0.0, 0.0, 0.0]}
  - {guide: 0, offset_m: [-5.0, -5.0, 0.0]}
"""
SCENARIO = """\
name: fleet_pair
description: "two Qdrones, 30 m east"
starts_m:
  - [1.0, 1.0, 0.0]
  - [-4.0, -4.0, 0.0]
formation: {formation}
obstacles: []
mission:
  target_m: [31.0, 1.0, 2.0]
  max_time_s: 150.0
index:
  duration_s: 30.0
"""
#: the firmware's own log in the run folder, per autopilot (a glob under firmware/vehicleN/)
FIRMWARE_LOG = {"px4": "*.ulg", "ardupilot": "*.BIN"}


def _scenario(tmp_path: Path) -> Path:
    formation = tmp_path / "pair-formation.yaml"
    formation.write_text(FORMATION)
    scenario = tmp_path / "pair.yaml"
    scenario.write_text(SCENARIO.format(formation=formation))
    return scenario


def _command(tmp_path: Path, autopilot: str, *extra: str, out: str = "run") -> list[str]:
    return [sys.executable, "-m", "gcs", "run", str(_scenario(tmp_path)), "--autopilot",
            autopilot, "--no-plots", "--quiet", "--out", str(tmp_path / out), "--swarm",
            f"fleet-{autopilot}", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}",
            *extra]


def _qswarm_run(tmp_path: Path, autopilot: str, *extra: str, env: dict | None = None,
                out: str = "run") -> subprocess.CompletedProcess:
    return subprocess.run(_command(tmp_path, autopilot, *extra, out=out), cwd=REPO,
                          capture_output=True, text=True, timeout=540, env=env)


def _fly(tmp_path: Path, autopilot: str) -> None:
    done = _qswarm_run(tmp_path, autopilot, "--clock", "realtime", "--speed", "2")
    out = tmp_path / "run"
    assert (out / "summary.json").is_file(), done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    print(f"{autopilot} x2: exit {done.returncode}, version {summary['version']}, arrival "
          f"{summary['time_to_target_s']} s, separation {summary['min_separation_m']:.2f} m, "
          f"flight wall {summary['wall_time_s']:.0f} s, logs {summary['firmware_logs']}")
    assert done.returncode == 0, done.stderr[-3000:]
    assert summary["reached_target"] and summary["collisions"] == 0
    assert summary["autopilot"] == autopilot
    assert summary["version"][0].isdigit(), summary["version"]  # MAJOR.MINOR.PATCH...
    for sysid in (1, 2):
        folder = out / "firmware" / f"vehicle{sysid}"
        logs = list(folder.glob(FIRMWARE_LOG[autopilot]))
        assert logs and all(p.stat().st_size > 0 for p in logs), sorted(folder.iterdir())
        assert f"firmware/vehicle{sysid}/{logs[0].name}" in summary["firmware_logs"]
        assert (folder / "trajectory.csv").stat().st_size > 0
    assert (out / PNG_NAME).stat().st_size > 0


@needs_px4
def test_two_px4_qdrones_fly_with_qswarm_run(tmp_path: Path):
    _fly(tmp_path, "px4")


@needs_ardupilot
def test_two_arducopter_qdrones_fly_with_qswarm_run(tmp_path: Path):
    _fly(tmp_path, "ardupilot")


def _positions(run: Path) -> np.ndarray:
    """(ticks, vehicles, 3) positions of a run folder's trajectory.csv."""
    with (run / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    n = max(int(r["vehicle"]) for r in rows)
    xyz = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows])
    return xyz.reshape(-1, n, 3)


def _fly_lockstep_twice(tmp_path: Path, autopilot: str) -> None:
    runs = []
    for out in ("run1", "run2"):
        done = _qswarm_run(tmp_path, autopilot, out=out)
        summary = json.loads((tmp_path / out / "summary.json").read_text())
        print(f"{autopilot} lockstep {out}: exit {done.returncode}, arrival "
              f"{summary['time_to_target_s']} s, separation {summary['min_separation_m']:.2f}"
              f" m, real-time factor {summary['real_time_factor']:.2f}, late telemetry "
              f"{summary['late_telemetry']}")
        assert done.returncode == 0, done.stderr[-3000:]
        assert summary["clock"] == "lockstep"
        assert summary["reached_target"] and summary["collisions"] == 0
        runs.append(_positions(tmp_path / out))
    ticks = min(len(r) for r in runs)
    apart = float(np.max(np.linalg.norm(runs[0][:ticks] - runs[1][:ticks], axis=2)))
    print(f"{autopilot} lockstep: the two runs at most {apart:.3f} m apart over {ticks} ticks")
    assert apart < REPEAT_TOLERANCE_M


@needs_px4
def test_two_px4_qdrones_fly_lockstep_and_repeat(tmp_path: Path):
    _fly_lockstep_twice(tmp_path, "px4")


@needs_ardupilot
def test_two_arducopter_qdrones_fly_lockstep_and_repeat(tmp_path: Path):
    _fly_lockstep_twice(tmp_path, "ardupilot")


#: the firmware binary's name, per autopilot (its process, found by its working folder)
FIRMWARE_BINARY = {"px4": "px4", "ardupilot": "arducopter"}


def _firmware_pid(autopilot: str, sysid: int) -> int | None:
    """The running firmware of vehicle ``sysid`` of a fleet (its working folder is
    ``.../qswarm-AUTOPILOT-*/vehicleN``), None while there is none."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cwd = os.readlink(entry / "cwd")
            exe = Path(os.readlink(entry / "exe")).name
        except OSError:
            continue
        if (exe == FIRMWARE_BINARY[autopilot] and cwd.endswith(f"/vehicle{sysid}")
                and f"/qswarm-{autopilot}-" in cwd):
            return int(entry.name)
    return None


def _last_time_s(trajectory: Path) -> float:
    """The sim time of the last whole row of a trajectory being written (the run folder's
    ``.trajectory.csv.partial`` while flying), 0 before any."""
    try:
        lines = trajectory.read_text().splitlines()
    except FileNotFoundError:
        return 0.0
    rows = [line for line in lines[1:] if line.count(",") == lines[0].count(",")]
    return float(rows[-1].split(",")[0]) if rows else 0.0


def _lose_the_follower(tmp_path: Path, autopilot: str) -> None:
    out = tmp_path / "run"
    with subprocess.Popen(_command(tmp_path, autopilot), cwd=REPO, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True) as proc:
        deadline = time.monotonic() + 400
        while _last_time_s(out / ".trajectory.csv.partial") < 8.0:  # flying in lockstep
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.2)
        pid = _firmware_pid(autopilot, 2)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=400)
    summary = json.loads((out / "summary.json").read_text())
    print(f"{autopilot} lockstep, follower killed: exit {proc.returncode}, arrival "
          f"{summary['time_to_target_s']} s, lost {summary['lost_vehicles']}")
    assert proc.returncode == 0, err[-3000:]
    assert summary["clock"] == "lockstep" and summary["reached_target"]
    assert [loss["sysid"] for loss in summary["lost_vehicles"]] == [2]
    assert "firmware exited" in summary["lost_vehicles"][0]["cause"]
    assert summary["lost_vehicles"][0]["t_s"] >= 8.0


@needs_px4
def test_a_px4_follower_killed_in_lockstep_is_lost_and_the_leader_flies_on(tmp_path: Path):
    _lose_the_follower(tmp_path, "px4")


@needs_ardupilot
def test_an_arducopter_follower_killed_in_lockstep_is_lost_and_the_leader_flies_on(
        tmp_path: Path):
    _lose_the_follower(tmp_path, "ardupilot")


def test_missing_firmware_is_a_one_line_error(tmp_path: Path):
    env = {k: v for k, v in os.environ.items() if k != "ARDUPILOT_SITL"}
    missing = _qswarm_run(tmp_path, "ardupilot", env=env)
    assert missing.returncode == 2
    assert missing.stderr.strip().splitlines() == [
        "qswarm: --autopilot: ardupilot: ARDUPILOT_SITL is not set: set it to ArduCopter's "
        "SITL binary (arducopter, with copter.parm beside it or ARDUPILOT_PARM)"]
    assert not (tmp_path / "run").exists()

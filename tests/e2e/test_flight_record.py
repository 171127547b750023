"""The flight record survives the way a run ends: repeated Ctrl-Cs or SIGTERMs while the run
folder is being written are held until it is written."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.launch import REPO, free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.e2e]


def _flying(out, min_bytes: int) -> bool:
    """Every vehicle's API tlog holds at least ``min_bytes`` (it has flown for a while)."""
    logs = list(out.glob("sitl-*-api.tlog"))
    return len(logs) == 5 and all(p.stat().st_size >= min_bytes for p in logs)


@contextlib.contextmanager
def _case1_flying(out, min_bytes: int) -> Iterator[subprocess.Popen]:
    """``qswarm run`` of case I into ``out``, handed over once every vehicle's tlog holds
    ``min_bytes``; killed at the end if it still runs."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs", "run", "case1_big_obstacle", "--quiet", "--no-plots",
         "--out", str(out), "--gcs-port", str(free_udp_port())],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300  # (only catches a hang)
        while not _flying(out, min_bytes):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the vehicles never flew"
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("gap_s", [0.05, 0.5])
def test_a_second_signal_while_stopping_keeps_the_flight_record(signum, gap_s, tmp_path):
    out = tmp_path / "run"
    with _case1_flying(out, 400_000) as proc:  # about 20 s of sim time each
        proc.send_signal(signum)
        time.sleep(gap_s)  # the second signal lands while the first is being handled
        proc.send_signal(signum)
        code = proc.wait(60)
    _, err = proc.communicate()
    assert code == 128 + signum, err
    summary = json.loads((out / "summary.json").read_text())
    reason = "interrupted (SIGINT)" if signum == signal.SIGINT else "terminated (SIGTERM)"
    assert summary["completed"] is False and summary["reason"] == reason, summary
    assert summary["sim_time_s"] > 10.0, summary
    assert "partial run folder" in err
    with open(out / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["t_s"]) == pytest.approx(summary["sim_time_s"], abs=0.05)
    assert len(rows) % 5 == 0 and (out / "config.yaml").is_file()


def test_an_out_folder_that_holds_files_is_refused_before_anything_flies(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "trajectory.csv").write_text("t_s\n")
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "run", "case2_small_obstacle", "--engine", "inprocess",
         "--no-plots", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and "not empty" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == ["trajectory.csv"]


def test_a_disk_that_fills_in_flight_is_one_line_and_leaves_no_false_record(small_disk):
    # (the vehicles' tlogs fill the 3 MiB disk about 30 s into case I)
    out = small_disk / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "run", "case1_big_obstacle", "--quiet", "--no-plots",
         "--out", str(out), "--gcs-port", str(free_udp_port()), "--set", "mission.max_time_s=90"],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    err = proc.stderr
    assert proc.returncode == 4, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(f"qswarm: the run folder {out} could not")
    # every vehicle flew on without its log (none was lost), the flight was shown
    assert " lost " not in err, err
    assert "90.0 s /" in proc.stdout, proc.stdout  # flown to its time limit
    # nothing claims a record it does not have: no summary, no truncated or temporary file
    names = {p.name for p in out.iterdir()}
    assert "summary.json" not in names and "trajectory.csv" not in names, names
    assert not [n for n in names if n.endswith(".tmp")], names


def _vehicle_pids(parent: int) -> list[int]:
    """The pids of ``parent``'s ``qswarm sitl`` children."""
    out = []
    for entry in Path("/proc").iterdir():
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError):
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent and b"sitl" in cmd[:4]:
            out.append(int(entry.name))
    return out


def test_every_vehicle_lost_at_once_is_said_for_each_and_the_record_is_kept(tmp_path):
    out = tmp_path / "run"
    with _case1_flying(out, 200_000) as proc:
        pids = _vehicle_pids(proc.pid)
        assert len(pids) == 5
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        code = proc.wait(60)
    _, err = proc.communicate()
    assert code == 1, err
    for sysid in range(1, 6):
        assert f"vehicle {sysid} lost at sim" in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert summary["reason"] == "every vehicle of the formation is lost", summary
    assert "Error" not in err, err  # no exception class names in what the operator reads

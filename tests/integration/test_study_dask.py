"""Studies on ``dask.distributed``: a LocalCluster study equals the same study flown in this
process, point for point; a study killed half-way resumes without flying a point twice; a
failing point is reported and the study goes on; a running scheduler's workers fly the same
records."""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.sim.runner import comparable, run_points
from gcs.sim.studies import grid_points, study_points

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]


def _qswarm(*args: str, cwd: Path, **popen) -> subprocess.Popen:
    env = os.environ | {"PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "gcs", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            **popen)


def _records(results: Path) -> list[dict]:
    return [json.loads(line) for line in results.read_text().splitlines()]


def _indices(results: Path) -> list[int]:
    return [r["index"] for r in _records(results)]


def test_a_local_cluster_study_equals_the_study_in_process(tmp_path):
    points = study_points("case2_small_obstacle", [], 20, seed=11,
                          strategies=["total", "minimal"])
    here = run_points(points, scheduler="inprocess")
    dask = run_points(points, results=tmp_path / "results.jsonl", scheduler="local",
                      workers=2)
    assert [comparable(r) for r in dask] == [comparable(r) for r in here]
    assert all(r["error"] is None for r in here) and len(here) == 40
    # the file holds the same records, in the order they finished
    on_disk = {r["index"]: r for r in _records(tmp_path / "results.jsonl")}
    assert [comparable(on_disk[i]) for i in range(40)] == [comparable(r) for r in here]


def test_a_killed_study_resumes_where_it_stopped(tmp_path):
    args = ("study", "case2_small_obstacle", "--samples", "100", "--strategies", "total",
            "--seed", "3", "--out", "out", "--no-plots", "--workers", "2")
    results = tmp_path / "out" / "results.jsonl"
    first = _qswarm(*args, cwd=tmp_path, start_new_session=True)
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and first.poll() is None:
        if results.is_file() and len(results.read_text().splitlines()) >= 15:
            break
        time.sleep(0.05)
    os.killpg(first.pid, signal.SIGKILL)  # the study and its workers, at once
    first.communicate()
    before = _indices(results)
    assert 15 <= len(before) < 100, "the study ended before it could be killed"
    second = _qswarm(*args, cwd=tmp_path)
    out, _ = second.communicate(timeout=300)
    assert second.returncode == 0, out
    assert f"({len(before)} from an earlier run)" in out
    after = _indices(results)
    counts = collections.Counter(after)
    assert sorted(counts) == list(range(100)) and max(counts.values()) == 1, out
    assert after[:len(before)] == before  # the earlier points untouched, the rest appended


def test_a_failing_point_is_reported_and_the_sweep_goes_on(tmp_path):
    proc = _qswarm("sweep", "case2_small_obstacle", "--grid", "apf.k_att=1,banana,0.5",
                   "--strategies", "total", "--set", "mission.max_time_s=30", "--out", "out",
                   "--no-plots", "--workers", "2", cwd=tmp_path)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    records = {r["index"]: r for r in _records(tmp_path / "out/results.jsonl")}
    assert sorted(records) == [0, 1, 2]
    assert records[0]["error"] is None and records[2]["error"] is None
    assert "k_att" in records[1]["error"] and records[1]["summary"] is None
    assert "failed" in out and "point 1" in out


def test_a_sweep_on_a_running_scheduler(tmp_path):
    """``--scheduler tcp://HOST:PORT``: a scheduler and a worker started as a cluster's
    would be (on loopback), the same records as in this process."""
    env = os.environ | {"PYTHONPATH": str(REPO)}
    log = tmp_path / "scheduler.log"
    with log.open("w") as sink:  # a file, not a pipe: the scheduler never blocks on its log
        scheduler = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--no-dashboard", "--dashboard-address", "127.0.0.1:0"],
            env=env, stderr=sink)
    worker = None
    try:
        address = None
        deadline = time.monotonic() + 120.0
        while address is None and time.monotonic() < deadline and scheduler.poll() is None:
            for line in log.read_text().splitlines():
                if "Scheduler at:" in line:
                    address = line.split("Scheduler at:")[1].strip()
            time.sleep(0.1)
        assert address and address.startswith("tcp://127.0.0.1:"), log.read_text()
        worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
             "--nworkers", "1", "--no-dashboard"], env=env, stderr=subprocess.DEVNULL)
        proc = _qswarm("sweep", "case2_small_obstacle", "--grid", "apf.k_rep=40,1",
                       "--strategies", "total,minimal", "--out", "out", "--no-plots",
                       "--scheduler", address, cwd=tmp_path)
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, out
    finally:
        for p in (worker, scheduler):
            if p is not None:
                p.terminate()
                p.wait(30)
    points = grid_points("case2_small_obstacle", [], {"apf.k_rep": ["40", "1"]}, False,
                         ["total", "minimal"])
    here = run_points(points, scheduler="inprocess")
    there = sorted(_records(tmp_path / "out" / "results.jsonl"), key=lambda r: r["index"])
    assert [comparable(r) for r in there] == [comparable(r) for r in here]

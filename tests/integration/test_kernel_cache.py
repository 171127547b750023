"""The numba cache is keyed on content: a second copy of the sources at another path (new
mtimes) loads every kernel the first compiled; after ``qswarm warm`` no flight compiles a
kernel in any of its processes; after ``qswarm run``'s warm-ups the flight compiles nothing."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.launch import REPO

pytestmark = pytest.mark.integration

_SMALL = """
import json, os
import numpy as np
from common.jit import counting_compiles
from sitl.model.dynamics import derivative, hover_state
from sitl.model.params import load_vehicle
from gcs.guidance.formation import guidance_points
with counting_compiles() as n:
    derivative(hover_state(), np.zeros(4), load_vehicle().airframe.as_array(), np.zeros(13))
    guidance_points(np.zeros((2, 3)), np.array([-1, 0]), np.zeros((2, 3)), 0.0)
print(json.dumps({"compiled": n[0], "cache": os.environ["NUMBA_CACHE_DIR"]}))
"""


def _copy_sources(to: Path) -> Path:
    """``common``, ``sitl``, ``gcs`` and ``configs`` copied without their metadata (new mtimes) and
    without bytecode."""
    for tree in ("common", "sitl", "gcs", "configs"):
        shutil.copytree(REPO / tree, to / tree, copy_function=shutil.copy,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return to


def _env(cache_home: Path, path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    return env | {"XDG_CACHE_HOME": str(cache_home), "PYTHONPATH": str(path)}


def test_a_copy_at_another_path_loads_what_the_first_compiled(tmp_path):
    runs = []
    for name in ("a", "b"):
        clone = _copy_sources(tmp_path / name)
        out = subprocess.run([sys.executable, "-c", _SMALL], cwd=clone, check=True,
                             capture_output=True, text=True, timeout=600,
                             env=_env(tmp_path / "cache", clone)).stdout
        runs.append(json.loads(out.splitlines()[-1]))
    assert runs[0]["compiled"] > 0
    assert runs[1] == {"compiled": 0, "cache": runs[0]["cache"]}
    assert Path(runs[0]["cache"]).parent == tmp_path / "cache" / "qswarm" / "numba"


def _cache_files(root: Path) -> set[str]:
    """Every file of the kernel cache under ``root`` (one data file per compiled signature)."""
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.suffix in (".nbi", ".nbc")}


def _qswarm(args: list[str], cache_home: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli.main", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=900,
                          env=_env(cache_home, REPO))


@pytest.mark.e2e
@pytest.mark.timeout(1200)
def test_after_qswarm_warm_no_flight_compiles_a_kernel(tmp_path):
    """A fresh cache warmed by ``qswarm warm`` (what the image build runs): a SITL flight
    (vehicle processes and a station) and an in-process one add no file to the kernel cache,
    in any process (a kernel compiled in flight writes its data file)."""
    cache = tmp_path / "cache"
    warm = _qswarm(["warm"], cache)
    assert warm.returncode == 0, warm.stderr
    assert "compiling kernels for this version (first run only" in warm.stderr
    warmed = _cache_files(cache)
    assert warmed
    for engine in ("sitl", "inprocess"):
        run = _qswarm(["run", "--engine", engine, "--set", "mission.max_time_s=5",
                       "--no-plots", "--quiet", "--out", str(tmp_path / engine)], cache)
        assert (tmp_path / engine / "summary.json").exists(), run.stderr  # (5 s: no target)
        assert sorted(_cache_files(cache) - warmed) == [], engine
        assert "compiling" not in run.stderr, run.stderr


_RUN = """
import contextlib, json, sys
from gcs.cli import run as cli_run
from gcs.cli.main import main
from common.jit import counting_compiles

counts, stack = [], contextlib.ExitStack()
compile_kernels = cli_run.compile_kernels

def compile_then_count(*args, **kwargs):
    compile_kernels(*args, **kwargs)
    counts.append(stack.enter_context(counting_compiles()))

cli_run.compile_kernels = compile_then_count
code = main(sys.argv[1:])
print(json.dumps({"code": code, "after_warm_ups": counts[0][0]}))
"""


@pytest.mark.e2e
@pytest.mark.timeout(900)
@pytest.mark.parametrize("engine", ["sitl", "inprocess"])
def test_after_the_warm_ups_a_run_compiles_nothing(engine, tmp_path):
    """A fresh cache: ``qswarm run`` compiles the kernels it needs up front (the vehicles'
    and the station's, or the in-process engine's; with the progress line), then flies and
    writes the run folder without compiling."""
    proc = subprocess.run(
        [sys.executable, "-c", _RUN, "run", "--engine", engine, "--set",
         "mission.max_time_s=5", "--no-plots", "--quiet", "--out", str(tmp_path / "run")],
        cwd=REPO, capture_output=True, text=True, timeout=900,
        env=_env(tmp_path / "cache", REPO))
    result = json.loads(proc.stdout.splitlines()[-1])
    assert result["after_warm_ups"] == 0, proc.stderr
    assert "compiling kernels for this version (first run only" in proc.stderr
    print(proc.stderr)

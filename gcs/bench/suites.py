"""The benchmark suites of ``qswarm bench SUITE`` (:mod:`gcs.cli.bench`): performance figures
printed as a table or JSON lines.

Benchmarks measure, they never assert: targets are in the issues and the README, the numbers
are printed with the machine they were taken on. Each row is one JSON object with ``name``
and the measured values, plus ``machine`` (cores, CPU model, Python, numba).
"""

from __future__ import annotations

import importlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from importlib.metadata import version

import numpy as np

from sitl.model.params import VehicleConfig

SUITES = ("model", "engine", "sitl", "swarm", "multihost")


def run_suite(suite: str, vehicle: VehicleConfig, cases: list[int], seconds: float) -> list[dict]:
    """The rows of one suite of :data:`SUITES` (``cases`` and ``seconds``: the model suite's
    vehicle counts and sim seconds per case)."""
    suites: dict[str, Callable[[], list[dict]]] = {
        "model": lambda: bench_model(vehicle, cases, seconds),
        "engine": lambda: importlib.import_module("gcs.bench.engine").bench_engine(),
        "sitl": lambda: importlib.import_module("gcs.bench.sitl").bench_sitl(),
        "swarm": lambda: importlib.import_module("gcs.bench.swarm").bench_swarm(),
        "multihost": lambda: importlib.import_module("gcs.bench.multihost").bench_multihost(),
    }
    return suites[suite]()


def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "cores": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "numba": version("numba"),
    }


def print_table(rows: list[dict], machine: dict) -> None:
    columns = list(dict.fromkeys(k for row in rows for k in row))
    cells = [[_fmt(row.get(c, "")) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for r in cells:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)))
    print(
        f"machine: {machine['cores']} cores, {machine['cpu']}, Python {machine['python']}, "
        f"numba {machine['numba']}"
    )


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.3e}"
    return str(value)


def bench_model(vehicle: VehicleConfig, counts: list[int], seconds: float) -> list[dict]:
    """Drone-steps per second of the stepping kernel, and its cold/warm JIT start."""
    from sitl.model.dynamics import hover_state
    from sitl.model.stepping import advance, advance_parallel

    rates = vehicle.rates
    air, gains = vehicle.airframe.as_array(), vehicle.inner_loop.as_array()
    cold, warm = jit_start_times()
    rows = []
    rng = np.random.default_rng(0)
    for n in counts:
        for kernel in (advance, advance_parallel) if n >= 100 else (advance,):
            states = np.array([hover_state(*rng.uniform(-100, 100, 2), 10.0) for _ in range(n)])
            setpoints = np.zeros((n, 10))
            setpoints[:, :3] = states[:, :3] + rng.uniform(-40, 40, (n, 3))
            ticks = max(1, round(seconds * rates.control_hz))
            args = (air, gains, rates.physics_dt_s, rates.physics_per_control)
            kernel(states, setpoints, *args, 1)  # compile / load before timing
            start = time.perf_counter()
            kernel(states, setpoints, *args, ticks)
            wall = time.perf_counter() - start
            steps = n * ticks * rates.physics_per_control
            rows.append(
                {
                    "name": f"model/{kernel.__name__}",
                    "n_vehicles": n,
                    "drone_steps_per_s": steps / wall,
                    "real_time_factor": ticks / rates.control_hz / wall,
                    "jit_cold_s": cold,
                    "jit_warm_s": warm,
                }
            )
    return rows


_FIRST_STEP = """
import time
t0 = time.perf_counter()
import numpy as np
from sitl.model.dynamics import hover_state
from sitl.model.params import load_vehicle
from sitl.model.stepping import advance
v = load_vehicle()
advance(hover_state()[None].copy(), np.zeros((1, 10)), v.airframe.as_array(),
        v.inner_loop.as_array(), v.rates.physics_dt_s, v.rates.physics_per_control, 1)
print(time.perf_counter() - t0)
"""


def jit_start_times() -> tuple[float, float]:
    """Import + first step in a fresh interpreter: with an empty numba cache, then warm."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        times = [
            float(
                subprocess.run(
                    [sys.executable, "-c", _FIRST_STEP],
                    env=env,
                    check=True,
                    capture_output=True,
                    text=True,
                ).stdout
            )
            for _ in range(2)
        ]
    return times[0], times[1]

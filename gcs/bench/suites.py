"""The benchmark suites of ``qswarm bench SUITE`` (:mod:`gcs.cli.bench`): performance figures
printed as a table, JSON lines or a block of docs/performance.md (:mod:`gcs.bench.report`).

Benchmarks measure, they never assert. Each row is one dict with ``name`` and the measured
values; a suite's rows come in families (:data:`FAMILIES`), each measured on its own with
``--only``.
"""

from __future__ import annotations

import importlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Collection
from importlib.metadata import version

import numpy as np

from sitl.model.params import VehicleConfig

#: suite -> its row families (what each measures), in the order the suite measures them
FAMILIES: dict[str, dict[str, str]] = {
    "model": {
        "kernel": "drone-steps per second of the stepping kernel, per vehicle count",
        "jit": "import + first step in a fresh interpreter, empty and filled numba cache",
    },
    "engine": {
        "case1": "the in-process engine flying case I to the target",
        "grid": "the in-process engine flying grids of 100 and 1000 vehicles",
    },
    "sitl": {
        "realtime": "CPU share of one realtime vehicle, setpoint arrival -> applied tick",
        "lockstep": "lockstep grants and outer-loop ticks per second of one vehicle",
    },
    "swarm": {
        "start": "fresh interpreter -> first setpoint of case I, cold and warm cache",
        "wake": "UDP ping-pong round trips on one CPU, across two, across two kept awake",
        "case1": "case I, 5 SITL processes in lockstep: idle CPUs halted, spinning; batch",
        "lockstep": "grids of 10, 25, 50 SITL processes in lockstep",
        "realtime": "grids of 10 to 75 SITL processes in realtime: missed deadlines",
        "bus": "state propagation over Zenoh between two processes",
        "multihost": "the whole multihost suite",
    },
    "multihost": {
        "lockstep": "the scaled compose layout in lockstep, 25, 50, 100 vehicles",
        "realtime": "the same in realtime: missed deadlines, the realtime capacity",
        "bus": "state propagation between two hosts through the router",
    },
}
SUITES = tuple(FAMILIES)


def run_suite(suite: str, vehicle: VehicleConfig, cases: list[int], seconds: float,
              families: Collection[str] | None = None) -> list[dict]:
    """The rows of one suite of :data:`SUITES` (``families``: just these of
    :data:`FAMILIES`, default all; ``cases`` and ``seconds``: the model suite's vehicle
    counts and sim seconds per case)."""
    only = tuple(FAMILIES[suite]) if families is None else tuple(families)
    suites: dict[str, Callable[[], list[dict]]] = {
        "model": lambda: bench_model(vehicle, cases, seconds, only),
        "engine": lambda: importlib.import_module("gcs.bench.engine").bench_engine(only),
        "sitl": lambda: importlib.import_module("gcs.bench.sitl").bench_sitl(families=only),
        "swarm": lambda: importlib.import_module("gcs.bench.swarm").bench_swarm(only),
        "multihost": lambda: importlib.import_module("gcs.bench.multihost").bench_multihost(
            families=only),
    }
    return suites[suite]()


def machine_info() -> dict:
    """Cores, CPU model (``/proc/cpuinfo``, else the architecture), Python and numba
    versions."""
    cpu = platform.machine()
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


def bench_model(vehicle: VehicleConfig, counts: list[int], seconds: float,
                families: Collection[str] = tuple(FAMILIES["model"])) -> list[dict]:
    """Drone-steps per second of the stepping kernel (family ``kernel``), and its cold/warm
    JIT start (``jit``)."""
    from sitl.model.dynamics import hover_state
    from sitl.model.stepping import advance, advance_parallel

    rates = vehicle.rates
    air, gains = vehicle.airframe.as_array(), vehicle.inner_loop.as_array()
    rows = []
    rng = np.random.default_rng(0)
    for n in counts if "kernel" in families else ():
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
                }
            )
    if "jit" in families:
        cold, warm = jit_start_times()
        rows.append({"name": "model/jit start", "cold_s": cold, "warm_s": warm})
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

"""``qswarm bench swarm``: what flying N SITL processes from one ground station costs.

Rows (the format of :mod:`gcs.bench`):

* ``swarm/lockstep case1``: real-time factor of the paper's case I, 5 SITL processes in
  lockstep, from take-off to the target (the ``qswarm run`` default);
* ``swarm/lockstep grid N``: the same for a grid of N = 10, 25, 50 vehicles flying
  :data:`GRID_SECONDS` of sim time (:func:`gcs.bench_engine.grid_scenario`);
* ``swarm/realtime grid N``: N vehicles at speed 1 for :data:`REALTIME_SECONDS`: the share
  of outer-loop ticks that missed their deadline (:mod:`gcs.station`); the realtime capacity
  is the largest N with at most 1 % missed;
* every flight row also gives the station's CPU time (this process, Zenoh's threads included)
  per vehicle and outer-loop tick, and the vehicle processes' CPU time per vehicle and tick,
  from the first progress report (sim second 0) to the last (Linux ``/proc``);
* ``swarm/start cold`` and ``swarm/start warm``: wall time from a fresh interpreter to the
  first setpoint sent (case I, 5 vehicles), with an empty and with a filled numba cache;
* ``bus latency ...``: one-way state propagation over Zenoh between two processes
  (:mod:`gcs.bench_bus`).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from gcs.bench_bus import bench_bus
from gcs.bench_engine import grid_scenario
from gcs.scenario import load_scenario
from gcs.swarm import fly_sitl
from sitl.launch import REPO, free_udp_port

GRID_SIZES = (10, 25, 50)
GRID_SECONDS = 10.0
REALTIME_SIZES = (10, 25, 50, 75)
REALTIME_SECONDS = 10.0

_FIRST_SETPOINT = """
import time
t0 = time.perf_counter()
import sys
from gcs.scenario import load_scenario
from gcs.swarm import fly_sitl
from sitl.launch import free_udp_port

def first(sim_s, distance_m):
    print(time.perf_counter() - t0, flush=True)

fly_sitl(load_scenario("case1_big_obstacle", ["mission.max_time_s=0"]), first,
         gcs_port=free_udp_port(), swarm="benchstart")
"""


def bench_swarm() -> list[dict]:
    rows = [_start_row(cold) for cold in (True, False)]
    rows.append(_flight_row("swarm/lockstep case1", load_scenario("case1_big_obstacle")))
    for n in GRID_SIZES:
        rows.append(_flight_row(f"swarm/lockstep grid {n}", grid_scenario(n, GRID_SECONDS)))
    for n in REALTIME_SIZES:
        res = grid_scenario(n, REALTIME_SECONDS)
        rows.append(_flight_row(f"swarm/realtime grid {n}", res, clock="realtime"))
    rows.extend(bench_bus())
    return rows


def _flight_row(name: str, res, clock: str = "lockstep") -> dict:
    marks: list[tuple[float, float, float]] = []  # (station, vehicles CPU [s], sim [s])

    def progress(sim_s: float, _distance_m: float) -> None:
        marks.append((time.process_time(), _children_cpu_s(), sim_s))

    flight, report = fly_sitl(res, progress, clock=clock, gcs_port=free_udp_port(),
                              swarm="bench")
    sim = float(flight.t_s[-1])
    (station0, vehicles0, sim0), (station1, vehicles1, sim1) = marks[0], marks[-1]
    per_tick = 1e6 / max((sim1 - sim0) * res.scenario.outer_hz, 1.0) / res.n_vehicles
    return {
        "name": name,
        "n_vehicles": res.n_vehicles,
        "sim_time_s": sim,
        "wall_time_s": flight.wall_time_s,
        "real_time_factor": sim / flight.wall_time_s,
        "missed_pct": 100.0 * report.deadline_misses / report.ticks,
        "max_lateness_ms": 1000.0 * report.max_lateness_s,
        "station_cpu_us_per_vehicle_tick": per_tick * (station1 - station0),
        "vehicle_cpu_us_per_tick": per_tick * (vehicles1 - vehicles0),
    }


def _children_cpu_s() -> float:
    """CPU time [s] (user + system) of this process's live child processes (the vehicles)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in Path(f"/proc/self/task/{threading.get_native_id()}/children").read_text().split():
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
    return total / tick


def _start_row(cold: bool) -> dict:
    """Fresh interpreter -> first setpoint of case I [s]; cold = empty numba cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ)
        if cold:
            env["NUMBA_CACHE_DIR"] = cache
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_SETPOINT],
            env=env,
            cwd=REPO,
            check=True,
            capture_output=True,
            text=True,
            timeout=600,
        ).stdout
    return {
        "name": f"swarm/start {'cold' if cold else 'warm'}",
        "n_vehicles": 5,
        "to_first_setpoint_s": float(out.split()[0]),
    }

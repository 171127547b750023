"""``qswarm bench swarm``: what flying N SITL processes from one ground station costs.

Rows (the format of :mod:`gcs.bench.suites`):

* ``swarm/lockstep case1`` (family ``case1``): real-time factor of the paper's case I, 5 SITL
  processes in lockstep, from take-off to the target (the ``qswarm run`` default, idle CPUs left
  to halt); ``... spin``: the same with ``--idle-cpus spin`` (a spinner per CPU,
  :mod:`gcs.station.scheduling`), and ``... batch``: the vehicles under ``--vehicle-scheduling
  batch``, each flown right after the other (``--runs N`` then alternates them, a shared VM's
  speed drifting within minutes);
* ``swarm/lockstep grid N`` (family ``lockstep``): the same for a grid of N = 10, 25, 50
  vehicles flying :data:`GRID_SECONDS` of sim time (:func:`gcs.bench.engine.grid_scenario`);
* ``swarm/realtime grid N`` (family ``realtime``): N vehicles at speed 1 for
  :data:`REALTIME_SECONDS`: the share of outer-loop ticks that missed their deadline
  (:mod:`gcs.station.loop`); the realtime capacity is the largest N with at most 1 % missed;
* every flight row also gives the station's CPU time (this process, Zenoh's threads included)
  per vehicle and outer-loop tick, and the vehicle processes' CPU time per vehicle and tick,
  from the first progress report (sim second 0) to the last (Linux ``/proc``), and the share of
  the machine's CPU time the hypervisor took for others meanwhile (``steal_pct``, 0 on bare
  metal: the speed of a shared VM drifts with it);
* ``machine/wake`` (family ``wake``): round trip of a 60-byte UDP ping-pong between two
  processes on one CPU, on two CPUs, and on two CPUs kept awake by :mod:`gcs.station.scheduling`
  [us] (what a lockstep tick pays a dozen times);
* ``swarm/start cold`` and ``swarm/start warm`` (family ``start``): wall time from a fresh
  interpreter to the first setpoint sent (case I, 5 vehicles), with an empty and with a filled
  numba cache;
* ``bus latency ...`` (family ``bus``): one-way state propagation over Zenoh between two
  processes (:mod:`gcs.bench.bus`);
* ``multihost/...`` (family ``multihost``): the compose layout scaled to 25, 50 and 100 vehicles
  over network namespaces, lockstep and realtime, and the propagation between hosts through the
  router (:mod:`gcs.bench.multihost`; also alone as ``qswarm bench multihost``).
"""

from __future__ import annotations

import contextlib
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Collection
from pathlib import Path

from common.launch import REPO, free_udp_port
from gcs.bench.bus import bench_bus
from gcs.bench.engine import grid_scenario
from gcs.bench.multihost import bench_multihost
from gcs.bench.suites import FAMILIES
from gcs.sim.scenario import load_scenario
from gcs.station.launcher import fly_sitl
from gcs.station.options import Options
from gcs.station.scheduling import keep_awake

GRID_SIZES = (10, 25, 50)
GRID_SECONDS = 10.0
REALTIME_SIZES = (10, 25, 50, 75)
REALTIME_SECONDS = 10.0

_FIRST_SETPOINT = """
import time
t0 = time.perf_counter()
import sys
from gcs.sim.scenario import load_scenario
from gcs.station.launcher import fly_sitl
from gcs.station.options import Options
from common.launch import free_udp_port

def first(sim_s, distance_m):
    print(time.perf_counter() - t0, flush=True)

fly_sitl(load_scenario("case1_big_obstacle", ["mission.max_time_s=0.001"]),
         Options(gcs_port=free_udp_port(), swarm="benchstart"), first)
"""


def bench_swarm(families: Collection[str] = tuple(FAMILIES["swarm"])) -> list[dict]:
    """The rows of ``families`` (module docstring)."""
    rows = []
    if "start" in families:
        rows += [_start_row(cold) for cold in (True, False)]
    if "wake" in families:
        rows.append(_wake_row())
    if "case1" in families:
        case1 = load_scenario("case1_big_obstacle")
        rows.append(_flight_row("swarm/lockstep case1", case1, idle_cpus="halt"))
        rows.append(_flight_row("swarm/lockstep case1 spin", case1, idle_cpus="spin"))
        rows.append(_flight_row("swarm/lockstep case1 batch", case1, idle_cpus="halt",
                                scheduling="batch"))
    for n in GRID_SIZES if "lockstep" in families else ():
        rows.append(_flight_row(f"swarm/lockstep grid {n}", grid_scenario(n, GRID_SECONDS)))
    for n in REALTIME_SIZES if "realtime" in families else ():
        res = grid_scenario(n, REALTIME_SECONDS)
        rows.append(_flight_row(f"swarm/realtime grid {n}", res, clock="realtime"))
    if "bus" in families:
        rows.extend(bench_bus())
    if "multihost" in families:
        rows.extend(bench_multihost())
    return rows


def _flight_row(name: str, res, clock: str = "lockstep", idle_cpus: str | None = None,
                scheduling: str | None = None) -> dict:
    """One flight (module docstring); a flight that ended early or before it flew a row (the
    station says why on stderr) is a row with ``completed`` false, the suite's other rows
    kept."""
    marks: list[tuple[float, float, float, tuple]] = []  # station, vehicles CPU [s], sim [s]

    def progress(sim_s: float, _distance_m: float) -> None:
        marks.append((time.process_time(), _vehicles_cpu_s(), sim_s, _cpu_ticks()))

    from gcs.station.loop import FlightInterruptedError

    try:
        options = Options(clock=clock, gcs_port=free_udp_port(), swarm="bench",
                          scheduling=scheduling, idle_cpus=idle_cpus)
        flight, report = fly_sitl(res, options, progress)
    except FlightInterruptedError as exc:  # (e.g. realtime past the machine's capacity)
        return {"name": name, "n_vehicles": res.n_vehicles, "completed": False,
                "error": f"the flight ended early: {exc.reason}"}
    if len(flight.t_s) == 0 or not marks:
        return {"name": name, "n_vehicles": res.n_vehicles, "completed": False,
                "error": "the flight ended before its first row"}
    sim = float(flight.t_s[-1])
    (station0, vehicles0, sim0, cpu0), (station1, vehicles1, sim1, cpu1) = marks[0], marks[-1]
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
        "steal_pct": 100.0 * (cpu1[1] - cpu0[1]) / max(cpu1[0] - cpu0[0], 1),
    }


def _vehicles_cpu_s() -> float:
    """CPU time [s] (user + system) of this process's live vehicle processes (its
    ``qswarm sitl`` children)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for pid in Path(f"/proc/self/task/{threading.get_native_id()}/children").read_text().split():
        with contextlib.suppress(OSError):
            if b"\0sitl\0" not in Path(f"/proc/{pid}/cmdline").read_bytes():
                continue  # (a spinner of gcs.station.scheduling)
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
    return total / tick


def _cpu_ticks() -> tuple[int, int]:
    """The machine's (all, stolen) CPU time so far [clock ticks] (``/proc/stat``)."""
    fields = [int(f) for f in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return sum(fields[:8]), fields[7]  # user nice system idle iowait irq softirq steal


_ECHO = """
import os, socket, sys
os.sched_setaffinity(0, {int(sys.argv[1])})
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, peer = s.recvfrom(100)
    if not data:
        break
    s.sendto(data, peer)
"""
_PINGS = 5000


def _wake_row() -> dict:
    """``machine/wake``: ping-pong round trips (module docstring)."""
    cpus = sorted(os.sched_getaffinity(0))
    row: dict = {"name": "machine/wake", "cpus": len(cpus)}
    mine = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpus[0]})
        row["same_cpu_rtt_us"] = _ping_pong(cpus[0])
        if len(cpus) > 1:
            row["cross_cpu_rtt_us"] = _ping_pong(cpus[1])
            with contextlib.ExitStack() as stack:
                keep_awake(stack)
                time.sleep(0.2)  # (the spinners start)
                row["cross_cpu_awake_rtt_us"] = _ping_pong(cpus[1])
    finally:
        os.sched_setaffinity(0, mine)
    return row


def _ping_pong(cpu: int) -> float:
    """Median round trip [us] of :data:`_PINGS` ping-pongs with an echo process on
    ``cpu``."""
    echo = subprocess.Popen([sys.executable, "-c", _ECHO, str(cpu)], stdout=subprocess.PIPE,
                            text=True)
    try:
        port = int(echo.stdout.readline())
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("127.0.0.1", port))
            s.settimeout(5.0)
            trips = []
            for _ in range(_PINGS):
                t0 = time.perf_counter()
                s.send(b"x" * 60)
                s.recv(100)
                trips.append(time.perf_counter() - t0)
            s.send(b"")
        echo.wait(5.0)
    finally:
        echo.kill()
        echo.wait()
        echo.stdout.close()
    return round(1e6 * statistics.median(trips), 1)


def _start_row(cold: bool) -> dict:
    """Fresh interpreter -> first setpoint of case I [s]; cold = empty numba cache. A start
    that fails is a row with the last line the child wrote to stderr."""
    row: dict = {"name": f"swarm/start {'cold' if cold else 'warm'}", "n_vehicles": 5}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ)
        if cold:
            env["NUMBA_CACHE_DIR"] = cache
        child = subprocess.run(
            [sys.executable, "-c", _FIRST_SETPOINT],
            env=env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
        )
    if child.returncode != 0 or not child.stdout.split():
        last = (child.stderr.strip().splitlines() or ["no output"])[-1]
        return row | {"error": f"exit {child.returncode}: {last}"}
    return row | {"to_first_setpoint_s": float(child.stdout.split()[0])}

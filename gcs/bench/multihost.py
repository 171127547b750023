"""``qswarm bench swarm``'s multi-host rows: the compose layout scaled to N vehicles
(:func:`gcs.bench.layout.scaled_commands`: half of them on ``vehicles-a`` flown by ``gcs-a``,
the rest on ``vehicles-b`` flown by ``gcs-b``, a ``qswarm router`` between the stations),
each service in its own network namespace on one bridge.

Rows (the format of :mod:`gcs.bench.suites`), for N in :data:`SIZES`:

* ``multihost/lockstep grid N`` (family ``lockstep``): a grid of N vehicles
  (:func:`gcs.bench.engine.grid_scenario`) flying :data:`LOCKSTEP_SECONDS` of sim time in
  lockstep: the real-time factor (the slower station's), whether both stations flew it to the
  end;
* ``multihost/realtime grid N`` (family ``realtime``, with the capacity row): the same at speed
  1 for :data:`REALTIME_SECONDS`: the share of outer-loop ticks that missed their deadline (the
  worse station) and the latest tick;
* each flight row also says where the time goes: the CPU time each host's processes used during
  the flight as a share of the machine's (``cpu_pct_*``: both stations, both vehicle hosts, the
  router; ``cpu_pct_machine``: every process's, this layout's or not, and ``steal_pct``: the
  hypervisor's share for others), the stations' and the vehicles' CPU time per vehicle and outer
  tick [us], and the vehicle processes' memory (PSS: shared pages in shares);
* ``bus latency ... 2 hosts via the router`` (family ``bus``): one-way state propagation of N
  vehicles at 50 Hz from a publisher in one namespace to this process, both clients of the
  router in a third (:func:`gcs.bench.bus.measure`).

Where namespaces cannot be made (not Linux, not root) one row says why.
"""

from __future__ import annotations

import math
import os
import subprocess
import tempfile
import time
from collections.abc import Collection
from pathlib import Path

import yaml

from common import config
from gcs.bench.bus import measure
from gcs.bench.engine import grid_scenario
from gcs.bench.hosts import VirtualHosts, compose_commands, unavailable
from gcs.bench.layout import (
    MACHINE,
    MACHINE_ALL,
    STATIONS,
    STEAL,
    VEHICLE_HOSTS,
    fly_layout,
    scaled_commands,
)
from gcs.bench.suites import FAMILIES
from gcs.bus import zenoh_config

SIZES = (25, 50, 100)
LOCKSTEP_SECONDS = 30.0
REALTIME_SECONDS = 10.0
PROPAGATION_S = 3.0
#: wall time allowed per flight: the vehicles' start plus the flight
TIMEOUT_S = 900.0


def bench_multihost(sizes: tuple[int, ...] = SIZES,
                    families: Collection[str] = tuple(FAMILIES["multihost"])) -> list[dict]:
    why = unavailable()
    if why is not None:
        return [{"name": "multihost", "skipped": f"no network namespaces: {why}"}]
    rows = []
    with tempfile.TemporaryDirectory(prefix="qswarm-multihost-") as tmp:
        for clock, seconds in (("lockstep", LOCKSTEP_SECONDS), ("realtime", REALTIME_SECONDS)):
            for n in sizes if clock in families else ():
                folder = Path(tmp) / f"{clock}-{n}"
                rows.append(flight_row(folder, n, seconds, clock))
    if "realtime" in families:
        rows.append({"name": "multihost/realtime capacity (<= 1 % missed)",
                     "n_vehicles": capacity(rows)})
    if "bus" in families:
        rows.extend(propagation_rows(sizes))
    return rows


def write_grid_scenario(folder: Path, n: int, seconds: float) -> Path:
    """:func:`gcs.bench.engine.grid_scenario` as files ``qswarm vehicles`` and ``qswarm gcs``
    can load (a scenario and its formation); the scenario's path."""
    res = grid_scenario(n, seconds)
    folder.mkdir(parents=True, exist_ok=True)
    formation = folder / f"grid{n}-formation.yaml"
    formation.write_text(yaml.safe_dump(config.to_dict(res.formation), sort_keys=False))
    sc = res.scenario
    scenario = folder / f"grid{n}.yaml"
    scenario.write_text(yaml.safe_dump({
        "name": sc.name,
        "starts_m": [list(s) for s in sc.starts_m],
        "formation": str(formation),
        "mission": {"target_m": list(sc.mission.target_m), "max_time_s": seconds},
    }, sort_keys=False))
    return scenario


def flight_row(folder: Path, n: int, seconds: float, clock: str) -> dict:
    """One flight of the scaled layout (module docstring)."""
    scenario = write_grid_scenario(folder, n, seconds)
    commands = scaled_commands(str(scenario), n, {"CLOCK": clock, "SPEED": "1"})
    run = fly_layout(folder, commands, timeout_s=TIMEOUT_S, quiet_before_stations_s=180.0)
    row: dict = {"name": f"multihost/{clock} grid {n}", "n_vehicles": n}
    if len(run.summaries) < len(STATIONS):
        missing = [s for s in STATIONS if s not in run.summaries]
        return row | {"completed": False,
                      "error": f"{missing} wrote no summary: "
                               + " | ".join(run.logs[s][-300:] for s in missing)}
    summaries = [run.summaries[s] for s in STATIONS]
    early = [f"{name}: {s.get('reason')}" for name, s in zip(STATIONS, summaries, strict=True)
             if "wall_time_s" not in s]  # (a partial run folder: the flight ended early)
    if early:
        return row | {"completed": False, "error": "the flight ended early: " + "; ".join(early)}
    sim = min(s["sim_time_s"] for s in summaries)
    row["completed"] = all(s["sim_time_s"] >= seconds - 1e-6 for s in summaries)
    row["sim_time_s"] = sim
    row["real_time_factor"] = min(s["sim_time_s"] / s["wall_time_s"] for s in summaries)
    if clock == "realtime":
        row["missed_pct"] = max(100.0 * s["deadline_misses"] / s["outer_ticks"]
                                for s in summaries)
        row["max_lateness_ms"] = max(1000.0 * s["max_lateness_s"] for s in summaries)
    row.update(_where_the_time_goes(run, n, summaries))
    return row


def _where_the_time_goes(run, n: int, summaries: list[dict]) -> dict:
    """CPU shares over the flight: from both stations' first progress report for the longer
    station's flight wall time."""
    wall = max(s["wall_time_s"] for s in summaries)
    if run.flight_start_s is None or wall <= 0:
        return {}
    cpu = run.cpu_between(run.flight_start_s, run.flight_start_s + wall)
    cores = os.cpu_count() or 1
    ticks = max(s["outer_ticks"] for s in summaries)
    stations = sum(cpu.get(s, 0.0) for s in STATIONS)
    vehicles = sum(cpu.get(h, 0.0) for h in VEHICLE_HOSTS)
    router = cpu.get("router", 0.0)
    share = 100.0 / (wall * cores)
    everything = max(cpu.get(MACHINE_ALL, 0.0), 1e-9)
    return {
        "flight_wall_s": wall,
        "cpu_pct_machine": 100.0 * cpu.get(MACHINE, 0.0) / everything,
        "steal_pct": 100.0 * cpu.get(STEAL, 0.0) / everything,
        "cpu_pct_stations": stations * share,
        "cpu_pct_vehicles": vehicles * share,
        "cpu_pct_router": router * share,
        "station_cpu_us_per_vehicle_tick": 1e6 * stations / ticks / n,
        "vehicle_cpu_us_per_tick": 1e6 * vehicles / ticks / n,
        "vehicle_pss_mb_each": run.vehicle_pss_mb / n,
    }


def propagation_rows(sizes: tuple[int, ...] = SIZES, rate_hz: float = 50.0) -> list[dict]:
    """State propagation between two hosts through the router (module docstring)."""
    router = compose_commands()["router"]
    port = router[router.index("--listen") + 1].rsplit(":", 1)[1]
    rows = []
    with tempfile.TemporaryDirectory() as tmp, VirtualHosts(["router", "publisher"]) as hosts:
        log = Path(tmp) / "router.log"
        with log.open("w") as out:
            hosts.qswarm("router", router, stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60.0
        while "ready" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
        endpoint = f"tcp/{hosts.addresses['router']}:{port}"
        env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[2])}
        for n in sizes:
            config = zenoh_config(mode="client", connect=[endpoint])
            try:
                row = measure(n, rate_hz, PROPAGATION_S, config=config,
                              endpoint="tcp/router:" + port,
                              start=lambda argv: hosts.start("publisher", argv, env=env),
                              path="2 hosts via the router")
            except Exception as exc:  # (no router, a lost publisher)
                row = {"name": f"bus latency, {rate_hz:g} Hz x {n} vehicles, 2 hosts via the "
                       "router", "error": f"not measured: {exc}"}
            rows.append(row)
    return rows


def capacity(rows: list[dict], limit_pct: float = 1.0) -> int | None:
    """The largest N of the realtime rows with at most ``limit_pct`` missed deadlines."""
    ok = [r["n_vehicles"] for r in rows if r.get("name", "").startswith("multihost/realtime")
          and r.get("completed") and r.get("missed_pct", math.inf) <= limit_pct]
    return max(ok) if ok else None

"""The compose layout flown over network namespaces: ``docker/compose.yaml``'s five services
(a Zenoh router, two vehicle hosts, two ground stations), each in its own namespace
(:class:`gcs.bench.hosts.VirtualHosts`), started with the compose file's own commands.

:func:`scaled_commands` keeps that structure for any number of vehicles and any scenario
file: the first half of the vehicles on ``vehicles-a``/``gcs-a``, the rest on
``vehicles-b``/``gcs-b``. :func:`fly_layout` starts the services, optionally kills the router
mid-flight and starts it again, waits for both stations and returns what they wrote and what
each host's processes cost (CPU time sampled from ``/proc``). The multi-host test
(``tests/e2e/test_multihost.py``) and ``qswarm bench swarm``'s multi-host rows use it; the
companion test (``tests/e2e/test_companions.py``) flies ``docker/compose.companions.yaml``
with it (its own stations, two services per host, one station killed mid-flight).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.bench.hosts import VirtualHosts, compose_commands, stop

SERVICES = ("router", "vehicles-a", "vehicles-b", "gcs-a", "gcs-b")
STATIONS = ("gcs-a", "gcs-b")
VEHICLE_HOSTS = ("vehicles-a", "vehicles-b")
#: a station's progress line (``qswarm gcs``, not on a terminal)
_PROGRESS = re.compile(r"^\s+sim\s+([0-9.]+) s", re.M)


def scaled_commands(scenario: str, n: int, env: Mapping[str, str] | None = None,
                    extra: tuple[str, ...] = ()) -> dict[str, list[str]]:
    """The compose services' commands with ``scenario`` (a name or a path) in place of the
    compose file's, ``n`` vehicles split over the two vehicle hosts and their stations (as
    compose splits its five: the first host's share first), and ``extra`` arguments for every
    vehicle host and station (e.g. ``--set`` overrides)."""
    commands = compose_commands(env)
    lists = sorted({argv[argv.index("--vehicles") + 1] for argv in commands.values()
                    if "--vehicles" in argv}, key=lambda text: int(text.split(",")[0]))
    first = -(-n // len(lists)) if len(lists) > 1 else n
    shares = [range(1, first + 1), range(first + 1, n + 1)][:len(lists)]
    new = {old: ",".join(map(str, share)) for old, share in zip(lists, shares, strict=True)}
    out = {}
    for name, argv in commands.items():
        argv = list(argv)
        if "--vehicles" in argv:
            at = argv.index("--vehicles") + 1
            argv[at] = new[argv[at]]
            argv[1] = scenario
            argv += list(extra)
        out[name] = argv
    return out


@dataclass
class LayoutRun:
    """What one flight of the layout left: each station's summary (with its exit code),
    each service's log tail, the router's starts, and CPU samples of each host's processes."""

    stations: Sequence[str] = STATIONS  #: the layout's stations
    summaries: dict[str, dict] = field(default_factory=dict)
    logs: dict[str, str] = field(default_factory=dict)
    router_starts: int = 0
    #: (seconds since the stations started, {service: CPU time [s] of its processes so far})
    cpu_samples: list[tuple[float, dict[str, float]]] = field(default_factory=list)
    flight_start_s: float | None = None  #: when both stations had reported sim time 0
    vehicle_pss_mb: float = 0.0  #: the vehicle processes' memory (PSS), at the flight start

    def failure(self) -> str | None:
        """Why the run is not a completed flight of every station (None: it is)."""
        for station in self.stations:
            s = self.summaries.get(station)
            if s is None:
                return f"{station} wrote no summary: {self.logs.get(station, '')[-1500:]}"
            if s["exit"] != 0 or not s.get("reached_target") or s.get("collisions", 1):
                return (f"{station}: exit {s['exit']}, reached {s.get('reached_target')}, "
                        f"collisions {s.get('collisions')}, {s.get('reason', 'completed')}: "
                        f"{self.logs.get(station, '')[-1500:]}")
        return None

    def cpu_between(self, t0: float, t1: float) -> dict[str, float]:
        """CPU time [s] of each service's processes from ``t0`` to ``t1`` (interpolated
        between the samples, :data:`SAMPLE_S` apart)."""
        def at(t: float, name: str) -> float:
            times = [ts for ts, _ in self.cpu_samples]
            values = [cpu.get(name, 0.0) for _, cpu in self.cpu_samples]
            return float(np.interp(t, times, values))

        names = self.cpu_samples[-1][1] if self.cpu_samples else {}
        return {name: at(t1, name) - at(t0, name) for name in names}


SAMPLE_S = 0.2  #: CPU sampling interval of :func:`fly_layout` [s]
#: :attr:`LayoutRun.cpu_samples` keys beside the services: the whole machine's busy, all and
#: stolen CPU time (every process's, this layout's or not)
MACHINE, MACHINE_ALL, STEAL = "(machine busy)", "(machine all)", "(machine steal)"


def fly_layout(folder: Path, commands: Mapping[str, list[str]], *, timeout_s: float,
               kill_router_after_sim_s: float | None = None,
               quiet_before_stations_s: float = 0.0, stations: Sequence[str] = STATIONS,
               hosts: Mapping[str, str] | None = None,
               kill_after_sim_s: tuple[str, float] | None = None) -> LayoutRun:
    """Run every service of ``commands`` in its own namespace (``hosts``: the host of each
    service, :func:`gcs.bench.hosts.compose_hosts`; services of one host share its
    namespace), cwd ``folder`` (the run folders and ``SERVICE.log`` land there), until every
    one of ``stations`` exits or ``timeout_s``; the stations start after the other services.

    ``kill_router_after_sim_s``: once the first station reports this sim time, the router is
    stopped and started again 1 s later. ``kill_after_sim_s`` (service, sim time): once the
    first station reports that sim time, the service is killed (SIGKILL) and stays down.
    ``quiet_before_stations_s``: start the stations only when
    the vehicle hosts have printed their links and the CPUs have been idle half the time for
    1 s (at most this long): many vehicle processes starting at once load the machine for a
    while."""
    folder.mkdir(parents=True, exist_ok=True)
    run = LayoutRun(stations=tuple(stations))
    host_of = {name: name for name in commands} | dict(hosts or {})
    logs = {name: (folder / f"{name}.log").open("w") for name in commands}
    try:
        with VirtualHosts(list(dict.fromkeys(host_of[n] for n in commands))) as virtual:
            def start(name: str):
                return virtual.qswarm(host_of[name], commands[name], cwd=folder,
                                      stdout=logs[name], stderr=logs[name])

            procs = {name: start(name) for name in commands if name not in stations}
            run.router_starts = 1
            if quiet_before_stations_s > 0:
                _wait_quiet(folder, procs, quiet_before_stations_s)
            procs |= {name: start(name) for name in stations}
            began = time.monotonic()
            deadline = began + timeout_s
            seen: dict[tuple[str, int], float] = {}  # (service, pid) -> CPU time so far
            killed = kill_router_after_sim_s is None
            victim, victim_sim_s = kill_after_sim_s or (None, 0.0)
            while (any(procs[s].poll() is None for s in stations)
                   and time.monotonic() < deadline):
                now = time.monotonic() - began
                for name, proc in procs.items():
                    for pid, cpu in _tree_cpu_s(proc.pid).items():
                        seen[name, pid] = max(cpu, seen.get((name, pid), 0.0))
                totals = dict.fromkeys(procs, 0.0)
                for (name, _), cpu in seen.items():
                    totals[name] += cpu
                busy, everything, steal = _cpu_ticks()
                tick = os.sysconf("SC_CLK_TCK")
                totals |= {MACHINE: busy / tick, MACHINE_ALL: everything / tick,
                           STEAL: steal / tick}
                run.cpu_samples.append((now, totals))
                if run.flight_start_s is None and all(_sim_seconds(folder, s) is not None
                                                      for s in stations):
                    run.flight_start_s = now
                    run.vehicle_pss_mb = sum(_tree_pss_mb(procs[h].pid) for h in VEHICLE_HOSTS
                                             if h in procs)
                flown_s = _sim_seconds(folder, stations[0]) or 0.0
                if victim is not None and flown_s >= victim_sim_s:
                    procs[victim].kill()
                    victim = None
                if not killed and flown_s >= kill_router_after_sim_s:
                    stop(procs["router"])
                    time.sleep(1.0)
                    procs["router"] = start("router")
                    run.router_starts += 1
                    killed = True
                time.sleep(SAMPLE_S)
            codes = {s: procs[s].poll() for s in stations}
    finally:
        for log in logs.values():
            log.close()
    run.logs = {name: (folder / f"{name}.log").read_text()[-4000:] for name in commands}
    for station in stations:
        summary = _station_folder(folder, commands[station]) / "summary.json"
        if summary.is_file() and codes[station] is not None:
            run.summaries[station] = json.loads(summary.read_text()) | {"exit": codes[station]}
    return run


def _station_folder(folder: Path, argv: list[str]) -> Path:
    return folder / argv[argv.index("--out") + 1]


def _sim_seconds(folder: Path, station: str) -> float | None:
    """The last sim time ``station`` reported in its log (None: none yet)."""
    with contextlib.suppress(OSError):
        found = _PROGRESS.findall((folder / f"{station}.log").read_text())
        if found:
            return float(found[-1])
    return None


def _wait_quiet(folder: Path, procs: dict, limit_s: float) -> None:
    deadline = time.monotonic() + limit_s

    def started(host: str) -> bool:
        with contextlib.suppress(OSError):
            return "API link" in (folder / f"{host}.log").read_text()
        return False

    while time.monotonic() < deadline:
        if all(started(h) for h in VEHICLE_HOSTS if h in procs):
            break
        time.sleep(0.5)
    while time.monotonic() < deadline:
        busy0, all0, _ = _cpu_ticks()
        time.sleep(1.0)
        busy1, all1, _ = _cpu_ticks()
        if (busy1 - busy0) <= 0.5 * max(all1 - all0, 1):
            return


def _cpu_ticks() -> tuple[int, int, int]:
    """The machine's (busy, all, stolen) CPU time so far [clock ticks]: every process's,
    this layout's or not (``/proc/stat``)."""
    fields = [int(f) for f in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return sum(fields) - fields[3] - fields[4], sum(fields), fields[7]


def _descendants(pid: int) -> list[int]:
    """``pid`` and every live process below it."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{p}/task"):
                todo += [int(c) for c in
                         Path(f"/proc/{p}/task/{task}/children").read_text().split()]
    return out


def _tree_cpu_s(pid: int) -> dict[int, float]:
    """CPU time [s] (user + system) of each live process of ``pid``'s tree."""
    out = {}
    tick = os.sysconf("SC_CLK_TCK")
    for p in _descendants(pid):
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            out[p] = (int(fields[11]) + int(fields[12])) / tick
    return out


def _tree_pss_mb(pid: int) -> float:
    """Proportional set size [MB] of ``pid``'s live process tree: its memory, the pages it
    shares with other processes counted in shares (``/proc/PID/smaps_rollup``)."""
    kb = 0
    for p in _descendants(pid):
        with contextlib.suppress(OSError, StopIteration, ValueError):
            lines = Path(f"/proc/{p}/smaps_rollup").read_text().splitlines()
            kb += int(next(line for line in lines if line.startswith("Pss:")).split()[1])
    return kb / 1e3

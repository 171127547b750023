"""``qswarm run --engine sitl``: one ``qswarm sitl`` process per vehicle and one ground
station flying them all (issue 5).

:func:`fly_sitl` picks free local ports for every vehicle's API link (any N), starts the
vehicle processes (``subprocess``: fork + exec, before the Zenoh session is opened), connects
one :class:`gcs.mavlink.client.VehicleLink` per vehicle, opens the neighbour bus and flies the
agents
with :func:`gcs.station.loop.fly_station`. Every vehicle's ground-control link goes to
``gcs_port`` (default 14550: QGroundControl there sees every vehicle). The children are always
stopped on the way out: at the end, on an error and on Ctrl-C.

In lockstep the trajectory equals the in-process engine's to the bit on what crosses MAVLink:
the vehicles' internal state is float64 and identical to the engine's; what the station (and
this run's ``trajectory.csv``) sees of it is the float32 telemetry, which the engine rounds
the same way (:func:`gcs.guidance.outer_loop.wire`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import zenoh

from gcs.bus import Bus, zenoh_config
from gcs.guidance.outer_loop import OuterLoop
from gcs.mavlink.client import LinkError, LinkTimeoutError, VehicleLink
from gcs.sim.engine import Flight
from gcs.sim.scenario import ResolvedScenario
from gcs.station.agent import Agent
from gcs.station.loop import Clock, ClockReport, fly_station
from gcs.station.scheduling import IDLE_CPUS, keep_awake
from sitl.app import API_BASE_PORT, GCS_PORT
from sitl.errors import ConfigError
from sitl.launch import reserve_udp_ports, sitl_command, warm_kernels

#: a vehicle process must send its first heartbeat within this, plus CONNECT_PER_VEHICLE_S per
#: vehicle started with it (they start at once and share the CPUs: about 1-1.5 s of CPU each)
CONNECT_TIMEOUT_S, CONNECT_PER_VEHICLE_S = 60.0, 1.0
#: How the vehicle processes are scheduled (Linux): ``batch`` (SCHED_BATCH) keeps a vehicle
#: woken by its grant from preempting the ground station that sent it (measured: without
#: it about 1 send in 7 waited ~150-200 us for a vehicle's whole tick, and case I ran 10-20 %
#: slower on 2 cores); ``normal`` leaves them as started. The default is ``batch`` in
#: lockstep, where throughput counts, and ``normal`` in realtime, where wake-up latency does.
SCHEDULING = ("batch", "normal")


def start_vehicles(
    stack: ExitStack,
    res: ResolvedScenario,
    api_urls: list[str],
    gcs_url: str,
    clock: Clock,
    speed: float = 1.0,
    log_dir: Path | None = None,
    sysids: list[int] | None = None,
    scheduling: str | None = None,
    idle_cpus: str | None = None,
) -> list[subprocess.Popen]:
    """Start one ``qswarm sitl`` process per vehicle of ``sysids`` (default all) at its
    scenario start, entered into ``stack`` (stopped when it closes), scheduled as
    ``scheduling`` says (:data:`SCHEDULING`; None: the clock's default); ``idle_cpus``
    (:data:`gcs.station.scheduling.IDLE_CPUS`; None: ``spin`` in lockstep, ``halt`` in realtime):
    ``spin`` keeps the CPUs awake while ``stack`` is open
    (:func:`gcs.station.scheduling.keep_awake`)."""
    lockstep = clock == "lockstep"
    batch = (scheduling or ("batch" if lockstep else "normal")) == "batch"
    if (idle_cpus or ("spin" if lockstep else "halt")) == "spin":
        keep_awake(stack)
    warm_kernels()  # children load the compiled kernels instead of compiling them N times
    clock_args = ["--clock", "lockstep"] if clock == "lockstep" else ["--speed", str(speed)]
    procs = []
    for sysid, api_url in zip(sysids or range(1, res.n_vehicles + 1), api_urls, strict=True):
        start = ",".join(map(str, res.scenario.starts_m[sysid - 1]))
        args = [*clock_args, f"--start={start}", "--api-url", api_url, "--gcs-url", gcs_url]
        if log_dir:
            args += ["--log-dir", str(log_dir)]
        procs.append(stack.enter_context(sitl_command(args, sysid=sysid, instance=sysid - 1)))
        if batch:
            _schedule_batch(procs[-1].pid)
    return procs


def _schedule_batch(pid: int) -> None:
    """SCHED_BATCH for process ``pid`` where the OS has it (a lower priority needs no
    privilege); elsewhere nothing."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))


def fly_sitl(
    res: ResolvedScenario,
    progress: Callable[[float, float], None] | None = None,
    *,
    log_dir: Path | None = None,
    clock: Clock = "lockstep",
    speed: float = 1.0,
    gcs_port: int = GCS_PORT,
    swarm: str = "qswarm",
    bus_config: zenoh.Config | None = None,
    scheduling: str | None = None,
    idle_cpus: str | None = None,
) -> tuple[Flight, ClockReport]:
    """Fly the scenario through N SITL processes (scheduled as ``scheduling`` says, the CPUs
    kept awake as ``idle_cpus`` says: :func:`start_vehicles`); always stops them."""
    sc = res.scenario
    sysids = list(range(1, res.n_vehicles + 1))
    loop = OuterLoop.from_scenario(res)
    with ExitStack() as stack:
        links = []  # bound before the vehicles start: their first heartbeats wait there
        for sysid, sock in zip(sysids, reserve_udp_ports(len(sysids), exclude={gcs_port}),
                               strict=True):
            port = sock.getsockname()[1]
            sock.close()  # the link binds the port at once
            links.append(stack.enter_context(VehicleLink(
                f"udpin:127.0.0.1:{port}", sysid=sysid, rate_hz=sc.outer_hz, wait=False)))
        procs = start_vehicles(
            stack,
            res,
            [f"udpout:127.0.0.1:{link.conn.port.getsockname()[1]}" for link in links],
            f"udpout:127.0.0.1:{gcs_port}",
            clock,
            speed,
            log_dir,
            scheduling=scheduling,
            idle_cpus=idle_cpus,
        )
        for link, sysid, proc in zip(links, sysids, procs, strict=True):
            try:
                link.connect(CONNECT_TIMEOUT_S + CONNECT_PER_VEHICLE_S * len(links))
            except LinkTimeoutError:
                if proc.poll() is None:
                    raise
                why = proc.stderr.read().decode(errors="replace").strip().splitlines()
                raise LinkError(
                    f"vehicle {sysid} exited with code {proc.returncode}: "
                    f"{why[-1] if why else 'no message'}"
                ) from None
        bus = stack.enter_context(
            Bus(
                bus_config or zenoh_config(),
                swarm=swarm,
                own=sysids,
                time_base="sim" if clock == "lockstep" else "wall",
            )
        )
        agents = [
            Agent(loop, i, sysid, link, bus, start)
            for i, (sysid, link, start) in enumerate(zip(sysids, links, sc.starts_m, strict=True))
        ]
        for agent in agents:
            agent.start_mission()
        return fly_station(res, agents, bus, sysids, clock=clock, speed=speed, progress=progress)


def add_vehicles_arguments(parser: argparse.ArgumentParser) -> None:
    from gcs.cli.run import add_scenario_overrides, sysid_list

    add_scenario_overrides(parser)
    parser.add_argument(
        "--vehicles",
        type=sysid_list,
        default=None,
        metavar="1,2,3",
        help="system ids to start (default: all of the scenario)",
    )
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--speed", type=float, default=1.0, help="realtime speed factor")
    parser.add_argument(
        "--api-host",
        default="127.0.0.1",
        help="where the ground station runs: vehicle I sends its API link to "
        "udpout:HOST:14540+I (default 127.0.0.1)",
    )
    parser.add_argument(
        "--api-url",
        action="append",
        default=[],
        metavar="SYSID=URL",
        help="one vehicle's API link instead, repeatable",
    )
    parser.add_argument(
        "--gcs-url",
        default=f"udpout:127.0.0.1:{GCS_PORT}",
        help=f"every vehicle's ground-control link (default udpout:127.0.0.1:{GCS_PORT})",
    )
    parser.add_argument("--log-dir", type=Path, default=None, help="tlogs and stats here")
    add_scheduling_arguments(parser)


def add_scheduling_arguments(parser: argparse.ArgumentParser) -> None:
    """``--vehicle-scheduling`` and ``--idle-cpus`` (``run`` and ``vehicles``)."""
    parser.add_argument(
        "--vehicle-scheduling",
        choices=SCHEDULING,
        default=None,
        help="Linux scheduling of the vehicle processes: batch (they do not preempt the "
        "station) or normal (default: batch in lockstep, normal in realtime)",
    )
    parser.add_argument(
        "--idle-cpus",
        choices=IDLE_CPUS,
        default=None,
        help="spin: an idle-priority spinner per CPU keeps the CPUs from halting between the "
        "processes' turns (faster lockstep on VMs); halt: leave them (default: spin in "
        "lockstep, halt in realtime)",
    )


def resolve_host(host: str, flag: str) -> str:
    """A host name as an IP address, looked up once (a UDP send to a name would look it up on
    every datagram); ConfigError if it does not resolve."""
    try:
        return socket.gethostbyname(host)
    except OSError as exc:
        raise ConfigError(flag, host, f"does not resolve ({exc})") from None


def resolve_url_host(url: str, flag: str) -> str:
    """``udpout:HOST:PORT`` / ``udpin:`` / ``tcp:`` with HOST resolved (:func:`resolve_host`);
    other connection strings unchanged."""
    kind, sep, rest = url.partition(":")
    host, sep2, port = rest.rpartition(":")
    if kind in ("udpout", "udpin", "udp", "tcp") and sep and sep2 and host:
        return f"{kind}:{resolve_host(host, flag)}:{port}"
    return url


def run_vehicles(args: argparse.Namespace) -> int:
    """``qswarm vehicles SCENARIO``: the scenario's vehicles as SITL processes, until Ctrl-C
    (or SIGTERM) or until one of them exits."""
    from gcs.cli.run import parse_sysid_urls, resolve

    res = resolve(args)
    sysids = args.vehicles or list(range(1, res.n_vehicles + 1))
    host = resolve_host(args.api_host, "--api-host")
    urls = {s: f"udpout:{host}:{API_BASE_PORT + s - 1}" for s in sysids}
    urls |= parse_sysid_urls(args.api_url, "--api-url", sysids)
    urls = {s: resolve_url_host(url, "--api-url") for s, url in urls.items()}
    args.gcs_url = resolve_url_host(args.gcs_url, "--gcs-url")
    with ExitStack() as stack:
        procs = start_vehicles(
            stack,
            res,
            [urls[s] for s in sysids],
            args.gcs_url,
            args.clock,
            args.speed,
            args.log_dir,
            sysids,
            args.vehicle_scheduling,
            args.idle_cpus,
        )
        for sysid in sysids:
            print(f"vehicle {sysid}: API link {urls[sysid]}, ground control {args.gcs_url}")
        sys.stdout.flush()
        while all(p.poll() is None for p in procs):
            time.sleep(0.2)
        gone = [s for s, p in zip(sysids, procs, strict=True) if p.poll() is not None]
        print(f"vehicles {gone} exited; stopping the others", file=sys.stderr)
    return 1

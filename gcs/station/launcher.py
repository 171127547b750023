"""``qswarm run --engine sitl``: one ``qswarm sitl`` process per vehicle and one ground
station flying them all.

:func:`fly_sitl` picks free local ports for every vehicle's API link (any N), starts the
vehicle processes (``subprocess``: fork + exec, before the Zenoh session is opened), connects
one :class:`gcs.mavlink.client.VehicleLink` per vehicle, opens the neighbour bus and flies the
agents
with :func:`gcs.station.loop.fly_station`. Every vehicle's ground-control link goes to
``gcs_port`` (default 14550: QGroundControl there sees every vehicle). Every link and the bus
are signed (:mod:`common.mavlink.signing`), with the key file given or else with a key made for
the run (:func:`run_key`). The children are always stopped on the way out: at the end, on an
error and on Ctrl-C.

In lockstep the trajectory equals the in-process engine's to the bit on what crosses MAVLink:
the vehicles' internal state is float64 and identical to the engine's; what the station (and
this run's ``trajectory.csv``) sees of it is the float32 telemetry, which the engine rounds
the same way (:func:`gcs.guidance.outer_loop.wire`).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import zenoh

from common.launch import GCS_PORT, reserve_udp_ports, sitl_command
from common.mavlink.signing import read_key_file, write_key_file
from gcs.bus import Bus, zenoh_config
from gcs.mavlink.budget import say_budget
from gcs.mavlink.client import LinkError, LinkTimeoutError, VehicleLink
from gcs.sim.engine import Flight
from gcs.sim.run_folder import TrajectoryFile
from gcs.sim.scenario import ResolvedScenario
from gcs.station.loop import Clock, ClockReport, fly_station
from gcs.station.scheduling import schedule_run
from gcs.station.takeover import bring_up
from gcs.station.watch import LOCKSTEP_LOST_AFTER_S, LOST_AFTER_S, LinkWatch
from sitl.warming import compile_kernels
from sitl.warmups import VEHICLE

#: a vehicle process must send its first heartbeat within this, plus CONNECT_PER_VEHICLE_S per
#: vehicle started with it (they start at once and share the CPUs: about 1-1.5 s of CPU each)
CONNECT_TIMEOUT_S, CONNECT_PER_VEHICLE_S = 60.0, 1.0
#: the station's MAVLink ids (VehicleLink's defaults), as ``qswarm sitl --station`` takes them
STATION_IDS = "245:190"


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
    security: list[str] | None = None,
) -> list[subprocess.Popen]:
    """Start one ``qswarm sitl`` process per vehicle of ``sysids`` (default all) at its
    scenario start, entered into ``stack`` (stopped when it closes); ``scheduling`` and
    ``idle_cpus`` as :func:`gcs.station.scheduling.schedule_run` takes them (None: the
    defaults); ``security``: the vehicles' admission and signing flags (default: commands from
    the station's 245:190 only, :func:`vehicle_security`)."""
    schedule = schedule_run(stack, clock, scheduling, idle_cpus)
    # Children load the compiled kernels instead of compiling them N times; once this version's
    # cache holds them (common.jit), this process need not load them itself.
    compile_kernels(children=(VEHICLE,))
    clock_args = ["--clock", "lockstep"] if clock == "lockstep" else ["--speed", str(speed)]
    procs = []
    for sysid, api_url in zip(sysids or range(1, res.n_vehicles + 1), api_urls, strict=True):
        start = ",".join(map(repr, res.scenario.starts_m[sysid - 1]))
        home = ",".join(map(repr, res.scenario.origin))  # (its own origin: its start there)
        args = [*clock_args, f"--start={start}", f"--home={home}", "--api-url", api_url,
                "--gcs-url", gcs_url,
                *(vehicle_security() if security is None else security)]
        if log_dir:
            args += ["--log-dir", str(log_dir)]
        # the scenario's obstacles, shown as fence exclusion circles (not enforced)
        args += ["--obstacle=" + ",".join(repr(float(v)) for v in o)
                 for o in res.scenario.obstacle_array()]
        procs.append(stack.enter_context(sitl_command(args, sysid=sysid, instance=sysid - 1)))
        schedule(procs[-1].pid)
    stack.callback(_terminate, procs)  # (runs first: every vehicle stops at once, each
    return procs  # sitl_command then waits for its own)


def vehicle_security(key_file: str | None = None, allow: list[str] = ()) -> list[str]:
    """The ``qswarm sitl`` flags of a launched vehicle: commands from the station (its
    VehicleLink's ids, 245:190) and the ``allow`` senders only, signed with ``key_file``'s key
    if given (:mod:`sitl.mavlink.admission`, :mod:`common.mavlink.signing`)."""
    out = ["--station", STATION_IDS]
    for sender in allow:
        out += ["--allow-commands-from", sender]
    if key_file is not None:
        out += ["--signing-key", str(key_file)]
    return out


def run_key(stack: ExitStack) -> Path:
    """A key file made for this run (:func:`common.mavlink.signing.write_key_file`) in a folder
    of its own that only this user can read, removed when ``stack`` closes."""
    folder = Path(tempfile.mkdtemp(prefix="qswarm-key-"))  # (mode 0700)
    stack.callback(shutil.rmtree, folder, ignore_errors=True)
    path = folder / "swarm.key"
    write_key_file(path)
    return path


def _quiet(_line: str) -> None:
    """Our own vehicles come up armable: their start-up lines are not shown."""


def _terminate(procs: list[subprocess.Popen]) -> None:
    """SIGTERM to every vehicle still running."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()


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
    leader_policy: str = "continue",
    lost_after_s: float = LOST_AFTER_S,
    lockstep_lost_after_s: float = LOCKSTEP_LOST_AFTER_S,
    signing_key: str | Path | None = None,
    signed: bool = True,
    allow_commands_from: list[str] = (),
    events: Callable[[str], None] | None = None,
    trajectory: TrajectoryFile | None = None,
) -> tuple[Flight, ClockReport]:
    """Fly the scenario through N SITL processes (scheduled as ``scheduling`` says, the CPUs
    kept awake as ``idle_cpus`` says: :func:`start_vehicles`); always stops them. A vehicle
    whose process exits mid-flight is lost (:mod:`gcs.station.membership`: the others fly on,
    ``leader_policy`` if it led); an interrupted flight raises
    :class:`gcs.station.loop.FlightInterruptedError` with what was flown. ``signing_key``: the
    key file every link and the bus sign with (None: one made for the run, :func:`run_key`;
    ``signed`` False: none, nothing signed); ``allow_commands_from``: senders besides the
    station the vehicles take commands from (:func:`vehicle_security`). The vehicles are not
    switched to a safe mode at the end: their processes are stopped."""
    sc = res.scenario
    sysids = list(range(1, res.n_vehicles + 1))
    say_budget(sc, clock == "lockstep", signed)
    with ExitStack() as stack:
        if signed and signing_key is None:
            signing_key = run_key(stack)
        key = read_key_file(signing_key) if signed else None
        links = []  # bound before the vehicles start: their first heartbeats wait there
        for sysid, sock in zip(sysids, reserve_udp_ports(len(sysids), exclude={gcs_port}),
                               strict=True):
            port = sock.getsockname()[1]
            sock.close()  # the link binds the port at once
            links.append(stack.enter_context(VehicleLink(
                f"udpin:127.0.0.1:{port}", sysid=sysid,
                rate_hz=sc.link.rate_of("telemetry_hz", sc.outer_hz), wait=False,
                signing_key=key, frame_origin=sc.origin)))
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
            security=vehicle_security(signing_key if signed else None,
                                      list(allow_commands_from)),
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
                key=key,
            )
        )
        res, agents = bring_up(res, dict(zip(sysids, links, strict=True)), bus,
                               lockstep=clock == "lockstep", say=_quiet)
        watches = {sysid: LinkWatch(link, proc, lost_after_s, lockstep_lost_after_s)
                   for sysid, link, proc in zip(sysids, links, procs, strict=True)}
        return fly_station(res, agents, bus, sysids, clock=clock, speed=speed, progress=progress,
                           watches=watches, leader_policy=leader_policy,
                           lost_after_s=lost_after_s,
                           lockstep_lost_after_s=lockstep_lost_after_s, safe_mode=None,
                           trajectory=trajectory,
                           **({"events": events} if events else {}))

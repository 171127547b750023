"""The start-ups of ``qswarm vehicles``, ``qswarm gcs`` and ``qswarm run --engine sitl``, all
from one :class:`gcs.station.options.Options`.

:func:`start_vehicles` starts ``qswarm sitl`` processes (``subprocess``: fork + exec, before
the Zenoh session is opened); the station is the neighbour bus (:func:`open_bus`) and
:func:`fly_links` (:func:`gcs.station.takeover.bring_up`,
:func:`gcs.station.loop.fly_station`); :func:`fly_gcs` connects it to vehicles that run
elsewhere and :func:`fly_sitl` to vehicles it starts itself, on free local ports for every
vehicle's API link (any N), every ground-control link to ``options.gcs_port`` (default 14550:
QGroundControl there sees every vehicle). There every link and the bus are signed
(:mod:`common.mavlink.signing`), with the key file given or else with a key made for the run
(:func:`run_key`), and the children are always stopped on the way out: at the end, on an
error and on Ctrl-C.

In lockstep the trajectory equals the in-process engine's to the bit on what crosses MAVLink:
the vehicles' internal state is float64 and identical to the engine's; what the station (and
this run's ``trajectory.csv``) sees of it is the float32 telemetry, which the engine rounds
the same way (:func:`gcs.guidance.outer_loop.wire`).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

from common.launch import reserve_udp_ports, sitl_command
from common.mavlink.signing import read_key_file, write_key_file
from gcs.bus import Bus, zenoh_config
from gcs.mavlink.budget import say_budget
from gcs.mavlink.client import LinkError, LinkTimeoutError, VehicleLink
from gcs.mavlink.startup import leave_safe, say_stderr
from gcs.sim.engine import Flight
from gcs.sim.run_folder import TrajectoryFile
from gcs.sim.scenario import ResolvedScenario
from gcs.station.loop import ClockReport, fly_station
from gcs.station.options import DEFAULTS, Options
from gcs.station.scheduling import schedule_run
from gcs.station.takeover import bring_up
from gcs.station.watch import LinkWatch
from sitl.warming import compile_kernels
from sitl.warmups import VEHICLE

#: a vehicle process must send its first heartbeat within this, plus CONNECT_PER_VEHICLE_S per
#: vehicle started with it (they start at once and share the CPUs: about 1-1.5 s of CPU each)
CONNECT_TIMEOUT_S, CONNECT_PER_VEHICLE_S = 60.0, 1.0
#: the station's MAVLink ids (VehicleLink's defaults), as ``qswarm sitl --station`` takes them
STATION_IDS = "245:190"


def start_vehicles(stack: ExitStack, res: ResolvedScenario, api_urls: list[str], gcs_url: str,
                   options: Options = DEFAULTS,
                   sysids: list[int] | None = None) -> list[subprocess.Popen]:
    """Start one ``qswarm sitl`` process per vehicle of ``sysids`` (default all) at its
    scenario start, entered into ``stack`` (stopped when it closes), on ``options``' clock,
    scheduled as its ``scheduling`` and ``idle_cpus`` say
    (:func:`gcs.station.scheduling.schedule_run`), taking commands and signing as
    :func:`vehicle_security` says."""
    schedule = schedule_run(stack, options.lockstep, options.scheduling, options.idle_cpus)
    # Children load the compiled kernels instead of compiling them N times; once this version's
    # cache holds them (common.jit), this process need not load them itself.
    compile_kernels(children=(VEHICLE,))
    shared = ["--clock", "lockstep"] if options.lockstep else ["--speed", str(options.speed)]
    shared += vehicle_security(options)
    if options.log_dir:
        shared += ["--log-dir", str(options.log_dir)]
    # the scenario's obstacles, shown as fence exclusion circles (not enforced)
    shared += ["--obstacle=" + ",".join(repr(float(v)) for v in o)
               for o in res.scenario.obstacle_array()]
    home = ",".join(map(repr, res.scenario.origin))  # (its own origin: its start there)
    procs = []
    for sysid, api_url in zip(sysids or range(1, res.n_vehicles + 1), api_urls, strict=True):
        start = ",".join(map(repr, res.scenario.starts_m[sysid - 1]))
        args = [f"--start={start}", f"--home={home}", "--api-url", api_url,
                "--gcs-url", gcs_url, *shared]
        procs.append(stack.enter_context(sitl_command(args, sysid=sysid, instance=sysid - 1)))
        schedule(procs[-1].pid)
    stack.callback(_terminate, procs)  # (runs first: every vehicle stops at once, each
    return procs  # sitl_command then waits for its own)


def vehicle_security(options: Options) -> list[str]:
    """The ``qswarm sitl`` flags of a launched vehicle: commands from the station (its
    VehicleLink's ids, 245:190) and ``options.allow_commands_from`` only, signed with the key
    of ``options.signing_key`` if given and ``options.signed`` (:mod:`sitl.mavlink.admission`,
    :mod:`common.mavlink.signing`)."""
    out = ["--station", STATION_IDS]
    for sender in options.allow_commands_from:
        out += ["--allow-commands-from", sender]
    if options.signed and options.signing_key is not None:
        out += ["--signing-key", str(options.signing_key)]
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


def fly_sitl(res: ResolvedScenario, options: Options = DEFAULTS,
             progress: Callable[[float, float], None] | None = None, *,
             events: Callable[[str], None] | None = None,
             trajectory: TrajectoryFile | None = None) -> tuple[Flight, ClockReport]:
    """``qswarm run --engine sitl``: the vehicles of ``qswarm vehicles``
    (:func:`start_vehicles`, API links to free local ports) flown by the station of ``qswarm
    gcs`` (:func:`fly_links`), in this process; the vehicles are always stopped at the end
    (not switched to a safe mode). A vehicle whose process exits mid-flight is lost
    (:mod:`gcs.station.membership`); an interrupted flight raises
    :class:`gcs.station.loop.FlightInterruptedError` with what was flown. Every link and the
    bus sign with ``options.signing_key`` (None: a key made for the run, :func:`run_key`;
    ``options.signed`` False: nothing signed)."""
    sc = res.scenario
    sysids = list(range(1, res.n_vehicles + 1))
    say_budget(sc, options.lockstep, options.signed)
    with ExitStack() as stack:
        if options.signed and options.signing_key is None:
            options = replace(options, signing_key=run_key(stack))
        key = read_key_file(options.signing_key) if options.signed else None
        links = []  # bound before the vehicles start: their first heartbeats wait there
        for sysid, sock in zip(sysids, reserve_udp_ports(len(sysids), exclude={options.gcs_port}),
                               strict=True):
            port = sock.getsockname()[1]
            sock.close()  # the link binds the port at once
            links.append(stack.enter_context(VehicleLink(
                f"udpin:127.0.0.1:{port}", sysid=sysid,
                rate_hz=sc.link.rate_of("telemetry_hz", sc.outer_hz), wait=False,
                signing_key=key, frame_origin=sc.origin)))
        procs = start_vehicles(
            stack, res, [f"udpout:127.0.0.1:{link.conn.port.getsockname()[1]}" for link in links],
            f"udpout:127.0.0.1:{options.gcs_port}", options)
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
        watches = {sysid: LinkWatch(link, proc, options.lost_after_s,
                                    options.lockstep_lost_after_s)
                   for sysid, link, proc in zip(sysids, links, procs, strict=True)}
        bus = open_bus(stack, options, sysids, key)
        return fly_links(res, options, dict(zip(sysids, links, strict=True)), bus,
                         watches=watches, say=_quiet, safe_mode=None, progress=progress,
                         events=events, trajectory=trajectory)


def fly_gcs(res: ResolvedScenario, options: Options, urls: dict[int, str], own: list[int],
            key: bytes | None, *, pinned: dict[int, bytes] | None = None, rearm: bool = False,
            progress: Callable[[float, float], None] | None = None,
            trajectory: TrajectoryFile | None = None) -> tuple[Flight, ClockReport]:
    """``qswarm gcs``: connect to the vehicles of ``own`` at ``urls`` (each one's positions
    mapped into the scenario frame from its own origin) and fly them (:func:`fly_links`); the
    other vehicles fly elsewhere. The bus is opened first: the other stations' sessions find
    this one while its vehicles are connected. A vehicle that cannot start raises LinkError,
    the ones that took off left holding."""
    sc = res.scenario
    say_budget(sc, options.lockstep, key is not None)
    with ExitStack() as stack:
        bus = open_bus(stack, options, own, key, pinned)
        links: dict = {}
        try:
            for sysid in own:
                print(f"vehicle {sysid}: waiting for its heartbeat on {urls[sysid]}",
                      file=sys.stderr)
                links[sysid] = stack.enter_context(VehicleLink(
                    urls[sysid], sysid=sysid,
                    rate_hz=sc.link.rate_of("telemetry_hz", sc.outer_hz), timeout=60.0,
                    signing_key=key, frame_origin=sc.origin,
                    heartbeat_s=None if options.lockstep else 1.0))
            return fly_links(res, options, links, bus, rearm=rearm, progress=progress,
                             trajectory=trajectory)
        except LinkError:
            leave_safe(list(links.values()))
            raise


def open_bus(stack: ExitStack, options: Options, own: list[int], key: bytes | None,
             pinned: dict[int, bytes] | None = None) -> Bus:
    """The neighbour bus of a station speaking for the vehicles ``own`` (``pinned``:
    :mod:`gcs.bus.stations`), entered into ``stack``."""
    return stack.enter_context(Bus(options.bus_config or zenoh_config(), swarm=options.swarm,
                                   own=own, time_base="sim" if options.lockstep else "wall",
                                   key=key, pinned=pinned))


def fly_links(res: ResolvedScenario, options: Options, links: dict, bus: Bus, *,
              watches: dict[int, LinkWatch] | None = None, rearm: bool = False,
              say: Callable[[str], None] = say_stderr, safe_mode: str | None = "hold",
              progress: Callable[[float, float], None] | None = None,
              events: Callable[[str], None] | None = None,
              trajectory: TrajectoryFile | None = None) -> tuple[Flight, ClockReport]:
    """The station of ``qswarm run`` and ``qswarm gcs``: :func:`gcs.station.takeover.bring_up`
    of the vehicles of ``links`` (sysid -> connected link) on ``bus`` (:func:`open_bus`), then
    :func:`gcs.station.loop.fly_station` to the end of the mission."""
    sysids = list(range(1, res.n_vehicles + 1))
    res, agents = bring_up(res, links, bus, lockstep=options.lockstep, rearm=rearm, say=say)
    return fly_station(res, agents, bus, sysids, clock=options.clock, speed=options.speed,
                       progress=progress, watches=watches, leader_policy=options.leader_policy,
                       lost_after_s=options.lost_after_s,
                       lockstep_lost_after_s=options.lockstep_lost_after_s,
                       safe_mode=safe_mode, trajectory=trajectory,
                       **({"events": events} if events else {}))

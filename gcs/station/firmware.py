"""``qswarm run --autopilot px4|ardupilot``: the paper's Qdrone flown by real autopilot
firmware, one firmware instance and one face (:mod:`sitl.faces`) per vehicle.

The firmware is found through an environment variable (:func:`find_firmware`):
``ARDUPILOT_SITL`` names ArduCopter's SITL binary (its ``copter.parm`` beside it, or
``ARDUPILOT_PARM``), ``PX4_SITL_BUNDLE`` a PX4 SITL bundle (``px4_sitl_*.tar.gz``: ``bin/px4``
and its ``etc/``, unpacked into a temporary folder, :func:`px4_bundle`). Every instance gets
its own working folder and only free ports: ArduCopter's SERIAL0 is a UDP client of the
station's port, or its own default, a TCP server on 5760 + 10 I, or a serial port (SERIAL1/2
to free ports nobody reads; its instance number ``-I`` is chosen so that its RC input port
5501 + 10 I, its TCP port 5760 + 10 I and its JSON physics port 9002 + 10 I are free); PX4's
start-up script for MAVLink is rewritten in the unpacked copy so that the instance opens its
API link alone, on the ports given, with the system id given.

:func:`gcs.station.fleet.fly_fleet` starts, per vehicle of the scenario, the face
(``--speed``: the face's
clock, which is the firmware's, at most wall time x speed) and the firmware at the vehicle's
start point (its geodetic home from the scenario's origin) with the Qdrone's parameters
(``configs/ardupilot/qdrone.parm``; ``configs/px4/qdrone.params``), and flies them with the
station ``qswarm gcs`` runs (:func:`gcs.station.takeover.bring_up`,
:func:`gcs.station.loop.fly_station`) on the wall clock, or in lockstep on the fleet clock
(:class:`gcs.station.fleet.FaceClocks`: the station grants each face a sim time over a
loopback UDP side channel and the face runs its firmware exactly that far). The run
folder gets each firmware's own logs (:func:`keep_logs`) and the leader's step response
beside the paper's inner loop (:func:`write_leader_step_response`).
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from common.config import CONFIG_ROOT
from common.errors import ConfigError
from common.launch import free_udp_port, free_udp_ports, port_is_free
from gcs.mavlink.errors import LinkError
from gcs.sim.engine import Flight
from gcs.sim.scenario import ResolvedScenario
from sitl.faces.ardupilot import BASE_PORT as JSON_BASE_PORT
from sitl.faces.process import listening_line
from sitl.faces.px4 import BASE_PORT as PX4_SIM_BASE_PORT

#: the environment variable that finds each firmware
FIRMWARE_VARIABLES = {"ardupilot": "ARDUPILOT_SITL", "px4": "PX4_SITL_BUNDLE"}
#: the Qdrone's ArduCopter parameters (loaded after copter.parm for the JSON physics face)
QDRONE_PARM = CONFIG_ROOT / "ardupilot" / "qdrone.parm"
#: ArduCopter SITL's SERIAL0 by default: a TCP server on this port + 10 * instance
ARDUPILOT_TCP_BASE = 5760
_ARDUPILOT_RC_BASE = 5501  # its RC input (UDP) port + 10 * instance
ARDUPILOT_MAX_INSTANCE = 255  #: ArduPilot's largest instance number (a uint8)
#: wait this long for a face to listen (its kernels load or, the first time, compile) [s]
FACE_READY_S = 300.0
#: wait this long for a firmware's first heartbeat, and for its AUTOPILOT_VERSION [s]
CONNECT_S, VERSION_S = 120.0, 10.0

#: PX4's MAVLink start-up (etc/init.d-posix/px4-rc.mavlink) in the unpacked copy: the API
#: link alone, on the ports the launcher gives (environment variables); the system id is set
#: before the commander starts (``PX4_PARAM_MAV_SYS_ID``: a later change leaves the
#: commander deaf to commands addressed to the new id)
PX4_RC_MAVLINK = """#!/bin/sh
# qswarm: one API link on the ports the launcher chose.
mavlink start -x -u $QSWARM_PX4_PORT_LOCAL -r 4000000 -f -m onboard -o $QSWARM_PX4_PORT_REMOTE
"""


def firmware_paths(autopilot: str) -> tuple[Path | None, str]:
    """``(path, why)``: the firmware of ``autopilot`` (``ardupilot``: the arducopter binary;
    ``px4``: the bundle) as its variable of :data:`FIRMWARE_VARIABLES` names it, and ``""``;
    or None and why not (a sentence naming the variable)."""
    var = FIRMWARE_VARIABLES[autopilot]
    value = os.environ.get(var)
    what = ("ArduCopter's SITL binary (arducopter, with copter.parm beside it or "
            "ARDUPILOT_PARM)" if autopilot == "ardupilot" else "a PX4 SITL bundle "
            "(px4_sitl_*.tar.gz)")
    if not value:
        return None, f"{var} is not set: set it to {what}"
    path = Path(value)
    if not path.is_file():
        return None, f"{var}={value}: no such file: set it to {what}"
    if autopilot == "ardupilot" and not ardupilot_parm(path).is_file():
        return None, (f"{var}={value}: no copter.parm beside it (or set ARDUPILOT_PARM to "
                      "ArduPilot's Tools/autotest/default_params/copter.parm)")
    return path, ""


def find_firmware(autopilot: str) -> Path:
    """The firmware of ``autopilot`` (:func:`firmware_paths`); :class:`ConfigError` naming
    its variable if it is absent."""
    path, why = firmware_paths(autopilot)
    if path is None:
        raise ConfigError("--autopilot", autopilot, why)
    return path


def ardupilot_parm(binary: Path) -> Path:
    """ArduCopter's SITL parameters: ``ARDUPILOT_PARM``, else ``copter.parm`` beside it."""
    return Path(os.environ.get("ARDUPILOT_PARM", binary.parent / "copter.parm"))


def check_fleet(autopilot: str, engine: str) -> None:
    """What ``qswarm run --autopilot`` needs before anything starts: firmware flies through
    the station (``--engine sitl``, either clock) and is found (:func:`find_firmware`);
    :class:`ConfigError` otherwise."""
    if autopilot == "qswarm":
        return
    if engine != "sitl":
        raise ConfigError("--engine", engine, f"--autopilot {autopilot} flies through the "
                          "station: --engine sitl")
    find_firmware(autopilot)


def ardupilot_instance_number() -> int:
    """An instance number ``-I`` whose RC input port (UDP 5501 + 10 I), SERIAL0 TCP port
    (5760 + 10 I) and JSON physics port (UDP 9002 + 10 I) are free now; below 256
    (ArduPilot keeps its instance in a byte: ``-I 307`` is instance 51)."""
    for _ in range(200):
        i = random.randrange(10, ARDUPILOT_MAX_INSTANCE + 1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as physics, \
                socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp, \
                contextlib.suppress(OSError):
            udp.bind(("0.0.0.0", _ARDUPILOT_RC_BASE + 10 * i))
            physics.bind(("127.0.0.1", JSON_BASE_PORT + 10 * i))
            tcp.bind(("0.0.0.0", ARDUPILOT_TCP_BASE + 10 * i))
            return i
    raise RuntimeError("no free ArduCopter instance number")


def px4_instance_number() -> int:
    """A PX4 instance number whose lock socket (``px4-sock-N`` in the temp folder) and
    simulator port (TCP 4560 + N) are free."""
    for _ in range(200):
        i = random.randrange(100, 1000)
        if not (Path(tempfile.gettempdir()) / f"px4-sock-{i}").exists() \
                and port_is_free(PX4_SIM_BASE_PORT + i, socket.SOCK_STREAM):
            return i
    raise RuntimeError("no free PX4 instance number")


def log_tails(workdir: Path, *names: str, lines: int = 25) -> str:
    """The last ``lines`` lines of each log ``names`` in ``workdir`` (what a failure shows)."""
    out = []
    for name in names:
        path = workdir / name
        text = path.read_text(errors="replace").splitlines()[-lines:] if path.is_file() else []
        out.append(f"--- {path} (last {len(text)} lines)\n" + "\n".join(text))
    return "\n".join(out)


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, wait_s: float = 5.0) -> None:
    """Send ``sig`` to ``proc`` if it runs; kill it if it has not exited ``wait_s`` later."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        try:
            proc.wait(wait_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def arducopter(workdir: Path, sysid: int, home: tuple, port: int | None,
               speedup: float = 1.0, serial0: str | None = None,
               instance: int | None = None, model: str = "quad",
               parms: tuple[Path, ...] = ()) -> Iterator[subprocess.Popen]:
    """One ArduCopter SITL quad (:func:`find_firmware`) with system id ``sysid`` standing at
    ``home`` (lat, lon, alt AMSL, heading), its MAVLink on SERIAL0 sent to UDP
    ``127.0.0.1:port``, or else on ``serial0`` (an ArduPilot device string, e.g.
    ``uart:/dev/pts/3:115200``), or with both None on its default, a TCP server on
    ``ARDUPILOT_TCP_BASE + 10 * instance`` (``instance`` None:
    :func:`ardupilot_instance_number`); its physics ``model`` (its own ``quad``, or
    ``JSON:127.0.0.1`` for a JSON physics face), ``parms`` loaded after copter.parm; its
    output in ``workdir/arducopter.log``; stopped at exit."""
    binary = find_firmware("ardupilot")
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "id.parm").write_text(f"MAV_SYSID {sysid}\n")
    spare = free_udp_ports(2)
    if port is not None:
        serial0 = f"udpclient:127.0.0.1:{port}"
    defaults = ",".join(str(p) for p in (ardupilot_parm(binary), *parms, workdir / "id.parm"))
    cmd = [str(binary), "--model", model, "--speedup", f"{speedup:g}", "-I",
           str(ardupilot_instance_number() if instance is None else instance), "-w",
           "--defaults", defaults,
           "--home", ",".join(f"{v:.9f}" if k < 2 else f"{v:g}" for k, v in enumerate(home)),
           *(("--serial0", serial0) if serial0 else ()),
           "--serial1", f"udpclient:127.0.0.1:{spare[0]}",
           "--serial2", f"udpclient:127.0.0.1:{spare[1]}"]
    log = open(workdir / "arducopter.log", "wb")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen(cmd, cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        stop(proc)
        log.close()


@contextlib.contextmanager
def px4_bundle() -> Iterator[Path]:
    """The PX4 bundle (:func:`find_firmware`) unpacked into a temporary folder, its MAVLink
    start-up rewritten (:data:`PX4_RC_MAVLINK`); the folder of ``bin/px4``."""
    bundle = find_firmware("px4")
    with tempfile.TemporaryDirectory(prefix="qswarm-px4-") as tmp, tarfile.open(bundle) as tar:
        tar.extractall(tmp, filter="tar")
        root = next(Path(tmp).glob("*/bin/px4")).parents[1]
        (root / "etc/init.d-posix/px4-rc.mavlink").write_text(PX4_RC_MAVLINK)
        yield root


@contextlib.contextmanager
def px4(root: Path, workdir: Path, sysid: int, home: tuple, port: int,
        speed: float = 1.0, instance: int | None = None,
        face_params: dict[str, str] | None = None) -> Iterator[subprocess.Popen]:
    """One PX4 quad (``root``: :func:`px4_bundle`) with system id ``sysid`` at ``home``
    (lat, lon, alt AMSL), its API link sending to UDP ``127.0.0.1:port``: SIH (its own
    physics), or with ``face_params`` airframe 10016 with those parameters, flown by a
    simulator face on TCP 4560 + ``instance``; its output in ``workdir/px4.log``; stopped at
    exit (SIGINT, its socket removed)."""
    workdir.mkdir(parents=True, exist_ok=True)
    instance = px4_instance_number() if instance is None else instance
    env = os.environ | {
        "PX4_HOME_LAT": f"{home[0]:.9f}", "PX4_HOME_LON": f"{home[1]:.9f}",
        "PX4_HOME_ALT": f"{home[2]:g}", "PX4_SIM_SPEED_FACTOR": f"{speed:g}",
        "PX4_PARAM_MAV_SYS_ID": str(sysid), "QSWARM_PX4_PORT_LOCAL": str(free_udp_port()),
        "QSWARM_PX4_PORT_REMOTE": str(port)}
    if face_params is None:
        cmd = [str(root / "run_sih.sh"), str(instance), str(workdir)]
    else:
        cmd = [str(root / "bin/px4"), "-d", "-i", str(instance), "-w", str(workdir),
               str(root / "etc")]
        env |= {"PX4_SYS_AUTOSTART": "10016"}
        env |= {f"PX4_PARAM_{k}": v for k, v in face_params.items()}
    log = open(workdir / "px4.log", "wb")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen(cmd, env=env, cwd=workdir, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        yield proc
    finally:
        stop(proc, signal.SIGINT, 10.0)
        log.close()
        with contextlib.suppress(OSError):
            (Path(tempfile.gettempdir()) / f"px4-sock-{instance}").unlink()


@contextlib.contextmanager
def firmware_face(workdir: Path, face: str, instance: int, *args: str,
                  serial: str | None = None) -> Iterator[Path]:
    """The Qdrone's ``face`` (``ardupilot``: ``python -m sitl.faces.ardupilot``, listening on
    UDP 9002 + 10 I; ``px4``: ``python -m sitl.faces.px4``, on TCP 4560 + I, or with
    ``serial`` on that serial port, HITL) for firmware instance ``instance``, with ``args``;
    its output in ``workdir/face.log``; listening (it said so, :func:`listening_line`;
    serial: the port open) when this yields
    the path of its true trajectory (``workdir/trajectory.csv``); stopped at exit. A face
    that exits or is not listening within :data:`FACE_READY_S` is a :class:`LinkError`
    carrying its log's last lines."""
    workdir.mkdir(parents=True, exist_ok=True)
    trajectory = workdir / "trajectory.csv"
    face_log = workdir / "face.log"
    port, kind = ((JSON_BASE_PORT + 10 * instance, socket.SOCK_DGRAM) if face == "ardupilot"
                  else (PX4_SIM_BASE_PORT + instance, socket.SOCK_STREAM))
    if serial is None:
        said = listening_line(kind, port)
    else:
        args = (*args, "--serial", serial)
        said = f"HITL over {serial.split(',')[0]}"
    log = open(face_log, "wb")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen([sys.executable, "-m", f"sitl.faces.{face}", "--instance",
                             str(instance), "--trajectory", str(trajectory), *args],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        end = time.monotonic() + FACE_READY_S
        while said not in face_log.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > end:
                state = (f"exited with code {proc.returncode}" if proc.poll() is not None
                         else f"not listening within {FACE_READY_S:g} s")
                raise LinkError(f"the {face} face {state}\n{log_tails(workdir, 'face.log')}")
            time.sleep(0.05)
        yield trajectory
    finally:
        stop(proc)
        log.close()


@dataclass(frozen=True)
class FirmwareVehicle:
    """One vehicle of a fleet: its firmware process, working folder and face trajectory."""

    sysid: int
    proc: subprocess.Popen
    workdir: Path
    trajectory: Path
    log: str  #: the firmware's console log in ``workdir``


def start_vehicle(stack: ExitStack, autopilot: str, sysid: int, home: tuple, port: int,
                  speed: float, workdir: Path, root: Path | None = None,
                  clock_port: int | None = None) -> FirmwareVehicle:
    """Start ``autopilot``'s face and then its firmware (PX4: from the unpacked ``root``)
    with system id ``sysid`` at ``home`` (lat, lon, alt AMSL), its MAVLink sent to UDP
    ``127.0.0.1:port``, both at ``speed`` times real time at most (``clock_port``: the face
    takes the station's fleet clock there, :class:`gcs.station.fleet.FaceClocks`), entered
    into ``stack``."""
    pace = ("--speed", f"{speed:g}",
            *(("--clock-port", str(clock_port)) if clock_port is not None else ()))
    if autopilot == "px4":
        from sitl.faces.px4 import px4_parameters

        instance = px4_instance_number()
        trajectory = stack.enter_context(firmware_face(
            workdir, "px4", instance, "--home", ",".join(map(repr, home)), *pace))
        proc = stack.enter_context(px4(root, workdir, sysid, home, port, speed, instance,
                                       face_params=px4_parameters(home)))
        return FirmwareVehicle(sysid, proc, workdir, trajectory, "px4.log")
    instance = ardupilot_instance_number()
    trajectory = stack.enter_context(firmware_face(workdir, "ardupilot", instance, *pace))
    proc = stack.enter_context(arducopter(workdir, sysid, (*home, 0.0), port, speed,
                                          instance=instance, model="JSON:127.0.0.1",
                                          parms=(QDRONE_PARM,)))
    return FirmwareVehicle(sysid, proc, workdir, trajectory, "arducopter.log")


def keep_logs(vehicles: list[FirmwareVehicle], folder: Path) -> list[str]:
    """Copy each vehicle's firmware logs (PX4: its ULogs under ``log/``; ArduPilot: its
    dataflash logs ``logs/*.BIN``), the firmware's console log, the face's and the face's
    true trajectory (``trajectory.csv``: t,x,y,z ENU from the vehicle's start) into
    ``folder/firmware/vehicleN/``; the copies' paths relative to ``folder``."""
    kept = []
    for v in vehicles:
        into = folder / "firmware" / f"vehicle{v.sysid}"
        into.mkdir(parents=True, exist_ok=True)
        logs = [*sorted(v.workdir.glob("log/**/*.ulg")), *sorted(v.workdir.glob("logs/*.BIN")),
                v.workdir / v.log, v.workdir / "face.log", v.trajectory]
        for path in logs:
            if path.is_file():
                shutil.copy2(path, into / path.name)
                kept.append(str((into / path.name).relative_to(folder)))
    return kept


def write_leader_step_response(folder: Path, autopilot: str, res: ResolvedScenario,
                               leader: FirmwareVehicle, flight: Flight, start_s: float,
                               end_s: float) -> None:
    """The leader's step response (:func:`sitl.faces.step_response.write_step_response`)
    from its face's true trajectory: the take-off to its take-off point, then the mission's
    target from the first tick of ``flight`` past its take-off phase until ``end_s``,
    beside the paper's inner loop given the same commands. ``start_s`` and ``end_s`` are
    the firmware's sim times at the flight's first tick and at its end; the station's clock
    and the firmware's both run at the same speed over the wall clock, so the mission began
    at ``start_s`` plus the station's time from its first tick to that tick."""
    import numpy as np

    from gcs.guidance.outer_loop import TAKEOFF, OuterLoop
    from sitl.faces.step_response import write_step_response
    from sitl.model.params import load_vehicle

    sc = res.scenario
    start = np.asarray(sc.starts_m[leader.sysid - 1], float)
    takeoff = OuterLoop.from_scenario(res).takeoff[leader.sysid - 1] - start
    target = np.asarray(sc.mission.target_m, float) - start
    moving = np.flatnonzero(flight.phases[:, leader.sysid - 1] != TAKEOFF)
    mission_s = start_s + (float(flight.t_s[moving[0]] - flight.t_s[0]) if moving.size else 0.0)
    write_step_response(folder, f"{autopilot} vehicle {leader.sysid}", leader.trajectory,
                        [(0.0, tuple(takeoff)), (mission_s, tuple(target))], end_s,
                        load_vehicle("qdrone"))


def firmware_version(link) -> str:
    """The firmware's version from its AUTOPILOT_VERSION (asked for once a second, for
    :data:`VERSION_S`); ``"unknown"`` if it never answers."""
    from pymavlink.dialects.v20 import common as m

    end = time.monotonic() + VERSION_S
    while link.version is None and time.monotonic() < end:
        link.request(m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        asked = time.monotonic()
        while link.version is None and time.monotonic() - asked < 1.0:
            link.poll(0.1)
    return link.version or "unknown"

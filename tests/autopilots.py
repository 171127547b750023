"""Real autopilots for the tests: ArduCopter SITL and PX4 SIH instances on free ports.

The binaries are test partners, not part of qswarm: ``ARDUPILOT_SITL`` names ArduCopter's
SITL binary (its ``copter.parm`` beside it, or ``ARDUPILOT_PARM``), ``PX4_SITL_BUNDLE`` the
PX4 SIH bundle (``px4_sitl_sih.tar.gz``, unpacked into a temporary folder); their defaults are
the shared tools folder beside the repository. A test that needs one skips, saying which
variable to set, where it is absent.

Every instance gets its own working folder and only OS-chosen free ports: ArduCopter's
SERIAL0 is a UDP client of the station's port, or its own default, a TCP server on
5760 + 10 I, or a serial port (SERIAL1/2 to free ports nobody reads; its instance number ``-I``
is chosen so that its RC input port 5501 + 10 I and its TCP port 5760 + 10 I are free); PX4's
start-up script for MAVLink is rewritten in the unpacked copy so that the instance opens its
API link alone, on ports given by the test, with the system id given by the test.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.launch import REPO, free_udp_port, free_udp_ports, port_is_free
from sitl.faces.ardupilot import BASE_PORT as JSON_BASE_PORT
from sitl.faces.px4 import BASE_PORT as PX4_SIM_BASE_PORT
from tests.waiting import wait_for, wait_until  # noqa: F401 (the autopilot tests poll with it)

ARDUPILOT = Path(os.environ.get("ARDUPILOT_SITL", REPO / "../shared/tools/ardupilot/arducopter"))
ARDUPILOT_PARM = Path(os.environ.get("ARDUPILOT_PARM", ARDUPILOT.parent / "copter.parm"))
PX4_BUNDLE = Path(os.environ.get("PX4_SITL_BUNDLE",
                                 REPO / "../shared/tools/px4/px4_sitl_sih.tar.gz"))

needs_ardupilot = pytest.mark.skipif(
    not (ARDUPILOT.is_file() and ARDUPILOT_PARM.is_file()),
    reason=f"ArduCopter SITL not found at {ARDUPILOT} (set ARDUPILOT_SITL to its arducopter "
    "binary, with copter.parm beside it or ARDUPILOT_PARM)")
needs_px4 = pytest.mark.skipif(
    not PX4_BUNDLE.is_file(),
    reason=f"PX4 SIH bundle not found at {PX4_BUNDLE} (set PX4_SITL_BUNDLE to "
    "px4_sitl_sih.tar.gz)")

#: PX4's MAVLink start-up (etc/init.d-posix/px4-rc.mavlink) in the tests' copy: the API link
#: alone, on the ports the test gives (environment variables); the system id is set before
#: the commander starts (``PX4_PARAM_MAV_SYS_ID``: a later change leaves the commander deaf to
#: commands addressed to the new id)
PX4_RC_MAVLINK = """#!/bin/sh
# qswarm tests: one API link on the ports the test chose.
mavlink start -x -u $QSWARM_PX4_PORT_LOCAL -r 4000000 -f -m onboard -o $QSWARM_PX4_PORT_REMOTE
"""


#: ArduCopter SITL's SERIAL0 by default: a TCP server on this port + 10 * instance
ARDUPILOT_TCP_BASE = 5760
_ARDUPILOT_RC_BASE = 5501  # its RC input (UDP) port + 10 * instance
#: the Qdrone's ArduCopter parameters (loaded after copter.parm for the JSON physics face)
QDRONE_PARM = REPO / "configs/ardupilot/qdrone.parm"


def ardupilot_instance_number() -> int:
    """An instance number ``-I`` whose RC input port (UDP 5501 + 10 I), SERIAL0 TCP port
    (5760 + 10 I) and JSON physics port (UDP 9002 + 10 I) are free now."""
    for _ in range(200):
        i = random.randrange(10, 400)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as physics, \
                socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp, \
                contextlib.suppress(OSError):
            udp.bind(("0.0.0.0", _ARDUPILOT_RC_BASE + 10 * i))
            physics.bind(("127.0.0.1", JSON_BASE_PORT + 10 * i))
            tcp.bind(("0.0.0.0", ARDUPILOT_TCP_BASE + 10 * i))
            return i
    raise RuntimeError("no free ArduCopter instance number")


def log_tails(workdir: Path, *names: str, lines: int = 25) -> str:
    """The last ``lines`` lines of each log ``names`` in ``workdir`` (what a failure shows)."""
    out = []
    for name in names:
        path = workdir / name
        text = path.read_text(errors="replace").splitlines()[-lines:] if path.is_file() else []
        out.append(f"--- {path} (last {len(text)} lines)\n" + "\n".join(text))
    return "\n".join(out)


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, wait_s: float = 5.0) -> None:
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
    """One ArduCopter SITL quad with system id ``sysid`` standing at ``home`` (lat, lon, alt
    AMSL, heading), its MAVLink on SERIAL0 sent to UDP ``127.0.0.1:port``, or else on
    ``serial0`` (an ArduPilot device string, e.g. ``uart:/dev/pts/3:115200``), or with both
    None on its default, a TCP server on ``ARDUPILOT_TCP_BASE + 10 * instance`` (``instance``
    None: :func:`ardupilot_instance_number`); its physics ``model`` (its own ``quad``, or
    ``JSON:127.0.0.1`` for a JSON physics face), ``parms`` loaded after copter.parm; stopped
    at exit."""
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "id.parm").write_text(f"MAV_SYSID {sysid}\n")
    spare = free_udp_ports(2)
    if port is not None:
        serial0 = f"udpclient:127.0.0.1:{port}"
    defaults = ",".join(str(p) for p in (ARDUPILOT_PARM, *parms, workdir / "id.parm"))
    cmd = [str(ARDUPILOT), "--model", model, "--speedup", f"{speedup:g}", "-I",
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
        _stop(proc)
        log.close()


@contextlib.contextmanager
def firmware_face(workdir: Path, face: str, instance: int, *args: str,
                  serial: str | None = None) -> Iterator[Path]:
    """The Qdrone's ``face`` (``ardupilot``: ``python -m sitl.faces.ardupilot``, listening on
    UDP 9002 + 10 I; ``px4``: ``python -m sitl.faces.px4``, on TCP 4560 + I, or with
    ``serial`` on that serial port, HITL) for firmware instance ``instance``, with ``args``;
    its output in ``workdir/face.log``; listening (serial: the port open) when this yields
    the path of its true trajectory (``workdir/trajectory.csv``); stopped at exit."""
    workdir.mkdir(parents=True, exist_ok=True)
    trajectory = workdir / "trajectory.csv"
    face_log = workdir / "face.log"
    port, kind = ((JSON_BASE_PORT + 10 * instance, socket.SOCK_DGRAM) if face == "ardupilot"
                  else (PX4_SIM_BASE_PORT + instance, socket.SOCK_STREAM))
    if serial is None:
        ready = lambda: not port_is_free(port, kind)  # noqa: E731
    else:
        args = (*args, "--serial", serial)
        ready = lambda: f"HITL over {serial.split(',')[0]}" in face_log.read_text()  # noqa: E731
    log = open(face_log, "wb")  # noqa: SIM115 (closed below)
    proc = subprocess.Popen([sys.executable, "-m", f"sitl.faces.{face}", "--instance",
                             str(instance), "--trajectory", str(trajectory), *args],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        wait_until(lambda: ready() or proc.poll() is not None, 300.0, "the face listening")
        assert proc.poll() is None, face_log.read_text()
        yield trajectory
    finally:
        _stop(proc)
        log.close()


@contextlib.contextmanager
def px4_bundle() -> Iterator[Path]:
    """The PX4 SIH bundle unpacked into a temporary folder, its MAVLink start-up rewritten
    (:data:`PX4_RC_MAVLINK`); the folder of ``run_sih.sh``."""
    with tempfile.TemporaryDirectory(prefix="qswarm-px4-") as tmp, \
            tarfile.open(PX4_BUNDLE) as tar:
        tar.extractall(tmp, filter="tar")
        root = Path(tmp) / "px4_sitl_sih"
        (root / "etc/init.d-posix/px4-rc.mavlink").write_text(PX4_RC_MAVLINK)
        yield root


def px4_instance_number() -> int:
    """A PX4 instance number whose lock socket (``px4-sock-N`` in the temp folder) and
    simulator port (TCP 4560 + N) are free."""
    for _ in range(200):
        i = random.randrange(100, 1000)
        if not (Path(tempfile.gettempdir()) / f"px4-sock-{i}").exists() \
                and port_is_free(PX4_SIM_BASE_PORT + i, socket.SOCK_STREAM):
            return i
    raise RuntimeError("no free PX4 instance number")


@contextlib.contextmanager
def px4(root: Path, workdir: Path, sysid: int, home: tuple, port: int,
        speed: float = 1.0, instance: int | None = None,
        face_params: dict[str, str] | None = None) -> Iterator[subprocess.Popen]:
    """One PX4 quad (``root``: :func:`px4_bundle`) with system id ``sysid`` at ``home``
    (lat, lon, alt AMSL), its API link sending to UDP ``127.0.0.1:port``: SIH (its own
    physics), or with ``face_params`` airframe 10016 with those parameters, flown by a
    simulator face on TCP 4560 + ``instance``; stopped at exit (SIGINT, its socket removed)."""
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
        _stop(proc, signal.SIGINT, 10.0)
        log.close()
        with contextlib.suppress(OSError):
            (Path(tempfile.gettempdir()) / f"px4-sock-{instance}").unlink()

"""The paper's Qdrone flown by real firmware: ArduCopter SITL with its JSON physics (``--model
JSON:127.0.0.1``) answered by ``python -m sitl.faces.ardupilot`` and its parameters
``configs/ardupilot/qdrone.parm``; PX4 SITL with airframe 10016 and simulator_mavlink
answered by ``python -m sitl.faces.px4`` and ``configs/px4/qdrone.params``. Each face runs the
rotor model and the Qdrone's physics step in lockstep with the firmware, which the station's
own client flies as any vehicle of its flavour: it arms, takes off to 10 m, flies 20 m east,
holds and lands; PX4 also over a serial port (HITL: the face on one end of a pseudo-terminal,
PX4's simulator TCP connection relayed onto the other). The position error against the
command over the flight goes to ``position-error.csv`` in the test's folder and to the test
log; the step response (height and east position against time, beside the paper's inner
loop given the same steps) to ``step-response.csv`` and ``step-response.png`` there, its
rise times and overshoots to the log."""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path

import numpy as np
import pytest
from autopilots import (
    QDRONE_PARM,
    arducopter,
    ardupilot_instance_number,
    firmware_face,
    log_tails,
    needs_ardupilot,
    needs_px4,
    px4,
    px4_bundle,
    px4_instance_number,
)
from null_modem import tcp_to_serial

from common.launch import free_udp_port
from common.origin import origin_point, vehicle_origin
from gcs.mavlink.client import VehicleLink
from gcs.mavlink.errors import LinkTimeoutError
from gcs.mavlink.startup import check_starts, start_vehicle, wait_ready
from gcs.sim.scenario import DEFAULT_ORIGIN
from sitl.faces.px4 import BASE_PORT as PX4_SIM_BASE_PORT
from sitl.faces.px4 import px4_parameters
from sitl.faces.step_response import PNG_NAME, write_step_response
from sitl.model.params import load_vehicle

pytestmark = pytest.mark.integration

START = (10.0, 20.0, 0.0)  #: the vehicle's start in the scenario frame [m; ENU]
CLIMB_M = 10.0
LEG_M = 20.0
HOLD_S = 5.0  #: sim seconds held at the end of the leg before landing
REACHED_M = 0.5  #: a phase ends within this of its command


def _home() -> tuple[float, float, float]:
    """The geodetic point of :data:`START` (the firmware's home)."""
    return origin_point(vehicle_origin(DEFAULT_ORIGIN, START))


def _record(link: VehicleLink, target, phase: str, rows: list) -> float:
    """Read once; append ``(phase, sim t, target, position)``; the distance to ``target``."""
    link.poll(0.05)
    pos = np.array(link.kinematics()[0])
    rows.append((phase, link.state().time_s, *target, *pos))
    return float(np.linalg.norm(pos - target))


def _write(path: Path, rows: list) -> None:
    head = "phase,t_s,x_cmd,y_cmd,z_cmd,x,y,z,error_m\n"
    lines = [f"{p},{t:.3f},{xc:.3f},{yc:.3f},{zc:.3f},{x:.3f},{y:.3f},{z:.3f},"
             f"{np.linalg.norm([x - xc, y - yc, z - zc]):.3f}\n"
             for p, t, xc, yc, zc, x, y, z in rows]
    path.write_text(head + "".join(lines))


def _fly(link: VehicleLink, folder: Path, trajectory: Path, lines: list) -> None:
    """Ready, at its start; take off to :data:`CLIMB_M`, fly :data:`LEG_M` east, hold, land
    until it disarms, every reading recorded (``position-error.csv``); then the checks."""
    wait_ready([link], timeout=180.0, say=lines.append)
    check_starts([link], [START], tolerance_m=1.0)
    takeoff = np.array([START[0], START[1], START[2] + CLIMB_M])
    stream = lambda: link.send_setpoint(takeoff, np.zeros(3), 0.0)  # noqa: E731
    # (PX4 leaves OFFBOARD without a stream while a command waits; a setpoint would cancel
    # ArduCopter's take-off)
    start_vehicle(link, takeoff, CLIMB_M, 0.0, say=lines.append,
                  keep_alive=stream if link.flavour == "px4" else None)
    rows: list = []
    target = takeoff + np.array([LEG_M, 0.0, 0.0])
    end = time.monotonic() + 180.0
    for phase, command in (("climb", takeoff), ("leg", target)):
        while _record(link, command, phase, rows) > REACHED_M and time.monotonic() < end:
            link.send_setpoint(command, np.zeros(3), 0.0)
    reached = link.state().time_s
    while link.state().time_s < reached + HOLD_S and time.monotonic() < end:
        link.send_setpoint(target, np.zeros(3), 0.0)
        _record(link, target, "hold", rows)
    ground = np.array([target[0], target[1], START[2]])
    link.land()
    _record(link, ground, "land", rows)
    while link.armed and time.monotonic() < end:
        _record(link, ground, "land", rows)
    _write(folder / "position-error.csv", rows)
    leg = np.array([r[-3:] for r in rows if r[0] == "leg"])
    leg_t = [r[1] for r in rows if r[0] == "leg"]
    off_track = np.abs(leg[:, 1:] - target[1:]).max(axis=0)
    hold = np.linalg.norm(np.array([r[-3:] for r in rows if r[0] == "hold"]) - target, axis=1)
    true = np.loadtxt(trajectory, delimiter=",")
    print(f"{link.flavour} flying the Qdrone: {LEG_M:g} m leg in {leg_t[-1] - leg_t[0]:.1f} s "
          f"sim, off the track at most {off_track[0]:.2f} m, off the height "
          f"{off_track[1]:.2f} m; hold error mean {hold.mean():.3f} m, max {hold.max():.3f} "
          f"m; landed at {true[-1, 1:]} (truth, from its start); rows in "
          f"{folder / 'position-error.csv'}")
    assert np.linalg.norm(leg[-1] - target) <= REACHED_M, lines
    assert off_track.max() < 1.5
    assert hold.max() < 1.0
    assert not link.armed  # landed and disarmed itself
    assert abs(true[-1, 3]) < 0.05  # the face's truth (ENU from its start): on the ground
    assert np.linalg.norm(true[-1, 1:3] - (target[:2] - START[:2])) < 1.5, true[-1]
    _step_response(link.flavour, folder, trajectory, rows)


def _step_response(flier: str, folder: Path, trajectory: Path, rows: list) -> None:
    """The flight's step response beside the paper's inner loop (take-off to
    :data:`CLIMB_M`, then :data:`LEG_M` east when the leg began, until the landing), its
    metrics to the log."""
    leg_s = next(r[1] for r in rows if r[0] == "leg")
    land_s = next(r[1] for r in rows if r[0] == "land")
    metrics = write_step_response(folder, flier, trajectory,
                                  [(0.0, (0.0, 0.0, CLIMB_M)), (leg_s, (LEG_M, 0.0, CLIMB_M))],
                                  land_s, load_vehicle("qdrone"))
    for m in metrics:
        print(m.line())
    print(f"step response in {folder / PNG_NAME}")
    assert (folder / PNG_NAME).stat().st_size > 0
    assert all(math.isfinite(m.rise_s) for m in metrics), [m.line() for m in metrics]


def _connect(link: VehicleLink, firmware, folder: Path, log: str) -> None:
    """The firmware's first heartbeat; its log and the face's in the failure if none."""
    try:
        link.connect(120.0)
    except LinkTimeoutError as exc:
        state = "running" if firmware.poll() is None else f"exited {firmware.returncode}"
        raise AssertionError(f"{exc}; the firmware {state}\n"
                             f"{log_tails(folder, log, 'face.log')}") from None


@needs_ardupilot
def test_arducopter_flies_the_qdrone_through_its_json_face(tmp_path: Path):
    instance, port, lines = ardupilot_instance_number(), free_udp_port(), []
    with firmware_face(tmp_path, "ardupilot", instance) as trajectory, \
            VehicleLink(f"udpin:127.0.0.1:{port}", sysid=3, rate_hz=10.0, wait=False,
                        frame_origin=DEFAULT_ORIGIN, heartbeat_s=1.0) as link, \
            arducopter(tmp_path, 3, (*_home(), 0.0), port, 5.0, instance=instance,
                       model="JSON:127.0.0.1", parms=(QDRONE_PARM,)) as proc:
        _connect(link, proc, tmp_path, "arducopter.log")
        assert link.flavour == "ardupilot"
        _fly(link, tmp_path, trajectory, lines)


def _fly_px4(folder: Path, sysid: int, serial_leg: bool) -> None:
    """PX4 with airframe 10016 flown through the face (:func:`_fly`): on TCP 4560 + I, or
    with ``serial_leg`` over a terminal that PX4's TCP connection is relayed onto."""
    instance, port, lines, home = px4_instance_number(), free_udp_port(), [], _home()
    with contextlib.ExitStack() as stack:
        root = stack.enter_context(px4_bundle())
        serial = None
        if serial_leg:
            terminal = stack.enter_context(tcp_to_serial(PX4_SIM_BASE_PORT + instance))
            serial = f"{terminal},921600"
        trajectory = stack.enter_context(firmware_face(
            folder, "px4", instance, "--home", ",".join(map(str, home)), serial=serial))
        link = stack.enter_context(VehicleLink(
            f"udpin:127.0.0.1:{port}", sysid=sysid, rate_hz=10.0, wait=False,
            frame_origin=DEFAULT_ORIGIN, heartbeat_s=1.0))
        proc = stack.enter_context(px4(root, folder, sysid, home, port, instance=instance,
                                       face_params=px4_parameters(home)))
        _connect(link, proc, folder, "px4.log")
        assert link.flavour == "px4"
        _fly(link, folder, trajectory, lines)


@needs_px4
def test_px4_flies_the_qdrone_through_its_simulator_face(tmp_path: Path):
    _fly_px4(tmp_path, 4, serial_leg=False)


@needs_px4
def test_px4_flies_the_qdrone_through_its_face_over_a_serial_port(tmp_path: Path):
    """HITL's serial leg: PX4 SITL's simulator connection (TCP 4560 + I; its
    simulator_mavlink speaks TCP or UDP only) relayed onto a terminal, the face on that
    terminal as on a flight controller's USB port, on the wall clock."""
    _fly_px4(tmp_path, 5, serial_leg=True)

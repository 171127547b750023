"""The paper's Qdrone flown by real ArduCopter firmware: ArduCopter SITL with its JSON physics
(``--model JSON:127.0.0.1``) answered by the Qdrone's face (``python -m sitl.faces.ardupilot``:
rotor model and the Qdrone's physics step, lockstep), its parameters
``configs/ardupilot/qdrone.parm``, flown by the station's own client as any ArduCopter: it
arms, takes off to 10 m, flies 20 m east and lands. The position error against the command
over the flight goes to ``position-error.csv`` in the test's folder and to the test log."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from autopilots import (
    QDRONE_PARM,
    arducopter,
    ardupilot_face,
    ardupilot_instance_number,
    needs_ardupilot,
)

from gcs.mavlink.client import VehicleLink
from gcs.mavlink.startup import check_starts, start_vehicle, wait_ready
from gcs.sim.scenario import DEFAULT_ORIGIN
from sitl.launch import free_udp_port
from sitl.model.origin import origin_point, vehicle_origin

pytestmark = pytest.mark.integration

START = (10.0, 20.0, 0.0)  #: the vehicle's start in the scenario frame [m; ENU]
CLIMB_M = 10.0
LEG_M = 20.0
SPEEDUP = 5.0  #: ArduCopter --speedup (the face answers as fast as it is asked)
HOLD_S = 5.0  #: sim seconds held at the end of the leg before landing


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


@needs_ardupilot
def test_arducopter_flies_the_qdrone_through_its_json_face(tmp_path: Path):
    home = (*origin_point(vehicle_origin(DEFAULT_ORIGIN, START)), 0.0)
    instance, port, lines, rows = ardupilot_instance_number(), free_udp_port(), [], []
    with ardupilot_face(tmp_path, instance), \
            VehicleLink(f"udpin:127.0.0.1:{port}", sysid=3, rate_hz=10.0, wait=False,
                        frame_origin=DEFAULT_ORIGIN, heartbeat_s=1.0) as link, \
            arducopter(tmp_path, 3, home, port, SPEEDUP, instance=instance,
                       model="JSON:127.0.0.1", parms=(QDRONE_PARM,)):
        link.connect(120.0)
        assert link.flavour == "ardupilot"
        wait_ready([link], timeout=180.0, say=lines.append)
        check_starts([link], [START], tolerance_m=1.0)
        takeoff = np.array([START[0], START[1], START[2] + CLIMB_M])
        start_vehicle(link, takeoff, CLIMB_M, 0.0, say=lines.append)
        assert abs(link.kinematics()[0][2] - takeoff[2]) < 1.0, lines
        target = takeoff + np.array([LEG_M, 0.0, 0.0])
        end = time.monotonic() + 120.0
        while _record(link, target, "leg", rows) > 0.5 and time.monotonic() < end:
            link.send_setpoint(target, np.zeros(3), 0.0)
        reached = link.state().time_s
        while link.state().time_s < reached + HOLD_S and time.monotonic() < end:
            link.send_setpoint(target, np.zeros(3), 0.0)
            _record(link, target, "hold", rows)
        hold = np.array([r[-3:] for r in rows if r[0] == "hold"])
        ground = np.array([target[0], target[1], START[2]])
        link.land()
        _record(link, ground, "land", rows)
        while link.armed and time.monotonic() < end:
            _record(link, ground, "land", rows)
        _write(tmp_path / "position-error.csv", rows)
    leg = np.array([r[-3:] for r in rows if r[0] == "leg"])
    cross_track = np.abs(leg[:, 1:] - target[1:]).max(axis=0)
    hold_error = np.linalg.norm(hold - target, axis=1)
    true = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",")
    print(f"qdrone under ArduCopter: leg of {LEG_M:g} m reached in "
          f"{reached - rows[0][1]:.1f} s sim, cross-track max {cross_track[0]:.2f} m, "
          f"height max deviation {cross_track[1]:.2f} m; hold error mean "
          f"{hold_error.mean():.3f} m, max {hold_error.max():.3f} m; "
          f"rows in {tmp_path / 'position-error.csv'}")
    assert np.linalg.norm(leg[-1] - target) <= 0.5, lines
    assert cross_track.max() < 1.5
    assert hold_error.max() < 0.5
    assert not link.armed  # landed and disarmed itself
    assert abs(true[-1, 3]) < 0.05  # the face's truth (ENU from its start): on the ground
    assert np.linalg.norm(true[-1, 1:3] - (target[:2] - START[:2])) < 1.0, true[-1]

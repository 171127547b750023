"""One real autopilot flown through the station's own code: an ArduCopter SITL quad and a PX4
SIH quad (tests/autopilots.py finds them; skipped, saying which variable to set, where
absent). Each comes up unarmable and in its own local frame, standing at its start of the
scenario frame; the station waits until it can arm, checks where it stands, takes off as its
flavour needs, flies it 20 m east by position targets in the scenario frame, sees it stop
answering within 1.5 s once the process is killed."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from autopilots import arducopter, needs_ardupilot, needs_px4, px4, px4_bundle

from gcs.mavlink.client import VehicleLink
from gcs.mavlink.startup import check_starts, make_safe, start_vehicle, wait_ready
from gcs.mavlink.watch import LOST, LOST_AFTER_S
from gcs.sim.scenario import DEFAULT_ORIGIN
from sitl.launch import free_udp_port
from sitl.model.origin import origin_point, vehicle_origin

pytestmark = pytest.mark.integration

START = (10.0, 20.0, 0.0)  #: the vehicle's start in the scenario frame [m; ENU]
CLIMB_M = 5.0
ARDUPILOT_SPEEDUP = 5.0  #: ArduCopter --speedup (its own clock)
PX4_SPEED = 2.0  #: PX4_SIM_SPEED_FACTOR (its lockstep inside)


def _home() -> tuple[float, float, float]:
    """The geodetic point of :data:`START` (the vehicle's --home)."""
    return origin_point(vehicle_origin(DEFAULT_ORIGIN, START))


def _fly_east(link: VehicleLink, sim_speed: float, lines: list[str]) -> None:
    """The common part: ready, at its start, take-off, 20 m east, watched; then killed."""
    wait_ready([link], timeout=120.0, say=lines.append)
    check_starts([link], [START], tolerance_m=3.0)
    takeoff = (START[0], START[1], START[2] + CLIMB_M)
    link.on_wait = lambda: link.send_setpoint(*link.last_setpoint) if link.last_setpoint \
        else None  # (PX4 leaves OFFBOARD without a stream while a command waits)
    start_vehicle(link, takeoff, CLIMB_M, 0.0, say=lines.append)
    link.on_wait = None
    link.watch(LOST_AFTER_S)
    target = np.array([START[0] + 20.0, START[1], START[2] + CLIMB_M])
    end = time.monotonic() + 60.0 / sim_speed
    while time.monotonic() < end:
        link.send_setpoint(target, np.zeros(3), 0.0)
        link.poll(0.05)
        assert not link.events(), lines
        if np.linalg.norm(np.array(link.kinematics()[0]) - target) < 1.0:
            break
    pos = np.array(link.kinematics()[0])
    assert np.linalg.norm(pos - target) < 1.0, (pos, lines)
    assert link.armed


def _assert_lost_when_killed(link: VehicleLink, proc) -> None:
    proc.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    events = []
    while not events and time.monotonic() - killed < 3.0:
        link.poll(0.05)
        events = link.events()
    assert [e.kind for e in events] == [LOST]
    assert events[0].wall_s - killed < 1.5
    assert make_safe(link, timeout=0.5).startswith("could not switch it to hold")  # no raise


@needs_ardupilot
def test_arducopter_arms_takes_off_and_follows_setpoints(tmp_path: Path):
    port, lines = free_udp_port(), []
    with VehicleLink(f"udpin:127.0.0.1:{port}", sysid=3, rate_hz=10.0, wait=False,
                     frame_origin=DEFAULT_ORIGIN, heartbeat_s=1.0) as link, \
            arducopter(tmp_path, 3, (*_home(), 0.0), port, ARDUPILOT_SPEEDUP) as proc:
        link.connect(60.0)
        assert link.flavour == "ardupilot"
        _fly_east(link, ARDUPILOT_SPEEDUP, lines)
        assert link.mode_name == "GUIDED"
        assert any("waiting" in line for line in lines)  # it came up unarmable
        _assert_lost_when_killed(link, proc)


@needs_px4
def test_px4_arms_takes_off_and_follows_setpoints(tmp_path: Path):
    port, lines = free_udp_port(), []
    with px4_bundle() as root, \
            VehicleLink(f"udpin:127.0.0.1:{port}", sysid=4, rate_hz=10.0, wait=False,
                        frame_origin=DEFAULT_ORIGIN, heartbeat_s=1.0) as link, \
            px4(root, tmp_path, 4, _home(), port, PX4_SPEED) as proc:
        link.connect(60.0)
        assert link.flavour == "px4"
        _fly_east(link, PX4_SPEED, lines)
        assert link.mode_name == "OFFBOARD"
        _assert_lost_when_killed(link, proc)

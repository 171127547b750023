"""One real autopilot flown through the station's own code: an ArduCopter SITL quad and a PX4
SIH quad (tests/autopilots.py finds them; skipped, saying which variable to set, where
absent). Each comes up unarmable and in its own local frame, standing at its start of the
scenario frame; the station waits until it can arm, checks where it stands, takes off as its
flavour needs, flies it 20 m east by position targets in the scenario frame, sees it stop
answering within 1.5 s once the process is killed."""

from __future__ import annotations

import contextlib
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from autopilots import (
    ARDUPILOT_TCP_BASE,
    arducopter,
    ardupilot_instance_number,
    needs_ardupilot,
    needs_px4,
    px4,
    px4_bundle,
)
from null_modem import null_modem

from gcs.mavlink.client import VehicleLink
from gcs.mavlink.startup import check_starts, make_safe, start_vehicle, wait_ready
from gcs.mavlink.watch import LOST, LOST_AFTER_S, RESET
from gcs.sim.scenario import DEFAULT_ORIGIN
from sitl.launch import free_udp_port, port_is_free
from sitl.model.origin import origin_point, vehicle_origin
from tests.waiting import wait_for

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
    """Killed, the vehicle is lost within 1.5 s: by its silence, or at once where the
    connection ends with the process (TCP: a ``reset``)."""
    proc.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    events = []
    while not events and time.monotonic() - killed < 3.0:
        link.poll(0.05)
        events = link.events()
    stream_ends = link.conn.address.startswith("tcp:")
    assert [e.kind for e in events] == [RESET if stream_ends else LOST]
    assert events[0].wall_s - killed < 1.5
    said = make_safe(link, timeout=0.5)  # no raise
    assert said == "connection lost: left to its own failsafe" if stream_ends \
        else said.startswith("could not switch it to hold")


@contextlib.contextmanager
def _arducopter_link(tmp_path: Path, link: str):
    """ArduCopter (system id 3) and the station's VehicleLink to it over ``link``: ``udpin``
    (SERIAL0 a UDP client of the station), ``tcp`` (its default SERIAL0, a TCP server) or
    ``serial`` (SERIAL0 a UART, the two ends of a null modem); connected."""
    home = (*_home(), 0.0)
    with contextlib.ExitStack() as stack:
        if link == "tcp":
            instance = ardupilot_instance_number()
            proc = stack.enter_context(arducopter(tmp_path, 3, home, None, ARDUPILOT_SPEEDUP,
                                                  instance=instance))
            tcp = ARDUPILOT_TCP_BASE + 10 * instance
            url = f"tcp:127.0.0.1:{tcp}"
            # (pymavlink's connect retries for a few seconds only: wait for the listener)
            assert wait_for(lambda: not port_is_free(tcp, socket.SOCK_STREAM)
                            or proc.poll() is not None, 120.0, step=0.1)
        elif link == "serial":
            station, vehicle = stack.enter_context(null_modem())
            url = station
        else:
            port = free_udp_port()
            url = f"udpin:127.0.0.1:{port}"
        vl = stack.enter_context(VehicleLink(url, sysid=3, rate_hz=10.0, wait=False,
                                             frame_origin=DEFAULT_ORIGIN, heartbeat_s=1.0))
        if link == "serial":
            proc = stack.enter_context(arducopter(tmp_path, 3, home, None, ARDUPILOT_SPEEDUP,
                                                  serial0=f"uart:{vehicle}:115200"))
        elif link == "udpin":
            proc = stack.enter_context(arducopter(tmp_path, 3, home, port, ARDUPILOT_SPEEDUP))
        vl.connect(60.0)
        yield vl, proc


@needs_ardupilot
@pytest.mark.parametrize("link", ["udpin", "tcp", "serial"])
def test_arducopter_arms_takes_off_and_follows_setpoints(tmp_path: Path, link: str):
    """Over a UDP link, over its default TCP server and over a serial port alike (its
    readiness needs EKF_STATUS_REPORT, which a byte stream must deliver whole)."""
    lines = []
    with _arducopter_link(tmp_path, link) as (vl, proc):
        assert vl.flavour == "ardupilot"
        _fly_east(vl, ARDUPILOT_SPEEDUP, lines)
        assert vl.mode_name == "GUIDED"
        assert any("waiting" in line for line in lines)  # it came up unarmable
        _assert_lost_when_killed(vl, proc)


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

"""One real autopilot flown through the station's own code: an ArduCopter SITL quad and a PX4
SIH quad (tests/autopilots.py finds them; skipped, saying which variable to set, where
absent). Each comes up unarmable and in its own local frame, standing at its start of the
scenario frame; the station waits until it can arm, checks where it stands, takes off as its
flavour needs, flies it 20 m east by position targets in the scenario frame, sees it stop
answering within 1.5 s once the process is killed."""

from __future__ import annotations

import collections
import contextlib
import math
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
from pymavlink.dialects.v20 import ardupilotmega

from common.launch import free_udp_port, port_is_free
from common.origin import origin_point, vehicle_origin
from gcs.mavlink.client import VehicleLink
from gcs.mavlink.startup import check_starts, make_safe, start_vehicle, wait_ready
from gcs.mavlink.watch import LOST, LOST_AFTER_S, RESET
from gcs.sim.scenario import DEFAULT_ORIGIN
from tests.e2e.test_faults import RadioRelay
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


#: ArduCopter's stream groups on its first MAVLink channel (SERIAL0; ``MAV1_``, SR0_ before
#: ArduPilot 4.7) at the rates a ground station usually asks for
STREAM_RATES = {"MAV1_RAW_SENS": 2, "MAV1_EXT_STAT": 2, "MAV1_RC_CHAN": 2, "MAV1_POSITION": 4,
                "MAV1_EXTRA1": 4, "MAV1_EXTRA2": 4, "MAV1_EXTRA3": 2}
#: what a lean link may still hear: the telemetry it asked for, and no stream
NOT_STREAMS = {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "COMMAND_ACK", "STATUSTEXT",
               "PARAM_VALUE", "TIMESYNC"}


@needs_ardupilot
@pytest.mark.parametrize("lean", [True, False])
def test_arducopter_behind_a_radio_sends_only_what_the_station_reads(tmp_path: Path, lean):
    """ArduCopter with its stream groups on (:data:`STREAM_RATES`), through an emulated
    radio (:class:`tests.e2e.test_faults.RadioRelay`): once the station's link is connected
    and the vehicle has a position the radio carries the HEARTBEAT and the
    LOCAL_POSITION_NED and ATTITUDE asked for, and none of the streams
    (``lean_streams=False``: they keep coming)."""
    parm = tmp_path / "streams.parm"
    parm.write_text("".join(f"{k} {v}\n" for k, v in STREAM_RATES.items()))
    port = free_udp_port()
    with contextlib.ExitStack() as stack:
        relay = stack.enter_context(RadioRelay(port, seed=5))
        link = stack.enter_context(VehicleLink(f"udpin:127.0.0.1:{port}", sysid=3, rate_hz=10.0,
                                               wait=False, lean_streams=lean, heartbeat_s=1.0))
        stack.enter_context(arducopter(tmp_path, 3, (*_home(), 0.0), relay.port,
                                       ARDUPILOT_SPEEDUP, parms=(parm,)))
        link.connect(60.0)
        assert wait_for(lambda: link.poll(0.1) is None or math.isfinite(
            link.kinematics()[0][0]), 120.0, step=0.0), "no position estimate"
        t0 = time.monotonic() + 1.0  # (what was queued before the requests has gone)
        while time.monotonic() < t0 + 4.0:
            link.poll(0.1)
        t1 = time.monotonic()
    parser = ardupilotmega.MAVLink(None)
    parser.robust_parsing = True  # (a datagram of ArduPilot's may end inside a frame)
    types = collections.Counter()
    for t, data in relay.offered["down"]:
        names = [msg.get_type() for msg in parser.parse_buffer(data) or []]
        if t0 <= t < t1:
            types.update(names)
    del types["BAD_DATA"]
    down = relay.bytes_s("down", t0, t1)
    print(f"lean={lean}: {down:.0f} B/s down; messages over {t1 - t0:.1f} s: {dict(types)}")
    assert types["LOCAL_POSITION_NED"] and types["ATTITUDE"]
    streams = set(types) - NOT_STREAMS
    if lean:
        assert not streams
    else:
        assert {"RAW_IMU", "SYS_STATUS", "GLOBAL_POSITION_INT", "VFR_HUD"} <= streams

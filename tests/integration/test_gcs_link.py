"""gcs.link.VehicleLink against real `qswarm sitl` processes (lockstep) and a silent vehicle."""

import contextlib
import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import (
    CommandRejectedError,
    Flavour,
    LinkTimeoutError,
    VehicleLink,
)
from sitl import setpoints
from sitl import vehicle as vh
from sitl.launch import free_udp_port, sitl_process, warm_kernels
from sitl.params import load_vehicle

pytestmark = pytest.mark.integration
OUTER = 10  #: control ticks per 50 Hz outer-loop tick (500 Hz control)
START = (3.0, 4.0, 0.0)
YAW0 = 0.0  #: ENU heading 0 (NED 90 deg): the only heading the inner loop holds (docs/sitl.md)


@pytest.fixture(scope="module", autouse=True)
def _warm():
    warm_kernels()


@contextlib.contextmanager
def lockstep_link(*extra: str):
    """A VehicleLink to a fresh lockstep vehicle started at START."""
    api, gcs_sock = free_udp_port(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))  # somewhere for the GCS link to send
    args = ("--clock", "lockstep", "--start", ",".join(map(str, START)), *extra)
    try:
        with sitl_process(api, gcs_sock.getsockname()[1], *args), \
                VehicleLink(f"udpin:127.0.0.1:{api}", timeout=30.0) as link:
            yield link
    finally:
        gcs_sock.close()


class Replica:
    """The same vehicle stepped in this process, fed the setpoints exactly as on the wire."""

    def __init__(self, link: VehicleLink) -> None:
        self.v = vh.Vehicle(load_vehicle(), START)
        self.parser = mavlink.MAVLink(None)
        self.sent: list = []
        send = link.mav.send

        def record(msg, *a, **kw):
            send(msg, *a, **kw)
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.sent.append(self.parser.decode(bytearray(msg.get_msgbuf())))

        link.mav.send = record

    def apply_setpoints(self) -> None:
        for msg in self.sent:
            self.v.offboard_setpoint(*setpoints.from_local_ned(msg, self.v.state[0], 0.0))
        self.sent.clear()

    def wire(self) -> tuple[np.ndarray, np.ndarray]:
        """float32 of the replica's ENU position and velocity, as float64."""
        s = self.v.state[0]
        return s[0:3].astype(np.float32).astype(np.float64), s[3:6].astype(np.float32) * 1.0


def step(link: VehicleLink, rep: Replica, target, vel=(0.0, 0.0, 0.0)):
    """One outer tick: setpoint, grant; the state is the grant end's, bit for bit the replica's."""
    link.send_setpoint(target, vel, YAW0)
    rep.apply_setpoints()
    ticks = link.grant(OUTER)
    rep.v.step(OUTER)
    st = link.state()
    assert ticks == rep.v.ticks and st.time_boot_ms == ticks * 2
    pos, vel_wire = rep.wire()
    assert np.array_equal(st.pos_enu, pos) and np.array_equal(st.vel_enu, vel_wire)
    return st


def fly(link: VehicleLink, rep: Replica, target, max_s: float, radius: float):
    """Stream ``target`` each outer tick until within ``radius``."""
    for _ in range(int(max_s * 50)):
        st = step(link, rep, target)
        if np.linalg.norm(st.pos_enu - np.asarray(target)) < radius:
            return st
    raise AssertionError(f"not within {radius} m of {target} in {max_s} s: {st.pos_enu}")


def test_lockstep_arm_offboard_takeoff_and_fly_east():
    with lockstep_link() as link:
        assert link.flavour == Flavour.PX4 and (link.sysid, link.compid) == (1, 1)
        rep = Replica(link)
        link.arm()
        rep.v.arm()
        takeoff_pt = (START[0], START[1], 2.0)
        link.send_setpoint(takeoff_pt, (0.0, 0.0, 0.0), YAW0)
        link.start_offboard()  # at tick 0: no time passes
        rep.apply_setpoints()
        assert rep.v.set_mode(vh.MODE_OFFBOARD)[0] == mavlink.MAV_RESULT_ACCEPTED
        assert link.grant(0) == 0
        fly(link, rep, takeoff_pt, max_s=10.0, radius=0.3)
        st = link.state()
        assert st.armed and st.mode_name == "OFFBOARD"
        assert abs(st.yaw_enu - YAW0) < 0.05
        east = (START[0] + 20.0, START[1], 2.0)
        fly(link, rep, east, max_s=30.0, radius=0.3)
        # Position + velocity is applied as sent (the reference does not move along the
        # velocity): a fixed position with 1 m/s east feed-forward settles at a constant offset.
        for _ in range(500):  # 10 s
            st = step(link, rep, east, (1.0, 0.0, 0.0))
        assert 1.5 < st.pos_enu[0] - east[0] < 2.5 and abs(st.vel_enu[0]) < 0.05
        # A NaN position component is ignored (type_mask): velocity only, the vehicle moves.
        x0 = st.pos_enu[0]
        for _ in range(300):  # 6 s
            st = step(link, rep, (math.nan, *east[1:]), (1.0, 0.0, 0.0))
        assert st.pos_enu[0] - x0 > 3.0 and st.vel_enu[0] == pytest.approx(1.0, abs=0.1)
        link.land()


def test_denied_command_raises_with_reason():
    with lockstep_link("--param", "QS_ARM_DENY=1") as link:
        t0 = time.monotonic()
        with pytest.raises(CommandRejectedError, match=r"ARM_DISARM.*DENIED") as err:
            link.arm()
        assert err.value.result == mavlink.MAV_RESULT_DENIED
        assert "QS_ARM_DENY" in str(err.value)
        assert time.monotonic() - t0 < 1.0  # no retries after an answer
        with pytest.raises(CommandRejectedError, match="TEMPORARILY_REJECTED"):
            link.set_mode(vh.MODE_OFFBOARD)  # no setpoint stream
        with pytest.raises(CommandRejectedError, match="DENIED"):
            link.grant(-1)


def test_no_vehicle_times_out():
    t0 = time.monotonic()
    with pytest.raises(LinkTimeoutError, match=r"no heartbeat .* within 0\.5 s"):
        VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}", timeout=0.5)
    assert time.monotonic() - t0 < 1.0


def test_silent_vehicle_command_times_out_after_retries():
    """A vehicle that heartbeats but never acknowledges: the stream request times out."""
    port, stop, seen = free_udp_port(), threading.Event(), []
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3
    ).pack(mav)

    def silent_vehicle():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.05)
            parser = mavlink.MAVLink(None)
            while not stop.is_set():
                s.sendto(hb, ("127.0.0.1", port))
                with contextlib.suppress(TimeoutError):
                    data = s.recv(65535)
                    seen.extend(m for m in parser.parse_buffer(data) or []
                                if m.get_type() == "COMMAND_LONG")

    th = threading.Thread(target=silent_vehicle, daemon=True)
    th.start()
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkTimeoutError, match=r"SET_MESSAGE_INTERVAL.* within 0\.8 s"):
            VehicleLink(f"udpin:127.0.0.1:{port}", timeout=0.8)
        assert time.monotonic() - t0 < 1.3
    finally:
        stop.set()
        th.join(2.0)
    assert [m.confirmation for m in seen] == [0, 1, 2, 3]
    assert all(m.target_system == 7 and m.command == 511 for m in seen)
    assert math.isclose(seen[0].param2, 20000.0)

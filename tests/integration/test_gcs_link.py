"""gcs.mavlink.client.VehicleLink against real `qswarm sitl` processes (lockstep) and scripted
vehicles."""

import contextlib
import math
import socket
import threading
import time

import numpy as np
import pytest
from null_modem import null_modem
from pymavlink.dialects.v20 import common as mavlink

from common.launch import free_tcp_port, free_udp_port, port_is_free, sitl_process
from common.mavlink.constants import PX4_OFFBOARD
from gcs.mavlink.client import (
    CMD_LOCKSTEP_GRANT,
    GRANT_RESEND_S,
    CommandRejectedError,
    Flavour,
    LinkError,
    LinkGroup,
    LinkTimeoutError,
    VehicleLink,
    finish_grants,
    grant_all,
)
from gcs.mavlink.startup import hand_over
from sitl.mavlink import setpoints
from sitl.model.params import load_vehicle
from sitl.vehicle import vehicle as vh
from sitl.warmups import VEHICLE, warm
from tests.waiting import wait_for

pytestmark = pytest.mark.integration
OUTER = 10  #: control ticks per 50 Hz outer-loop tick (500 Hz control)
START = (3.0, 4.0, 0.0)
YAW0 = 0.0  #: ENU heading 0 (NED 90 deg): the only heading the inner loop holds (docs/sitl.md)


@pytest.fixture(scope="module", autouse=True)
def _warm():
    warm(VEHICLE)


#: The connection strings a station may use (docs/gcs-link.md): the station's and the
#: vehicle's API link for each (``{port}``: a free port; serial: the two ends of a null modem).
TRANSPORTS = {
    "udpin": ("udpin:127.0.0.1:{port}", "udpout:127.0.0.1:{port}"),
    "udpout": ("udpout:127.0.0.1:{port}", "udpin:127.0.0.1:{port}"),
    "tcp": ("tcp:127.0.0.1:{port}", "tcpin:127.0.0.1:{port}"),
    "tcpin": ("tcpin:127.0.0.1:{port}", "tcp:127.0.0.1:{port}"),
    "serial": ("{station}", "{vehicle}"),
}


@contextlib.contextmanager
def lockstep_link(*extra: str, sysid: int = 1, start=START, transport: str = "udpin"):
    """A VehicleLink to a fresh lockstep vehicle started at ``start`` over ``transport`` (a
    :data:`TRANSPORTS` key). The station's end is open before the vehicle starts."""
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))  # somewhere for the GCS link to send
    args = ("--clock", "lockstep", "--start", ",".join(map(str, start)), "--local-origin",
            "home", *extra)  # (positions in the shared frame: the link maps nothing)
    station, vehicle = TRANSPORTS[transport]
    with contextlib.ExitStack() as stack:
        stack.callback(gcs_sock.close)
        port = free_tcp_port() if transport.startswith("tcp") else free_udp_port()
        ends = (stack.enter_context(null_modem()) if transport == "serial"
                else (None, None))
        url = station.format(port=port, station=ends[0])
        args = (*args, "--api-url", vehicle.format(port=port, vehicle=ends[1]))
        if transport == "tcp":  # (the vehicle listens first)
            stack.enter_context(sitl_process(port, gcs_sock.getsockname()[1], *args,
                                             sysid=sysid, instance=sysid - 1))
            assert wait_for(lambda: not port_is_free(port, socket.SOCK_STREAM), 60.0)
        link = stack.enter_context(VehicleLink(url, sysid=sysid, wait=False))
        if transport != "tcp":
            stack.enter_context(sitl_process(port, gcs_sock.getsockname()[1], *args,
                                             sysid=sysid, instance=sysid - 1))
        link.connect(30.0)
        yield link


class Replica:
    """The same vehicle stepped in this process, fed the setpoints exactly as on the wire."""

    def __init__(self, link: VehicleLink, start=START) -> None:
        self.v = vh.Vehicle(load_vehicle(), start)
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
        assert rep.v.set_mode(vh.Mode.OFFBOARD)[0] == vh.ACCEPTED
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
            link.set_mode(PX4_OFFBOARD)  # no setpoint stream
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


def take_off(links: list[VehicleLink], reps: list[Replica]) -> list:
    """Arm, stream a point 2 m above the start and switch to OFFBOARD (at tick 0)."""
    targets = []
    for link, rep in zip(links, reps, strict=True):
        link.arm()
        rep.v.arm()
        start = rep.v.state[0, :3]
        targets.append((start[0], start[1], 2.0))
        link.send_setpoint(targets[-1], (0.0, 0.0, 0.0), YAW0)
        link.start_offboard()
        rep.apply_setpoints()
        assert rep.v.set_mode(vh.Mode.OFFBOARD)[0] == vh.ACCEPTED
    return targets


def check(link: VehicleLink, rep: Replica, ticks: int) -> None:
    """The link's state after a grant is the replica's, bit for bit."""
    st = link.state()
    assert ticks == rep.v.ticks and st.time_boot_ms == ticks * 2
    pos, vel = rep.wire()
    assert np.array_equal(st.pos_enu, pos) and np.array_equal(st.vel_enu, vel)


def test_grants_in_flight_on_three_vehicles_at_once():
    """send_grant to every vehicle, then wait_grant each (in any order): every vehicle's
    state is its replica's, bit for bit, as with one grant at a time."""
    starts = [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 3.0, 0.0)]
    with contextlib.ExitStack() as stack:
        links = [stack.enter_context(lockstep_link(sysid=i + 1, start=st))
                 for i, st in enumerate(starts)]
        assert [link.sysid for link in links] == [1, 2, 3]
        reps = [Replica(link, st) for link, st in zip(links, starts, strict=True)]
        targets = take_off(links, reps)
        for k in range(150):  # 3 s: climbing
            for link, rep, target in zip(links, reps, targets, strict=True):
                link.send_setpoint(target, (0.0, 0.0, 0.0), YAW0)
                rep.apply_setpoints()
            for link in links:
                link.send_grant(OUTER)
            order = links if k % 2 else links[::-1]
            totals = {link.sysid: link.wait_grant() for link in order}
            for link, rep in zip(links, reps, strict=True):
                rep.v.step(OUTER)
                check(link, rep, totals[link.sysid])
        assert all(link.state().pos_enu[2] > 1.0 for link in links)
        for link, rep in zip(links, reps, strict=True):  # grant_all: the same, in one call
            link.send_setpoint(targets[0], (0.0, 0.0, 0.0), YAW0)
            rep.apply_setpoints()
        for total, link, rep in zip(grant_all(links, OUTER), links, reps, strict=True):
            rep.v.step(OUTER)
            check(link, rep, total)

        # One grant in flight per link; a wait needs a grant.
        links[0].send_grant(1)
        with pytest.raises(LinkError, match="still in flight"):
            links[0].send_grant(1)
        assert links[0].wait_grant() == reps[0].v.ticks + 1
        with pytest.raises(LinkError, match=r"no grant .* in flight"):
            links[0].wait_grant()
        # A refused grant among good ones raises on its own link only.
        links[1].send_grant(-1)
        links[2].send_grant(0)
        with pytest.raises(CommandRejectedError, match=r"LOCKSTEP_GRANT.*DENIED"):
            links[1].wait_grant()
        assert links[2].wait_grant() == reps[2].v.ticks
        assert links[1].grant(0) == reps[1].v.ticks  # the refused link takes new grants


@pytest.mark.parametrize("transport", [t for t in TRANSPORTS if t != "udpin"])
def test_every_connection_string_reads_the_same_values(transport):
    """UDP either way, TCP either way and a serial port: the same bit-exact state as the
    replica's through every connection (a byte stream's frames cut anywhere)."""
    with lockstep_link(transport=transport) as link:
        assert link.udp == transport.startswith("udp")
        rep = Replica(link)
        (target,) = take_off([link], [rep])
        for _ in range(100):
            step(link, rep, target)


class ScriptedVehicle:
    """A PX4-flavoured vehicle in a thread: heartbeats, ACKs every COMMAND_LONG (a grant
    ``answer_grants`` with LOCAL_POSITION_NED, ATTITUDE and the ACK in one datagram), keeps
    every datagram received. ``sign``: its frames are signed with ``KEY``. Grants follow
    protocol version 2 (an end tick T in param2/param3 caps the ticks run; a negative tick
    count is refused); ``ignore``: the first that many datagrams with a grant are lost (not
    answered, not run); ``stale``: the first that many grants with an end tick are answered
    with ``result_param2`` of the tick count before them, without running them; ``deny``:
    the first that many grants with an end tick are refused."""

    KEY = bytes(range(32))

    def __init__(self, answer_grants: bool = True, sign: bool = False, ignore: int = 0,
                 stale: int = 0, deny: int = 0) -> None:
        self.port, self.answer_grants = free_udp_port(), answer_grants
        self.ignore, self.stale, self.deny = ignore, stale, deny
        self.mav = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
        if sign:
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing = self.KEY, True
            self.mav.signing.link_id = 1
            # MAVLink signing time: 10 us units since 2015-01-01 (a receiver with a key
            # rejects a new stream more than a minute behind its own clock)
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.parser = mavlink.MAVLink(None)
        self.parser.signing.secret_key = self.KEY  # checks signed frames, takes unsigned ones
        self.parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
        self.received: list[bytes] = []
        self.ticks = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "ScriptedVehicle":
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def lpn(self) -> tuple:
        """The LOCAL_POSITION_NED fields at the current tick (odd float32 values)."""
        k = self.ticks
        return (2 * k, 0.1 * k, -1.0 / 3.0, -2.5 - k, math.pi, -0.0, 1e-3 * k)

    def _run(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                               mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.02)
            dest, last_hb = ("127.0.0.1", self.port), 0.0
            while not self._stop.is_set():
                if time.monotonic() - last_hb > 0.05:
                    s.sendto(hb.pack(self.mav), dest)
                    self.mav.seq = (self.mav.seq + 1) % 256
                    last_hb = time.monotonic()
                try:
                    data = s.recv(65535)
                except TimeoutError:
                    continue
                self.received.append(data)
                out = b""
                for m in self.parser.parse_buffer(data) or []:
                    if m.get_type() != "COMMAND_LONG":
                        continue
                    if m.command == CMD_LOCKSTEP_GRANT:
                        if not self.answer_grants or self.ignore > 0:
                            self.ignore -= 1
                            continue
                        end = int(m.param2) + int(m.param3) * 2**24
                        if m.param1 < 0 or (end and self.deny > 0):  # refused
                            self.deny -= 1 if end else 0
                            out += self._pack(mavlink.MAVLink_command_ack_message(
                                m.command, mavlink.MAV_RESULT_DENIED, 0, 0, m.get_srcSystem(),
                                m.get_srcComponent()))
                            continue
                        n = int(m.param1) if not end else min(int(m.param1),
                                                              max(0, end - self.ticks))
                        if end and self.stale > 0:
                            self.stale, n = self.stale - 1, 0
                        self.ticks += n
                        out += self._pack(mavlink.MAVLink_local_position_ned_message(
                            *self.lpn()))
                        out += self._pack(mavlink.MAVLink_attitude_message(
                            2 * self.ticks, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0))
                    out += self._pack(mavlink.MAVLink_command_ack_message(
                        m.command, 0, 0, self.ticks, m.get_srcSystem(), m.get_srcComponent()))
                if out:
                    s.sendto(out, dest)

    def _pack(self, msg) -> bytes:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame


def reference_setpoint(mav, seq: int, sysid: int, compid: int, pos, vel, yaw) -> bytes:
    """The frame pymavlink builds for a setpoint, computed as VehicleLink always did
    (np.nan_to_num), with pymavlink's own message and packing."""
    from common.frames import yaw_enu_to_ned

    pos_ned = [pos[1], pos[0], -pos[2]]
    vel_ned = [math.nan] * 3 if vel is None else [vel[1], vel[0], -vel[2]]
    mask = 0x1C0 | 0x800
    for bit, v in enumerate([*pos_ned, *vel_ned]):
        if math.isnan(v):
            mask |= 1 << bit
    if math.isnan(yaw):
        mask |= 0x400
    p, v = (np.nan_to_num(np.asarray(x, dtype=float), nan=0.0) for x in (pos_ned, vel_ned))
    yaw_ned = 0.0 if math.isnan(yaw) else yaw_enu_to_ned(yaw)
    ref = mavlink.MAVLink(None, srcSystem=mav.srcSystem, srcComponent=mav.srcComponent)
    ref.seq = seq
    return bytes(mavlink.MAVLink_set_position_target_local_ned_message(
        0, sysid, compid, mavlink.MAV_FRAME_LOCAL_NED, mask, *p.tolist(), *v.tolist(),
        0.0, 0.0, 0.0, yaw_ned, 0.0).pack(ref))


def wait_received(vehicle: ScriptedVehicle, count: int) -> list[bytes]:
    wait_for(lambda: len(vehicle.received) >= count, 5.0, step=0.01)
    return vehicle.received[-count:] if count else []


def test_setpoint_and_grant_bytes_are_pymavlinks():
    f32 = np.float32
    cases = [
        (np.array([3.0, 4.0, 2.0]), np.array([0.5, -0.25, 0.0]), 0.3),
        ((3, 4, 0), None, math.nan),  # ints, velocity ignored, heading kept
        ((math.nan, 4.0, -0.0), (1.0, math.nan, 0.1), -3.0),  # NaN axes, negative zero
        (np.array([1.1, 2.2, 3.3], dtype=f32), np.array([1e-40, 0, 7], dtype=f32), 1.0),
        ((3.4e38, -3.4e38, 1e-45), (0.1, 0.2, 0.3), math.pi),
    ]
    with ScriptedVehicle() as vehicle, VehicleLink(f"udpin:127.0.0.1:{vehicle.port}") as link:
        before = len(vehicle.received)
        expected = []
        for pos, vel, yaw in cases:
            expected.append(reference_setpoint(link.mav, link.mav.seq, link.sysid, link.compid,
                                               pos, vel, yaw))
            link.send_setpoint(pos, vel, yaw)
        ref = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        ref.seq = link.mav.seq
        expected.append(bytes(ref.command_long_encode(
            9, 1, CMD_LOCKSTEP_GRANT, 0, 25.0, 0, 0, 0, 0, 0, 0).pack(ref)))
        assert link.grant(25) == 25
        assert wait_received(vehicle, len(vehicle.received) - before) == expected
        # An infinity cannot go out as float32: the same error as ever, nothing sent.
        seq = link.mav.seq
        with pytest.raises(OverflowError):
            link.send_setpoint((math.inf, 0.0, 0.0), None)
        assert link.mav.seq == seq and link.last_setpoint[0] == cases[-1][0]
        # The received values are pymavlink's float32 decode, bit for bit.
        st = link.state()
        _t, x, y, z, vx, vy, vz = (float(np.float32(v)) for v in vehicle.lpn())
        assert st.time_boot_ms == 50
        assert st.pos_enu.tolist() == [y, x, -z] and st.vel_enu.tolist() == [vy, vx, -vz]
        assert math.copysign(1.0, st.vel_enu[0]) == -1.0  # vy = -0.0 stays -0.0


def test_signed_frames_both_ways():
    """A signing vehicle's frames are decoded through pymavlink; a link set up to sign
    sends signed setpoints and grants (sitl.mavlink.endpoint.fast_pack falls back to pymavlink)."""
    with ScriptedVehicle(sign=True) as vehicle, \
            VehicleLink(f"udpin:127.0.0.1:{vehicle.port}") as link:
        assert link.grant(10) == 10 and link.state().time_boot_ms == 20
        assert link.state().yaw_enu == pytest.approx(math.pi / 2 - 0.25)
        link.conn.setup_signing(ScriptedVehicle.KEY, sign_outgoing=True)
        before = len(vehicle.received)
        link.send_setpoint((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 0.0)
        assert link.grant(5) == 15
        frames = wait_received(vehicle, len(vehicle.received) - before)
        checker = mavlink.MAVLink(None)
        checker.signing.secret_key = ScriptedVehicle.KEY  # rejects anything unsigned
        msgs = [checker.decode(bytearray(f)) for f in frames]
        assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
        assert all(m._signed for m in msgs)
        assert (msgs[0].x, msgs[0].y, msgs[0].z) == (2.0, 1.0, -3.0)


def test_wait_grant_times_out_then_takes_a_new_grant():
    with ScriptedVehicle(answer_grants=False) as vehicle, \
            VehicleLink(f"udpin:127.0.0.1:{vehicle.port}") as link:
        link.send_grant(10)
        t0 = time.monotonic()
        with pytest.raises(LinkTimeoutError, match=r"LOCKSTEP_GRANT\(31010\) of 10 ticks"):
            link.wait_grant(timeout=0.3)
        assert 0.25 < time.monotonic() - t0 < 1.0
        with pytest.raises(LinkTimeoutError):
            grant_all([link], 3, timeout=0.1)
        link.send_grant(1)  # nothing in flight any more


def test_a_link_with_a_key_rejects_unsigned_frames():
    """The connection's signing rules apply to the frames the link decodes (pymavlink's)."""
    with ScriptedVehicle() as vehicle, VehicleLink(f"udpin:127.0.0.1:{vehicle.port}") as link:
        assert link.grant(1) == 1
        link.conn.setup_signing(ScriptedVehicle.KEY, sign_outgoing=True)
        with pytest.raises(LinkTimeoutError):
            link.grant(1, timeout=0.3)  # the vehicle's unsigned ACK is not accepted
        link.poll(0.3)  # (a late one is read, and rejected, here)
        link.conn.mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
        assert link.grant(1) == 3


def decode_all(datagram: bytes) -> list:
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(datagram) or []


def test_grant_v2_end_tick_split_and_setpoint_in_the_same_datagram():
    """Once the link knows the vehicle's tick count every grant carries its end tick T
    (param2 = T mod 2^24, param3 = T // 2^24); send_setpoint_and_grant puts pymavlink's
    setpoint frame and the grant frame in one datagram."""
    with ScriptedVehicle() as vehicle, VehicleLink(f"udpin:127.0.0.1:{vehicle.port}") as link:
        assert link.ticks is None
        assert link.grant(0) == 0 and link.ticks == 0  # relative (T = 0): learns the count
        for total in (10_000_000, 20_000_000):
            assert link.grant(10_000_000) == total == vehicle.ticks
            (grant,) = decode_all(wait_received(vehicle, 1)[0])
            assert (grant.param1, grant.param2 + grant.param3 * 2**24) == (1e7, total)
            assert grant.param2 < 2**24 and grant.param3 == total // 2**24
        ref = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        ref.seq = link.mav.seq
        pos, vel = (3.0, 4.0, 2.0), (0.5, -0.25, 0.0)
        expected = reference_setpoint(link.mav, link.mav.seq, 9, 1, pos, vel, 0.3)
        ref.seq = (link.mav.seq + 1) % 256
        t = 20_000_010
        expected += bytes(ref.command_long_encode(9, 1, CMD_LOCKSTEP_GRANT, 0, 10.0,
                                                  t % 2**24, t // 2**24, 0, 0, 0, 0).pack(ref))
        before = len(vehicle.received)
        link.send_setpoint_and_grant(pos, vel, 0.3, 10)
        assert link.wait_grant() == t
        assert vehicle.received[before:] == [expected]
        assert link.last_setpoint == (pos, vel, 0.3)


def test_a_lost_grant_is_resent_and_a_stale_ack_ignored():
    """A grant with an end tick that gets no answer is resent every GRANT_RESEND_S (the same
    frames, new sequence numbers); an ACK whose result_param2 is not T does not finish it.
    A relative grant (tick count unknown, n > 0) is never resent."""
    with ScriptedVehicle(ignore=2, stale=1) as vehicle, \
            VehicleLink(f"udpin:127.0.0.1:{vehicle.port}") as link:
        before = len(vehicle.received)
        with pytest.raises(LinkTimeoutError):
            link.grant(5, timeout=3 * GRANT_RESEND_S)  # lost; relative: not resent
        assert len(vehicle.received) == before + 1 and link.ticks is None
        t0 = time.monotonic()
        assert link.grant(0) == 0  # lost once, resent, answered (0 ticks: safe to resend)
        assert GRANT_RESEND_S <= time.monotonic() - t0 < 3 * GRANT_RESEND_S
        (first,), (again,) = (decode_all(d) for d in wait_received(vehicle, 2))
        assert first.to_dict() == again.to_dict()  # the same grant ...
        assert again.get_seq() == (first.get_seq() + 1) % 256  # ... with a new number
        t0 = time.monotonic()
        assert link.grant(10) == 10 == vehicle.ticks  # a stale ACK (0) first, then resent
        assert GRANT_RESEND_S <= time.monotonic() - t0 < 3 * GRANT_RESEND_S


def test_finish_grants_yields_in_answer_order_and_abandons_on_error():
    with ScriptedVehicle(ignore=1) as slow, ScriptedVehicle() as fast, \
            VehicleLink(f"udpin:127.0.0.1:{slow.port}") as a, \
            VehicleLink(f"udpin:127.0.0.1:{fast.port}") as b:
        assert grant_all([b], 0) == [0]
        b.send_grant(3)
        a.send_grant(0)  # lost once: answered after a resend
        assert [(link, ticks) for link, ticks in finish_grants([a, b])] == [(b, 3), (a, 0)]
        with pytest.raises(LinkError, match="no grant"):
            next(finish_grants([a]))
        a.send_grant(2)  # (relative: a.ticks is known, so T = 2)
        b.send_grant(-1)  # refused
        with pytest.raises(CommandRejectedError):
            dict(finish_grants([a, b]))
        assert a.grant(0) == slow.ticks and b.grant(0) == 3  # both take new grants


def _group_setpoints() -> np.ndarray:
    """Two setpoint rows (sitl.model.control layout: position, velocity ENU, ...)."""
    rows = np.zeros((2, 10))
    rows[0, :6] = (3.0, 4.0, 2.0, 0.5, -0.25, 0.0)
    rows[1, :6] = (-1.0 / 3.0, 2.0, 2.5, 0.0, -0.0, 0.1)
    return rows


def test_link_group_sends_the_bytes_of_each_link_and_collects_in_compiled_calls(monkeypatch):
    """LinkGroup.send frames every link's setpoint + grant in one call: the bytes
    send_setpoint_and_grant sends, the same sequence numbers; LinkGroup.finish collects the
    answers with gcs.mavlink.exchange.next_answer: in answer order, a stale ACK ignored and the
    grant
    resent, heartbeats (declined by the scan) and a stranger's datagram taken by the general
    path in between; a refusal raises, a silent vehicle times out, and both abandon the rest."""
    import gcs.mavlink.exchange as gl

    calls = []
    next_answer = gl.next_answer

    def spy(*args):
        calls.append(1)
        return next_answer(*args)

    monkeypatch.setattr(gl, "next_answer", spy)
    with ScriptedVehicle(stale=1) as slow, ScriptedVehicle() as fast, \
            VehicleLink(f"udpin:127.0.0.1:{slow.port}") as a, \
            VehicleLink(f"udpin:127.0.0.1:{fast.port}") as b, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        calls.clear()  # (the links load the kernel when they open)
        assert grant_all([a, b], 0) == [0, 0] and calls  # relative: the same collector
        group, rows = LinkGroup([a, b]), _group_setpoints()
        expected = []
        for link, row in zip((a, b), rows.tolist(), strict=True):
            ref = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
            ref.seq = (link.mav.seq + 1) % 256
            expected.append(reference_setpoint(link.mav, link.mav.seq, 9, 1, row[:3], row[3:6],
                                               0.3)
                            + bytes(ref.command_long_encode(9, 1, CMD_LOCKSTEP_GRANT, 0, 10.0,
                                                            10.0, 0, 0, 0, 0, 0).pack(ref)))
        seqs = [a.mav.seq, b.mav.seq]
        counts = [len(slow.received), len(fast.received)]
        group.send(rows, 0.3, 10)
        assert [a.mav.seq, b.mav.seq] == [(s + 2) % 256 for s in seqs]
        hb = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
        stranger.bind(("127.0.0.1", 0))
        stranger.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(hb),
                        a.conn.port.getsockname())
        t0 = time.monotonic()
        assert [(link, ticks) for link, ticks in group.finish()] == [(b, 10), (a, 10)]
        assert time.monotonic() - t0 >= GRANT_RESEND_S  # a's first answer was stale
        assert calls and stranger.getsockname() in a.conn.clients and a.sysid == 9
        assert slow.received[counts[0]] == expected[0]
        assert fast.received[counts[1]] == expected[1]
        first, again = (decode_all(d) for d in slow.received[counts[0]:counts[0] + 2])
        assert [m.to_dict() for m in first] == [m.to_dict() for m in again]  # the resend ...
        assert again[0].get_seq() == (first[1].get_seq() + 1) % 256  # ... newly numbered
        lpn = slow.lpn()
        np.testing.assert_array_equal(a.state().pos_enu,
                                      np.float32([lpn[2], lpn[1], -lpn[3]]).astype(float))
        assert b.grant(0) == 10 and a.last_setpoint[0] == rows[0, :3].tolist()
        seq = b.mav.seq  # without a grant: the setpoint alone, as send_setpoint sends it
        expected = reference_setpoint(b.mav, seq, 9, 1, rows[1, :3], rows[1, 3:6], 0.3)
        count = len(fast.received)
        group.send(rows, 0.3, None)
        assert wait_received(fast, count + 1)[-1] == expected
        assert b.mav.seq == (seq + 1) % 256 and b.pending is None

    with ScriptedVehicle(deny=1) as refusing, ScriptedVehicle() as good, \
            ScriptedVehicle(answer_grants=False) as silent, \
            VehicleLink(f"udpin:127.0.0.1:{refusing.port}") as a, \
            VehicleLink(f"udpin:127.0.0.1:{good.port}") as b, \
            VehicleLink(f"udpin:127.0.0.1:{silent.port}") as c:
        assert grant_all([a, b], 0) == [0, 0]
        calls.clear()
        group = LinkGroup([a, b])
        group.send(_group_setpoints(), 0.3, 5)
        with pytest.raises(CommandRejectedError, match="DENIED"):
            dict(group.finish())
        assert calls and a.pending is None and b.pending is None  # b abandoned (if unanswered)
        assert a.ticks == 0 and a.grant(0) == 0 and b.grant(0) == 5  # both take new grants
        c.ticks = 0  # (as if learnt: the silent vehicle never answers a grant)
        group = LinkGroup([b, c])
        group.send(_group_setpoints(), 0.3, 5)
        before = len(silent.received)
        with pytest.raises(LinkTimeoutError, match=r"systems \[9\] within 0.6 s"):
            dict(group.finish(timeout=0.6))
        assert c.ticks is None and c.pending is None
        assert len(silent.received) - before >= 2  # resent while waiting


def test_link_group_takes_the_general_path_after_a_signal():
    """A signal during the compiled wait (poll fails with EINTR) hands the rest of the
    collection to finish_grants: the grants still finish, the handler has run."""
    import signal

    fired = []
    old = signal.signal(signal.SIGALRM, lambda *_: fired.append(1))
    try:
        with ScriptedVehicle(stale=1) as slow, \
                VehicleLink(f"udpin:127.0.0.1:{slow.port}") as a:
            assert a.grant(0) == 0
            group = LinkGroup([a])
            group.send(_group_setpoints()[:1], 0.3, 4)
            signal.setitimer(signal.ITIMER_REAL, 0.05)
            assert list(group.finish()) == [(a, 4)] and fired
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _streaming(link: VehicleLink) -> None:
    """A takeoff setpoint, sent again whenever the link waits (the station's keep-alive)."""
    link.send_setpoint((START[0], START[1], 2.0), (0.0, 0.0, 0.0), YAW0)
    link.on_wait = lambda: link.send_setpoint(*link.last_setpoint)


def test_the_hand_over_ends_only_once_the_heartbeat_says_armed_in_offboard():
    """A vehicle whose OFFBOARD switch is accepted while its heartbeat says disarmed (as a PX4
    whose arm went through late and fell back): :func:`hand_over` arms it again, switches
    again and returns only once a heartbeat says armed in OFFBOARD, saying why it retried."""
    lines: list[str] = []
    with lockstep_link() as link:
        _streaming(link)
        hand_over(link, say=lines.append)
        assert link.armed and link.mode == PX4_OFFBOARD
    assert lines == ["vehicle 1 (px4): not armed in OFFBOARD (its heartbeat says disarmed in "
                     "OFFBOARD); retrying"]


def test_a_vehicle_that_never_gets_armed_in_offboard_is_named_within_the_bound():
    """A vehicle that refuses every arm (``QS_ARM_DENY``): one :class:`LinkError` naming it
    after the hand-over's bound, its own reason said while it retried."""
    lines: list[str] = []
    with lockstep_link("--param", "QS_ARM_DENY=1") as link:
        _streaming(link)
        began = time.monotonic()
        with pytest.raises(LinkError, match=r"vehicle 1 \(px4\) not armed in OFFBOARD within "
                           "5 s"):
            hand_over(link, timeout=5.0, say=lines.append)
        assert time.monotonic() - began >= 5.0
        assert not link.armed
    assert any("QS_ARM_DENY" in line for line in lines), lines

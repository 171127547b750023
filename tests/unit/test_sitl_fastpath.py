"""The compiled lockstep fast path (sitl.fastpath, sitl.stretch) against the general path:
the same datagrams to two vehicles on real UDP sockets, one with ``fast_path=False``; every
byte they send on both links, and their tlogs, must be the same."""

from __future__ import annotations

import math
import os
import socket

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from sitl import vehicle as vh
from sitl.commands import CMD_LOCKSTEP_GRANT, END_TICK_SPLIT
from sitl.launch import warm_kernels
from sitl.link import MavlinkServer
from sitl.params import load_vehicle

NAN = math.nan
_SP_MASK = 0x9F8  # position and yaw
_SP_VEL_MASK = 0x1C0 | 0x800  # position, velocity and yaw


class Rig:
    """A lockstep MavlinkServer and the station's two sockets (API, GCS)."""

    def __init__(self, fast_path: bool, log_dir) -> None:
        self.socks = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.settimeout(5.0)
            self.socks.append(s)
        api, gcs = (f"udpout:127.0.0.1:{s.getsockname()[1]}" for s in self.socks)
        self.v = vh.Vehicle(load_vehicle(), (1.0, -2.0, 0.0))
        self.srv = MavlinkServer(self.v, 1, (47.4, 8.5, 488.0), api, gcs, lockstep=True,
                                 log_dir=log_dir, wall_epoch=False, fast_path=fast_path)
        self.srv.presence_heartbeat()  # binds the vehicle's sockets
        self.srv.flush()
        self.addr = ("127.0.0.1", self.srv.api.conn.port.getsockname()[1])
        self.got: list[list[bytes]] = [[], []]
        self.drain()

    def drain(self) -> None:
        for k, s in enumerate(self.socks):
            s.setblocking(False)
            while True:
                try:
                    self.got[k].append(s.recv(65535))
                except BlockingIOError:
                    break
            s.settimeout(5.0)

    def send(self, data: bytes) -> None:
        self.socks[0].sendto(data, self.addr)
        while self.srv.poll_one(self.srv.api) is None:
            pass
        self.drain()

    def close(self) -> None:
        self.srv.close()
        for s in self.socks:
            s.close()


class Station:
    """Packs frames with pymavlink (its own sequence numbers)."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def command(self, cmd: int, *params: float, target: int = 1) -> bytes:
        p = [*params, *[0.0] * (7 - len(params))]
        return self.pack(mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p))

    def grant(self, n: int, end: int = 0, target: int = 1) -> bytes:
        return self.command(CMD_LOCKSTEP_GRANT, float(n), float(end % END_TICK_SPLIT),
                            float(end // END_TICK_SPLIT), target=target)

    def setpoint(self, n: float, e: float, d: float, yaw: float = 0.5, mask: int = _SP_MASK,
                 vel=(0.0, 0.0, 0.0), target: int = 1,
                 frame: int = mavlink.MAV_FRAME_LOCAL_NED) -> bytes:
        return self.pack(mavlink.MAVLink_set_position_target_local_ned_message(
            0, target, 1, frame, mask, n, e, d, *vel, 0, 0, 0, yaw, 0.0))


def _script(st: Station):
    """The datagrams of a flight: take off, Offboard, standard datagrams of every kind, and
    the ones the fast path must leave to the general path."""
    yield st.command(400, 1.0)  # arm
    yield st.command(22, *[NAN] * 7)  # take off to 2.5 m
    for _ in range(25):
        yield st.grant(100)  # the climb; then Hold (batched in compiled code)
    for _ in range(5):
        yield st.setpoint(-2.0, 1.0, -2.5) + st.grant(0)
    yield st.command(176, 1, 6, 0)  # OFFBOARD
    ticks = 25 * 100
    for k in range(400):
        n = (10, 10, 10, 1, 37, 10, 0, 250)[k % 8]
        ticks += n
        sp = st.setpoint(-2.0 + 0.01 * k, 1.0 - 0.005 * k, -2.5 - 0.002 * k, 0.5 + 0.001 * k)
        if k % 5 == 1:
            sp = st.setpoint(-2.0, 1.0, -2.6, 0.3, _SP_VEL_MASK, (0.1, -0.05, 0.02))
        if k % 11 == 3:
            sp = st.setpoint(-2.0, 1.0, -2.5, 0.0, _SP_MASK | 0x400)  # no yaw: axis by axis
        data = sp + st.grant(n, ticks)
        if k % 17 == 5:
            data = data[:-3] + bytes([data[-3] ^ 0x55]) + data[-2:]  # a bad CRC
            ticks -= n
        if k % 19 == 7:
            data = st.setpoint(NAN, 0.0, -2.5) + st.grant(n, ticks)  # rejected setpoint
        if k % 23 == 9:
            data = sp + st.grant(n, ticks, target=2)  # a grant for another vehicle
            ticks -= n
        if k % 29 == 11:
            data += b"\x00\x01"  # trailing garbage
        yield data
        if k % 13 == 6:
            yield data  # resent: runs nothing, sends the telemetry of its tick again
        if k == 100:
            yield st.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 1e4)
        if k == 200:
            yield st.command(511, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 4e4)
        if k == 300:
            yield st.command(511, mavlink.MAVLINK_MSG_ID_HEARTBEAT, -1)


@pytest.mark.parametrize("tlog", [False, True])
def test_fast_path_sends_the_bytes_of_the_general_path(tmp_path, tlog):
    warm_kernels()
    rigs = [Rig(fast, tmp_path / str(fast) if tlog else None) for fast in (True, False)]
    try:
        for data in _script(Station()):
            for rig in rigs:
                rig.send(data)
        fast, general = rigs
        assert fast.v.mode == vh.MODE_OFFBOARD and fast.v.state[0, 2] > 2.0
        for link in (0, 1):
            assert len(fast.got[link]) == len(general.got[link]) > 100
            assert fast.got[link] == general.got[link]
        assert (fast.v.state == general.v.state).all() and fast.v.ticks == general.v.ticks
        assert fast.srv.fast_datagrams > 250 and fast.srv.fast_ticks > 10000
        assert general.srv.fast_datagrams == general.srv.fast_ticks == 0
    finally:
        for rig in rigs:
            rig.close()
    if tlog:
        for name in ("api", "gcs"):
            a, b = ((tmp_path / str(f) / f"sitl-1-{name}.tlog").read_bytes()
                    for f in (True, False))
            assert a == b and len(a) > 10000

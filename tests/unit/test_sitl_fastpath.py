"""The lockstep vehicle on real UDP sockets, its compiled paths (sitl.mavlink.fastpath,
sitl.mavlink.stretches) included: scripted flights whose every datagram pymavlink decodes to
the protocol's answers (ACKs of the right tick counts, telemetry at the right sim times, one
sequence number per frame), whose tlogs pymavlink reads back, taking every exit of the
steady-grant kernel."""

from __future__ import annotations

import collections
import itertools
import math
import select
import socket
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.constants import CMD_LOCKSTEP_GRANT, END_SPLIT, TICKS_MASK
from sitl.mavlink import fastpath as fast
from sitl.mavlink.commands import AT_END, grant_ticks
from sitl.mavlink.server import MavlinkServer
from sitl.model.params import load_vehicle
from sitl.vehicle import vehicle as vh
from sitl.warmups import VEHICLE, warm

pytestmark = pytest.mark.integration  # (real UDP sockets)

NAN = math.nan
_SP_MASK = 0x9F8  # position and yaw
_SP_VEL_MASK = 0x1C0 | 0x800  # position, velocity and yaw


class Rig:
    """A lockstep MavlinkServer and the station's two sockets (API, GCS)."""

    def __init__(self, log_dir) -> None:
        self.socks = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.settimeout(5.0)
            self.socks.append(s)
        api, gcs = (f"udpout:127.0.0.1:{s.getsockname()[1]}" for s in self.socks)
        self.v = vh.Vehicle(load_vehicle(), (1.0, -2.0, 0.0))
        self.srv = MavlinkServer(self.v, 1, (47.4, 8.5, 488.0), api, gcs, lockstep=True,
                                 log_dir=log_dir, wall_epoch=False)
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

    def send_batch(self, batch: list[bytes], loop: bool) -> None:
        """Send all of ``batch``, then handle it: in the lockstep loop's compiled loop
        (``loop``: :meth:`MavlinkServer.serve_lockstep`) or datagram by datagram."""
        for data in batch:
            self.socks[0].sendto(data, self.addr)
        fd = self.srv.api.fileno()
        while select.select([fd], [], [], 0.05)[0]:
            if loop:
                assert self.srv.serve_lockstep(time.perf_counter() + 0.002, 1.0)
            else:
                self.srv.poll_one(self.srv.api)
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
        return self.command(CMD_LOCKSTEP_GRANT, float(n), float(end % END_SPLIT),
                            float(end // END_SPLIT), target=target)

    def param(self, name: str, value: float, kind: int = mavlink.MAV_PARAM_TYPE_REAL32) -> bytes:
        if kind == mavlink.MAV_PARAM_TYPE_INT32:  # bytewise encoding (PX4)
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return self.pack(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, kind))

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


def _steady_exits(st: Station):
    """Datagrams that take each way out of the steady-grant kernel
    (:func:`sitl.mavlink.fastpath.serve_loop`) besides serving: standard datagrams of a vehicle
    that is not steady (taking off; Hold, a failsafe Hold, a geofence breach are steady), of
    another frame, with a target that is not a whole row or is rejected, with a grant that is
    refused, runs no ticks or re-sends; stops in the ticks (a due message that is not hot, the
    end of the offboard idle time, a stretch that is not clear of the geofence) and a reply too
    large for one datagram."""
    yield st.command(400, 1.0)  # arm
    yield st.command(22, *[NAN] * 7)  # take off to 2.5 m
    for _ in range(3):
        yield st.setpoint(-2.0, 1.0, -2.5) + st.grant(100)  # taking off: not steady
    for _ in range(22):
        yield st.grant(100)
    for k in range(20):
        yield st.setpoint(-2.0, 1.0, -2.5) + st.grant(20 + k)  # Hold: steady
    yield st.command(176, 1, 6, 0)  # OFFBOARD
    yield st.param("GF_ACTION", 1, mavlink.MAV_PARAM_TYPE_INT32)  # a breach only warns
    yield st.param("GF_MAX_HOR_DIST", 5.0)
    for k in range(120):
        yield st.setpoint(-2.0 + 0.08 * k, 1.0, -2.5) + st.grant(10)  # out of the fence
    yield st.setpoint(-2.0, 1.0, -2.5, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED) + st.grant(10)
    yield st.setpoint(math.inf, 1.0, -2.5) + st.grant(10)  # rejected
    yield st.setpoint(8.0, 1.0, -2.5) + st.grant(1.5)  # refused: bad tick count
    yield st.setpoint(8.0, 1.0, -2.5) + st.command(CMD_LOCKSTEP_GRANT, 10.0, 0.5)  # bad end
    yield st.setpoint(8.0, 1.0, -2.5) + st.grant(0)
    for mid in (mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_ALTITUDE):
        yield st.command(511, mid, -1)  # (the API link's non-hot streams at 2 and 10 Hz)
    for _ in range(5):
        yield st.setpoint(8.0, 1.0, -2.5) + st.grant(150)  # more than a datagram of telemetry
    for _ in range(3):
        yield st.setpoint(8.0, 1.0, -2.5) + st.grant(10)
    yield st.setpoint(8.0, 1.0, -2.5) + st.grant(700)  # past COM_OF_LOSS_T: failsafe Hold
    for _ in range(30):
        yield st.setpoint(8.0, 1.0, -2.5) + st.grant(100)  # failsafe Hold, then Land


def _partial_reason(serve) -> str:
    """Why :func:`sitl.mavlink.fastpath.serve_standard` stopped (PARTIAL; its record)."""
    sv = serve[0]
    if sv["status"] != 0:
        return "due"
    return "stopped" if sv["reached"] < sv["end"] else "size"


def _decode(datagrams: list[bytes]) -> list:
    """Every message of ``datagrams`` (pymavlink's robust parser), in order."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    msgs = []
    for data in datagrams:
        msgs += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    return msgs


def _expected_acks(datagrams: list[bytes], sysid: int = 1) -> list[tuple[int, int]]:
    """(result, result_param2) of the grant ACKs the protocol asks for (docs/sitl.md): the
    grants addressed to us in the datagrams that pymavlink decodes whole, run by the rule of
    :func:`sitl.mavlink.commands.grant_ticks` from tick 0."""
    ticks, acks = 0, []
    for msgs in map(lambda d: _decode([d]), datagrams):
        for m in msgs:
            if (m.get_type() != "COMMAND_LONG" or m.command != CMD_LOCKSTEP_GRANT
                    or m.target_system not in (0, sysid)):
                continue
            k = grant_ticks(m.param1, m.param2, m.param3, ticks)
            if k < 0 and k != AT_END:
                acks.append((mavlink.MAV_RESULT_DENIED, 0))
                continue
            ticks += max(k, 0)
            acks.append((mavlink.MAV_RESULT_ACCEPTED, ticks & TICKS_MASK))
    return acks


def _check_link(msgs: list, period_ms: int, repeats: bool) -> None:
    """One sequence number per frame; LOCAL_POSITION_NED every ``period_ms`` of sim time
    from the first tick on (``repeats``: a repeated grant may send the one of its tick
    again)."""
    seqs = [m.get_seq() for m in msgs]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    stamps = [m.time_boot_ms for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert stamps[0] == 2  # (the first tick: 2 ms at 500 Hz)
    steps = {b - a for a, b in itertools.pairwise(stamps[1:])}
    assert stamps[1] == period_ms and steps <= ({period_ms, 0} if repeats else {period_ms})


def _run(tmp_path, tlog: bool, script, monkeypatch, batch: int = 0,
         repeats: bool = False) -> tuple[Rig, collections.Counter]:
    """A rig through ``script`` (``batch``: in batches of that many datagrams, through the
    compiled loop) and its checks; (the rig, the kernel's outcomes)."""
    warm(VEHICLE)
    seen: collections.Counter = collections.Counter()
    serve = fast.serve_loop

    def spy(*args):
        status = serve(*args)
        seen[status] += 1
        if status == fast.PARTIAL:
            seen[_partial_reason(args[0])] += 1  # (its record)
        return status

    monkeypatch.setattr(fast, "serve_loop", spy)
    rig = Rig(tmp_path if tlog else None)
    try:
        datagrams = list(script(Station()))
        for k in range(0, len(datagrams), batch or 1):
            if batch:
                rig.send_batch(datagrams[k:k + batch], True)
            else:
                rig.send(datagrams[k])
        api, gcs = (_decode(got) for got in rig.got)
        assert len(api) > 1000 and len(gcs) > 300
        acks = [(m.result, m.result_param2) for m in api
                if m.get_type() == "COMMAND_ACK" and m.command == CMD_LOCKSTEP_GRANT]
        assert acks == _expected_acks(datagrams)
        assert all((m.target_system, m.target_component) == (255, 190) for m in api
                   if m.get_type() == "COMMAND_ACK")
        _check_link(api, 20, repeats)  # LOCAL_POSITION_NED 50 Hz on the API link, 10 on GCS
        _check_link(gcs, 100, False)
        last = [m for m in api if m.get_type() == "LOCAL_POSITION_NED"][-1]
        assert rig.v.ticks % 10 == 0 and last.time_boot_ms == rig.v.ticks * 2
        s = rig.v.state[0]
        assert (last.x, last.y, last.z) == tuple(float(v) for v in
                                                 (s[1].astype("f4"), s[0].astype("f4"),
                                                  (-s[2]).astype("f4")))
        rig.srv.close()
        if tlog:
            for name, sent in (("api", api), ("gcs", gcs)):
                log = mavutil.mavlink_connection(str(tmp_path / f"sitl-1-{name}.tlog"))
                logged = []
                while (m := log.recv_msg()) is not None:
                    if m.get_type() != "BAD_DATA":
                        logged.append(m)
                log.close()
                ours = [m.get_msgbuf() for m in logged if m.get_srcSystem() == 1]
                assert ours == [m.get_msgbuf() for m in sent]  # every frame sent, in order
                if name == "api":  # and every valid frame received
                    assert len(logged) - len(ours) == rig.srv.api.received > 300
    finally:
        rig.close()
    return rig, seen


@pytest.mark.parametrize("tlog", [False, True])
def test_steady_grant_kernel_exits(tmp_path, tlog, monkeypatch):
    rig, seen = _run(tmp_path, tlog, _steady_exits, monkeypatch)
    assert rig.v.mode == vh.Mode.LAND and rig.v.fence.breached
    for outcome in (fast.SERVED, fast.PARTIAL, fast.DECLINED, fast.NOT_STANDARD, "due",
                    "stopped", "size"):
        assert seen[outcome] > 0, (outcome, seen)
    assert seen[fast.SERVED] > 100, seen


@pytest.mark.parametrize("tlog", [False, True])
def test_steady_grant_loop_serves_datagram_after_datagram(tmp_path, tlog, monkeypatch):
    """The compiled loop (several datagrams waiting) answers each as the protocol says."""
    rig, seen = _run(tmp_path, tlog, _steady_exits, monkeypatch, batch=4)
    assert rig.srv.fast_datagrams > 150 and seen[fast.SERVED] == 0, seen
    assert seen[fast.PARTIAL] > 0 and seen[fast.DECLINED] > 0, seen


@pytest.mark.parametrize("tlog", [False, True])
def test_lockstep_flight_answers_every_grant(tmp_path, tlog, monkeypatch):
    """End-tick grants, repeats (the telemetry of tick T again, then its ACK), a bad CRC
    and a grant for another vehicle (no answer, the bad frame counted), a rejected
    setpoint (a STATUSTEXT), trailing garbage (counted)."""
    rig, _ = _run(tmp_path, tlog, _script, monkeypatch, repeats=True)
    assert rig.v.mode == vh.Mode.OFFBOARD and rig.v.state[0, 2] > 2.0
    assert rig.srv.fast_datagrams > 250 and rig.srv.fast_ticks > 10000
    assert rig.srv.api.bad >= 400 // 17 + 400 // 29

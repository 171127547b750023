"""Lockstep grant protocol version 2 (docs/sitl.md "Lockstep protocol") against a real
``qswarm sitl --clock lockstep`` process, with pymavlink on real UDP sockets."""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import sitl_process
from common.mavlink.constants import CMD_LOCKSTEP_GRANT
from common.mavlink.constants import END_SPLIT as END_TICK_SPLIT
from sitl.probe import Client
from sitl.warmups import VEHICLE, warm

pytestmark = pytest.mark.integration
REFUSED = "Time grant refused: bad end tick"


@pytest.fixture(scope="module", autouse=True)
def _warm():
    warm(VEHICLE)


@pytest.fixture()
def api():
    """The API-link client of a lockstep vehicle (sysid 1) at tick 0; stopped afterwards."""
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep"):
        api.wait("HEARTBEAT", 30.0)
        api.log.clear()
        yield api
    api.close()
    gcs.close()


class Station:
    """Sends what a v2 station sends: one datagram of frames packed with pymavlink."""

    def __init__(self, api: Client) -> None:
        self.api = api
        self.addr = next(iter(api.conn.clients))

    def grant_frame(self, n: float, param2: float = 0.0, param3: float = 0.0) -> bytes:
        msg = mavlink.MAVLink_command_long_message(1, 1, CMD_LOCKSTEP_GRANT, 0, n, param2,
                                                   param3, 0, 0, 0, 0)
        return bytes(msg.pack(self.api.mav))

    def setpoint_frame(self) -> bytes:
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 0.0, 0.0, -2.5, 0, 0, 0, 0, 0, 0,
            math.pi / 2, 0.0)
        return bytes(msg.pack(self.api.mav))

    def send(self, *frames: bytes) -> None:
        """Send ``frames`` as one datagram (each already has its own sequence number)."""
        self.api.conn.port.sendto(b"".join(frames), self.addr)
        self.api.mav.seq = (self.api.mav.seq + len(frames)) % 256

    def exchange(self, *frames: bytes) -> tuple[list, object]:
        """Send one datagram; (messages received before the grant's ACK, the ACK)."""
        start = len(self.api.log)
        self.send(*frames)
        ack = self.api.wait("COMMAND_ACK", 5.0, lambda m: m.command == CMD_LOCKSTEP_GRANT)
        before = self.api.log[start:]
        return before[:before.index(ack)], ack


def split(end_tick: int) -> tuple[float, float]:
    """(param2, param3) of end tick ``end_tick``."""
    return float(end_tick % END_TICK_SPLIT), float(end_tick // END_TICK_SPLIT)


def ticks_now(station: Station) -> int:
    """The vehicle's tick count, from the ACK of an n = 0 grant."""
    return station.exchange(station.grant_frame(0))[1].result_param2


def test_grant_with_end_tick_runs_to_it(api):
    st = Station(api)
    t0 = ticks_now(st)
    _, ack = st.exchange(st.grant_frame(10, *split(t0 + 10)))
    assert (ack.result, ack.result_param2) == (mavlink.MAV_RESULT_ACCEPTED, t0 + 10)
    _, ack = st.exchange(st.grant_frame(10, *split(t0 + 15)))  # min(n, T - ticks) = 5
    assert ack.result_param2 == t0 + 15
    big = t0 + 15 + END_TICK_SPLIT  # param3 = 1: T far ahead, n ticks run
    _, ack = st.exchange(st.grant_frame(7, *split(big)))
    assert ack.result_param2 == t0 + 22 and split(big)[1] == 1.0


def test_repeated_grant_runs_nothing_and_resends_the_telemetry_of_its_tick(api):
    st = Station(api)
    t0 = ticks_now(st)
    end = t0 + 10 - t0 % 10  # a tick at which the 50 Hz streams fall due on the API link
    grant = split(end)
    first, ack1 = st.exchange(st.setpoint_frame(), st.grant_frame(end - t0, *grant))
    again, ack2 = st.exchange(st.setpoint_frame(), st.grant_frame(end - t0, *grant))
    assert ack1.result_param2 == ack2.result_param2 == end
    assert ticks_now(st) == end  # the repeat ran no tick
    lpn1 = [m for m in first if m.get_type() == "LOCAL_POSITION_NED"]
    lpn2 = [m for m in again if m.get_type() == "LOCAL_POSITION_NED"]
    assert lpn1 and len(lpn2) == 1
    assert lpn2[0].to_dict() == lpn1[-1].to_dict()  # the same stamp and values
    assert lpn2[0].get_seq() != lpn1[-1].get_seq()  # sent again, new sequence numbers

    def of_tick(msgs):  # the frames of tick `end`: their payloads (sequence numbers differ)
        return [(m.get_msgId(), bytes(m.get_payload())) for m in msgs
                if getattr(m, "time_boot_ms", None) == lpn1[-1].time_boot_ms]

    assert of_tick(again) == of_tick(first)[-len(of_tick(again)):]


def test_a_delayed_grant_runs_nothing_and_its_ack_comes_with_the_current_telemetry(api):
    """A copy of an earlier grant that arrives after later ones (the network delayed it):
    no tick runs, and its ACK, which carries the current tick count, comes after the
    telemetry of the current tick, so a station that takes it for the answer to its grant
    ending there reads the right state."""
    st = Station(api)
    t0 = ticks_now(st)
    end = t0 + 20 - t0 % 10  # a tick at which the 50 Hz streams fall due on the API link
    first, _ = st.exchange(st.grant_frame(end - t0, *split(end)))
    late, ack = st.exchange(st.grant_frame(10, *split(end - 10)))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.result_param2 == end
    lpn = [m for m in first if m.get_type() == "LOCAL_POSITION_NED"]
    assert [m.to_dict() for m in late if m.get_type() == "LOCAL_POSITION_NED"] == [
        lpn[-1].to_dict()]  # tick `end`'s, sent again
    assert ticks_now(st) == end


@pytest.mark.parametrize("param2, param3", [
    (math.nan, 0.0), (math.inf, 0.0), (-1.0, 0.0), (1.5, 0.0), (float(END_TICK_SPLIT), 0.0),
    (5.0, -1.0), (5.0, 0.5), (5.0, math.nan), (0.0, math.inf)])
def test_bad_end_tick_denied_with_statustext(api, param2, param3):
    st = Station(api)
    t0 = ticks_now(st)
    ack = st.exchange(st.grant_frame(10, param2, param3))[1]
    assert ack.result == mavlink.MAV_RESULT_DENIED
    texts = [m.text for m in api.log if m.get_type() == "STATUSTEXT"]
    assert REFUSED in texts
    assert ticks_now(st) == t0


def test_legacy_grants_are_relative(api):
    """T = 0 (what every older client sends): n ticks, every time."""
    st = Station(api)
    t0 = ticks_now(st)
    for k in (1, 2):
        assert st.exchange(st.grant_frame(7))[1].result_param2 == t0 + 7 * k
    assert api.grant(5).result_param2 == t0 + 19  # sitl.probe's grant: COMMAND_LONG, p2 = 0

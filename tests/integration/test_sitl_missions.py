"""Missions, geofence and rally items, go-to, PING and FTP: a pymavlink ground station against
a real ``qswarm sitl`` process (lockstep, so the flights are fast and exact)."""

import math
import time

import pytest
import test_sitl_pymavlink as pymavlink_tests
from pymavlink.dialects.v20 import common as mavlink

from common import frames
from common.mavlink.constants import PX4_HOLD, PX4_MISSION, PX4_RTL
from sitl.app import DEFAULT_HOME
from sitl.mavlink import ftp, missions

pytestmark = pytest.mark.integration
m = mavlink
NAN = math.nan
HZ = 500
REL = m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FENCE, RALLY = m.MAV_MISSION_TYPE_FENCE, m.MAV_MISSION_TYPE_RALLY
#: the fixtures: kernels loaded once; (api client, gcs client, process) of a lockstep vehicle
_warm, lockstep = pymavlink_tests._warm, pymavlink_tests.lockstep


def latlon(east: float, north: float) -> tuple[int, int]:
    """Degrees * 1e7 of a point of the world ENU plane (origin DEFAULT_HOME)."""
    lat, lon, _ = frames.local_enu_to_global((east, north, 0.0), *DEFAULT_HOME)
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


def item(seq, command, east=None, north=None, alt=0.0, p1=0.0, p2=0.0, p3=0.0, p4=0.0,
         frame=REL, mtype=0):
    x, y = (0, 0) if east is None else latlon(east, north)
    return m.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, p1, p2, p3, p4,
                                              x, y, alt, mtype)


def wait_any(client, types, timeout=3.0):
    """The first message of one of ``types``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        while client.pending:
            msg = client.pending.popleft()
            if msg.get_type() in types:
                return msg
        client.recv(max(0.0, end - time.monotonic()))
    raise TimeoutError(f"none of {types} within {timeout} s")


def upload(client, items, mtype=0):
    """Upload ``items`` answering the vehicle's requests; the final MISSION_ACK."""
    client.drain()
    client.mav.mission_count_send(1, 1, len(items), mtype)
    while True:
        msg = wait_any(client, ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
        if msg.get_type() == "MISSION_ACK":
            return msg
        assert msg.mission_type == mtype
        client.mav.send(items[msg.seq])


def download(client, mtype=0):
    """Every item of ``mtype`` as MISSION_ITEM_INT messages, then our MISSION_ACK."""
    client.drain()
    client.mav.mission_request_list_send(1, 1, mtype)
    count = client.wait("MISSION_COUNT", 3.0).count
    got = []
    for seq in range(count):
        client.mav.mission_request_int_send(1, 1, seq, mtype)
        got.append(client.wait("MISSION_ITEM_INT", 3.0, lambda msg, s=seq: msg.seq == s))
    client.mav.mission_ack_send(1, 1, m.MAV_MISSION_ACCEPTED, mtype)
    return got


def fields(msg):
    """What an item says (not its seq, target, current flag)."""
    return (msg.frame, msg.command, msg.autocontinue, msg.param1, msg.param2, msg.param3,
            msg.param4, msg.x, msg.y, msg.z, msg.mission_type)


def heartbeat(client):
    """The next HEARTBEAT (a tick granted; the log is cleared first)."""
    client.log.clear()
    client.grant(1)
    beats = [x for x in client.log if x.get_type() == "HEARTBEAT"]
    return beats[-1] if beats else client.wait("HEARTBEAT", 5.0)


def fly(client, seconds, until=None, chunk=HZ // 10, also=None):
    """Grant up to ``seconds`` of sim time in chunks (reading client ``also`` too); stop once
    ``until(log)`` holds."""
    for _ in range(int(seconds * HZ / chunk)):
        client.grant(chunk)
        if also is not None:
            also.recv(0.0)
        if until is not None and until(client.log):
            return True
    return until is None


def reached(log):
    return [x.seq for x in log if x.get_type() == "MISSION_ITEM_REACHED"]


def last(log, mtype):
    return [x for x in log if x.get_type() == mtype][-1]


def take_off(api, alt=5.0):
    assert api.command(400, 1.0).result == 0
    assert api.command(22, NAN, 0, 0, NAN, NAN, NAN, alt + DEFAULT_HOME[2]).result == 0
    assert fly(api, 20, lambda log: any(x.get_type() == "STATUSTEXT"
                                        and x.text == "Takeoff complete" for x in log))


MISSION = [
    item(0, m.MAV_CMD_NAV_TAKEOFF, alt=5.0),
    item(1, m.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=3.0, p3=-1.0, frame=m.MAV_FRAME_MISSION),
    item(2, m.MAV_CMD_NAV_WAYPOINT, 10.0, 0.0, 5.0),
    item(3, m.MAV_CMD_NAV_WAYPOINT, 10.0, 10.0, 5.0, p1=1.0),  # hold 1 s
    item(4, m.MAV_CMD_NAV_WAYPOINT, 0.0, 10.0, 7.0),
    item(5, m.MAV_CMD_NAV_WAYPOINT, -5.0, 5.0, 5.0, p2=1.0),  # acceptance radius 1 m
    item(6, m.MAV_CMD_NAV_WAYPOINT, 0.0, 3.0, 5.0),
    item(7, m.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=m.MAV_FRAME_MISSION),
]


@pytest.mark.parametrize("lockstep", [("--param", "RTL_RETURN_ALT=6")], indirect=True)
def test_mission_upload_read_back_fly_pause_resume_rtl_land(lockstep):
    api, gcs, _ = lockstep
    ack = upload(api, MISSION)
    assert ack.type == m.MAV_MISSION_ACCEPTED and (ack.target_system, ack.target_component) == (
        245, 190)
    back = download(gcs)  # the other link reads the same mission
    assert [fields(x) for x in back] == [fields(x) for x in MISSION]
    assert [x.current for x in back] == [1] + [0] * (len(MISSION) - 1)
    # Arm in AUTO.MISSION: it takes off and flies.
    assert api.command(176, 1, 4, 4).result == 0  # AUTO.MISSION
    assert api.command(400, 1.0).result == 0
    assert fly(api, 60, lambda log: 3 in reached(log), also=gcs)
    assert reached(api.log) == [0, 1, 2, 3]
    cur = last(api.log, "MISSION_CURRENT")
    assert cur.seq == 4 and cur.total == len(MISSION)
    assert cur.mission_state == m.MISSION_STATE_ACTIVE and cur.mission_mode == 1
    # Pause: Hold where it is; nothing more is reached.
    assert api.command(176, 1, 4, 3).result == 0
    here = last(api.log, "LOCAL_POSITION_NED")
    api.log.clear()
    fly(api, 3, also=gcs)
    there = last(api.log, "LOCAL_POSITION_NED")
    assert math.dist((here.x, here.y), (there.x, there.y)) < 1.0 and not reached(api.log)
    assert last(api.log, "MISSION_CURRENT").mission_state == m.MISSION_STATE_PAUSED
    assert heartbeat(api).custom_mode == PX4_HOLD
    # Resume from the current item, then RTL (item 7) and land at home.
    assert api.command(176, 1, 4, 4).result == 0
    assert fly(api, 60, lambda log: 7 in reached(log), also=gcs)
    assert reached(api.log) == [4, 5, 6, 7]
    assert heartbeat(api).custom_mode == PX4_RTL
    assert fly(api, 60, lambda log: any(x.get_type() == "STATUSTEXT" and "disarmed" in x.text
                                        for x in log))
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.hypot(pos.x, pos.y) < 1.0 and abs(pos.z) < 0.2  # home
    gcs.recv(0.2)
    assert sorted(set(reached(gcs.log))) == list(range(len(MISSION)))  # on both links


def test_malformed_uploads_get_the_right_mission_ack(lockstep):
    api, _, _ = lockstep
    wp = item(0, m.MAV_CMD_NAV_WAYPOINT, 5.0, 5.0, 5.0)
    # Unsupported command, unsupported frame, invalid parameter: that error, nothing stored.
    for bad, result in (
        (item(0, m.MAV_CMD_DO_SET_SERVO, frame=m.MAV_FRAME_MISSION), m.MAV_MISSION_UNSUPPORTED),
        (item(0, m.MAV_CMD_NAV_WAYPOINT, 5.0, 5.0, 5.0, frame=m.MAV_FRAME_LOCAL_NED),
         m.MAV_MISSION_UNSUPPORTED_FRAME),
        (item(0, m.MAV_CMD_NAV_LOITER_TIME, 5.0, 5.0, 5.0, p1=-1.0),
         m.MAV_MISSION_INVALID_PARAM1),
        (item(0, m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 1.0, 1.0), m.MAV_MISSION_UNSUPPORTED),
    ):
        assert upload(api, [bad]).type == result
    assert download(api) == []
    # Too many items.
    api.mav.mission_count_send(1, 1, 5000, 0)
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_NO_SPACE
    # Out of order: an item beyond the count ends the upload; one inside it is re-requested.
    api.drain()
    api.mav.mission_count_send(1, 1, 2, 0)
    assert api.wait("MISSION_REQUEST_INT", 3.0).seq == 0
    api.mav.send(item(1, m.MAV_CMD_NAV_WAYPOINT, 5.0, 5.0, 5.0))
    assert api.wait("MISSION_REQUEST_INT", 3.0).seq == 0
    # A second MISSION_COUNT from another partner on the link while busy: ERROR.
    other = m.MAVLink(None, srcSystem=200, srcComponent=1)
    api.conn.write(other.mission_count_encode(1, 1, 3, 0).pack(other))
    assert api.wait("MISSION_ACK", 3.0, lambda a: a.target_system == 200).type == (
        m.MAV_MISSION_ERROR)
    api.mav.send(item(5, m.MAV_CMD_NAV_WAYPOINT, 5.0, 5.0, 5.0))
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_INVALID_SEQUENCE
    # An item when no upload is in progress: ERROR.
    api.mav.send(wp)
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_ERROR
    # A fence polygon with the wrong vertex count.
    poly = [item(k, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, e, n, p1=4.0, mtype=FENCE)
            for k, (e, n) in enumerate(((0, 0), (9, 0), (9, 9)))]
    assert upload(api, poly, FENCE).type == m.MAV_MISSION_INVALID
    # Unanswered requests: sent again (every 250 ms), then, 5 s after the uploader's last
    # message, the upload is cancelled.
    api.drain()
    api.log.clear()
    api.mav.mission_count_send(1, 1, 3, 0)
    t0 = time.monotonic()
    ack = api.wait("MISSION_ACK", 15.0)
    waited = time.monotonic() - t0
    print(f"upload cancelled after {waited:.2f} s")
    requests = [x for x in api.log if x.get_type() == "MISSION_REQUEST_INT"]
    assert ack.type == m.MAV_MISSION_OPERATION_CANCELLED
    assert waited >= missions.UPLOAD_TIMEOUT_S - 0.1
    assert len(requests) > 2 and {x.seq for x in requests} == {0}  # the first and retries
    # After all that, a good upload is stored.
    assert upload(api, [wp]).type == m.MAV_MISSION_ACCEPTED
    assert [fields(x) for x in download(api)] == [fields(wp)]


def test_partial_lists_clear_and_set_current(lockstep):
    api, _, _ = lockstep
    wps = [item(k, m.MAV_CMD_NAV_WAYPOINT, 2.0 * k, 0.0, 5.0) for k in range(4)]
    assert upload(api, wps).type == m.MAV_MISSION_ACCEPTED
    # Partial download of items 1..2, and a bad range.
    api.drain()
    api.mav.mission_request_partial_list_send(1, 1, 1, 2, 0)
    got = [api.wait("MISSION_ITEM_INT", 3.0) for _ in range(2)]
    assert [x.seq for x in got] == [1, 2]
    api.mav.mission_request_partial_list_send(1, 1, 3, 9, 0)
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_INVALID_SEQUENCE
    # Partial upload replaces item 2 only.
    new = item(2, m.MAV_CMD_NAV_LOITER_TIME, 1.0, 1.0, 6.0, p1=3.0)
    api.drain()
    api.mav.mission_write_partial_list_send(1, 1, 2, 2, 0)
    assert api.wait("MISSION_REQUEST_INT", 3.0).seq == 2
    api.mav.send(new)
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_ACCEPTED
    assert [fields(x) for x in download(api)] == [fields(x) for x in (*wps[:2], new, wps[3])]
    api.mav.mission_write_partial_list_send(1, 1, 3, 4, 0)
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_INVALID_SEQUENCE
    # MISSION_SET_CURRENT: MISSION_CURRENT on success, a STATUSTEXT for a bad index.
    api.drain()
    api.mav.mission_set_current_send(1, 1, 3)
    cur = api.wait("MISSION_CURRENT", 3.0)
    assert cur.seq == 3 and cur.mission_state == m.MISSION_STATE_NOT_STARTED
    api.mav.mission_set_current_send(1, 1, 9)
    assert "does not exist" in api.wait("STATUSTEXT", 3.0).text
    ack = api.command(m.MAV_CMD_DO_SET_MISSION_CURRENT, 1)
    assert ack.result == 0 and api.wait("MISSION_CURRENT", 3.0).seq == 1
    assert api.command(m.MAV_CMD_DO_SET_MISSION_CURRENT, 7).result == m.MAV_RESULT_DENIED
    # Clear: nothing left, MISSION_CURRENT says no mission, starting it is denied.
    api.mav.mission_clear_all_send(1, 1, 0)
    assert api.wait("MISSION_ACK", 3.0).type == m.MAV_MISSION_ACCEPTED
    assert last(api.log, "MISSION_CURRENT").mission_state == m.MISSION_STATE_NO_MISSION
    assert download(api) == []
    assert api.command(m.MAV_CMD_MISSION_START).result == m.MAV_RESULT_DENIED
    assert api.command(176, 1, 4, 4).result == m.MAV_RESULT_DENIED


def test_mission_start_command_and_upload_in_flight_replaces(lockstep):
    api, _, _ = lockstep
    take_off(api)
    assert upload(api, [item(0, m.MAV_CMD_NAV_WAYPOINT, 30.0, 0.0, 5.0)]).type == 0
    assert api.command(m.MAV_CMD_MISSION_START, 0, 0).result == 0
    assert heartbeat(api).custom_mode == PX4_MISSION
    fly(api, 2)
    # A new mission while flying the old one: flown at once from its first item.
    assert upload(api, [item(0, m.MAV_CMD_NAV_WAYPOINT, 0.0, 8.0, 5.0)]).type == 0
    assert fly(api, 30, lambda log: 0 in reached(log))
    pos = last(api.log, "LOCAL_POSITION_NED")  # NED: north 8, east 0
    assert math.hypot(pos.x - 8.0, pos.y) < 2.0
    assert last(api.log, "MISSION_CURRENT").mission_state == m.MISSION_STATE_COMPLETE


def test_reposition_goes_to_the_point_within_1_m(lockstep):
    api, _, _ = lockstep
    take_off(api)
    lat, lon = latlon(6.0, -4.0)  # 6 m east, 4 m south, 8 m above home
    api.mav.command_int_send(1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_DO_REPOSITION,
                             0, 0, -1, m.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN, lat, lon,
                             8.0)
    assert api.wait("COMMAND_ACK", 3.0, lambda a: a.command == 192).result == 0
    fly(api, 15)
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.dist((pos.x, pos.y, pos.z), (-4.0, 6.0, -8.0)) < 1.0
    assert heartbeat(api).custom_mode == PX4_HOLD
    # NaN position: keep it; a new altitude only.
    api.mav.command_int_send(1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_DO_REPOSITION,
                             0, 0, 2.0, 1, 0, NAN, 2**31 - 1, 2**31 - 1, 4.0)
    assert api.wait("COMMAND_ACK", 3.0, lambda a: a.command == 192).result == 0
    fly(api, 10)
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.dist((pos.x, pos.y, pos.z), (-4.0, 6.0, -4.0)) < 1.0
    # Without the change-mode flag, a vehicle in another mode than Hold stays.
    assert upload(api, [item(0, m.MAV_CMD_NAV_LOITER_UNLIM, 6.0, -4.0, 4.0)]).type == 0
    assert api.command(176, 1, 4, 4).result == 0
    api.mav.command_int_send(1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_DO_REPOSITION,
                             0, 0, -1, 0, 0, NAN, lat, lon, 20.0)
    assert api.wait("COMMAND_ACK", 3.0, lambda a: a.command == 192).result == 0
    fly(api, 5)
    assert last(api.log, "LOCAL_POSITION_NED").z > -5.0
    assert heartbeat(api).custom_mode == PX4_MISSION


def test_ping_and_ftp_answered(lockstep):
    api, _, _ = lockstep
    api.mav.ping_send(123456789, 42, 0, 0)
    pong = api.wait("PING", 3.0)
    assert (pong.time_usec, pong.seq) == (123456789, 42)
    assert (pong.target_system, pong.target_component) == (245, 190)
    api.mav.ping_send(5, 6, 245, 190)  # a reply to someone's ping: not answered
    with pytest.raises(TimeoutError):
        api.wait("PING", 0.5)
    for opcode, kind, err in ((ftp.OPEN_FILE_RO, ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
                              (ftp.LIST_DIRECTORY, ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
                              (ftp.READ_FILE, ftp.NAK, ftp.ERR_INVALID_SESSION),
                              (ftp.RESET_SESSIONS, ftp.ACK, None), (99, ftp.NAK, 7)):
        req = ftp.HEADER.pack(17, 0, opcode, 0, 0, 0, 0, 0) + b"@PARAM/param.pck"
        api.mav.file_transfer_protocol_send(0, 1, 1, list(req.ljust(251, b"\0")))
        got = bytes(api.wait("FILE_TRANSFER_PROTOCOL", 3.0).payload)
        seq, _, op, size, req_op, *_ = ftp.HEADER.unpack_from(got)
        assert (seq, op, req_op) == (18, kind, opcode)
        if err is not None:
            assert size == 1 and got[ftp.HEADER.size] == err


@pytest.mark.parametrize("lockstep", [("--obstacle=20,0,10,3", "--obstacle=-5,12.5,4,1.5")],
                         indirect=True)
def test_obstacles_are_fence_circles_and_an_uploaded_fence_is_enforced(lockstep):
    api, gcs, _ = lockstep
    circles = download(gcs, FENCE)
    assert [x.command for x in circles] == [m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION] * 2
    assert [(x.x, x.y) for x in circles] == [latlon(20.0, 0.0), latlon(-5.0, 12.5)]
    assert [(x.param1, x.z) for x in circles] == [(3.0, 10.0), (1.5, 4.0)]
    # Shown, not enforced: the vehicle flies through the first one.
    take_off(api)
    lat, lon = latlon(20.0, 0.0)
    api.mav.command_int_send(1, 1, REL, m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN, lat, lon,
                             5.0)
    assert api.wait("COMMAND_ACK", 3.0, lambda a: a.command == 192).result == 0
    fly(api, 10)
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.hypot(pos.x, pos.y - 20.0) < 1.0
    assert not any(x.get_type() == "STATUSTEXT" and "Geofence" in x.text for x in api.log)
    # An uploaded fence (an inclusion circle of 10 m around the start) is enforced: Hold.
    fence = [item(0, m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0.0, 0.0, p1=10.0, mtype=FENCE)]
    assert upload(api, fence, FENCE).type == m.MAV_MISSION_ACCEPTED
    assert [fields(x) for x in download(api, FENCE)] == [fields(fence[0])]
    fly(api, 1)
    assert any(x.get_type() == "STATUSTEXT" and x.text == "Geofence breached" for x in api.log)
    assert heartbeat(api).custom_mode == PX4_HOLD
    api.mav.mission_clear_all_send(1, 1, FENCE)
    assert api.wait("MISSION_ACK", 3.0).type == 0 and download(api, FENCE) == []


@pytest.mark.parametrize("lockstep", [("--param", "RTL_RETURN_ALT=6")], indirect=True)
def test_rtl_lands_at_the_nearest_rally_point(lockstep):
    api, _, _ = lockstep
    rally = [item(0, m.MAV_CMD_NAV_RALLY_POINT, 30.0, 0.0, 5.0, mtype=RALLY),
             item(1, m.MAV_CMD_NAV_RALLY_POINT, -8.0, 12.0, 5.0, mtype=RALLY)]
    assert upload(api, rally, RALLY).type == m.MAV_MISSION_ACCEPTED
    assert [fields(x) for x in download(api, RALLY)] == [fields(x) for x in rally]
    take_off(api)
    lat, lon = latlon(-6.0, 10.0)  # nearer the second rally point than home
    api.mav.command_int_send(1, 1, REL, m.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN, lat, lon,
                             5.0)
    fly(api, 10)
    assert api.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == 0
    assert fly(api, 60, lambda log: any(x.get_type() == "STATUSTEXT" and "disarmed" in x.text
                                        for x in log))
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.hypot(pos.x - 12.0, pos.y + 8.0) < 1.0


def test_launched_vehicles_offer_the_scenarios_obstacles_as_fence_circles():
    """``qswarm run --engine sitl`` starts its vehicles with the scenario's obstacles."""
    from contextlib import ExitStack

    from common.launch import free_udp_port
    from gcs.sim.scenario import load_scenario
    from gcs.station.launcher import start_vehicles
    from gcs.station.options import Options
    from sitl.probe import Client

    res = load_scenario("case3_various_obstacles")
    obstacles = res.scenario.obstacle_array()
    api = Client()
    with ExitStack() as stack:
        start_vehicles(stack, res, [f"udpout:127.0.0.1:{api.port}"],
                       f"udpout:127.0.0.1:{free_udp_port()}", Options(clock="lockstep"), sysids=[1])
        api.wait("HEARTBEAT", 30.0)
        circles = download(api, FENCE)
    api.close()
    assert [x.command for x in circles] == [m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION] * len(obstacles)
    assert [(x.param1, x.z) for x in circles] == [(r, h) for _, _, h, r in obstacles]
    # Where they are (the frame's origin aside): their offsets from the first one.
    ref = circles[0]
    for x, (e, n, _, _) in zip(circles, obstacles, strict=True):
        east, north, _ = frames.global_to_local_enu(x.x * 1e-7, x.y * 1e-7, 0.0, ref.x * 1e-7,
                                                    ref.y * 1e-7, 0.0)
        assert math.hypot(east - (e - obstacles[0][0]), north - (n - obstacles[0][1])) < 0.05


def test_upload_with_a_3_s_pause_between_items_completes(lockstep):
    """A ground station silent for 3 s in the middle of an upload (within PX4's 5 s) still
    completes it."""
    api, _, _ = lockstep
    items = [item(k, m.MAV_CMD_NAV_WAYPOINT, 5.0 * k, 0.0, 5.0) for k in range(3)]
    api.drain()
    api.mav.mission_count_send(1, 1, len(items), 0)
    paused = False
    while True:
        msg = wait_any(api, ("MISSION_REQUEST_INT", "MISSION_ACK"), 10.0)
        if msg.get_type() == "MISSION_ACK":
            break
        if msg.seq == 1 and not paused:
            time.sleep(3.0)  # the pause under test
            paused = True
        api.mav.send(items[msg.seq])
    assert paused and msg.type == m.MAV_MISSION_ACCEPTED
    assert [fields(x) for x in download(api)] == [fields(x) for x in items]


def test_do_jump_repeats_the_items_between(lockstep):
    """DO_JUMP (p1 the item, p2 the repeat count) flies items 1-2 three times; a jump to
    itself or beyond the mission is refused."""
    api, _, _ = lockstep
    bad = [item(0, m.MAV_CMD_DO_JUMP, p1=0.0, p2=1.0, frame=m.MAV_FRAME_MISSION)]
    assert upload(api, bad).type == m.MAV_MISSION_INVALID_PARAM1
    plan = [
        item(0, m.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        item(1, m.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 5.0),
        item(2, m.MAV_CMD_NAV_WAYPOINT, 6.0, 6.0, 5.0),
        item(3, m.MAV_CMD_DO_JUMP, p1=1.0, p2=2.0, frame=m.MAV_FRAME_MISSION),
        item(4, m.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 5.0),
    ]
    assert upload(api, plan).type == m.MAV_MISSION_ACCEPTED
    assert [x.command for x in download(api)][3] == m.MAV_CMD_DO_JUMP
    assert api.command(176, 1, 4, 4).result == 0
    assert api.command(400, 1.0).result == 0
    assert fly(api, 120, lambda log: 4 in reached(log))
    assert reached(api.log) == [0, 1, 2, 3, 1, 2, 3, 1, 2, 3, 4]


def test_do_land_start_jumps_to_the_landing_sequence(lockstep):
    """DO_LAND_START (MAVProxy's ``land``) flies the mission from its DO_LAND_START item:
    here out of an unlimited loiter, to land 10 m north; without one it is CANCELLED."""
    api, _, _ = lockstep
    take_off(api)
    no_landing = [item(0, m.MAV_CMD_NAV_WAYPOINT, 3.0, 0.0, 5.0)]
    assert upload(api, no_landing).type == m.MAV_MISSION_ACCEPTED
    assert api.command(m.MAV_CMD_DO_LAND_START).result == 6  # MAV_RESULT_CANCELLED
    plan = [
        item(0, m.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 5.0),
        item(1, m.MAV_CMD_NAV_LOITER_UNLIM, 6.0, 0.0, 5.0),
        item(2, m.MAV_CMD_DO_LAND_START, frame=m.MAV_FRAME_MISSION),
        item(3, m.MAV_CMD_NAV_WAYPOINT, 0.0, 10.0, 5.0),
        item(4, m.MAV_CMD_NAV_LAND, 0.0, 10.0),
    ]
    assert upload(api, plan).type == m.MAV_MISSION_ACCEPTED
    assert api.command(m.MAV_CMD_MISSION_START, 0, 0).result == 0
    assert fly(api, 30, lambda log: 0 in reached(log))
    fly(api, 3)
    assert last(api.log, "MISSION_CURRENT").seq == 1  # loitering for ever
    api.log.clear()
    assert api.command(m.MAV_CMD_DO_LAND_START).result == m.MAV_RESULT_ACCEPTED
    assert fly(api, 60, lambda log: 4 in reached(log))
    assert reached(api.log) == [2, 3, 4]
    assert {x.custom_mode for x in api.log if x.get_type() == "HEARTBEAT"} >= {PX4_MISSION}
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.hypot(pos.x - 10.0, pos.y) < 1.0 and abs(pos.z) < 0.2


def test_take_off_items_fly_to_their_position(lockstep):
    """A take-off item's latitude/longitude is flown to: on the ground after the vertical
    climb, in the air as a waypoint (10 m up, a take-off item 6 m east at 8 m: there, not
    down in place)."""
    api, _, _ = lockstep
    assert upload(api, [item(0, m.MAV_CMD_NAV_TAKEOFF, 0.0, 6.0, 4.0)]).type == 0
    assert api.command(176, 1, 4, 4).result == 0
    assert api.command(400, 1.0).result == 0
    assert fly(api, 40, lambda log: 0 in reached(log))
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.dist((pos.x, pos.y, pos.z), (6.0, 0.0, -4.0)) < 2.0  # NED: 6 north, 4 up
    assert api.command(m.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN,
                       DEFAULT_HOME[2] + 10.0).result == 0
    assert fly(api, 20, lambda log: any(x.get_type() == "STATUSTEXT"
                                        and x.text == "Takeoff complete" for x in log))
    assert upload(api, [item(0, m.MAV_CMD_NAV_TAKEOFF, 6.0, 6.0, 8.0)]).type == 0
    api.log.clear()
    assert api.command(176, 1, 4, 4).result == 0
    assert fly(api, 40, lambda log: 0 in reached(log))
    pos = last(api.log, "LOCAL_POSITION_NED")
    assert math.dist((pos.x, pos.y), (6.0, 6.0)) < 2.0 and abs(pos.z + 8.0) < 0.8

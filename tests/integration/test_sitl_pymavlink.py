"""The SITL vehicle process against a pymavlink ground station on real UDP sockets."""

import itertools
import math
import signal
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.launch import sitl_process
from common.mavlink.constants import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, PX4_RTL
from sitl.probe import Client
from sitl.vehicle import vehicle as vh
from sitl.warmups import VEHICLE, warm

pytestmark = pytest.mark.integration
NAN = math.nan
HZ = 500
POS_ONLY = 0x9F8  # MAVSDK's position + yaw mask
#: NED yaw of ENU heading 0. The inner loop (sitl/model/control.py) assumes psi ~ 0 (paper): other
#: headings are not flown here.
YAW_EAST = math.pi / 2


@pytest.fixture(scope="module", autouse=True)
def _warm():
    warm(VEHICLE)


@pytest.fixture()
def lockstep(request):
    """(api client, gcs client, process) of a lockstep vehicle; killed afterwards."""
    extra = getattr(request, "param", ())
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep", *extra) as proc:
        api.wait("HEARTBEAT", 30.0)
        gcs.wait("HEARTBEAT", 5.0)
        api.log.clear()
        yield api, gcs, proc
    api.close()
    gcs.close()


def heartbeat_after(api, ticks=1):
    api.log.clear()
    api.grant(ticks)
    hbs = [m for m in api.log if m.get_type() == "HEARTBEAT"]
    if hbs:
        return hbs[-1]
    return api.wait("HEARTBEAT", 5.0)


def sp_local(api, n, e, d, yaw=NAN, mask=POS_ONLY, target=1):
    api.mav.set_position_target_local_ned_send(
        0, target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0.0
    )


def take_off(api, alt=10.0, max_s=40.0):
    assert api.command(400, 1.0).result == 0
    assert api.command(22, NAN, 0, 0, NAN, NAN, NAN, NAN).result == 0
    for _ in range(int(max_s * 5)):
        api.grant(HZ // 5)
        if any(m.get_type() == "STATUSTEXT" and m.text == "Takeoff complete" for m in api.log):
            return
    raise AssertionError("takeoff did not complete")


def test_heartbeat_fields(lockstep):
    api, gcs, _ = lockstep
    hb = heartbeat_after(api, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == PX4_HOLD and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    ss = [m for m in api.log if m.get_type() == "SYS_STATUS"][-1]
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    api.command(400, 1.0)
    hb = heartbeat_after(api, HZ)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert gcs.wait("HEARTBEAT", 2.0).custom_mode == PX4_HOLD


def test_stream_rates_after_set_message_interval(lockstep):
    api, _, _ = lockstep
    lpn, att = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert api.command(511, lpn, 1e6 / 100.0).result == 0
    assert api.command(511, att, 1e6 / 25.0).result == 0
    assert api.command(511, mavlink.MAVLINK_MSG_ID_VFR_HUD, -1).result == 0  # off
    assert api.command(511, 12345, 1000).result == mavlink.MAV_RESULT_UNSUPPORTED
    api.grant(1)
    api.log.clear()
    for _ in range(10):
        api.grant(HZ // 5)  # 2 s of sim time in all
    count = {}
    for m in api.log:
        count[m.get_type()] = count.get(m.get_type(), 0) + 1
    assert abs(count["LOCAL_POSITION_NED"] - 200) <= 20
    assert abs(count["ATTITUDE"] - 50) <= 5
    assert abs(count["HEARTBEAT"] - 2) <= 0.2 * 2
    assert "VFR_HUD" not in count
    # Realtime check of the same mechanism: the default heartbeat is 1 Hz of sim time.
    stamps = [m.time_boot_ms for m in api.log if m.get_type() == "LOCAL_POSITION_NED"]
    assert all(b - a == 10 for a, b in itertools.pairwise(stamps))


def test_every_command_answered(lockstep):
    api, _, _ = lockstep
    m = mavlink
    R = m  # results
    expect = [
        (m.MAV_CMD_REQUEST_MESSAGE, (148,), R.MAV_RESULT_ACCEPTED, "AUTOPILOT_VERSION"),
        (m.MAV_CMD_REQUEST_MESSAGE, (242,), R.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
        (m.MAV_CMD_REQUEST_MESSAGE, (300,), R.MAV_RESULT_UNSUPPORTED, None),
        (
            m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            (1,),
            R.MAV_RESULT_ACCEPTED,
            "AUTOPILOT_VERSION",
        ),
        (m.MAV_CMD_GET_HOME_POSITION, (), R.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
        (m.MAV_CMD_SET_MESSAGE_INTERVAL, (245, 1e6), R.MAV_RESULT_ACCEPTED, None),
        (m.MAV_CMD_GET_MESSAGE_INTERVAL, (245,), R.MAV_RESULT_ACCEPTED, "MESSAGE_INTERVAL"),
        (m.MAV_CMD_DO_SET_MODE, (1, 6, 0), R.MAV_RESULT_TEMPORARILY_REJECTED, None),
        (m.MAV_CMD_DO_SET_MODE, (1, 3, 0), R.MAV_RESULT_DENIED, None),  # POSCTL
        (m.MAV_CMD_DO_SET_MODE, (0, 4, 3), R.MAV_RESULT_UNSUPPORTED, None),
        (m.MAV_CMD_DO_SET_MODE, (1, 4, 3), R.MAV_RESULT_ACCEPTED, None),
        (m.MAV_CMD_NAV_LAND, (), R.MAV_RESULT_DENIED, None),  # not armed
        (m.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), R.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_DO_REPOSITION, (-1, 1, 0, NAN, NAN, NAN, NAN), R.MAV_RESULT_DENIED, None),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (0,), R.MAV_RESULT_ACCEPTED, None),
        (m.MAV_CMD_DO_CHANGE_SPEED, (1, 4.0, -1), R.MAV_RESULT_ACCEPTED, None),
        (m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (2,), R.MAV_RESULT_DENIED, None),  # no shutdown
        (m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (1,), R.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
        (m.MAV_CMD_USER_2, (), R.MAV_RESULT_UNSUPPORTED, None),
        (m.MAV_CMD_NAV_TAKEOFF, (NAN, 0, 0, NAN, NAN, NAN, NAN), R.MAV_RESULT_ACCEPTED, None),
        (m.MAV_CMD_COMPONENT_ARM_DISARM, (1,), R.MAV_RESULT_ACCEPTED, None),
    ]
    for cmd, params, result, reply in expect:
        api.log.clear()
        ack = api.command(cmd, *params)
        assert ack.result == result, (cmd, params, ack)
        assert (ack.target_system, ack.target_component) == (245, 190)
        if reply:
            api.wait(reply, 2.0)
    api.grant(10 * HZ)  # take off (AUTO.TAKEOFF then Hold)
    assert heartbeat_after(api).custom_mode == PX4_HOLD
    # Legacy SET_MODE is acknowledged with command 11.
    api.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_RTL)
    ack = api.wait("COMMAND_ACK", 2.0, lambda a: a.command == 11)
    assert ack.result == 0
    # DO_REPOSITION as COMMAND_INT (QGC), in flight: accepted, then Hold.
    api.mav.command_int_send(
        1,
        1,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        m.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1,
        1,
        0,
        NAN,
        int(47.3978 * 1e7),
        int(8.5456 * 1e7),
        6.0,
    )
    ack = api.wait("COMMAND_ACK", 2.0, lambda a: a.command == m.MAV_CMD_DO_REPOSITION)
    assert ack.result == 0
    assert api.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == R.MAV_RESULT_DENIED
    assert api.command(m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == R.MAV_RESULT_DENIED
    assert api.command(m.MAV_CMD_NAV_LAND).result == R.MAV_RESULT_ACCEPTED
    assert api.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == R.MAV_RESULT_ACCEPTED
    assert api.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == 0
    # Addressed to another system: silently dropped.
    api.mav.command_long_send(7, 1, m.MAV_CMD_USER_2, 0, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(TimeoutError):
        api.wait("COMMAND_ACK", 0.5)


def _params(client):
    client.mav.param_request_list_send(1, 1)
    got = {}
    end = time.monotonic() + 5
    total = None
    while time.monotonic() < end and (total is None or len(got) < total):
        for m in client.recv(0.5):
            if m.get_type() == "PARAM_VALUE":
                total = m.param_count
                got[m.param_index] = m
    return got, total


def test_parameters_list_read_set(lockstep):
    api, gcs, _ = lockstep
    got, total = _params(api)
    assert total and len(got) == total and sorted(got) == list(range(total))
    names = {m.param_id: m for m in got.values()}
    assert names["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    assert names["QD_K1"].param_value == 16.0
    gf = names["GF_ACTION"]
    assert gf.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", gf.param_value))[0] == 2  # bytewise
    # Read by name and by index.
    api.mav.param_request_read_send(1, 1, b"QD_K1", -1)
    r = api.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "QD_K1")
    api.mav.param_request_read_send(1, 1, b"", r.param_index)
    same = api.wait("PARAM_VALUE", 2.0, lambda m: m.param_index == r.param_index)
    assert same.param_value == 16.0
    # Set a float: answered on both links.
    gcs.log.clear()
    api.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 10.0, mavlink.MAV_PARAM_TYPE_REAL32)

    def is_alt(m):
        return m.param_id == "MIS_TAKEOFF_ALT"

    assert api.wait("PARAM_VALUE", 2.0, is_alt).param_value == 10.0
    assert gcs.wait("PARAM_VALUE", 2.0, is_alt).param_value == 10.0
    # Set an int bytewise, PX4 style.
    enc = struct.unpack("<f", struct.pack("<i", 5))[0]
    api.mav.param_set_send(1, 1, b"GF_ACTION", enc, mavlink.MAV_PARAM_TYPE_INT32)
    v = api.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "GF_ACTION")
    assert struct.unpack("<i", struct.pack("<f", v.param_value))[0] == 5
    # Refused: PARAM_ERROR to the sender (with a STATUSTEXT), nothing changes.
    api.log.clear()
    for name, value, error in ((b"QD_MASS", -1.0, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE),
                               (b"QD_CTRL_HZ", 100.0, mavlink.MAV_PARAM_ERROR_READ_ONLY),
                               (b"QS_NO_SUCH", 1.0, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)):
        api.mav.param_set_send(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32)
        refused = api.wait("PARAM_ERROR", 2.0)
        assert (refused.param_id, refused.error) == (name.decode(), error)
        assert (refused.target_system, refused.target_component) == (245, 190)
        assert any(m.get_type() == "STATUSTEXT" and name.decode() in m.text for m in api.log)
    assert not any(m.get_type() == "PARAM_VALUE" and m.param_id in ("QD_MASS", "QD_CTRL_HZ")
                   for m in api.log)
    api.mav.param_request_read_send(1, 1, b"QD_MASS", -1)
    assert api.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "QD_MASS").param_value == 1.0
    # A gain change in flight takes effect: the default takeoff now climbs to 10 m.
    take_off(api)
    lpn = [m for m in api.log if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert lpn.z == pytest.approx(-10.0, abs=0.3)
    api.mav.param_set_send(1, 1, b"QD_K1", 4.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert api.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "QD_K1").param_value == 4.0
    # Missions: empty list, uploads acknowledged, clear acknowledged.
    api.mav.mission_request_list_send(1, 1, 0)
    assert api.wait("MISSION_COUNT", 2.0).count == 0
    api.mav.mission_count_send(1, 1, 1, 0)
    req = api.wait("MISSION_REQUEST_INT", 2.0)
    assert req.seq == 0
    api.mav.mission_item_int_send(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0)
    assert api.wait("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    api.mav.mission_clear_all_send(1, 1, 0)
    assert api.wait("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    api.mav.timesync_send(0, 123456)
    ts = api.wait("TIMESYNC", 2.0)
    assert ts.ts1 == 123456 and ts.tc1 > 0


def _flight(api) -> list[bytes]:
    """Take off, hover, fly offboard 20 m north of the start (3, 4); every frame received."""
    take_off(api, max_s=20)
    api.grant(HZ)
    for _ in range(5):
        sp_local(api, 24.0, 3.0, -2.5, yaw=YAW_EAST)
    assert api.command(176, 1, 6, 0).result == 0
    for _ in range(20 * 50):
        sp_local(api, 24.0, 3.0, -2.5, yaw=YAW_EAST)
        api.grant(10)
    return [bytes(m.get_msgbuf()) for m in api.log]


def test_lockstep_flight_is_bit_identical():
    runs = []
    for _ in range(2):
        api, gcs = Client(), Client()
        with sitl_process(api.port, gcs.port, "--clock", "lockstep", "--start", "3,4,0"):
            api.wait("HEARTBEAT", 30.0)
            api.log.clear()
            runs.append(
                (_flight(api), [m for m in api.log if m.get_type() == "LOCAL_POSITION_NED"])
            )
        api.close()
        gcs.close()
    assert runs[0][0] == runs[1][0]
    last = runs[0][1][-1]
    assert abs(last.x - 24.0) < 1.0 and abs(last.y - 3.0) < 0.5  # north = 4 + 20, east = 3
    # The wire values are float32 of the float64 state in NED (reproducible exactly).
    assert last.x == struct.unpack("<f", struct.pack("<f", last.x))[0]


@pytest.mark.parametrize(
    "lockstep", [("--param", "COM_OF_LOSS_T=0.5", "--param", "COM_OF_LAND_T=2")], indirect=True
)
def test_setpoint_timeout_hold_then_land(lockstep):
    api, _, _ = lockstep
    take_off(api, max_s=20)
    for _ in range(3):
        sp_local(api, 0.0, 0.0, -2.5)
    assert api.command(176, 1, 6, 0).result == 0
    for _ in range(50):
        sp_local(api, 0.0, 0.0, -2.5)
        api.grant(10)
    assert heartbeat_after(api).custom_mode == PX4_OFFBOARD
    # Stop streaming: Hold within COM_OF_LOSS_T (+ a tick), then Land 2 s later.
    api.log.clear()
    api.grant(int(0.5 * HZ) + 2)
    texts = [m.text for m in api.log if m.get_type() == "STATUSTEXT"]
    assert any("offboard lost" in t for t in texts)
    assert heartbeat_after(api, 1).custom_mode == PX4_HOLD
    api.grant(2 * HZ)
    assert heartbeat_after(api, 1).custom_mode == PX4_LAND


def test_nan_setpoint_ignored_with_statustext(lockstep):
    api, _, _ = lockstep
    sp_local(api, NAN, 0.0, -5.0)
    st = api.wait("STATUSTEXT", 2.0)
    assert "NaN" in st.text
    assert api.command(176, 1, 6, 0).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    sp_local(api, NAN, 0.0, -5.0, mask=POS_ONLY | 1)  # x ignored: fine
    assert api.command(176, 1, 6, 0).result == 0


def test_sigterm_stops_fast_and_flushes_tlog(tmp_path):
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, log_dir=str(tmp_path)) as proc:
        api.wait("HEARTBEAT", 30.0)
        hb2 = api.wait("HEARTBEAT", 3.0)
        assert hb2.system_status == mavlink.MAV_STATE_STANDBY
        api.command(400, 1.0)
        api.wait("LOCAL_POSITION_NED", 3.0)  # (what the tlog must hold besides the command)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(5.0)
        assert time.monotonic() - t0 < 1.0 and rc == 0
    api.close()
    gcs.close()
    tlog = tmp_path / "sitl-1-api.tlog"
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    log.close()
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "COMMAND_LONG", "COMMAND_ACK"} <= types
    assert (tmp_path / "sitl-1-stats.json").is_file()


def _fixed_flight(api, gcs, ticks_per_grant: int) -> tuple[list, list]:
    """Arm, take off, hover, fly offboard on a fixed sim-time schedule, granting
    ``ticks_per_grant`` ticks at a time; (API, GCS) messages received, grant ACKs left out."""
    k = ticks_per_grant

    def run(ticks: int, setpoint=None) -> None:
        for t in range(0, ticks, k):
            if setpoint and t % 10 == 0:  # a 50 Hz outer loop whatever the grant size
                sp_local(api, *setpoint, yaw=YAW_EAST)
            api.grant(k)
            gcs.recv(0.0)

    assert api.command(400, 1.0).result == 0
    assert api.command(22, NAN, 0, 0, NAN, NAN, NAN, NAN).result == 0
    run(6 * HZ)  # the climb to 2.5 m and a hover
    for _ in range(5):
        sp_local(api, 13.0, 3.0, -2.5, yaw=YAW_EAST)
    assert api.command(176, 1, 6, 0).result == 0
    run(4 * HZ, (13.0, 3.0, -2.5))  # offboard: 9 m north
    run(2 * HZ)  # no setpoints: offboard lost -> Hold after COM_OF_LOSS_T
    time.sleep(0.05)
    gcs.recv(0.2)

    def content(m):  # what the message says: id and payload (sequence numbers differ)
        buf = bytes(m.get_msgbuf())
        return m.get_msgId(), buf[10:-2]

    api_msgs = [content(m) for m in api.log
                if not (m.get_type() == "COMMAND_ACK" and m.command == 31010)]
    return api_msgs, [bytes(m.get_msgbuf()) for m in gcs.log]


def test_lockstep_telemetry_same_for_1_and_10_tick_grants():
    """Granting 1 tick at a time or 10 at a time gives the same telemetry, the same STATUSTEXTs
    and ACKs at the same sim times; on the GCS link (no grant ACKs) the same bytes."""
    runs = []
    for k in (1, 10):
        api, gcs = Client(), Client()
        with sitl_process(api.port, gcs.port, "--clock", "lockstep", "--start", "3,4,0"):
            api.wait("HEARTBEAT", 30.0)
            gcs.wait("HEARTBEAT", 5.0)
            api.grant(1)  # align: both runs start their schedule at tick 1
            api.log.clear()
            gcs.recv(0.2)
            gcs.log.clear()
            runs.append(_fixed_flight(api, gcs, k))
        api.close()
        gcs.close()
    (api1, gcs1), (api10, gcs10) = runs
    assert len(api1) > 1500 and len(gcs1) > 300  # 12 s of sim time
    assert api1 == api10
    assert gcs1 == gcs10
    texts = [p for i, p in api1 if i == mavlink.MAVLINK_MSG_ID_STATUSTEXT]
    assert any(b"offboard lost" in t for t in texts)


def test_batched_ticks_keep_the_failsafe_timings_in_sim_time():
    """In process: with the vehicle's kernel batching (Vehicle.run runs silent ticks as one
    call) the offboard loss holds exactly COM_OF_LOSS_T after the last setpoint, lands
    COM_OF_LAND_T later and disarms on the ground; each note at its own tick."""
    from sitl.model.params import load_vehicle

    v = vh.Vehicle(load_vehicle(), (3.0, 4.0, 0.0))
    hz, calls, notes = round(v.control_hz), [0], []

    def run(n: int) -> None:  # as the server runs ticks: stop at each note, send it
        end = v.ticks + n
        while v.ticks < end:
            v.run(end - v.ticks, stop_on_note=True)
            calls[0] += 1
            notes.extend((v.ticks, text) for _, text in v.messages)
            v.messages = []

    target = ([3.0, 24.0, 2.5], [NAN] * 3, [NAN] * 3, 0.0, NAN)
    run(250)
    v.arm()
    v.takeoff()
    run(3000)
    v.offboard_setpoint(*target)
    assert v.set_mode(vh.Mode.OFFBOARD)[0] == vh.ACCEPTED
    for _ in range(500):
        v.offboard_setpoint(*target)
        run(10)
    last, calls[0], notes[:] = v.last_setpoint_tick, 0, []
    run(8000)  # offboard lost -> Hold -> Land -> auto-disarm
    hold = last + round(v.settings.offboard_loss_s * hz) + 1  # the tick that found it lost
    land = hold + round(v.settings.offboard_loss_land_s * hz)
    texts = [text for _, text in notes]
    assert (hold + 1, "Failsafe: offboard lost, holding") in notes
    assert (land + 1, "Failsafe: offboard lost, landing") in notes
    assert texts.index("Failsafe: offboard lost, landing") > texts.index(
        "Failsafe: offboard lost, holding")
    (disarmed,) = [t for t, text in notes if text == "Landing detected, disarmed"]
    assert disarmed - land > round(v.settings.disarm_land_s * hz) and not v.armed
    assert calls[0] < 8000 // 20  # the silent ticks ran as batches


def _home(client):
    """The vehicle's HOME_POSITION of now (GET_HOME_POSITION)."""
    client.drain()
    assert client.command(mavlink.MAV_CMD_GET_HOME_POSITION).result == 0
    return client.wait("HOME_POSITION", 2.0)


def test_set_home_as_long_and_int_then_reboot_in_place(lockstep):
    """QGroundControl's "Set Home" (DO_SET_HOME as COMMAND_LONG and COMMAND_INT) moves
    HOME_POSITION (on both links); a reboot is refused armed and, disarmed, brings the vehicle
    back in its power-on state where it stands (home there, Hold, default streams), keeping
    its parameters."""
    from common import frames
    from sitl.app import DEFAULT_HOME

    api, gcs, _ = lockstep
    m = mavlink
    assert (_home(api).x, _home(api).y) == (0.0, 0.0)
    lat, lon, _ = frames.local_enu_to_global((10.0, 5.0, 0.0), *DEFAULT_HOME)  # 10 E, 5 N
    gcs.log.clear()
    ack = api.command(m.MAV_CMD_DO_SET_HOME, 0, 0, 0, NAN, float(lat), float(lon),
                      DEFAULT_HOME[2] + 3.0)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    home = api.wait("HOME_POSITION", 2.0)
    # (COMMAND_LONG carries latitude and longitude as float32: about 0.4 m here)
    assert (home.x, home.y, home.z) == pytest.approx((5.0, 10.0, -3.0), abs=0.5)
    assert home.latitude == pytest.approx(lat * 1e7, abs=50)
    assert gcs.wait("HOME_POSITION", 2.0).x == pytest.approx(5.0, abs=0.5)
    lat2, lon2, _ = frames.local_enu_to_global((-4.0, 8.0, 0.0), *DEFAULT_HOME)
    api.mav.command_int_send(1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_DO_SET_HOME,
                             0, 0, 0, 0, 0, NAN, round(float(lat2) * 1e7),
                             round(float(lon2) * 1e7), 0.0)
    ack = api.wait("COMMAND_ACK", 2.0, lambda a: a.command == m.MAV_CMD_DO_SET_HOME)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert (_home(api).x, _home(api).y) == pytest.approx((8.0, -4.0), abs=0.01)
    assert api.command(m.MAV_CMD_DO_SET_HOME, 0, 0, 0, NAN, NAN, NAN, NAN).result == (
        m.MAV_RESULT_DENIED)
    # Fly 6 m east (the take-off climbs to MIS_TAKEOFF_ALT above home, z = 3 + 2.5), land.
    api.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.0, m.MAV_PARAM_TYPE_REAL32)
    api.wait("PARAM_VALUE", 2.0, lambda x: x.param_id == "MIS_TAKEOFF_ALT")
    assert api.command(m.MAV_CMD_DO_SET_HOME, 1).result == m.MAV_RESULT_ACCEPTED  # here
    assert (_home(api).x, _home(api).y) == pytest.approx((0.0, 0.0), abs=0.01)
    take_off(api)
    assert api.command(m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == m.MAV_RESULT_DENIED
    lat3, lon3, _ = frames.local_enu_to_global((6.0, 0.0, 0.0), *DEFAULT_HOME)
    assert api.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, float(lat3), float(lon3),
                       DEFAULT_HOME[2] + 3.0).result == 0
    api.grant(8 * HZ)
    assert api.command(m.MAV_CMD_NAV_LAND).result == 0
    for _ in range(60):
        if not heartbeat_after(api, HZ).base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED:
            break
    else:
        raise AssertionError("did not land and disarm")
    api.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_HEARTBEAT, -1)  # off
    ack = api.command(m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    home = api.wait("HOME_POSITION", 2.0)
    assert (home.x, home.y, home.z) == pytest.approx((0.0, 6.0, 0.0), abs=0.3)
    assert any(x.get_type() == "STATUSTEXT" and x.text == "Rebooted" for x in api.log)
    hb = heartbeat_after(api, HZ)  # the heartbeat streams again (its default rate)
    assert hb.custom_mode == PX4_HOLD and hb.system_status == m.MAV_STATE_STANDBY
    api.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    assert api.wait("PARAM_VALUE", 2.0).param_value == 3.0  # parameters persist

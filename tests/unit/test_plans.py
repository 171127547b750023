"""Mission items, fence zones, FTP replies and the mission executor, in process."""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import ftp, plans
from sitl.mavlink.plans import FENCE, MISSION, RALLY, Item
from sitl.model.control import GAIN_CRUISE
from sitl.model.params import load_vehicle
from sitl.vehicle import mission as ms
from sitl.vehicle import vehicle as vh
from sitl.vehicle.fence import Circle, Polygon, Zones

m = mavlink
REL = m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
ORIGIN = (47.397742, 8.545594, 488.0)
HZ = 500


def it(command, x=473977420, y=85455940, z=5.0, p1=0.0, p2=0.0, frame=REL):
    return Item(frame, command, 0, 1, p1, p2, 0.0, 0.0, x, y, z)


@pytest.mark.parametrize("mtype, item, result", [
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT), m.MAV_MISSION_ACCEPTED),
    (MISSION, it(m.MAV_CMD_DO_SET_SERVO, frame=m.MAV_FRAME_MISSION), m.MAV_MISSION_UNSUPPORTED),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, frame=m.MAV_FRAME_LOCAL_NED),
     m.MAV_MISSION_UNSUPPORTED_FRAME),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, frame=m.MAV_FRAME_MISSION),
     m.MAV_MISSION_UNSUPPORTED_FRAME),
    (MISSION, it(m.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0.0, frame=m.MAV_FRAME_MISSION),
     m.MAV_MISSION_ACCEPTED),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, x=910000000), m.MAV_MISSION_INVALID_PARAM5_X),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, y=1810000000), m.MAV_MISSION_INVALID_PARAM6_Y),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, z=math.nan), m.MAV_MISSION_INVALID_PARAM7),
    (MISSION, it(m.MAV_CMD_NAV_LAND, 0, 0, math.nan), m.MAV_MISSION_ACCEPTED),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, p1=-1.0), m.MAV_MISSION_INVALID_PARAM1),
    (MISSION, it(m.MAV_CMD_NAV_WAYPOINT, p2=-1.0), m.MAV_MISSION_INVALID_PARAM2),
    (MISSION, it(m.MAV_CMD_DO_CHANGE_SPEED, p1=2.0, p2=3.0), m.MAV_MISSION_INVALID_PARAM1),
    (MISSION, it(m.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=0.0), m.MAV_MISSION_INVALID_PARAM2),
    (MISSION, it(m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, p1=3.0), m.MAV_MISSION_UNSUPPORTED),
    (FENCE, it(m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, p1=0.0), m.MAV_MISSION_INVALID_PARAM1),
    (FENCE, it(m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, p1=2.0),
     m.MAV_MISSION_INVALID_PARAM1),
    (FENCE, it(m.MAV_CMD_NAV_WAYPOINT), m.MAV_MISSION_UNSUPPORTED),
    (RALLY, it(m.MAV_CMD_NAV_RALLY_POINT), m.MAV_MISSION_ACCEPTED),
])
def test_item_checks(mtype, item, result):
    assert plans.check(mtype, item) == result


def test_fence_polygons_need_their_vertex_count():
    v = m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    square = [it(v, p1=4.0)] * 4
    assert plans.check_plan(FENCE, square) == m.MAV_MISSION_ACCEPTED
    assert plans.check_plan(FENCE, square[:3]) == m.MAV_MISSION_INVALID
    assert plans.check_plan(FENCE, [*square[:3], it(v + 1, p1=4.0)]) == m.MAV_MISSION_INVALID


def test_zones_follow_the_inclusion_exclusion_rule():
    square = Polygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), True)
    hole = Circle(5.0, 5.0, 1.0, False)
    z = Zones((square, hole))
    assert z.contains(2.0, 2.0) and not z.contains(5.0, 5.5) and not z.contains(11.0, 5.0)
    assert Zones((hole,)).contains(20.0, 20.0)  # no inclusion zone: only the holes count
    assert Zones().contains(1e6, 1e6) and not Zones()


def test_items_convert_to_enu():
    origin = ORIGIN
    items = plans.obstacle_circles([(20.0, -10.0, 8.0, 3.0)], origin)
    (circle,) = plans.zones(items, origin).zones
    assert (circle.x, circle.y, circle.radius) == pytest.approx((20.0, -10.0, 3.0), abs=0.02)
    assert not circle.inclusion and items[0].z == 8.0
    (step,) = plans.steps([items[0].__class__(REL, m.MAV_CMD_NAV_WAYPOINT, 0, 1, 2.0, 1.5, 0.0,
                                              0.0, items[0].x, items[0].y, 6.0)], origin, 0.0)
    assert (step.kind, step.hold_s, step.radius_m) == (ms.WAYPOINT, 2.0, 1.5)
    assert (step.x, step.y, step.z) == pytest.approx((20.0, -10.0, 6.0), abs=0.02)


@pytest.mark.parametrize("opcode, kind, error", [
    (ftp.OPEN_FILE_RO, ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
    (ftp.LIST_DIRECTORY, ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
    (ftp.BURST_READ_FILE, ftp.NAK, ftp.ERR_INVALID_SESSION),
    (ftp.TERMINATE_SESSION, ftp.ACK, None),
    (ftp.RESET_SESSIONS, ftp.ACK, None),
    (200, ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),
])
def test_ftp_replies(opcode, kind, error):
    out = ftp.reply(ftp.HEADER.pack(65535, 3, opcode, 0, 0, 0, 0, 0).ljust(251, b"\0"))
    seq, session, op, size, req, *_ = ftp.HEADER.unpack_from(out)
    assert (seq, session, op, req, len(out)) == (0, 3, kind, opcode, 251)
    assert size == (0 if error is None else 1)
    if error is not None:
        assert out[ftp.HEADER.size] == error
    assert ftp.reply(out) is None and ftp.reply(b"\1\2") is None


def run(v, seconds):
    """Step ``seconds`` of sim time; the mission events seen."""
    events = []
    for _ in range(int(seconds * HZ / 10)):
        v.step(10)
        events += v.mission.events
        v.mission.events = []
    return events


def test_mission_flown_paused_resumed_in_process():
    v = vh.Vehicle(load_vehicle(), (0.0, 0.0, 0.0))
    steps = (ms.Step(ms.TAKEOFF, z=4.0), ms.Step(ms.SPEED, speed_mps=2.0),
             ms.Step(ms.WAYPOINT, 8.0, 0.0, 4.0, hold_s=1.0),
             ms.Step(ms.LOITER_TIME, 8.0, 6.0, 5.0, hold_s=2.0), ms.Step(ms.LAND, 0.0, 6.0))
    v.mission.load(steps)
    assert v.mission.start() == (vh.ACCEPTED, "") and v.mode == vh.Mode.MISSION
    v.arm()
    events = run(v, 12)
    assert [s for k, s in events if k == ms.REACHED] == [0, 1, 2]
    assert v.gains[GAIN_CRUISE] == 2.0  # the cruise speed of the SPEED step
    v.hold()
    here = v.state[0, :2].copy()
    assert not run(v, 2) and math.dist(here, v.state[0, :2]) < 0.5
    v.mission.start()
    events = run(v, 40)
    assert [s for k, s in events if k == ms.REACHED] == [3, 4]
    assert v.mission.done and not v.armed  # landed, disarmed
    assert math.hypot(v.state[0, 0], v.state[0, 1] - 6.0) < 0.5
    assert v.gains.tolist() == load_vehicle().inner_loop.as_array().tolist()  # speed reset


def test_uploaded_fence_breach_holds_and_rally_is_the_rtl_destination():
    v = vh.Vehicle(load_vehicle(), (0.0, 0.0, 0.0))
    v.mission.rally = ((30.0, 0.0, 0.0), (-5.0, 5.0, 0.0))
    assert v.mission.rtl_destination() == (0.0, 0.0)  # home is nearest
    v.state[0, :2] = (-5.0, 4.0)
    assert v.mission.rtl_destination() == (-5.0, 5.0)
    v.state[0, :2] = 0.0
    v.arm()
    v.takeoff()
    run(v, 5)
    v.fence.zones = Zones((Circle(0.0, 0.0, 3.0, True),))
    v.reposition((10.0, 0.0, 2.5))
    assert v.mode == vh.Mode.HOLD and abs(v.setpoint[0, 0]) < 0.1  # outside: refused
    v.fence.zones = Zones()
    v.reposition((10.0, 0.0, 2.5))
    v.fence.zones = Zones((Circle(0.0, 0.0, 3.0, True),))
    run(v, 3)
    assert v.fence.breached and v.mode == vh.Mode.HOLD and abs(v.state[0, 0]) < 8.0  # not 10

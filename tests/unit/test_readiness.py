"""What a vehicle says about itself before arming, and what its link notices in flight."""

from __future__ import annotations

from types import SimpleNamespace

from pymavlink.dialects.v20 import common as m

from gcs.mavlink.readiness import EKF_NEEDED, PREARM, Readiness
from gcs.mavlink.watch import DISARMED, LOST, MODE, OK, RESUMED, Watch


def _sys_status(present=0, enabled=0, health=0):
    return SimpleNamespace(onboard_control_sensors_present=present,
                           onboard_control_sensors_enabled=enabled,
                           onboard_control_sensors_health=health)


def test_a_fresh_vehicle_is_blocked_by_what_it_has_not_said():
    why = Readiness().blockers(origin_known=False, position_known=False, ardupilot=True)
    assert why == ["no SYS_STATUS yet", "no EKF_STATUS_REPORT yet",
                   "no origin yet (GPS_GLOBAL_ORIGIN / HOME_POSITION)",
                   "no LOCAL_POSITION_NED yet"]


def test_pre_arm_bit_counts_when_only_enabled_as_px4_reports_it():
    r = Readiness()
    r.on_sys_status(_sys_status(enabled=PREARM, health=0))
    assert "pre-arm checks failing" in r.blockers(origin_known=True, position_known=True,
                                                  ardupilot=False)
    r.on_sys_status(_sys_status(enabled=PREARM, health=PREARM))
    assert r.blockers(origin_known=True, position_known=True, ardupilot=False) == []


def test_ardupilot_needs_gps_fix_and_an_absolute_ekf_position():
    r = Readiness()
    r.on_sys_status(_sys_status(present=PREARM, health=PREARM))
    r.on_gps(SimpleNamespace(fix_type=1))
    r.on_ekf(SimpleNamespace(flags=1))
    assert r.blockers(origin_known=True, position_known=True, ardupilot=True) == [
        "GPS fix 1 (3D fix needed)", "EKF has no absolute position yet"]
    r.on_gps(SimpleNamespace(fix_type=m.GPS_FIX_TYPE_3D_FIX))
    r.on_ekf(SimpleNamespace(flags=EKF_NEEDED))
    assert r.blockers(origin_known=True, position_known=True, ardupilot=True) == []


def test_the_reason_is_the_latest_arming_text():
    r = Readiness()
    r.on_text(m.MAV_SEVERITY_INFO, "just chatting")  # (below a warning: not kept)
    assert r.reason() == ""
    r.on_text(m.MAV_SEVERITY_CRITICAL, "Arm: Need Alt Estimate")
    r.on_text(m.MAV_SEVERITY_WARNING, "something else")
    assert r.reason() == "Arm: Need Alt Estimate"


def test_watch_says_a_disarm_a_foreign_mode_and_silence_once_each():
    w = Watch()
    w.on_heartbeat(2, False, True, 5, "LOITER")  # (not watching yet: nothing)
    assert w.take(2, last_heard_s=0.0, now=100.0) == []
    w.start(mode=4, lost_after_s=1.0)
    w.on_heartbeat(2, True, True, 4, "GUIDED")
    assert w.take(2, last_heard_s=10.0, now=10.5) == []
    w.on_heartbeat(2, True, True, 5, "LOITER")
    w.on_heartbeat(2, True, True, 5, "LOITER")
    w.on_heartbeat(2, False, True, 5, "LOITER")
    kinds = [e.kind for e in w.take(2, last_heard_s=10.0, now=10.5)]
    assert kinds == [MODE, DISARMED]
    assert [e.kind for e in w.take(2, last_heard_s=10.0, now=11.6)] == [LOST]
    assert w.take(2, last_heard_s=10.0, now=12.0) == []  # (said once)
    assert w.health == MODE != OK


def test_watch_says_when_the_mode_comes_back_to_the_stations():
    w = Watch()
    w.start(mode=4, lost_after_s=1.0)
    w.on_heartbeat(2, True, True, 5, "LOITER")
    w.on_heartbeat(2, True, True, 6, "POSCTL")
    w.on_heartbeat(2, True, True, 4, "GUIDED")
    events = w.take(2, last_heard_s=10.0, now=10.5)
    assert [e.kind for e in events] == [MODE, MODE, RESUMED]
    assert events[-1].text == "mode back to GUIDED, the station's"

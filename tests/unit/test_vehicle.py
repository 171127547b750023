"""sitl.vehicle state machine, no sockets: modes, arming, takeoff/land, offboard, failsafes."""

import dataclasses
import math

import pytest

from sitl import vehicle as vh
from sitl.params import load_vehicle

NAN3 = [math.nan] * 3
HZ = 500  # control ticks per second of the default config


@pytest.fixture()
def v():
    return vh.Vehicle(load_vehicle(), (1.0, 2.0, 0.0))


def fly_to_hover(v, alt=5.0):
    assert v.arm()[0] == vh.ACCEPTED
    assert v.takeoff(alt)[0] == vh.ACCEPTED
    for _ in range(60 * HZ):
        v.step(1)
        if v.mode == vh.MODE_HOLD:
            break
    assert v.mode == vh.MODE_HOLD and abs(v.state[0, 2] - alt) < 0.25


def test_initial_state(v):
    assert not v.armed and v.mode == vh.MODE_HOLD and v.on_ground
    assert v.landed_state == vh.LANDED_ON_GROUND and v.is_armable
    before = v.state.copy()
    v.step(HZ)
    assert (v.state == before).all()  # disarmed on the ground: resting, zero thrust
    assert v.time_boot_ms == 1000 and v.time_us == 1_000_000


def test_arm_denied_when_not_armable(v):
    v.set_settings(dataclasses.replace(v.settings, arm_deny=1))
    assert not v.is_armable
    assert v.arm()[0] == vh.DENIED and not v.armed
    assert v.arm(force=True)[0] == vh.ACCEPTED  # p2 = 21196 bypasses the checks


def test_arm_denied_in_land_mode(v):
    v.mode = vh.MODE_LAND
    assert v.arm()[0] == vh.DENIED


def test_takeoff_hover_land_auto_disarm(v):
    fly_to_hover(v, 5.0)
    assert v.landed_state == vh.LANDED_IN_AIR
    assert v.disarm()[0] == vh.DENIED and v.armed  # in flight, no magic
    assert v.land()[0] == vh.ACCEPTED
    assert v.landed_state == vh.LANDED_LANDING
    for _ in range(40 * HZ):
        v.step(1)
        if not v.armed:
            break
    assert not v.armed and v.on_ground and v.state[0, 2] == 0.0


def test_takeoff_default_altitude_and_accepted_disarmed(v):
    assert v.takeoff()[0] == vh.ACCEPTED  # QGC: takeoff first, then arm
    assert v.mode == vh.MODE_TAKEOFF
    v.step(HZ)
    assert v.state[0, 2] == 0.0  # nothing happens until armed
    v.arm()
    v.step(20 * HZ)
    assert v.mode == vh.MODE_HOLD
    assert abs(v.state[0, 2] - v.settings.takeoff_alt_m) < 0.25


def test_preflight_auto_disarm(v):
    v.arm()
    v.step(round(v.settings.disarm_preflight_s * HZ) + 1)
    assert not v.armed


def test_forced_disarm_in_flight_falls(v):
    fly_to_hover(v, 3.0)
    assert v.disarm(force=True)[0] == vh.ACCEPTED
    v.step(2 * HZ)
    assert v.state[0, 2] == 0.0 and not v.armed


def test_offboard_needs_fresh_stream(v):
    fly_to_hover(v)
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.TEMPORARILY_REJECTED
    v.offboard_setpoint([10.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.step(round(1.5 * HZ))  # older than COM_OF_LOSS_T
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.TEMPORARILY_REJECTED
    v.offboard_setpoint([10.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.ACCEPTED


def test_offboard_position_and_loss_failsafe(v):
    fly_to_hover(v)
    v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.set_mode(vh.MODE_OFFBOARD)
    for _ in range(30):
        v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
        v.step(HZ // 2)
    assert abs(v.state[0, 0] - 11.0) < 0.5 and v.mode == vh.MODE_OFFBOARD
    # Stop streaming: Hold after COM_OF_LOSS_T, Land after COM_OF_LAND_T more.
    loss = round(v.settings.offboard_loss_s * HZ)
    v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.step(loss)
    assert v.mode == vh.MODE_OFFBOARD
    v.step(2)
    assert v.mode == vh.MODE_HOLD
    v.step(round(v.settings.offboard_loss_land_s * HZ) + 1)
    assert v.mode == vh.MODE_LAND


def test_velocity_only_setpoint_integrates_reference(v):
    fly_to_hover(v)
    x0 = v.state[0, 0]
    v.offboard_setpoint(
        [math.nan, math.nan, 5.0], [1.0, math.nan, math.nan], NAN3, math.nan, math.nan
    )
    v.set_mode(vh.MODE_OFFBOARD)
    for _ in range(10):
        v.offboard_setpoint(
            [math.nan, math.nan, 5.0], [1.0, math.nan, math.nan], NAN3, math.nan, math.nan
        )
        v.step(HZ // 2)
    assert abs(v.setpoint[0, 0] - (x0 + 5.0)) < 1e-6  # 5 s at 1 m/s
    assert abs(v.state[0, 3] - 1.0) < 0.2


def test_inf_setpoint_rejected(v):
    assert not v.offboard_setpoint([math.inf, 0, 0], NAN3, NAN3, math.nan, math.nan)
    assert v.last_setpoint_tick == -1
    assert any("rejected" in t for _s, t in v.messages)


def test_rtl_returns_home_and_lands(v):
    fly_to_hover(v, 5.0)
    v.reposition((21.0, 2.0, 5.0))
    v.step(15 * HZ)
    v.set_settings(dataclasses.replace(v.settings, rtl_alt_m=8.0))
    assert v.rtl()[0] == vh.ACCEPTED
    for _ in range(120 * HZ):
        v.step(1)
        if not v.armed:
            break
    assert not v.armed
    assert math.hypot(v.state[0, 0] - 1.0, v.state[0, 1] - 2.0) < 1.5


def test_geofence_breach_holds(v):
    v.set_settings(dataclasses.replace(v.settings, geofence_alt_m=3.0))
    assert v.takeoff(10.0)[0] == vh.DENIED
    v.set_settings(dataclasses.replace(v.settings, geofence_alt_m=0.0))
    fly_to_hover(v, 5.0)
    v.set_settings(dataclasses.replace(v.settings, geofence_radius_m=5.0))
    v.offboard_setpoint([20.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.set_mode(vh.MODE_OFFBOARD)
    for _ in range(20):
        v.offboard_setpoint([20.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
        v.step(HZ // 2)
        if v.geofence_breached:
            break
    assert v.geofence_breached and v.mode == vh.MODE_HOLD


def test_unsupported_mode_denied(v):
    assert v.set_mode(vh.MODE_POSCTL)[0] == vh.DENIED
    assert v.set_mode(vh.MODE_MISSION)[0] == vh.DENIED


def test_deterministic():
    runs = []
    for _ in range(2):
        w = vh.Vehicle(load_vehicle(), (0.0, 0.0, 0.0))
        fly_to_hover(w, 4.0)
        w.offboard_setpoint([3.0, -2.0, 6.0], NAN3, NAN3, 0.5, math.nan)
        w.set_mode(vh.MODE_OFFBOARD)
        w.step(2 * HZ)
        runs.append(w.state.copy())
    assert (runs[0] == runs[1]).all()

"""The link plan's arithmetic (gcs.mavlink.budget) and the scenario's link section."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from gcs.mavlink.budget import RADIO_57600, budget_line, say_budget, scenario_plan
from gcs.sim.scenario import load_scenario


def test_the_outer_rate_plan_is_the_frames_at_50_hz():
    """Setpoints (53-byte payload) at 50 Hz and the station's heartbeat up; the vehicle's
    heartbeat, LOCAL_POSITION_NED and ATTITUDE (28 bytes each) at 50 Hz down; 12 bytes of
    MAVLink 2 framing each, 13 more signed; lockstep: a grant (33) up and its ACK (10) down
    per tick instead of the station's heartbeat."""
    sc = load_scenario("case1_big_obstacle").scenario
    p = scenario_plan(sc, lockstep=False, signed=False)
    assert (p.up_bytes_s, p.down_bytes_s) == (50 * 65 + 21, 21 + 50 * 40 + 50 * 40)
    signed = scenario_plan(sc, lockstep=False, signed=True)
    assert (signed.up_bytes_s, signed.down_bytes_s) == (50 * 78 + 34, 34 + 100 * 53)
    lockstep = scenario_plan(sc, lockstep=True, signed=False)
    assert (lockstep.up_bytes_s, lockstep.down_bytes_s) == (50 * 65 + 50 * 45,
                                                            21 + 100 * 40 + 50 * 22)


def test_the_radio_plan_halves_both_directions_and_fits_its_budget():
    sc = load_scenario("case1_big_obstacle", list(RADIO_57600)).scenario
    p = scenario_plan(sc, lockstep=False, signed=False)
    assert (p.up_bytes_s, p.down_bytes_s) == (25 * 65 + 21, 21 + 50 * 40)
    assert budget_line(sc, lockstep=False, signed=False) is None
    assert budget_line(sc, lockstep=False, signed=True) is None


def test_a_plan_over_the_budget_is_one_line_naming_the_numbers_and_keys(capsys):
    sc = load_scenario("case1_big_obstacle", ["link.budget_bytes_s=2850"]).scenario
    say_budget(sc, lockstep=False, signed=False)
    err = capsys.readouterr().err
    assert err == ("link: the planned traffic per vehicle exceeds link.budget_bytes_s=2850 "
                   "(up 3271 B/s, down 4021 B/s); lower link.setpoint_hz (up) or "
                   "link.telemetry_hz (down)\n")
    up_only = load_scenario("case1_big_obstacle", ["link.budget_bytes_s=3500"]).scenario
    assert "(down 4021 B/s)" in budget_line(up_only, lockstep=False, signed=False)
    unlimited = load_scenario("case1_big_obstacle").scenario
    assert budget_line(unlimited, lockstep=True, signed=True) is None


def test_setpoints_go_out_every_outer_over_setpoint_ticks():
    assert load_scenario("case1_big_obstacle").outer_ticks_per_setpoint == 1
    assert load_scenario("case1_big_obstacle", list(RADIO_57600)).outer_ticks_per_setpoint == 2
    with pytest.raises(ConfigError, match=r"link\.setpoint_hz: must divide outer_hz"):
        load_scenario("case1_big_obstacle", ["link.setpoint_hz=20"])
    with pytest.raises(ConfigError, match="budget_bytes_s must be > 0"):
        load_scenario("case1_big_obstacle", ["link.budget_bytes_s=0"])

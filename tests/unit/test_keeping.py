"""Formation keeping (section II.D and gcs.guidance.keeping): the scales and the setpoints."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common import config
from common.errors import ConfigError
from gcs.guidance.keeping import KeepingConfig, leader_probe, setpoint_of, xy_scale, xy_scales

CRUISE, DT, K_ATT = 5.0, 0.02, 0.3


def params(**changes) -> np.ndarray:
    return dataclasses.replace(KeepingConfig(), **changes).as_array(CRUISE, DT, K_ATT)


PARAMS = params()


def test_formation_keeping_scales() -> None:
    assert xy_scale(True, 5.1, PARAMS) == 1 / 100
    assert xy_scale(True, 4.9, PARAMS) == 1.0
    assert xy_scale(False, 5.1, PARAMS) == 1.5
    assert xy_scale(False, 4.9, PARAMS) == 1.0


def test_the_slowdown_trigger_is_the_guidance_error_or_the_leader_distance() -> None:
    """guidance_error: a follower 6 m from its point slows the leader. leader_distance (the
    paper's words): only a follower more than too_far farther from the leader than the
    formation says; here follower 1 is 6 m off its point but at its formation distance."""
    positions = np.array([[0.0, 0.0, 0.0], [0.0, 8.0, 0.0], [0.0, 0.0, 5.0]])
    guidance = np.array([[0.0, 0.0, 0.0], [6.0, 8.0, 0.0], [0.0, 0.0, 5.0]])  # errors 6, 0
    formation = np.array([0.0, 8.0, 5.0])
    np.testing.assert_array_equal(xy_scales(positions, guidance, formation, PARAMS),
                                  [0.01, 1.5, 1.0])
    paper = params(slowdown_trigger="leader_distance")
    np.testing.assert_array_equal(xy_scales(positions, guidance, formation, paper),
                                  [1.0, 1.5, 1.0])
    positions[2, 2] = 10.1  # 5.1 m farther from the leader than the formation's 5 m
    guidance[2, 2] = 10.1
    np.testing.assert_array_equal(xy_scales(positions, guidance, formation, paper),
                                  [0.01, 1.5, 1.0])


X = (10.0, 20.0, 30.0)


def test_the_leader_flies_the_field_at_its_cruise_speed_one_tick_ahead() -> None:
    """Far from the goal: 0.8 x 5 m/s along F, the position one tick ahead along it, z as
    X + F. Off (fraction 0): the paper's X + F and no reference velocity."""
    ref = (X[0] + 300.0, X[1] + 400.0, X[2] + 2.0)  # F = (300, 400, 2)
    pos, vel = setpoint_of(0, X, X, ref, (9.0, 9.0, 9.0), PARAMS)
    np.testing.assert_allclose(vel, (4.0 * 0.6, 4.0 * 0.8, 0.0))
    np.testing.assert_allclose(pos, (X[0] + vel[0] * DT, X[1] + vel[1] * DT, ref[2]))
    pos, vel = setpoint_of(0, X, X, ref, (9.0, 9.0, 9.0), params(leader_speed_fraction=0.0))
    assert pos == ref and vel == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("distance", [0.5, 2.0, 10.0, 30.0])
def test_the_leader_brakes_toward_its_goal(distance: float) -> None:
    """Near the goal F = k_att d: the speed is min(cruise, sqrt(2 b d), gain k_att d)."""
    f = K_ATT * distance
    _, vel = setpoint_of(0, X, X, (X[0] + f, X[1], X[2]), (0.0, 0.0, 0.0), PARAMS)
    expected = min(4.0, math.sqrt(2 * 0.1 * distance), 1.0 * f)
    assert vel[0] == pytest.approx(expected, rel=1e-12) and vel[1] == 0.0
    unbraked = setpoint_of(0, X, X, (X[0] + f, X[1], X[2]), (0.0, 0.0, 0.0),
                           params(leader_braking_mps2=0.0))[1]
    assert unbraked[0] == pytest.approx(min(4.0, f), rel=1e-12)


def test_the_leader_steers_by_the_field_half_a_second_ahead() -> None:
    """Its field is evaluated at X + 0.5 s x its horizontal velocity (X when it does not
    cruise); F is measured from there, the position setpoint still from X."""
    velocity = (2.0, -4.0, 1.0)
    assert leader_probe(X, velocity, PARAMS) == (X[0] + 1.0, X[1] - 2.0, X[2])
    assert leader_probe(X, velocity, params(leader_speed_fraction=0.0)) == X
    probe = leader_probe(X, velocity, PARAMS)
    ref = (probe[0] + 300.0, probe[1] + 400.0, probe[2] + 2.0)
    pos, vel = setpoint_of(0, X, probe, ref, (0.0, 0.0, 0.0), PARAMS)
    np.testing.assert_allclose(vel, (2.4, 3.2, 0.0))
    np.testing.assert_allclose(pos, (X[0] + 2.4 * DT, X[1] + 3.2 * DT, X[2] + 2.0))


def test_a_follower_feeds_its_guide_velocity_and_its_force_forward() -> None:
    """Position X + F (the paper); velocity = guide's + gain x F (horizontal), capped at the
    cruise limit; each part can be switched off."""
    ref, guide = (X[0] + 0.6, X[1] - 0.3, X[2] + 0.1), (3.0, 2.0, 0.5)
    pos, vel = setpoint_of(2, X, X, ref, guide, PARAMS)
    assert pos == ref
    np.testing.assert_allclose(vel, (3.6, 1.7, 0.5))
    np.testing.assert_allclose(setpoint_of(2, X, X, ref, guide, params(follower_gain_per_s=0.0))[1],
                               guide)
    bare = setpoint_of(2, X, X, ref, guide, params(follower_gain_per_s=0.0,
                                                follower_guide_velocity=False))
    assert bare[0] == ref and bare[1] == (0.0, 0.0, 0.0)
    far = (X[0] + 30.0, X[1], X[2])  # 30 m/s asked for: capped at the cruise limit
    assert math.hypot(*setpoint_of(2, X, X, far, guide, PARAMS)[1][:2]) == pytest.approx(CRUISE)


def test_keeping_config_is_checked() -> None:
    cfg = config.build(KeepingConfig, {"slowdown_trigger": "leader_distance"}, "k.yaml")
    assert cfg.slowdown_trigger == "leader_distance"
    with pytest.raises(ConfigError, match="slowdown_trigger: must be one of"):
        config.build(KeepingConfig, {"slowdown_trigger": "sometimes"}, "k.yaml")
    with pytest.raises(ConfigError, match=r"leader_speed_fraction must be in \[0, 1\]"):
        config.build(KeepingConfig, {"leader_speed_fraction": 1.2}, "k.yaml")

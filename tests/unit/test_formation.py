"""The guidance route against eq. 21-24 and Table IV, and formations as data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import config
from common.errors import ConfigError
from gcs.guidance.formation import (
    FormationConfig,
    formation_extent,
    formation_rotation_rad,
    grid,
    guidance_points,
    ideal_positions,
    leader_course_rad,
    leader_to_first_follower_distance,
    line,
    load_formation,
    v_formation,
    wedge,
)

# Table IV as printed (16.003 is the paper's rounding of 16).
TABLE_IV = np.array(
    [
        [0, 8.9443, 8.9443, 17.8885, 17.8885],
        [8.9443, 0, 16.0, 8.9443, 24.3311],
        [8.9443, 16.0, 0, 24.3311, 8.9443],
        [17.8885, 8.9443, 24.3311, 0, 32.0],
        [17.8885, 24.3311, 8.9443, 32.0, 0],
    ]
)


def distances(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)


@pytest.mark.parametrize("cfg", [v_formation(), load_formation("v5")], ids=["code", "yaml"])
def test_default_v_reproduces_table_iv(cfg: FormationConfig) -> None:
    d = distances(ideal_positions(cfg))
    np.testing.assert_allclose(d, TABLE_IV, atol=1e-3)
    np.testing.assert_array_equal(d, d.T)


def test_table_iv_from_the_equations_by_hand() -> None:
    """Eq. 21-24 with l = 2, v = pi/4 written out: 2 l sin v = 2 sqrt 2, 6 l cos v = 6 sqrt 2."""
    r = math.sqrt(2.0)
    expected = np.array(
        [
            [0, 0, 0],
            [2 * r, -6 * r, 0],
            [-6 * r, 2 * r, 0],
            [4 * r, -12 * r, 0],
            [-12 * r, 4 * r, 0],
        ]
    )
    np.testing.assert_allclose(ideal_positions(v_formation()), expected, atol=1e-12)


def test_v_with_the_printed_angle_is_a_line() -> None:
    """The printed v = pi/2 gives leader distances 4, 12, 8, 24 (not Table IV)."""
    d = distances(ideal_positions(v_formation(v_rad=math.pi / 2)))[0]
    np.testing.assert_allclose(d[1:], [4.0, 12.0, 8.0, 24.0], atol=1e-12)


def test_extent_and_leader_follower_distance_of_the_v() -> None:
    assert formation_extent(v_formation()) == pytest.approx(8 * math.sqrt(5), abs=1e-12)
    assert leader_to_first_follower_distance(v_formation()) == pytest.approx(math.sqrt(80))
    alone = config.build(FormationConfig, {"vehicles": [{"guide": -1}]}, "one.yaml")
    assert formation_extent(alone) == 0.0
    assert leader_to_first_follower_distance(alone) == 0.0


def test_guidance_points_use_the_guides_current_positions() -> None:
    cfg = v_formation()
    positions = np.array(
        [[10.0, 20.0, 5.0], [0.0, 0.0, 1.0], [3.0, 4.0, 2.0], [7.0, 7.0, 7.0], [1.0, 2.0, 3.0]]
    )
    points = guidance_points(positions, cfg.guides(), cfg.offsets(), 0.0)
    r = math.sqrt(2.0)
    right, left = np.array([2 * r, -6 * r, 0]), np.array([-6 * r, 2 * r, 0])
    np.testing.assert_array_equal(points[0], positions[0])  # the leader's own position
    np.testing.assert_allclose(points[1], positions[0] + right, atol=1e-12)
    np.testing.assert_allclose(points[2], positions[0] + left, atol=1e-12)
    np.testing.assert_allclose(points[3], positions[1] + right, atol=1e-12)  # guide 2's actual
    np.testing.assert_allclose(points[4], positions[2] + left, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=15, max_size=15),
    st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e2, 1e2)),
    st.floats(-math.pi, math.pi),
)
def test_guidance_points_move_with_the_formation(coords, shift, rotation) -> None:
    cfg = v_formation()
    positions = np.array(coords).reshape(5, 3)
    a = guidance_points(positions, cfg.guides(), cfg.offsets(), rotation)
    b = guidance_points(positions + np.array(shift), cfg.guides(), cfg.offsets(), rotation)
    np.testing.assert_allclose(b - a, np.broadcast_to(shift, a.shape), atol=1e-9)
    # rotation keeps each follower's distance to its guide
    for i in range(1, 5):
        guide = cfg.vehicles[i].guide
        assert np.linalg.norm(a[i] - positions[guide]) == pytest.approx(
            np.linalg.norm(cfg.offsets()[i]), rel=1e-12
        )


def test_rotation_with_course() -> None:
    world = v_formation()
    rotating = FormationConfig(vehicles=world.vehicles, rotate_with_course=True)
    assert formation_rotation_rad(world, 2.0) == 0.0
    assert formation_rotation_rad(rotating, math.radians(45.0)) == pytest.approx(0.0)
    # flying north (90 deg) the V turns by +45 deg: follower 1 is still 4 m behind, 8 m right
    positions = np.zeros((5, 3))
    turn = formation_rotation_rad(rotating, math.pi / 2)
    points = guidance_points(positions, world.guides(), world.offsets(), turn)
    np.testing.assert_allclose(points[1], [8.0, -4.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(points[2], [-8.0, -4.0, 0.0], atol=1e-12)


def test_leader_course_is_the_bearing_to_the_target_and_held_near_it() -> None:
    target = np.array([500.0, 500.0, 30.0])
    assert leader_course_rad(np.array([1.0, 1.0, 0.0]), target, 0.0, 5.0) == pytest.approx(
        math.pi / 4
    )
    assert leader_course_rad(np.array([498.0, 499.0, 30.0]), target, 1.25, 5.0) == 1.25


def test_wedge_generalises_the_v() -> None:
    np.testing.assert_allclose(
        wedge(5, math.sqrt(80.0), math.atan(2.0)).offsets(), v_formation().offsets(), atol=1e-12
    )


@pytest.mark.parametrize(
    ("name", "generated"),
    [("line", line(5, 8.0)), ("wedge", wedge(7, 8.0, math.radians(60.0)))],
)
def test_yaml_formations_match_their_generators(name: str, generated: FormationConfig) -> None:
    loaded = load_formation(name)
    np.testing.assert_array_equal(loaded.guides(), generated.guides())
    np.testing.assert_allclose(loaded.offsets(), generated.offsets(), atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 7, 100, 1000])
def test_generated_formations_have_the_requested_spacing(n: int) -> None:
    course = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0])
    for cfg in (line(n, 6.0), wedge(n, 6.0, 1.0), grid(n, 6.0)):
        points = ideal_positions(cfg)
        assert points.shape == (n, 3)
        steps = np.linalg.norm(cfg.offsets()[1:], axis=1)
        np.testing.assert_allclose(steps, 6.0, rtol=1e-12)
        if n > 1:
            d = distances(points) + np.eye(n) * 1e9
            assert d.min() == pytest.approx(6.0, rel=1e-9)
    # a line abreast lies across the course
    np.testing.assert_allclose(ideal_positions(line(n, 6.0)) @ course, 0.0, atol=1e-9)
    # a grid fills rows of ceil(sqrt(n)) and stays behind the leader
    assert np.all(ideal_positions(grid(n, 6.0)) @ course <= 1e-9)


def test_tree_errors_name_the_file_and_key() -> None:
    bad = {"vehicles": [{"guide": -1}, {"guide": 2}, {"guide": 1}]}
    with pytest.raises(ConfigError, match=r"f\.yaml: \(top level\): .*cycle"):
        config.build(FormationConfig, bad, "f.yaml")
    with pytest.raises(ConfigError, match=r"f\.yaml: vehicles\[1\]\.offset: unknown key"):
        config.build(FormationConfig, {"vehicles": [{"guide": -1}, {"offset": 1}]}, "f.yaml")
    with pytest.raises(ConfigError, match="leader"):
        config.build(FormationConfig, {"vehicles": [{"guide": 0}]}, "f.yaml")

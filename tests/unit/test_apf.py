"""The optimal APF against eq. 25-32: potentials by hand, every force = -grad of its potential,
the height rule, the strategies, and the N-vehicle kernel against the one-vehicle one."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from common import config
from common.errors import ConfigError
from gcs.guidance.apf import (
    APF_GOAL_FLOOR,
    APF_K_REP,
    APF_N,
    APF_RHO_UAV,
    ApfConfig,
    attractive_force,
    attractive_potential,
    escape_force,
    obstacle_force,
    obstacle_potential,
    position_reference,
    vehicle_force,
    vehicle_potential,
)
from gcs.guidance.formation import formation_extent, leader_to_first_follower_distance, v_formation
from gcs.guidance.neighbours import position_references
from gcs.guidance.strategies import leader_obstacles, rho0_for_obstacles, uses_total
from sitl.model.params import VehicleConfig

HALF_HEIGHT = VehicleConfig().airframe.half_height_m
PARAMS = ApfConfig().as_array(HALF_HEIGHT)
NO_OBSTACLES = np.zeros((0, 4))
NONE = np.zeros(0)


def numerical_gradient(potential, x: np.ndarray, h: float = 1e-5) -> np.ndarray:
    grad = np.empty(3)
    for a in range(3):
        step = np.zeros(3)
        step[a] = h
        grad[a] = (potential(x + step) - potential(x - step)) / (2 * h)
    return grad


def assert_minus_gradient(force: np.ndarray, potential, x: np.ndarray, h: float = 1e-5) -> None:
    """Relative error <= 1e-6; forces below 1e-12 m (finite differences underflow) are 0, and
    so is what the differences' own rounding hides (~eps |U| / h: a force tiny next to a large
    potential, e.g. a neighbour a hair off the symmetry axis of a pair)."""
    expected = -numerical_gradient(potential, x, h)
    error = np.linalg.norm(force - expected)
    rounding = 8.0 * np.finfo(float).eps * abs(potential(x)) / h
    assert error <= 1e-6 * np.linalg.norm(force) + 1e-12 + rounding, (force, expected)


def params_with(**changes: float) -> np.ndarray:
    return dataclasses.replace(ApfConfig(), **changes).as_array(HALF_HEIGHT)


# --- potentials written out by hand ------------------------------------------------------------


@pytest.mark.parametrize(("floor", "goal_factor"), [(0.0, 4.0**2), (10.0, 10.0**2)])
def test_potentials_by_hand(floor: float, goal_factor: float) -> None:
    """The paper's eq. 25-27 (floor 0), and with ||X - X_target|| = 4 m floored at 10 m."""
    params = params_with(goal_floor_m=floor)
    x, target = np.array([5.0, 0.0, 10.0]), np.array([5.0, 4.0, 10.0])
    assert attractive_potential(x, target, params) == pytest.approx(0.5 * 0.3 * 16.0)
    np.testing.assert_allclose(attractive_force(x, target, params), [0.0, 0.3 * 4.0, 0.0])
    obstacle = np.array([[0.0, 0.0, 50.0, 2.0]])  # surface 3 m away, rho0 = 20
    u_rep = 0.5 * 0.04 * (1 / 3 - 1 / 20) ** 2 * goal_factor
    assert obstacle_potential(x, target, obstacle, np.array([20.0]), params) == pytest.approx(u_rep)
    other = np.array([[5.0, -2.0, 10.0]])  # 2 m away, rho_uav = 4
    u_quad = 0.5 * 0.04 * (1 / 2 - 1 / 4) ** 2 * goal_factor
    assert vehicle_potential(x, target, other, params) == pytest.approx(u_quad)


def test_repulsion_vanishes_at_the_goal_and_is_continuous_at_the_influence_distance() -> None:
    x = np.array([5.0, 0.0, 10.0])
    obstacle = np.array([[0.0, 0.0, 50.0, 2.0]])
    paper = params_with(goal_floor_m=0.0)  # Ge & Cui: no repulsion at the goal itself
    np.testing.assert_array_equal(obstacle_force(x, x, obstacle, np.array([20.0]), paper), 0.0)
    assert obstacle_force(x, x, obstacle, np.array([20.0]), PARAMS)[0] > 0.0  # floored: it pushes
    target = np.array([100.0, 0.0, 10.0])
    edge = np.array([[5.0 - 22.0 + 1e-9, 0.0, 50.0, 2.0]])  # rho = 20 - 1e-9
    assert 0.0 < obstacle_potential(x, target, edge, np.array([20.0]), PARAMS) < 1e-15
    other = np.array([[5.0, -4.0 + 1e-9, 10.0]])  # just inside rho_uav = 4
    assert 0.0 < vehicle_potential(x, target, other, PARAMS) < 1e-15


# --- forces are minus the gradients of their potentials ----------------------------------------

coords = st.floats(-60.0, 60.0)
point = st.tuples(coords, coords, st.floats(0.0, 60.0)).map(np.array)


@st.composite
def obstacle_cases(draw):
    params = params_with(
        k_rep=draw(st.floats(0.01, 40.0)), n=draw(st.floats(1.0, 4.0)), rho_min_m=0.01
    )
    m = draw(st.integers(1, 3))
    obstacles = np.array(
        [
            [draw(coords), draw(coords), draw(st.floats(1.0, 60.0)), draw(st.floats(0.5, 20.0))]
            for _ in range(m)
        ]
    )
    rho0 = np.array([draw(st.floats(1.0, 30.0)) for _ in range(m)])
    # put the vehicle near the first obstacle so that it is often inside rho0
    angle, rho = draw(st.floats(-math.pi, math.pi)), draw(st.floats(0.2, 40.0))
    reach = obstacles[0, 3] + rho
    x = np.array(
        [
            obstacles[0, 0] + reach * math.cos(angle),
            obstacles[0, 1] + reach * math.sin(angle),
            draw(st.floats(0.0, 70.0)),
        ]
    )
    return x, draw(point), obstacles, rho0, params


def far_from_kinks(x, target, obstacles, rho0) -> bool:
    rho = np.hypot(x[0] - obstacles[:, 0], x[1] - obstacles[:, 1]) - obstacles[:, 3]
    height = x[2] - HALF_HEIGHT - obstacles[:, 2]
    return bool(
        np.all(np.abs(rho - rho0) > 1e-3)
        and np.all(np.abs(height) > 1e-3)
        and np.all(rho > 0.1)
        and np.linalg.norm(x - target) > 0.1
        and abs(np.linalg.norm(x - target) - ApfConfig().goal_floor_m) > 1e-3
    )


@settings(max_examples=300, deadline=None)
@given(point, point, st.floats(0.01, 10.0))
def test_attractive_force_is_minus_the_gradient(x, target, k_att) -> None:
    params = params_with(k_att=k_att)
    assert_minus_gradient(
        attractive_force(x, target, params), lambda p: attractive_potential(p, target, params), x
    )


@settings(max_examples=500, deadline=None)
@given(obstacle_cases())
def test_obstacle_force_is_minus_the_gradient(case) -> None:
    x, target, obstacles, rho0, params = case
    assume(far_from_kinks(x, target, obstacles, rho0))
    force = obstacle_force(x, target, obstacles, rho0, params)
    assert_minus_gradient(
        force, lambda p: obstacle_potential(p, target, obstacles, rho0, params), x
    )


@st.composite
def neighbour_cases(draw):
    rho_uav = draw(st.floats(1.0, 6.0))
    params = params_with(rho_uav_m=rho_uav, k_rep=draw(st.floats(0.01, 40.0)))
    x, target = draw(point), draw(point)
    k = draw(st.integers(0, 5))
    neighbours = np.empty((k, 3))
    for j in range(k):
        direction = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(3)])
        assume(np.linalg.norm(direction) > 0.1)
        d = draw(st.floats(0.2, 1.5 * rho_uav))
        assume(abs(d - rho_uav) > 1e-3)
        neighbours[j] = x + d * direction / np.linalg.norm(direction)
    assume(np.linalg.norm(x - target) > 0.1)
    return x, target, neighbours, params


@settings(max_examples=500, deadline=None)
@given(neighbour_cases())
def test_vehicle_force_is_minus_the_gradient(case) -> None:
    x, target, neighbours, params = case
    force = vehicle_force(x, target, neighbours, params)
    assert_minus_gradient(force, lambda p: vehicle_potential(p, target, neighbours, params), x)


@settings(max_examples=300, deadline=None)
@given(
    obstacle_cases(),
    st.lists(st.tuples(*[st.floats(-6.0, 6.0)] * 3), max_size=4),
    st.floats(0.01, 2.0),
)
def test_total_force_is_minus_the_gradient_and_the_reference_adds_it(case, others, scale) -> None:
    x, target, obstacles, rho0, params = case
    assume(far_from_kinks(x, target, obstacles, rho0))
    neighbours = x + np.array(others).reshape(-1, 3)
    d = np.linalg.norm(neighbours - x, axis=1)
    assume(np.all(np.abs(d - params[APF_RHO_UAV]) > 1e-3) and np.all(d > 0.2))
    parts = [
        attractive_force(x, target, params),
        obstacle_force(x, target, obstacles, rho0, params),
        vehicle_force(x, target, neighbours, params),
    ]
    total = parts[0] + parts[1] + parts[2]

    def potential(p):
        return (
            attractive_potential(p, target, params)
            + obstacle_potential(p, target, obstacles, rho0, params)
            + vehicle_potential(p, target, neighbours, params)
        )

    expected = -numerical_gradient(potential, x)
    assert np.linalg.norm(total - expected) <= 1e-6 * sum(np.linalg.norm(f) for f in parts)
    reference = position_reference(x, target, obstacles, rho0, neighbours, params, scale)
    total += escape_force(x, target, obstacles, rho0, params)  # the non-potential part
    np.testing.assert_allclose(
        reference, x + np.array([scale, scale, 1.0]) * total, rtol=1e-12, atol=1e-9
    )


# --- the tangential escape (beyond the paper) --------------------------------------------------


@pytest.mark.parametrize(
    ("goal_y", "tie", "north"),
    [(0.0, "left", 1.0), (0.0, "right", -1.0), (30.0, "right", 1.0), (-30.0, "left", -1.0)],
)
def test_escape_is_tangential_on_the_goal_side(goal_y: float, tie: str, north: float) -> None:
    """Head-on (goal dead ahead behind the obstacle) it turns to ``escape_tie_turn``'s side;
    otherwise toward the side of the goal. Its size is escape_gain times the radial eq. 31
    term."""
    x = np.array([-30.0, 0.0, 10.0])  # flying east, north is its left
    target = np.array([100.0, goal_y, 10.0])
    obstacle = np.array([[0.0, 0.0, 50.0, 20.0]])  # surface 10 m ahead, rho0 = 20
    rho0 = np.array([20.0])
    params = dataclasses.replace(ApfConfig(), escape_gain=0.7,
                                 escape_tie_turn=tie).as_array(HALF_HEIGHT)
    escape = escape_force(x, target, obstacle, rho0, params)
    radial = obstacle_force(x, target, obstacle, rho0, params_with(n=2.0, escape_gain=0.7))
    g2 = float(np.sum((x - target) ** 2))
    f_rep1 = 0.04 * (1 / 10 - 1 / 20) / 10**2 * g2  # eq. 31 with n = 2
    assert escape[0] == 0.0 and escape[2] == 0.0  # perpendicular to d rho / dX = (-1, 0, 0)
    assert escape[1] == pytest.approx(north * 0.7 * f_rep1, rel=1e-12)
    assert radial[0] < 0.0
    assert np.all(escape_force(x, target, obstacle, rho0, params_with(escape_gain=0.0)) == 0.0)
    far = np.array([[0.0, 0.0, 50.0, 5.0]])  # surface 25 m away: outside rho0
    assert np.all(escape_force(x, target, far, rho0, params) == 0.0)


# --- the height rule ---------------------------------------------------------------------------


@pytest.mark.parametrize(("delta", "pushes"), [(-1e-6, False), (1e-6, True)])
def test_height_rule(delta: float, pushes: bool) -> None:
    assert HALF_HEIGHT == 0.075
    x, target = np.array([5.0, 0.0, 10.0]), np.array([100.0, 100.0, 10.0])
    obstacle = np.array([[0.0, 0.0, 10.0 - 0.075 + delta, 2.0]])
    force = obstacle_force(x, target, obstacle, np.array([20.0]), PARAMS)
    assert bool(np.linalg.norm(force) > 0.0) is pushes
    assert bool(obstacle_potential(x, target, obstacle, np.array([20.0]), PARAMS) > 0.0) is pushes
    assert force[2] == 0.0  # horizontal avoidance only (the target is at the same height)


# --- strategies ----------------------------------------------------------------------------------


def test_strategies_for_the_v() -> None:
    cfg, v = ApfConfig(minimal_floor_m=0.0), v_formation()  # the paper's rho0 = a r
    extent, lf = formation_extent(v), leader_to_first_follower_distance(v)
    radii = np.array([1.5, 15.0])
    # combined picks minimal for r = 1.5 and total for r = 15 (case IV)
    np.testing.assert_array_equal(uses_total("combined", radii, lf, cfg), [False, True])
    floored = rho0_for_obstacles("minimal", radii, extent, lf, ApfConfig())
    np.testing.assert_allclose(floored, [ApfConfig().minimal_floor_m, 30.0])
    np.testing.assert_allclose(rho0_for_obstacles("total", radii, extent, lf, cfg), 20.0)
    np.testing.assert_allclose(rho0_for_obstacles("minimal", radii, extent, lf, cfg), [3.0, 30.0])
    np.testing.assert_allclose(rho0_for_obstacles("combined", radii, extent, lf, cfg), [3.0, 20.0])
    # the switch is at a quarter of the leader-follower distance, sqrt(80) / 4 = 2.236 m
    edge = np.array([2.23, 2.24])
    np.testing.assert_allclose(rho0_for_obstacles("combined", edge, extent, lf, cfg), [4.46, 20])
    with pytest.raises(ValueError, match="strategy"):
        rho0_for_obstacles("partial", radii, extent, lf, cfg)


def test_the_leader_turns_at_rho0() -> None:
    """The leader's obstacle grows by rho0 - margin and its rho0 becomes the margin (the
    influence region stays r + rho0); off, it sees the obstacles as they are. For the V's
    total rho0 (20 m) the growth is the formation's extent."""
    v, obstacles = v_formation(), np.array([[0.0, 0.0, 50.0, 10.0], [9.0, 9.0, 50.0, 1.5]])
    cfg = ApfConfig()
    rho0 = np.array([20.0, 1.0])  # the second smaller than the margin: no growth
    grown, leader_rho0 = leader_obstacles(obstacles, rho0, cfg)
    np.testing.assert_allclose(grown[:, 3], [10.0 + formation_extent(v), 1.5])
    np.testing.assert_allclose(leader_rho0, [cfg.total_margin_m, 1.0])
    np.testing.assert_allclose(grown[:, 3] + leader_rho0, obstacles[:, 3] + rho0)
    same, same_rho0 = leader_obstacles(obstacles, rho0, ApfConfig(leader_turns_at_rho0=False))
    np.testing.assert_array_equal(same, obstacles)
    np.testing.assert_array_equal(same_rho0, rho0)


def test_apf_config_loads_through_the_project_loader() -> None:
    cfg = config.build(ApfConfig, {"strategy": "combined", "rho_uav_m": 3.0}, "apf.yaml")
    assert cfg.strategy == "combined" and cfg.as_array(HALF_HEIGHT)[APF_RHO_UAV] == 3.0
    with pytest.raises(ConfigError, match=r"apf\.yaml: strategy: must be one of"):
        config.build(ApfConfig, {"strategy": "partial"}, "apf.yaml")
    with pytest.raises(ConfigError, match="rho_uav_m must be > 0"):
        config.build(ApfConfig, {"rho_uav_m": 0.0}, "apf.yaml")


# --- all vehicles at once ----------------------------------------------------------------------

half_metres = st.integers(-8, 24).map(lambda k: k / 2.0)  # coarse: duplicates, exact edges
fine = st.floats(-10.0, 20.0)


@st.composite
def swarms(draw):
    n = draw(st.integers(1, 30))
    axis = draw(st.sampled_from([half_metres, fine]))
    positions = np.array([[draw(axis), draw(axis), draw(axis) / 4.0] for _ in range(n)])
    targets = positions + np.array([[draw(fine), draw(fine), draw(fine)] for _ in range(n)])
    scales = np.array([draw(st.sampled_from([1.0, 0.01, 1.5])) for _ in range(n)])
    m = draw(st.integers(0, 3))
    obstacles = np.array(
        [
            [draw(fine), draw(fine), draw(st.floats(0.0, 6.0)), draw(st.floats(0.3, 3))]
            for _ in range(m)
        ]
    ).reshape(m, 4)
    rho0 = np.array([draw(st.floats(0.5, 8.0)) for _ in range(m)])
    params = params_with(rho_uav_m=draw(st.sampled_from([0.5, 2.0, 4.0, 6.0])))
    return positions, targets, obstacles, rho0, scales, params


@settings(max_examples=300, deadline=None)
@given(swarms())
def test_all_vehicles_equal_one_vehicle_bit_for_bit(swarm) -> None:
    positions, targets, obstacles, rho0, scales, params = swarm
    together = position_references(positions, targets, obstacles, rho0, scales, params,
                                   np.arange(positions.shape[0]))
    for i in range(positions.shape[0]):
        others = np.delete(positions, i, axis=0)  # ascending vehicle index
        alone = position_reference(
            positions[i], targets[i], obstacles, rho0, others, params, scales[i]
        )
        np.testing.assert_array_equal(together[i].view(np.int64), alone.view(np.int64))


def test_the_kernels_constant_tuple_holds_every_parameter() -> None:
    from gcs.guidance import apf

    assert apf.constants(PARAMS) == tuple(PARAMS)


def brute_force_quad(positions: np.ndarray, targets: np.ndarray, params: np.ndarray):
    """Eq. 27's force by dense O(N^2) numpy, written from the equation (with the goal
    distance floored at goal_floor, below which the goal factor is constant)."""
    k_rep, n, rho_uav = params[APF_K_REP], params[APF_N], params[APF_RHO_UAV]
    floor = params[APF_GOAL_FLOOR]
    diff = positions[:, None, :] - positions[None, :, :]
    d = np.linalg.norm(diff, axis=2)
    near = (d <= rho_uav) & ~np.eye(len(positions), dtype=bool)
    d_safe = np.where(near, d, 1.0)
    w = np.where(near, 1.0 / d_safe - 1.0 / rho_uav, 0.0)
    goal = positions - targets
    g = np.maximum(np.linalg.norm(goal, axis=1), floor)[:, None]
    away = np.sum((k_rep * w / d_safe**2 * g**n / d_safe)[:, :, None] * diff, axis=1)
    toward = -0.5 * n * k_rep * np.sum(w**2, axis=1)[:, None] * g ** (n - 2) * goal * (g > floor)
    return away + toward


@pytest.mark.parametrize("n", [50, 1000])
def test_grid_repulsion_matches_brute_force(n: int) -> None:
    rng = np.random.default_rng(n)
    side = 5.0 * n ** (1 / 3)  # about 2 neighbours within 4 m each
    positions = rng.uniform(0.0, side, (n, 3))
    targets = positions + rng.normal(0.0, 5.0, (n, 3))
    refs = position_references(positions, targets, NO_OBSTACLES, NONE, np.ones(n), PARAMS,
                               np.arange(n))
    quad = brute_force_quad(positions, targets, PARAMS)
    assert np.count_nonzero(np.linalg.norm(quad, axis=1)) >= n // 2  # not vacuous
    expected = positions + attractive_force(positions, targets, PARAMS) + quad
    np.testing.assert_allclose(refs, expected, rtol=1e-12, atol=1e-9)

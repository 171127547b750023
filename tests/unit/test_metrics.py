"""Flight metrics on hand-made trajectories whose values are known by hand, and invariances."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.guidance.formation import guidance_points, ideal_positions, v_formation
from gcs.sim.metrics import compute_metrics, formation_index, separations

HALF = 0.075
NO_OBSTACLES = np.zeros((0, 4))
TARGET = np.array([500.0, 500.0, 30.0])


def v_flight(steps: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The V flying north-east at 1 m per sample, perfectly in formation."""
    cfg = v_formation()
    t = np.arange(steps) * 0.5
    path = np.stack([t * 2, t * 2, np.full(steps, 30.0)], axis=1)
    positions = path[:, None, :] + ideal_positions(cfg)[None]
    guidance = np.array([guidance_points(p, cfg.guides(), cfg.offsets(), 0.0) for p in positions])
    return t, positions, guidance


def test_perfect_formation_has_zero_index_and_error() -> None:
    t, positions, guidance = v_flight()
    m = compute_metrics(t, positions, guidance, NO_OBSTACLES, TARGET, HALF)
    assert m.formation_index_mean == pytest.approx(0.0, abs=1e-12)
    assert m.formation_index_abs_mean == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(m.rms_guidance_error_m, 0.0, atol=1e-12)
    assert len(m.rms_guidance_error_m) == 4
    assert m.min_separation_m == pytest.approx(8.9443, abs=1e-4)  # Table IV's nearest pair
    np.testing.assert_allclose(m.path_length_m, 19 * np.sqrt(2.0), rtol=1e-12)
    assert m.collisions == 0 and m.time_to_target_s is None
    assert m.min_clearance_m is None and m.min_clearance_per_obstacle_m == []
    json.dumps(m.as_dict())


def test_index_is_signed_and_its_absolute_mean_is_not() -> None:
    """Leader at 0, follower's point 3 m east; the follower 4 m east (I = +1), then 2 m (-1)."""
    t = np.array([0.0, 1.0])
    positions = np.array([[[0, 0, 0], [4, 0, 0]], [[0, 0, 0], [2, 0, 0]]], dtype=float)
    guidance = np.array([[[0, 0, 0], [3, 0, 0]], [[0, 0, 0], [3, 0, 0]]], dtype=float)
    np.testing.assert_allclose(formation_index(positions, guidance), [1.0, -1.0])
    m = compute_metrics(t, positions, guidance, NO_OBSTACLES, TARGET, HALF)
    assert m.formation_index_mean == pytest.approx(0.0)
    assert m.formation_index_abs_mean == pytest.approx(1.0)
    assert m.rms_guidance_error_m == pytest.approx([1.0])
    assert m.path_length_m == pytest.approx([0.0, 2.0])
    assert m.min_separation_m == pytest.approx(2.0)


def test_clearance_counts_only_below_the_top_and_contacts_are_events() -> None:
    obstacle = np.array([[0.0, 0.0, 5.0, 2.0]])  # top at 5 m: counted while z <= 5.075
    xs = [10.0, 1.0, 1.0, 10.0, 1.5, 1.0, 0.5]  # 2 m radius: inside at 1.0, 1.0 | 1.5, 1.0, 0.5
    zs = [1.0, 1.0, 1.0, 1.0, 1.0, 5.07, 5.08]  # the last sample is above the top
    positions = np.array([[[x, 0.0, z]] for x, z in zip(xs, zs, strict=True)])
    t = np.arange(len(xs), dtype=float)
    m = compute_metrics(t, positions, positions, obstacle, TARGET, HALF)
    assert m.min_clearance_per_obstacle_m == pytest.approx([-1.0])  # 0.5 m is above the top
    assert m.min_clearance_m == pytest.approx(-1.0)
    assert m.obstacle_contacts == 2 and m.collisions == 2
    above = positions.copy()
    above[:, :, 2] = 5.2
    m = compute_metrics(t, above, above, obstacle, TARGET, HALF)
    assert m.min_clearance_m is None and m.obstacle_contacts == 0


def test_vehicle_contacts_and_time_to_target() -> None:
    gaps = [1.0, 0.3, 0.3, 0.5, 0.2, 1.0]  # two approaches closer than 0.4 m
    t = np.arange(len(gaps)) * 0.1
    positions = np.array(
        [[[499.0 + k, 500.0, 30.0], [499.0 + k + g, 500.0, 30.0]] for k, g in enumerate(gaps)]
    )
    m = compute_metrics(t, positions, positions, NO_OBSTACLES, TARGET, HALF)
    assert m.vehicle_contacts == 2 and m.collisions == 2
    assert m.min_separation_m == pytest.approx(0.2)
    assert m.time_to_target_s == pytest.approx(0.0)  # 1 m from the target at t = 0
    m = compute_metrics(t, positions, positions, NO_OBSTACLES, TARGET, HALF, target_radius_m=0.5)
    assert m.time_to_target_s == pytest.approx(0.1)  # (500, 500, 30) itself at t = 0.1


@pytest.mark.parametrize("shape", ["random", "column"])
def test_separation_of_many_vehicles_matches_brute_force(shape: str) -> None:
    rng = np.random.default_rng(7)
    n = 600
    if shape == "random":
        points = rng.uniform(0.0, 200.0, (n, 3))
    else:  # a column along y: the sweep must pick the axis of largest spread
        points = np.stack([np.zeros(n), np.arange(n) * 3.0, np.zeros(n)], axis=1)
        points[rng.integers(n)] += [0.0, 0.1, 0.0]
    positions = np.stack([points, points + rng.normal(0.0, 0.05, (n, 3))])
    expected, close = np.inf, set()
    for k in range(2):
        d = np.linalg.norm(positions[k, :, None] - positions[k, None], axis=2)
        d[np.eye(n, dtype=bool)] = np.inf
        expected = min(expected, d.min())
        close |= {(k, i, j) for i, j in zip(*np.nonzero(d < 2.0), strict=True) if i < j}
    best, events = separations(positions, 2.0)
    assert best == pytest.approx(expected, rel=1e-12)
    starts = {(k, i, j) for k, i, j in close if k == 0 or (0, i, j) not in close}
    assert events == len(starts)


dyadic = st.integers(-800, 800).map(lambda k: k / 8.0)  # exact sums and differences


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(1, 8),
    st.data(),
    st.tuples(st.integers(-1000, 1000), st.integers(-1000, 1000), st.integers(-50, 50)),
)
def test_metrics_are_translation_invariant(n, steps, data, shift) -> None:
    shape = (steps, n, 3)
    draw = data.draw
    positions = np.array(draw(st.lists(dyadic, min_size=steps * n * 3, max_size=steps * n * 3)))
    positions = positions.reshape(shape)
    guidance = positions + np.array(
        draw(st.lists(dyadic, min_size=steps * n * 3, max_size=steps * n * 3))
    ).reshape(shape)
    obstacles = np.array(
        draw(st.lists(st.tuples(dyadic, dyadic, dyadic, dyadic.map(abs)), max_size=3))
    ).reshape(-1, 4)
    target = np.array([draw(dyadic) for _ in range(3)])
    t = np.arange(steps, dtype=float)
    args = dict(half_height_m=0.125, target_radius_m=20.0, collision_distance_m=1.0)
    before = compute_metrics(t, positions, guidance, obstacles, target, **args)
    d = np.array(shift, dtype=float)
    moved = obstacles + np.array([d[0], d[1], d[2], 0.0])  # the tops move with the ground
    after = compute_metrics(t, positions + d, guidance + d, moved, target + d, **args)
    assert after == before


def test_index_windows_and_the_reforming_after_an_obstacle() -> None:
    """Leader along x at 1 m/s toward (110, 0, 30), its follower 10 m to its right and I(t)
    metres farther: 2 m until t = 10 s, then 0.1 m, 1 m from the pass (t = 50 s) to 57 s.
    The obstacle (axis at (50, 1), r 0.5, rho0 1) is in range of the leader at t = 49-51 s;
    its axis is no longer ahead from t = 50 s: passed there, re-formed at 58 s."""
    from gcs.sim.scenario import IndexWindows
    from gcs.sim.windows import index_windows

    t = np.arange(100.0)
    error = np.where(t < 10, 2.0, 0.1)
    error[(t >= 50) & (t < 58)] = 1.0
    leader = np.stack([t, np.zeros_like(t), np.full_like(t, 30.0)], axis=1)
    guidance = np.stack([leader, leader - [0.0, 10.0, 0.0]], axis=1)
    positions = guidance.copy()
    positions[:, 1, 1] -= error
    obstacles = np.array([[50.0, 1.0, 50.0, 0.5]])
    index = formation_index(positions, guidance)
    np.testing.assert_allclose(index, error)
    w = index_windows(index, t, positions, guidance, np.ones(100, bool), obstacles,
                      np.array([1.0]), np.array([110.0, 0.0, 30.0]), HALF,
                      IndexWindows(duration_s=30.0))
    assert w["form_up_s"] == 10.0
    assert w["whole"]["mean"] == pytest.approx(error.mean())
    assert w["after_form_up"]["start_s"] == 10.0
    assert w["fixed"]["mean"] == pytest.approx(error[:31].mean()) and w["fixed"]["complete"]
    assert w["approach"]["start_s"] == 90.0  # the leader within 20 m of the target
    cruise = w["cruise"]  # 10-48 s and, 20 s after the obstacle was last in range, 71-89 s
    assert (cruise["start_s"], cruise["end_s"], cruise["seconds"]) == (10.0, 89.0, 39.0 + 19.0)
    assert cruise["max_abs"] == pytest.approx(0.1)
    assert w["passes"] == [{"obstacle": 0, "pass_s": 50.0, "clear_s": 39.0,
                            "reformed_after_s": 8.0}]
    assert w["reformed_within_settle"]
    late = index_windows(index, t, positions, guidance, np.ones(100, bool), obstacles,
                         np.array([1.0]), np.array([110.0, 0.0, 30.0]), HALF,
                         IndexWindows(settle_s=5.0, formed_within_m=0.05))
    assert late["form_up_s"] is None and late["after_form_up"]["mean"] is None
    assert "fixed" not in late and not late["reformed_within_settle"]  # 8 s > 5 s

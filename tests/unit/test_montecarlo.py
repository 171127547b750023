"""Monte-Carlo samples: reproducible from the study seed, independent of the sample count,
inside their ranges and valid (no obstacle on a start point or over the target)."""

from __future__ import annotations

import math

import pytest

from gcs.sim.montecarlo import Ranges, draw, overrides, problem, sample_seed
from gcs.sim.scenario import load_scenario
from gcs.sim.studies import study_points


@pytest.fixture(scope="module")
def case1():
    return load_scenario("case1_big_obstacle")


def test_samples_are_a_function_of_seed_and_index(case1):
    a = study_points("case1_big_obstacle", [], 6, seed=7, strategies=["total", "minimal"])
    b = study_points("case1_big_obstacle", [], 3, seed=7, strategies=["total", "minimal"])
    assert [(p.overrides, p.seed, p.params) for p in a[:6]] == \
        [(p.overrides, p.seed, p.params) for p in b]
    c = study_points("case1_big_obstacle", [], 6, seed=8, strategies=["total", "minimal"])
    assert all(p.overrides != q.overrides for p, q in zip(a, c, strict=True))
    # the strategies of one sample fly the same geometry
    assert a[0].params["obstacles"] == a[1].params["obstacles"] and a[0].seed == a[1].seed
    assert a[0].params["obstacles"] != a[2].params["obstacles"]
    assert draw(case1, a[4].seed) == {k: a[4].params[k] for k in ("obstacles", "starts_m")}
    assert sample_seed(7, 2) == a[4].seed and sample_seed(7, 2) != sample_seed(2, 7)


def test_samples_stay_in_their_ranges_and_are_valid(case1):
    ranges = Ranges()
    target = case1.scenario.mission.target_m
    (o,) = case1.scenario.obstacles
    for i in range(300):
        sample = draw(case1, sample_seed(1, i), ranges)
        assert problem(sample, target, ranges) is None
        ((x, y, h, r),) = sample["obstacles"]
        assert abs(x - o.x_m) <= ranges.obstacle_shift_m
        assert abs(y - o.y_m) <= ranges.obstacle_shift_m
        assert h == o.height_m and ranges.radius_m[0] <= r <= ranges.radius_m[1]
        for (sx, sy, sz), (ax, ay, az) in zip(sample["starts_m"], case1.scenario.starts_m,
                                              strict=True):
            assert abs(sx - ax) <= ranges.start_jitter_m and abs(sy - ay) <= 3.0
            assert sz == az
            assert math.hypot(sx - x, sy - y) >= r + ranges.clearance_m
        assert math.hypot(target[0] - x, target[1] - y) >= r + ranges.clearance_m


def test_invalid_samples_are_named():
    ranges = Ranges()
    starts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]
    on_start = {"obstacles": [[4.0, 0.0, 50.0, 2.0]], "starts_m": starts}
    assert "start 1" in problem(on_start, (100.0, 100.0, 30.0), ranges)
    over_target = {"obstacles": [[99.0, 99.0, 50.0, 2.0]], "starts_m": starts}
    assert "target" in problem(over_target, (100.0, 100.0, 30.0), ranges)
    close = {"obstacles": [], "starts_m": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]}
    assert "starts 1 and 2" in problem(close, (100.0, 100.0, 30.0), ranges)


def test_ranges_that_leave_no_room_fail_clearly(case1):
    with pytest.raises(ValueError, match="no valid sample"):
        draw(case1, 1, Ranges(obstacle_shift_m=0.0, radius_m=(400.0, 400.0)))
    with pytest.raises(ValueError, match="radius_m"):
        Ranges(radius_m=(5.0, 1.0))


def test_a_sample_loads_as_a_scenario(case1):
    sample = draw(case1, sample_seed(3, 0))
    res = load_scenario("case1_big_obstacle", overrides(sample))
    ((x, y, h, r),) = sample["obstacles"]
    o = res.scenario.obstacles[0]
    assert (o.x_m, o.y_m, o.height_m, o.radius_m) == (x, y, h, r)  # floats round-trip
    assert [list(s) for s in res.scenario.starts_m] == sample["starts_m"]

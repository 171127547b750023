"""The study runner without Dask (``scheduler="inprocess"``): every finished point is on
disk at once, a re-run skips them, a cut line is ignored, another study's file is refused,
and a failing point is recorded with its error without stopping the study."""

from __future__ import annotations

import json

import pytest

from common.errors import ConfigError
from gcs.sim.runner import Point, comparable, fly_point, read_results, record, run_points
from gcs.sim.studies import grid_points


def _points(n: int) -> list[Point]:
    return [Point(i, "case1_big_obstacle", (f"mission.max_time_s={i + 1}",), {"i": i})
            for i in range(n)]


def _fake_fly(flown: list[int]):
    def fly(point: Point) -> dict:
        flown.append(point.index)
        return record(point, {"value": point.index}, None)
    return fly


def test_finished_points_are_written_at_once_and_skipped_on_a_rerun(tmp_path):
    results = tmp_path / "results.jsonl"
    points, flown = _points(6), []
    lines_seen = []

    def progress(done, failed):
        lines_seen.append(len(results.read_text().splitlines()) if results.exists() else 0)

    run_points(points[:4], results=results, scheduler="inprocess", fly=_fake_fly(flown),
               progress=progress)
    assert lines_seen == [0, 1, 2, 3, 4]  # each point on disk when it is reported
    with results.open("a") as f:
        f.write('{"index": 4, "key": "cut sh')  # a line a kill cut short
    got = run_points(points, results=results, scheduler="inprocess", fly=_fake_fly(flown))
    assert flown == [0, 1, 2, 3, 4, 5]  # 0-3 once, then only the missing ones
    assert [r["summary"]["value"] for r in got] == list(range(6))
    assert sorted(read_results(results, points)) == list(range(6))


def test_a_file_of_another_study_is_refused(tmp_path):
    results = tmp_path / "results.jsonl"
    run_points(_points(2), results=results, scheduler="inprocess", fly=_fake_fly([]))
    other = [Point(0, "case2_small_obstacle")]
    with pytest.raises(ConfigError, match="another study"):
        run_points(other, results=results, scheduler="inprocess", fly=_fake_fly([]))


def test_a_failing_point_is_recorded_and_the_study_goes_on(tmp_path):
    points = grid_points("case2_small_obstacle", ["mission.max_time_s=20"],
                         {"apf.k_att": ["1", "-5", "banana", "0.5"]}, False, ["total"])
    results = tmp_path / "results.jsonl"
    got = run_points(points, results=results, scheduler="inprocess")
    errors = [r["error"] for r in got]
    assert errors[0] is None and errors[3] is None
    assert errors[1] is not None and errors[2] is not None
    assert "k_att" in errors[2]
    assert got[0]["summary"]["sim_time_s"] == pytest.approx(20.0)
    assert [json.loads(line)["index"] for line in results.read_text().splitlines()] == \
        [0, 1, 2, 3]
    flown = []
    run_points(points, results=results, scheduler="inprocess", fly=_fake_fly(flown))
    assert flown == []  # a failed point is finished ...
    run_points(points, results=results, scheduler="inprocess", fly=_fake_fly(flown),
               retry_failed=True)
    assert flown == [1, 2]  # ... until asked to retry it


@pytest.mark.parametrize("value", ["9" * 5000, "[1,"], ids=["long-integer", "malformed"])
def test_a_grid_value_yaml_cannot_use_fails_its_point_alone_naming_the_key(value, tmp_path):
    """An integer too long to use or a malformed value: its point records the one-line error
    of ``--set`` (the key named, cut to a sane length), the others fly."""
    points = grid_points("case2_small_obstacle", ["mission.max_time_s=5"],
                         {"apf.k_att": ["1", value]}, False, ["total"])
    assert points[1].params["apf.k_att"] == value  # (a record JSON can hold)
    got = run_points(points, results=tmp_path / "results.jsonl", scheduler="inprocess")
    assert got[0]["error"] is None
    assert "k_att" in got[1]["error"] and len(got[1]["error"]) < 1000, got[1]["error"]
    assert "Error" not in got[1]["error"]  # no class name


def test_fly_point_summaries_are_deterministic():
    point = Point(0, "case2_small_obstacle", ("mission.max_time_s=15",), {})
    a, b = fly_point(point), fly_point(point)
    assert a["summary"]["wall_time_s"] > 0 and a["error"] is None
    assert comparable(a) == comparable(b)


def test_an_unknown_scheduler_is_a_config_error():
    with pytest.raises(ConfigError, match="scheduler"):
        run_points(_points(1), scheduler="nowhere", fly=_fake_fly([]))

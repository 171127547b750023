"""The trajectory written while flying equals the one written whole at the end."""

from __future__ import annotations

import dataclasses
import os
import signal

import numpy as np
import pytest

from gcs.guidance.outer_loop import OuterLoop
from gcs.sim import run_folder
from gcs.sim.engine import fly
from gcs.sim.run_folder import TrajectoryFile, write_trajectory
from gcs.sim.scenario import load_scenario
from gcs.station.record import CHUNK_TICKS, Record


def test_chunks_appended_in_flight_then_finished_equal_the_whole_file(tmp_path):
    res = load_scenario("case2_small_obstacle", ["mission.max_time_s=7.3"])
    flight = fly(res)
    write_trajectory(tmp_path / "whole.csv", flight)
    stream = TrajectoryFile(tmp_path)
    for start in range(0, 292, 73):  # uneven chunks; the last ticks are left to finish()
        stream.append(_between(flight, start, 73))
    assert stream.partial.is_file() and not stream.path.exists()
    stream.finish(flight)
    assert not stream.partial.exists()
    assert stream.path.read_text() == (tmp_path / "whole.csv").read_text()


def test_a_flight_streamed_whole_finishes_with_no_rows_left(tmp_path):
    # (an interrupted flight whose every tick was streamed before the stop)
    res = load_scenario("case2_small_obstacle", ["mission.max_time_s=1.0"])
    flight = fly(res)
    write_trajectory(tmp_path / "whole.csv", flight)
    stream = TrajectoryFile(tmp_path)
    stream.append(_between(flight, 0, len(flight.t_s)))
    stream.finish(flight)
    assert stream.path.read_text() == (tmp_path / "whole.csv").read_text()


def test_a_signal_mid_chunk_leaves_no_partial_tick(tmp_path, monkeypatch):
    # (a Ctrl-C between two rows of a chunk: the run folder is then written from the file)
    res = load_scenario("case2_small_obstacle", ["mission.max_time_s=1.0"])
    flight = fly(res)
    write_trajectory(tmp_path / "whole.csv", flight)
    stream = TrajectoryFile(tmp_path)
    stream.append(_between(flight, 0, 10))

    def interrupted(f, _chunk):
        f.write("0.220,1,formation,1.5,2.")  # a row begun when the signal lands
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(run_folder, "_write_rows", interrupted)
        with pytest.raises(KeyboardInterrupt):
            stream.append(_between(flight, 10, 10))
    stream.finish(flight)
    assert stream.path.read_text() == (tmp_path / "whole.csv").read_text()


@pytest.mark.integration  # (mounts a tmpfs)
def test_a_disk_full_at_the_end_keeps_the_whole_ticks_written_in_flight(tmp_path, small_disk):
    res = load_scenario("case2_small_obstacle", ["mission.max_time_s=7.3"])
    flight = fly(res)
    write_trajectory(tmp_path / "whole.csv", flight)
    stats = os.statvfs(small_disk)
    (small_disk / "filler").write_bytes(bytes(stats.f_bavail * stats.f_frsize - 150_000))
    stream = TrajectoryFile(small_disk)
    for start in range(0, 292, 73):
        stream.append(_between(flight, start, 73))
    assert stream.failed and 0 < stream.ticks < 292  # the disk filled up in flight
    with pytest.raises(OSError) as raised:
        stream.finish(flight)
    assert f"the {stream.ticks} ticks written in flight are kept in .trajectory.csv.partial" \
        in str(raised.value)
    assert not stream.path.exists()  # nothing that looks whole
    rows = 1 + stream.ticks * res.n_vehicles  # the header, then whole ticks only
    whole = (tmp_path / "whole.csv").read_text().splitlines(keepends=True)
    assert stream.partial.read_text() == "".join(whole[:rows])


def test_a_signal_inside_a_compiled_call_ends_the_flight_as_that_signal(monkeypatch):
    from common import stopping
    from gcs.station.events import ending_of

    # what CPython raised once when SIGTERM's handler ran as a compiled kernel returned
    lost = SystemError("CPUDispatcher(...) returned a result with an exception set")
    assert ending_of(lost)[1] == 1  # no signal received: a defect, said as one
    for signum, expected in ((signal.SIGTERM, ("terminated (SIGTERM)", 143)),
                             (signal.SIGINT, ("interrupted (SIGINT)", 130))):
        monkeypatch.setattr(stopping, "_first", [signum])
        assert ending_of(lost) == expected
        assert ending_of(ValueError("anything")) == expected


def _between(flight, start: int, count: int):
    """Ticks ``start`` to ``start + count`` of ``flight``."""
    return dataclasses.replace(flight.rows(start), t_s=flight.t_s[start:start + count],
                               states=flight.states[start:start + count],
                               references=flight.references[start:start + count],
                               guidance=flight.guidance[start:start + count],
                               phases=flight.phases[start:start + count], observed=None)


def test_a_record_streams_every_chunk_and_its_slices_equal_the_whole_flight(tmp_path):
    res = load_scenario("case1_big_obstacle")
    loop = OuterLoop.from_scenario(res)
    stream = TrajectoryFile(tmp_path)
    record = Record(loop, res.n_vehicles, stream)
    rng = np.random.default_rng(7)
    for k in range(2 * CHUNK_TICKS + 7):
        seen = rng.normal(size=(res.n_vehicles, 7)) * 10.0
        record.add(k * 0.02, seen, rng.normal(size=(res.n_vehicles, 3)), 0.1 * k,
                   [1] * res.n_vehicles)
    assert stream.ticks == 2 * CHUNK_TICKS
    whole = record.flight(None, 0.0)
    part = record.flight(None, 0.0, start=CHUNK_TICKS)
    for name in ("t_s", "states", "references", "guidance", "phases"):
        np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[CHUNK_TICKS:])
    stream.finish(whole)
    write_trajectory(tmp_path / "whole.csv", whole)
    assert stream.path.read_text() == (tmp_path / "whole.csv").read_text()


def test_the_summary_lists_every_file_written_before_it_with_its_size(tmp_path):
    import json

    res = load_scenario("case2_small_obstacle", ["mission.max_time_s=2.0"])
    flight = fly(res)
    folder = tmp_path / "run"
    result = run_folder.write_run(folder, res, flight, "inprocess", plots=True)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary == result
    on_disk = {p.name: p.stat().st_size for p in folder.iterdir() if p.name != "summary.json"}
    assert {"trajectory.csv", "config.yaml", "index.png"} <= set(on_disk)
    assert {name: f["bytes"] for name, f in summary["files"].items()} == on_disk
    lines = (folder / "trajectory.csv").read_text().splitlines()
    assert summary["files"]["trajectory.csv"]["rows"] == len(lines) - 1 == \
        len(flight.t_s) * res.n_vehicles
    partial = run_folder.write_partial(tmp_path / "early", res, None, "gcs", "interrupted")
    assert partial["files"] == {
        "config.yaml": {"bytes": (tmp_path / "early" / "config.yaml").stat().st_size}}

"""The one runner of every study (``qswarm compare``, ``sweep``, ``study``, ``departures``):
scenario variants ("points") flown by the in-process engine on ``dask.distributed``.

A :class:`Point` is a scenario name, its ``--set`` overrides, the parameters it varies (for
the tables) and a seed. :func:`run_points` flies the points that are not finished yet:

* where: ``scheduler="local"`` (default) a :class:`distributed.LocalCluster` of ``workers``
  processes (default: the cores) with one thread each, started by *spawn* (never forked from
  a process that may hold a Zenoh session), no dashboard (the scheduler's HTTP server, which
  it always starts, on a free loopback port, never Dask's 8787); ``"tcp://HOST:8786"`` the
  workers of a running Dask scheduler (they need this package installed);
  ``"inprocess"``: one after the other in this process (no Dask);
* every finished point is appended at once to ``results`` (JSON lines, one per point:
  :func:`fly_point`'s record), so a study killed half-way loses only the points in flight:
  run again with the same ``results``, the points already there (same index, same key) are
  skipped; a file that holds another study's points is refused;
* a point that fails (a bad value, an exception in the flight, a lost worker) is recorded
  with its ``error`` and the study goes on.

The flights are deterministic (the engine has no clocks and no randomness), so a point's
summary is the same on any worker; only ``wall_time_s`` and ``real_time_factor`` differ.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import ConfigError, internal_error

#: a summary's keys that depend on the machine, not on the point (left out of comparisons)
TIMING_KEYS = ("wall_time_s", "real_time_factor")

Progress = Callable[[int, int], None]  #: ``progress(finished, failed)``, after each point


@dataclass(frozen=True)
class Point:
    """One scenario variant of a study."""

    index: int  #: position in the study (results are keyed and ordered by it)
    scenario: str  #: configs/scenarios/NAME.yaml or a path
    overrides: tuple[str, ...] = ()  #: ``key.path=value``, applied in order
    params: dict = field(default_factory=dict)  #: what this point varies (JSON values)
    seed: int | None = None  #: the seed its parameters were drawn with (None: not random)
    folder: str | None = None  #: also write the whole run folder here (``qswarm compare``)
    plots: bool = False  #: with the run folder's plots

    @property
    def key(self) -> str:
        """A digest of what decides the flight (scenario, overrides, seed): a results file
        whose point ``index`` has another key belongs to another study."""
        text = json.dumps([self.scenario, list(self.overrides), self.seed])
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def fly_point(point: Point) -> dict:
    """Fly one point with the in-process engine; its record: ``index``, ``key``, ``params``,
    ``seed``, ``scenario``, ``overrides``, ``summary`` (:func:`gcs.sim.run_folder.summary`'s
    dict, None on failure), ``error`` (None, or the exception as one line), ``worker_s`` (this
    call's wall time) and ``host``. Never raises for a bad point."""
    start = time.perf_counter()
    summary, error = None, None
    try:
        summary = _fly(point)
    except Exception as exc:  # a bad value or a failing flight: reported, the study goes on
        error = str(exc)  # a bad value: its one line; a defect: its kind and where it arose
        if not isinstance(exc, ConfigError):
            where = traceback.format_exc(limit=-1).strip().splitlines()[-2].strip()
            error = f"{internal_error(exc)} | {where}"
    return record(point, summary, error) | {
        "worker_s": round(time.perf_counter() - start, 3), "host": platform.node()}


def record(point: Point, summary: dict | None, error: str | None) -> dict:
    """A point's line of the results file (without the timing :func:`fly_point` adds)."""
    return {"index": point.index, "key": point.key, "params": point.params, "seed": point.seed,
            "scenario": point.scenario, "overrides": list(point.overrides), "summary": summary,
            "error": error}


def _fly(point: Point) -> dict:
    from gcs.sim.engine import fly
    from gcs.sim.run_folder import flight_metrics, summary, write_run
    from gcs.sim.scenario import load_scenario

    res = load_scenario(point.scenario, list(point.overrides))
    flight = fly(res)
    if point.folder is not None:
        return write_run(Path(point.folder), res, flight, "inprocess", plots=point.plots)
    return summary(res, flight, flight_metrics(res, flight), "inprocess")


# ------------------------------------------------------------------ results file


def read_results(path: Path | None, points: Sequence[Point]) -> dict[int, dict]:
    """The records of ``path`` that belong to ``points`` (by index; the last one of an index
    wins); a line cut short by a kill is ignored. ConfigError if a record's key differs
    from its point's (the file holds another study)."""
    if path is None or not path.is_file():
        return {}
    keys = {p.index: p.key for p in points}
    done: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # (the last line of a killed run)
        index = rec.get("index")
        if index not in keys:
            continue  # a point beyond this run's count: kept in the file, not used
        if rec.get("key") != keys[index]:
            raise ConfigError(str(path), f"point {index}", "holds the results of another "
                              "study (other scenario, overrides or seed): choose another --out")
        done[index] = rec
    return done


def _end_line(path: Path) -> None:
    """End a last line a kill cut short, so the next record starts on a line of its own."""
    if path.is_file() and path.stat().st_size:
        with path.open("rb+") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")


def append_result(path: Path | None, rec: dict) -> None:
    """Append one record as one line, in one write (a kill leaves whole lines behind)."""
    if path is None:
        return
    data = (json.dumps(rec, allow_nan=True) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)


# ------------------------------------------------------------------ running


def run_points(points: Sequence[Point], *, results: Path | None = None,
               scheduler: str = "local", workers: int | None = None,
               retry_failed: bool = False, progress: Progress | None = None,
               fly: Callable[[Point], dict] = fly_point) -> list[dict]:
    """Fly every point not yet in ``results`` (module docstring); every point's record, in
    index order. ``retry_failed``: fly again the points whose record has an error.
    ``progress(finished, failed)`` is called once before the first flight (counting the
    records found in ``results``) and after each point."""
    if results is not None:
        results.parent.mkdir(parents=True, exist_ok=True)
        _end_line(results)
    done = read_results(results, points)
    if retry_failed:
        done = {i: r for i, r in done.items() if r["error"] is None}
    todo = [p for p in points if p.index not in done]
    failed = sum(r["error"] is not None for r in done.values())
    if progress is not None:
        progress(len(done), failed)

    def finished(rec: dict) -> None:
        nonlocal failed
        append_result(results, rec)
        done[rec["index"]] = rec
        failed += rec["error"] is not None
        if progress is not None:
            progress(len(done), failed)

    if todo:
        if scheduler == "inprocess":
            for point in todo:
                finished(fly(point))
        else:
            _run_on_dask(todo, scheduler, workers, fly, finished)
    return [done[p.index] for p in sorted(points, key=lambda p: p.index)]


def _run_on_dask(points: Sequence[Point], scheduler: str, workers: int | None,
                 fly: Callable[[Point], dict], finished: Callable[[dict], None]) -> None:
    """Submit every point to a Dask cluster; ``finished(record)`` as each one ends (a lost
    worker or an unpicklable result: a failed record)."""
    import dask
    from distributed import Client, LocalCluster, as_completed

    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        if scheduler == "local":
            cluster = LocalCluster(n_workers=min(len(points), workers or os.cpu_count() or 1),
                                   threads_per_worker=1, processes=True,
                                   dashboard_address="127.0.0.1:0", scheduler_port=0,
                                   scheduler_kwargs={"dashboard": False},
                                   host="127.0.0.1")
        elif scheduler.startswith(("tcp://", "tls://", "ws://", "wss://", "inproc://")):
            cluster = None
        else:
            raise ConfigError("--scheduler", scheduler,
                              "local, inprocess or a Dask scheduler address tcp://HOST:PORT")
        try:
            with Client(cluster if cluster is not None else scheduler,
                        set_as_default=False) as client:
                futures = {client.submit(fly, p, key=f"qswarm-point-{p.index}-{p.key}",
                                         pure=False): p for p in points}
                for future in as_completed(futures, loop=client.loop):
                    point = futures[future]
                    try:
                        rec = future.result()
                    except Exception as exc:  # a worker lost mid-flight, a cancelled task
                        rec = record(point, None, _not_flown(exc))
                    finished(rec)
        finally:
            if cluster is not None:
                cluster.close()


def _not_flown(exc: Exception) -> str:
    """Why Dask gave no record of a point, in words (:func:`_run_on_dask`)."""
    from concurrent.futures import CancelledError

    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        return f"lost with the Dask worker flying it: {exc}"
    if isinstance(exc, CancelledError):
        return f"its Dask task was cancelled: {exc}"
    return internal_error(exc)  # (a result that cannot be sent back, a defect)


def comparable(rec: dict) -> dict:
    """A record without what depends on the machine and the run (timings, host): records of
    the same point compare equal wherever they were flown."""
    out = {k: v for k, v in rec.items() if k not in ("worker_s", "host")}
    if out.get("summary") is not None:
        out["summary"] = {k: v for k, v in out["summary"].items() if k not in TIMING_KEYS}
    return out


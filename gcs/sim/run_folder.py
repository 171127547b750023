"""The run folder: ``summary.json``, ``trajectory.csv``, the resolved config and PNG plots.

``summary.json`` schema (``schema_version`` 2) is documented in the README. ``trajectory.csv``
is long format, one row per vehicle per outer-loop tick, ordered by time then vehicle, in the
scenario's ENU frame.

A run that ended early (:func:`write_partial`: Ctrl-C, SIGTERM, a failed link) gets the same
files for what was flown, with ``completed: false`` and the ``reason``; one interrupted before
its first tick gets a summary of what was asked and why it stopped. A vehicle lost in flight
has NaN states from its loss on; the metrics count it until then (:func:`metric_positions`).

:func:`check_folder` tells before a flight whether the run folder can be written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml

from gcs.guidance.envelope import clamp_counts
from gcs.guidance.outer_loop import FORMATION, PHASE_NAMES
from gcs.sim.engine import Flight
from gcs.sim.metrics import FlightMetrics, compute_metrics, formation_index
from gcs.sim.scenario import RECORD_NAME, ResolvedScenario, resolved_record
from gcs.sim.windows import index_windows

SCHEMA_VERSION = 2

TRAJECTORY_COLUMNS = (
    "t_s",
    "vehicle",
    "phase",
    "x_m",
    "y_m",
    "z_m",
    "vx_mps",
    "vy_mps",
    "vz_mps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "x_ref_m",
    "y_ref_m",
    "z_ref_m",
    "x_guide_m",
    "y_guide_m",
    "z_guide_m",
)


#: where a lost vehicle is put for the metrics (far from everything, apart from the others) [m]
_PARKED_M = 1e7


def check_folder(folder: Path) -> str | None:
    """Why ``folder`` cannot hold a run folder (None: it can): it is created if missing and a
    file is written and removed in it; one that holds files already is refused (a run folder
    is one run's, whole: never a new summary beside an older run's trajectory)."""
    try:
        if folder.is_dir() and any(folder.iterdir()):
            return "it is not empty (give a new folder, or remove this one)"
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".qswarm-check-"):
            pass
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def metric_positions(positions: np.ndarray, guidance: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Positions and guidance points for the metrics: a vehicle's unknown (NaN) rows, once it
    is lost, parked far away (apart from the others, above every obstacle) with its guidance
    point on it, so it counts for nothing (no error, no contact) from then on."""
    gone = np.isnan(positions).any(axis=2)
    if not gone.any():
        return positions, guidance
    positions, guidance = positions.copy(), guidance.copy()
    for i in range(positions.shape[1]):
        park = (_PARKED_M * (i + 1), _PARKED_M, _PARKED_M)
        positions[gone[:, i], i] = park
        guidance[gone[:, i], i] = park
    guidance[np.isnan(guidance)] = positions[np.isnan(guidance)]
    return positions, guidance


def flight_metrics(res: ResolvedScenario, flight: Flight) -> FlightMetrics:
    sc = res.scenario
    positions, guidance = metric_positions(flight.states[:, :, :3], flight.guidance)
    metrics = compute_metrics(
        flight.t_s,
        positions,
        guidance,
        sc.obstacle_array(),
        np.array(sc.mission.target_m),
        res.vehicle.airframe.half_height_m,
        target_radius_m=sc.mission.arrive_radius_m,
    )
    if positions is flight.states[:, :, :3]:
        return metrics
    known = flight.states[:, :, :3]
    steps = np.linalg.norm(np.diff(known, axis=0), axis=2)
    errors = np.linalg.norm(known[:, 1:] - flight.guidance[:, 1:], axis=2)
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.nanmean(errors**2, axis=0))
    return dataclasses.replace(
        metrics, path_length_m=np.nansum(steps, axis=0).tolist(),
        rms_guidance_error_m=[float(x) for x in rms])


def flight_windows(res: ResolvedScenario, flight: Flight) -> dict[str, Any]:
    """Eq. 33 over the named windows and the obstacle passes (:mod:`gcs.sim.windows`)."""
    positions, guidance = metric_positions(flight.states[:, :, :3], flight.guidance)
    return index_windows(formation_index(positions, guidance), *window_inputs(res, flight))


def window_inputs(res: ResolvedScenario, flight: Flight) -> tuple:
    """The arguments of :func:`gcs.sim.windows.index_windows` after ``index`` (and of
    :func:`gcs.sim.windows.window_masks`) for one flight."""
    sc = res.scenario
    positions, guidance = metric_positions(flight.states[:, :, :3], flight.guidance)
    return (flight.t_s, positions, guidance, np.all(flight.phases == FORMATION, axis=1),
            sc.obstacle_array(), flight.rho0_m, np.array(sc.mission.target_m),
            res.vehicle.airframe.half_height_m, sc.index)


def _heading(res: ResolvedScenario, engine: str) -> dict:
    """The first keys of every ``summary.json``: what was flown, by which engine."""
    return {
        "schema_version": SCHEMA_VERSION,
        "scenario": res.scenario.name,
        "strategy": res.scenario.apf.strategy,
        "profile": res.scenario.profile or None,
        "engine": engine,
        "vehicles": res.n_vehicles,
    }


def summary(res: ResolvedScenario, flight: Flight, metrics: FlightMetrics, engine: str) -> dict:
    sim_time = float(flight.t_s[-1]) if len(flight.t_s) else 0.0
    windows = flight_windows(res, flight)
    return _heading(res, engine) | {
        "reached_target": flight.reached_target,
        "time_to_target_s": flight.time_to_target_s,
        "sim_time_s": sim_time,
        "wall_time_s": flight.wall_time_s,
        "real_time_factor": sim_time / flight.wall_time_s if flight.wall_time_s > 0 else None,
        "performance_index_mean": metrics.formation_index_mean,
        "performance_index_abs_mean": metrics.formation_index_abs_mean,
        "index_windows": {k: v for k, v in windows.items() if k != "passes"},
        "obstacle_passes": windows["passes"],
        "rms_guidance_error_m": metrics.rms_guidance_error_m,
        "min_obstacle_clearance_m": metrics.min_clearance_m,
        "min_obstacle_clearance_per_obstacle_m": metrics.min_clearance_per_obstacle_m,
        "min_separation_m": metrics.min_separation_m,
        "collisions": metrics.collisions,
        "path_length_m": metrics.path_length_m,
        "rho0_m": [float(r) for r in flight.rho0_m],
    }


def euler_angles(quats: np.ndarray) -> np.ndarray:
    """ZYX (roll, pitch, yaw) [rad] of ``(..., 4)`` quaternions [w, x, y, z]."""
    w, x, y, z = (quats[..., i] for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def write_trajectory(path: Path, flight: Flight) -> None:
    """``trajectory.csv`` of ``flight``, whole or not at all."""
    with _whole(path) as f:
        f.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        _write_rows(f, flight)


class TrajectoryFile:
    """``trajectory.csv`` written while flying: whole ticks are appended and flushed chunk by
    chunk (:meth:`append`) under a temporary name, which :meth:`finish` (the run folder's
    write) completes and renames. A station killed outright leaves ``.trajectory.csv.partial``
    with every chunk flown; a chunk that cannot be written (a full disk) is cut back to the
    last whole one and the rest is kept in memory for :meth:`finish`; when that cannot write
    it either, the partial file is left with its whole ticks (nothing truncated, nothing
    lost that reached the disk)."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / "trajectory.csv"
        self.partial = folder / ".trajectory.csv.partial"
        self.ticks = 0  #: ticks written so far
        self.failed = False  #: a write failed: nothing more is appended in flight
        self._file: TextIO | None = None
        self._whole = 0  #: the partial file's size after its last whole tick [bytes]

    def append(self, chunk: Flight) -> None:
        """Append the ticks of ``chunk`` (the flight from tick :attr:`ticks` on)."""
        if self.failed:
            return
        good = None
        try:
            if self._file is None:
                self._file = self.partial.open("w")
                self._file.write(",".join(TRAJECTORY_COLUMNS) + "\n")
            good = self._file.tell()
            _write_rows(self._file, chunk)
            self._file.flush()
            self._whole = self._file.tell()
        except OSError:
            self.failed = True
            self._cut(good)
            return
        except BaseException:  # a signal mid-chunk: back to the last whole tick, for finish
            self._cut(good)
            raise
        self.ticks += len(chunk.t_s)

    def _cut(self, good: int | None) -> None:
        """The file cut back to ``good`` (its end after the last whole tick), the next write
        there."""
        if self._file is not None and good is not None:
            with contextlib.suppress(OSError, ValueError):
                self._file.seek(good)
                self._file.truncate()

    def finish(self, flight: Flight) -> None:
        """The rest of ``flight`` appended, the file renamed ``trajectory.csv``; an OSError if
        it cannot be, saying what is kept: the partial file cut back to its last whole tick
        (removed when it holds none)."""
        try:
            if self.failed or self._file is None:
                write_trajectory(self.path, flight)
            else:
                _write_rows(self._file, flight.rows(self.ticks))
                self._file.close()
                self.partial.replace(self.path)
        except OSError as exc:
            self._close()  # (its unwritten buffer dropped before the cut)
            kept = self._keep_whole_ticks()
            raise OSError(exc.errno, f"{exc.strerror}; {kept}", str(self.path)) from None
        finally:
            self._close()
        self.partial.unlink(missing_ok=True)  # (written whole after a failed chunk)

    def _close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()

    def _keep_whole_ticks(self) -> str:
        """The partial file cut back to its whole ticks (or removed, with none); in words."""
        if self.ticks and self.partial.exists():
            with contextlib.suppress(OSError), self.partial.open("r+") as f:
                f.truncate(self._whole)
                return f"the {self.ticks} ticks written in flight are kept in {self.partial.name}"
        self.partial.unlink(missing_ok=True)
        return "no tick was written in flight"


_G9 = "{:.9g}".format  #: a trajectory value's text


def _write_rows(f: TextIO, flight: Flight) -> None:
    """The rows of ``flight``'s ticks, vehicle by vehicle (the trajectory's long format)."""
    t_count, n = flight.states.shape[:2]
    numeric = np.concatenate(
        [
            flight.states[:, :, :6],
            euler_angles(flight.states[:, :, 6:10]),
            flight.references,
            flight.guidance,
        ],
        axis=2,
    )
    numeric = numeric.reshape(t_count * n, numeric.shape[2])  # (no rows left: none written)
    times = np.repeat(flight.t_s, n)
    vehicles = np.tile(np.arange(1, n + 1), t_count)
    phases = np.array(PHASE_NAMES)[flight.phases.reshape(-1)]
    for t, v, ph, row in zip(times.tolist(), vehicles.tolist(), phases.tolist(),
                             numeric.tolist(), strict=True):
        f.write(f"{t:.3f},{v},{ph}," + ",".join(map(_G9, row)) + "\n")


def safety(flight: Flight) -> dict[str, Any]:
    """summary.json's safety keys: ``envelope_clamps`` (setpoints the safety envelope clamped,
    per kind, :mod:`gcs.guidance.envelope`) and ``link_events`` (a station's in-flight events,
    :mod:`gcs.mavlink.watch`), where the flight kept them."""
    out: dict[str, Any] = {}
    if flight.clamps is not None:
        out["envelope_clamps"] = clamp_counts(flight.clamps)
    if flight.events is not None:
        out["link_events"] = flight.events
    return out


def write_run(
    folder: Path,
    res: ResolvedScenario,
    flight: Flight,
    engine: str,
    plots: bool = True,
    extra: dict[str, Any] | None = None,
    trajectory: TrajectoryFile | None = None,
) -> dict[str, Any]:
    """Write the whole run folder; returns the summary (``extra``: engine-specific keys, e.g.
    ``completed: false`` and the ``reason`` of a partial run; ``trajectory``: the file the
    flight streamed to, completed here). A flight without a single tick (every own vehicle
    lost before the first) writes :func:`write_partial`'s summary."""
    if not len(flight.t_s):
        return write_partial(folder, res, None, engine, "no tick flown", extra)
    metrics = flight_metrics(res, flight)
    result = (summary(res, flight, metrics, engine) | safety(flight) | {"completed": True}
              | (extra or {}))
    with _writing(folder):
        (trajectory or TrajectoryFile(folder)).finish(flight)
        write_record(folder, res)
        if plots:
            write_plots(folder, res, flight)
        rows = {"trajectory.csv": len(flight.t_s) * flight.states.shape[1]}
        _write_summary(folder, result, rows)
    return result


class RunFolderError(Exception):
    """The run folder could not be written (a full disk, a removed folder): the message
    names the folder and the reason; ``summary.json`` was not written."""


@contextlib.contextmanager
def _writing(folder: Path) -> Iterator[None]:
    """Creates ``folder``; an OSError while writing it is a :class:`RunFolderError`."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        yield
    except OSError as exc:
        where = Path(exc.filename).name if exc.filename else "a file"
        raise RunFolderError(f"the run folder {folder} could not be written ({where}: "
                             f"{exc.strerror or exc})") from None


def write_record(folder: Path, res: ResolvedScenario) -> None:
    """``config.yaml``: every resolved value of the run (:func:`resolved_record`)."""
    _write_text(folder / RECORD_NAME, yaml.safe_dump(resolved_record(res), sort_keys=False))


def write_partial(folder: Path, res: ResolvedScenario, flight: Flight | None, engine: str,
                  reason: str, extra: dict[str, Any] | None = None,
                  plots: bool = False,
                  trajectory: TrajectoryFile | None = None) -> dict[str, Any]:
    """The run folder of a run that ended early (module docstring): ``completed: false`` and
    ``reason``; without a flown tick, only ``summary.json`` with what was asked."""
    marks = {"completed": False, "reason": reason} | (extra or {})
    if flight is not None and len(flight.t_s):
        return write_run(folder, res, flight, engine, plots=plots, extra=marks,
                         trajectory=trajectory)
    result = _heading(res, engine) | {
        "reached_target": False,
        "time_to_target_s": None,
        "sim_time_s": 0.0,
    } | marks
    with _writing(folder):
        write_record(folder, res)
        _write_summary(folder, result)
    return result


SUMMARY_NAME = "summary.json"


def _write_summary(folder: Path, result: dict[str, Any],
                   rows: dict[str, int] | None = None) -> None:
    """``summary.json``, the run folder's last file: ``result`` and its ``files`` (added to
    ``result``), every other file of the folder as written (:func:`listing`)."""
    result["files"] = listing(folder, rows or {})
    _write_text(folder / SUMMARY_NAME, json.dumps(result, indent=2) + "\n")


def listing(folder: Path, rows: dict[str, int]) -> dict[str, dict[str, int]]:
    """summary.json's ``files``: every file under ``folder`` but ``summary.json`` and hidden
    ones (a write in progress), by its path relative to ``folder`` in sorted order, with its
    size (``bytes``) and, for the names in ``rows``, its data rows (``rows``)."""
    out = {}
    for path in sorted(folder.rglob("*")):
        name = path.relative_to(folder).as_posix()
        if name == SUMMARY_NAME or any(part.startswith(".") for part in name.split("/")) \
                or not path.is_file():
            continue
        out[name] = {"bytes": path.stat().st_size} | (
            {"rows": rows[name]} if name in rows else {})
    return out


def _write_text(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (:func:`_whole`)."""
    with _whole(path) as f:
        f.write(text)


@contextlib.contextmanager
def _whole(path: Path) -> Iterator[TextIO]:
    """A text file written whole or not at all: a temporary file beside it, renamed over it
    when the block ends, removed if it fails (a full disk leaves no truncated file)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("w") as f:
            yield f
        tmp.replace(path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror, str(path)) from None  # (names the file)
        raise


def write_plots(folder: Path, res: ResolvedScenario, flight: Flight) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = flight.states[:, :, :3]
    obstacles = res.scenario.obstacle_array()
    target = res.scenario.mission.target_m
    n = pos.shape[1]
    title = f"{res.scenario.name} ({res.scenario.apf.strategy})"

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], pos[:, i, 2], label=f"Q{i + 1}")
    for x, y, h, r in obstacles:
        a, z = np.meshgrid(np.linspace(0, 2 * math.pi, 40), np.linspace(0, h, 2))
        ax.plot_surface(x + r * np.cos(a), y + r * np.sin(a), z, color="grey", alpha=0.4)
    ax.scatter(*target, color="red", marker="*", s=80)
    ax.set(xlabel="X east [m]", ylabel="Y north [m]", zlabel="Z [m]", title=title)
    ax.legend()
    fig.savefig(folder / "paths_3d.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 7))
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], label=f"Q{i + 1}")
    for (x, y, _, r), rho0 in zip(obstacles, flight.rho0_m, strict=True):
        ax.add_patch(plt.Circle((x, y), r, color="grey", alpha=0.6))
        ax.add_patch(plt.Circle((x, y), r + rho0, fill=False, ls="--", color="grey"))
    ax.plot(*target[:2], "r*", ms=12)
    ax.set(xlabel="X east [m]", ylabel="Y north [m]", title=f"top view - {title}", aspect="equal")
    ax.legend()
    fig.savefig(folder / "top_view.png", dpi=90)
    plt.close(fig)

    t = flight.t_s
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for i in range(1, n):
        axes[0].plot(t, np.linalg.norm(pos[:, 0] - pos[:, i], axis=1), label=f"Q1-Q{i + 1}")
    for i in range(1, n):
        for j in range(i + 1, n):
            axes[1].plot(
                t, np.linalg.norm(pos[:, i] - pos[:, j], axis=1), label=f"Q{i + 1}-Q{j + 1}"
            )
    axes[0].set(ylabel="leader-follower [m]", title=f"distances (Fig. 9-11) - {title}")
    axes[1].set(ylabel="follower-follower [m]", xlabel="t [s]")
    for a in axes:
        a.legend(fontsize=7, ncol=3)
    fig.savefig(folder / "distances.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, formation_index(pos, flight.guidance))
    ax.set(xlabel="t [s]", ylabel="I(t) [m]", title=f"formation index, eq. 33 (Fig. 12) - {title}")
    fig.savefig(folder / "index.png", dpi=90)
    plt.close(fig)

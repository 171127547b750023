"""What a station records of a flight, tick by tick, and the :class:`gcs.sim.engine.Flight`
made of it (whole or, after an interruption, as far as it went).

Per tick: every vehicle's state as the bus gave it (NaN for a lost vehicle from its loss on:
the station no longer knows where it is), the own agents' position references (NaN for the
others), the phases, the leader's course and which formation tree flew (the survivors'
outer loop, :class:`gcs.station.membership.Membership`). The guidance points and the state
rows are derived once, at the end, with the tree of each tick (the same functions on the same
values as per tick).
"""

from __future__ import annotations

import numpy as np

from gcs.guidance.outer_loop import OuterLoop
from gcs.sim.engine import Flight
from gcs.sim.run_folder import TrajectoryFile
from sitl.model.dynamics import STATE_SIZE

#: ticks written to the trajectory file at a time while flying (1 s of sim time at 50 Hz)
CHUNK_TICKS = 50


class Record:
    """The rows of a :class:`gcs.sim.engine.Flight` (module docstring)."""

    def __init__(self, loop: OuterLoop, n: int, sink: TrajectoryFile | None = None) -> None:
        self.n = n
        self.sink = sink  #: where the ticks are written while flying, every CHUNK_TICKS
        self.rho0 = loop.rho0
        self.t: list[float] = []
        self.seen: list[np.ndarray] = []
        self.references: list[np.ndarray] = []
        self.courses: list[float] = []
        self.phases: list[list[int]] = []
        self.trees: list[tuple[OuterLoop, tuple[int, ...]]] = [(loop, tuple(range(n)))]
        self.tree_of: list[int] = []

    def regroup(self, loop: OuterLoop, rows: tuple[int, ...]) -> None:
        """From the next tick on the formation is ``loop`` over original indices ``rows``."""
        self.trees.append((loop, rows))

    def add(self, t_s: float, seen: np.ndarray, references: np.ndarray, course_rad: float,
            phases: list[int]) -> None:
        """One tick: the bus states ``seen`` (N, 7), the references (N, 3; NaN: not own),
        the leader's course as the first own agent saw it and every vehicle's phase."""
        self.t.append(t_s)
        self.seen.append(seen)
        self.references.append(references)
        self.courses.append(course_rad)
        self.phases.append(phases)
        self.tree_of.append(len(self.trees) - 1)
        sink = self.sink
        if sink is not None and len(self.t) - sink.ticks >= CHUNK_TICKS:
            sink.append(self.flight(None, 0.0, start=sink.ticks))

    def flight(self, reached_at: float | None, wall_time_s: float, start: int = 0) -> Flight:
        """The flight so far from tick ``start`` on (a flight interrupted before its first
        tick has no rows)."""
        n, ticks = self.n, len(self.t) - start
        seen = np.array(self.seen[start:]).reshape(ticks, n, 7)
        guidance = np.full((ticks, n, 3), np.nan)
        for k, (row, course, tree) in enumerate(zip(seen, self.courses[start:],
                                                    self.tree_of[start:], strict=True)):
            loop, rows = self.trees[tree]
            if len(rows) == n:
                guidance[k] = loop.guidance(np.ascontiguousarray(row[:, :3]), course)
            else:
                picked = np.ascontiguousarray(row[list(rows), :3])
                guidance[k, list(rows)] = loop.guidance(picked, course)
        return Flight(
            t_s=np.array(self.t[start:]),
            states=state_rows(seen),
            references=np.array(self.references[start:]).reshape(ticks, n, 3),
            guidance=guidance,
            phases=np.array(self.phases[start:], dtype=np.int64).reshape(ticks, n),
            rho0_m=self.rho0,
            reached_target=reached_at is not None,
            time_to_target_s=reached_at,
            wall_time_s=wall_time_s,
        )


def state_rows(seen: np.ndarray) -> np.ndarray:
    """State rows (layout of sitl.model.dynamics) from what the station sees, (..., 7) -> (...,
    STATE_SIZE): position, velocity and the heading (a yaw-only attitude quaternion); body
    rates unknown (0)."""
    out = np.zeros((*seen.shape[:-1], STATE_SIZE))
    out[..., :6] = seen[..., :6]
    out[..., 6] = np.cos(0.5 * seen[..., 6])
    out[..., 9] = np.sin(0.5 * seen[..., 6])
    return out

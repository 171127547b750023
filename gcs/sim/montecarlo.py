"""Monte-Carlo variants of a scenario (``qswarm study``): obstacles moved and resized and the
start points jittered at random, within :class:`Ranges`, reproducibly from a seed.

Sample ``i`` of a study with seed ``S`` is drawn by ``numpy.random.default_rng(seed_i)``,
``seed_i`` = :func:`sample_seed` ``(S, i)`` (a :class:`numpy.random.SeedSequence` of
``[S, i]``): the same study seed gives the same samples on any machine, in any order, and
sample ``i`` does not depend on how many samples the study has. Per sample, in this order:

* every obstacle of the scenario: its centre moved by ``(dx, dy)``, each uniform in
  ``[-obstacle_shift_m, +obstacle_shift_m]``; its radius uniform in ``radius_m``; its height
  kept;
* every start point: moved by ``(dx, dy)``, each uniform in ``[-start_jitter_m,
  +start_jitter_m]`` (still on the ground).

A sample is valid when no obstacle comes within ``clearance_m`` of a start point or of the
target (horizontally: nothing starts inside or under an obstacle, and the target is never
inside one) and no two start points are closer than ``min_start_separation_m``. An invalid
sample is drawn again from the same generator (at most :data:`MAX_DRAWS` times), so the
result is still a function of ``(S, i)`` alone.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from gcs.sim.scenario import ResolvedScenario

MAX_DRAWS = 1000  #: draws per sample before giving up on the ranges


@dataclass(frozen=True)
class Ranges:
    """What a Monte-Carlo study varies, and how far."""

    obstacle_shift_m: float = 60.0  #: each obstacle centre moves up to this in x and in y [m]
    radius_m: tuple[float, float] = (1.5, 25.0)  #: obstacle radius, uniform in [lo, hi] [m]
    start_jitter_m: float = 3.0  #: each start point moves up to this in x and in y [m]
    clearance_m: float = 5.0  #: no obstacle edge this close to a start or to the target [m]
    min_start_separation_m: float = 2.0  #: start points at least this far apart [m]

    def __post_init__(self) -> None:
        lo, hi = self.radius_m
        if not (0.0 < lo <= hi):
            raise ValueError(f"radius_m: need 0 < lo <= hi, got {self.radius_m}")
        for name in ("obstacle_shift_m", "start_jitter_m", "clearance_m",
                     "min_start_separation_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


def sample_seed(study_seed: int, index: int) -> int:
    """The seed of sample ``index`` of a study seeded ``study_seed`` (a 63-bit integer)."""
    state = np.random.SeedSequence([study_seed, index]).generate_state(2, np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


def draw(res: ResolvedScenario, seed: int, ranges: Ranges = Ranges()) -> dict:
    """One valid sample of ``res`` from ``seed``: ``{"obstacles": [[x, y, height, radius],
    ...], "starts_m": [[x, y, z], ...]}``; ValueError if :data:`MAX_DRAWS` draws all fail."""
    rng = np.random.default_rng(seed)
    sc = res.scenario
    for _ in range(MAX_DRAWS):
        obstacles = [
            [o.x_m + rng.uniform(-ranges.obstacle_shift_m, ranges.obstacle_shift_m),
             o.y_m + rng.uniform(-ranges.obstacle_shift_m, ranges.obstacle_shift_m),
             o.height_m, rng.uniform(*ranges.radius_m)]
            for o in sc.obstacles
        ]
        starts = [
            [x + rng.uniform(-ranges.start_jitter_m, ranges.start_jitter_m),
             y + rng.uniform(-ranges.start_jitter_m, ranges.start_jitter_m), z]
            for x, y, z in sc.starts_m
        ]
        sample = {"obstacles": obstacles, "starts_m": starts}
        if problem(sample, sc.mission.target_m, ranges) is None:
            return sample
    raise ValueError(f"no valid sample in {MAX_DRAWS} draws: the ranges leave no room")


def problem(sample: dict, target_m, ranges: Ranges) -> str | None:
    """Why ``sample`` is not valid (module docstring), or None."""
    starts = sample["starts_m"]
    for k, (x, y, _height, radius) in enumerate(sample["obstacles"]):
        reach = radius + ranges.clearance_m
        for i, (sx, sy, _) in enumerate(starts):
            if math.hypot(sx - x, sy - y) < reach:
                return f"obstacle {k} within {ranges.clearance_m} m of start {i + 1}"
        if math.hypot(target_m[0] - x, target_m[1] - y) < reach:
            return f"obstacle {k} within {ranges.clearance_m} m of the target"
    for i, (ax, ay, _) in enumerate(starts):
        for j in range(i):
            bx, by, _ = starts[j]
            if math.hypot(ax - bx, ay - by) < ranges.min_start_separation_m:
                return f"starts {j + 1} and {i + 1} closer than {ranges.min_start_separation_m} m"
    return None


def overrides(sample: dict) -> list[str]:
    """The ``--set`` overrides that fly ``sample`` (JSON is YAML; floats round-trip)."""
    obstacles = [{"x_m": x, "y_m": y, "height_m": h, "radius_m": r}
                 for x, y, h, r in sample["obstacles"]]
    return [f"obstacles={json.dumps(obstacles)}", f"starts_m={json.dumps(sample['starts_m'])}"]

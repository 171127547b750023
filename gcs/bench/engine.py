"""``qswarm bench engine``: real-time factor of the in-process engine.

Case I (5 vehicles, to the target) and grid formations of 100 and 1000 vehicles flying 20 s
of sim time toward a far target with no obstacles (the inter-vehicle repulsion is the part
that must scale like N, not N^2): the families ``case1`` and ``grid``. Each case is flown once
to compile, then timed.
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np

from gcs.bench.suites import FAMILIES
from gcs.guidance.formation import grid, ideal_positions
from gcs.sim.engine import fly
from gcs.sim.scenario import Mission, ResolvedScenario, Scenario, load_scenario
from sitl.model.params import load_vehicle


def grid_scenario(n: int, seconds: float, spacing_m: float = 8.0) -> ResolvedScenario:
    """``n`` vehicles already at their grid places on the ground, flying north-east."""
    formation = grid(n, spacing_m)
    starts = ideal_positions(formation) + np.array([0.0, 0.0, 0.0])
    scenario = Scenario(
        name=f"grid{n}",
        starts_m=tuple(tuple(float(c) for c in row) for row in starts),
        mission=Mission(target_m=(5000.0, 5000.0, 30.0), max_time_s=seconds),
    )
    return ResolvedScenario(scenario, load_vehicle(scenario.vehicle), formation, "bench")


def bench_engine(families: Collection[str] = tuple(FAMILIES["engine"])) -> list[dict]:
    cases = []
    if "case1" in families:
        cases.append(("case1 (to target)", load_scenario("case1_big_obstacle")))
    if "grid" in families:
        cases += [("grid 100, 20 s", grid_scenario(100, 20.0)),
                  ("grid 1000, 20 s", grid_scenario(1000, 20.0))]
    rows = []
    for name, res in cases:
        fly(res)  # compile (or load the cache) outside the timing
        flight = fly(res)
        sim = float(flight.t_s[-1])
        rows.append(
            {
                "name": f"engine/{name}",
                "n_vehicles": res.n_vehicles,
                "sim_time_s": sim,
                "wall_time_s": flight.wall_time_s,
                "real_time_factor": sim / flight.wall_time_s,
                "vehicle_seconds_per_s": res.n_vehicles * sim / flight.wall_time_s,
            }
        )
    return rows

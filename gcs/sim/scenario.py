"""Scenarios (``configs/scenarios/*.yaml``): vehicles, formation, obstacles, mission, rates.

One frozen dataclass tree mirrors the YAML key for key and is validated on load
(:mod:`sitl.config`): a wrong key or type names the file and the key, and the command line
exits with code 2. ``--set key.path=value`` overrides are applied to the raw YAML before
validation, so they are checked the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.guidance.apf import ApfConfig
from gcs.guidance.formation import FormationConfig, load_formation
from sitl import config
from sitl.errors import ConfigError
from sitl.model.params import VehicleConfig, load_vehicle

#: The paper's runs (scenario, strategy): cases I-III with total and minimal, IV combined.
PAPER_RUNS = (
    ("case1_big_obstacle", "total"),
    ("case1_big_obstacle", "minimal"),
    ("case2_small_obstacle", "total"),
    ("case2_small_obstacle", "minimal"),
    ("case3_various_obstacles", "total"),
    ("case3_various_obstacles", "minimal"),
    ("case4_combined", "combined"),
)


@dataclass(frozen=True)
class Obstacle:
    """A vertical cylinder standing on the ground (the paper's "tubular" obstacle)."""

    x_m: float  #: centre east [m; ENU]
    y_m: float  #: centre north [m; ENU]
    height_m: float  #: top above the ground [m]
    radius_m: float  #: [m]

    def __post_init__(self) -> None:
        if not (self.height_m > 0 and self.radius_m > 0):
            raise ValueError("height_m and radius_m must be > 0")


@dataclass(frozen=True)
class Mission:
    """What the ground station asks of the swarm (paper-notes 8)."""

    target_m: tuple[float, float, float] = (500.0, 500.0, 30.0)  #: the leader's goal [m; ENU]
    arrive_radius_m: float = 2.0  #: arrived when the leader is this close to the target [m]
    takeoff_alt_m: float = 2.0  #: vertical climb before the outer loop starts [m]
    takeoff_tolerance_m: float = 0.3  #: every vehicle this close to its takeoff point [m]
    max_time_s: float = 900.0  #: give up after this much sim time [s]
    #: a neighbour's state older than this is stale; a follower with a stale guide holds [s]
    stale_after_s: float = 0.5


@dataclass(frozen=True)
class Scenario:
    """One experiment: the paper's cases are ``case1_big_obstacle`` .. ``case4_combined``."""

    name: str
    starts_m: tuple[tuple[float, float, float], ...]  #: Table V, one row per vehicle [m; ENU]
    description: str = ""
    vehicle: str = "qdrone"  #: configs/vehicle/NAME.yaml
    formation: str = "v5"  #: configs/formations/NAME.yaml
    obstacles: tuple[Obstacle, ...] = ()
    apf: ApfConfig = field(default_factory=ApfConfig)
    mission: Mission = field(default_factory=Mission)
    outer_hz: float = 50.0  #: outer-loop (guidance route + APF) rate [Hz]
    #: ``qswarm gcs``: pymavlink connection string per vehicle, in order (empty: PX4's SITL
    #: convention, ``udpin:0.0.0.0:14540+I`` for vehicle I = 0..N-1)
    connections: tuple[str, ...] = ()

    def obstacle_array(self) -> np.ndarray:
        """``(M, 4)`` rows ``(x, y, height, radius)``, the APF kernels' layout."""
        rows = [(o.x_m, o.y_m, o.height_m, o.radius_m) for o in self.obstacles]
        return np.array(rows, dtype=np.float64).reshape(-1, 4)


@dataclass(frozen=True)
class ResolvedScenario:
    """A scenario with its vehicle and formation configs loaded and cross-checked."""

    scenario: Scenario
    vehicle: VehicleConfig
    formation: FormationConfig
    source: str
    raw: dict  #: the validated YAML (with overrides), written to the run folder

    @property
    def n_vehicles(self) -> int:
        return len(self.scenario.starts_m)

    @property
    def control_ticks_per_outer(self) -> int:
        return round(self.vehicle.rates.control_hz / self.scenario.outer_hz)


def load_scenario(name: str | Path, overrides: list[str] | None = None) -> ResolvedScenario:
    """Load ``configs/scenarios/NAME.yaml`` (or a path), apply ``key.path=value`` overrides."""
    path = config.resolve_config_path(name, "scenarios")
    source = str(path)
    raw = config.with_overrides(config.read_yaml(path), overrides or [], source)
    scenario = config.build(Scenario, raw, source)
    vehicle = load_vehicle(scenario.vehicle)
    formation = load_formation(scenario.formation)
    if formation.size != len(scenario.starts_m):
        raise ConfigError(
            source,
            "starts_m",
            f"{len(scenario.starts_m)} vehicles but formation "
            f"{scenario.formation!r} has {formation.size}",
        )
    ratio = vehicle.rates.control_hz / scenario.outer_hz
    if not (scenario.outer_hz > 0 and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
        raise ConfigError(
            source,
            "outer_hz",
            f"must divide the vehicle's control_hz ({vehicle.rates.control_hz} Hz)",
        )
    return ResolvedScenario(scenario, vehicle, formation, source, raw)

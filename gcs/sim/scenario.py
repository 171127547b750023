"""Scenarios (``configs/scenarios/*.yaml``): vehicles, formation, obstacles, mission, rates.

One frozen dataclass tree mirrors the YAML key for key and is validated on load
(:mod:`common.config`): a wrong key or type names the file and the key, and the command line
exits with code 2. ``--set key.path=value`` overrides are applied to the raw YAML before
validation, so they are checked the same way. A ``profile`` (``configs/profiles/NAME.yaml``,
e.g. ``paper``: the paper's literal method) fills in every key the scenario and the
overrides leave unset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common import config
from common.errors import ConfigError
from gcs.guidance.apf import ApfConfig
from gcs.guidance.envelope import EnvelopeConfig
from gcs.guidance.formation import FormationConfig, load_formation
from gcs.guidance.keeping import KeepingConfig
from sitl.model.params import VehicleConfig, load_vehicle

#: The geodetic origin of a scenario's ENU frame when it names none: latitude, longitude [deg],
#: altitude above mean sea level [m] (PX4's SITL home, which ``qswarm sitl`` also defaults to).
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)

#: Bounds that keep a run's memory bounded whatever the scenario says: vehicles, obstacles
#: (each costs every vehicle's APF term every tick), and vehicles x outer ticks recorded (about
#: 200 bytes each in memory)
MAX_VEHICLES, MAX_OBSTACLES, MAX_VEHICLE_TICKS = 1000, 1000, 10_000_000
#: the farthest any start, the target or an obstacle may be from the frame's origin, on each
#: axis [m]: x and y within +-EXTENT_M, altitudes (z, an obstacle's height) 0..EXTENT_M. The
#: frame is a flat tangent plane (:mod:`common.frames`) and MAVLink carries local positions
#: as 32-bit floats, whose step grows with the distance (docs/configuration.md)
EXTENT_M = 1e5
#: vehicles flown over MAVLink: system ids 1..MAVLINK_VEHICLES (245 is the station's)
MAVLINK_VEHICLES = 244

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
    """What the ground station asks of the swarm: take off, form up, fly, arrive."""

    target_m: tuple[float, float, float] = (500.0, 500.0, 30.0)  #: the leader's goal [m; ENU]
    arrive_radius_m: float = 2.0  #: arrived when the leader is this close to the target [m]
    takeoff_alt_m: float = 2.0  #: vertical climb before the outer loop starts [m]
    takeoff_tolerance_m: float = 0.3  #: every vehicle this close to its takeoff point [m]
    max_time_s: float = 900.0  #: give up after this much sim time [s]
    #: a neighbour's state older than this is stale; a follower with a stale guide holds [s]
    stale_after_s: float = 0.5
    #: a vehicle held by an operator is an obstacle for the others: a cylinder of this
    #: radius around it [m] (the 0.4 m airframe, its hover wander and the others' tracking
    #: error; below a quarter of the V's 8.9 m leader-follower spacing, so ``combined``
    #: avoids it vehicle by vehicle)
    held_radius_m: float = 2.0
    #: ... standing on the ground up to this far above the held vehicle [m]
    held_height_margin_m: float = 2.0
    #: the obstacle is moved once the held vehicle is this far from where it was put [m]
    held_moved_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("arrive_radius_m", "takeoff_alt_m", "takeoff_tolerance_m", "max_time_s",
                     "stale_after_s", "held_radius_m", "held_height_margin_m",
                     "held_moved_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class IndexWindows:
    """Scenario key ``index``: the windows over which summary.json averages eq. 33 and the
    thresholds that define them (:func:`gcs.sim.windows.index_windows`)."""

    #: formed up: every vehicle past take-off and every follower this close to its
    #: guidance point [m]; the ``after_form_up`` window starts there
    formed_within_m: float = 0.3
    #: the ``fixed`` window: the first this many seconds of the run (the paper averages over
    #: a fixed number of iterations; its time base is not given); none: no such window
    duration_s: float | None = None
    settle_s: float = 20.0  #: time allowed to re-form after an obstacle [s]
    recovered_m: float = 0.5  #: re-formed: |I(t)| within this [m]
    approach_m: float = 20.0  #: cruise ends when the leader is this close to the target [m]

    def __post_init__(self) -> None:
        for name in ("formed_within_m", "settle_s", "recovered_m", "approach_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.duration_s is not None and not self.duration_s > 0.0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")


@dataclass(frozen=True)
class LinkConfig:
    """Scenario key ``link``: the rates the station uses on every vehicle's MAVLink link and
    the traffic it may plan each way (:mod:`gcs.mavlink.budget`; docs/ground-station.md).
    None: the outer-loop rate (``outer_hz``), no budget: loopback's plan."""

    #: bytes per second the station may plan per vehicle, each way; over it the station says
    #: so in one line at start-up (none: unlimited)
    budget_bytes_s: float | None = None
    #: LOCAL_POSITION_NED and ATTITUDE are requested at this rate [Hz] (none: ``outer_hz``)
    telemetry_hz: float | None = None
    #: setpoints go out at this rate, every ``outer_hz / setpoint_hz``-th outer tick; it must
    #: divide ``outer_hz`` [Hz] (none: ``outer_hz``, every tick)
    setpoint_hz: float | None = None

    def __post_init__(self) -> None:
        for name in ("budget_bytes_s", "telemetry_hz", "setpoint_hz"):
            value = getattr(self, name)
            if value is not None and not value > 0.0:
                raise ValueError(f"{name} must be > 0 (or none), got {value}")

    def rate_of(self, name: str, outer_hz: float) -> float:
        """``telemetry_hz`` or ``setpoint_hz``, ``outer_hz`` where it is none."""
        value = getattr(self, name)
        return outer_hz if value is None else value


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
    keeping: KeepingConfig = field(default_factory=KeepingConfig)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    index: IndexWindows = field(default_factory=IndexWindows)
    #: configs/profiles/NAME.yaml fills in the keys left unset ("": none; ``paper``: the
    #: paper's literal method)
    profile: str = ""
    mission: Mission = field(default_factory=Mission)
    outer_hz: float = 50.0  #: outer-loop (guidance route + APF) rate [Hz]
    #: the geodetic point of the ENU frame's origin: latitude, longitude [deg], altitude
    #: AMSL [m]; every vehicle's telemetry is mapped into this frame from its own origin
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    #: a vehicle on the ground within this of its start (``starts_m``) is at its start;
    #: one farther away is armed only with ``--rearm`` and flies from where it stands [m]
    start_tolerance_m: float = 3.0
    #: ``qswarm gcs``: pymavlink connection string per vehicle, in order (empty: PX4's SITL
    #: convention, ``udpin:0.0.0.0:14540+I`` for vehicle I = 0..N-1)
    connections: tuple[str, ...] = ()
    link: LinkConfig = field(default_factory=LinkConfig)

    def __post_init__(self) -> None:
        lat, lon, alt = self.origin
        if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and -1000.0 < alt < 1e5):
            raise ValueError(f"origin must be [latitude, longitude, altitude AMSL] in degrees "
                             f"and metres, got {list(self.origin)}")
        if not self.start_tolerance_m > 0.0:
            raise ValueError(f"start_tolerance_m must be > 0, got {self.start_tolerance_m}")
        if not 1 <= len(self.starts_m) <= MAX_VEHICLES:
            raise ValueError(f"starts_m: 1 to {MAX_VEHICLES} vehicles, got "
                             f"{len(self.starts_m)}")
        if len(self.obstacles) > MAX_OBSTACLES:
            raise ValueError(f"obstacles: at most {MAX_OBSTACLES}, got {len(self.obstacles)}")
        ticks = len(self.starts_m) * self.mission.max_time_s * self.outer_hz
        if ticks > MAX_VEHICLE_TICKS:
            raise ValueError(f"mission.max_time_s: {len(self.starts_m)} vehicles for "
                             f"{self.mission.max_time_s:g} s at {self.outer_hz:g} Hz would "
                             f"record {ticks:.3g} vehicle-ticks, more than a run keeps "
                             f"({MAX_VEHICLE_TICKS:.0e}, about 2 GB)")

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

    @property
    def n_vehicles(self) -> int:
        return len(self.scenario.starts_m)

    @property
    def control_ticks_per_outer(self) -> int:
        return round(self.vehicle.rates.control_hz / self.scenario.outer_hz)

    @property
    def outer_ticks_per_setpoint(self) -> int:
        """A setpoint goes out every this many outer ticks (``link.setpoint_hz``)."""
        sc = self.scenario
        return round(sc.outer_hz / sc.link.rate_of("setpoint_hz", sc.outer_hz))


def load_scenario(name: str | Path, overrides: list[str] | None = None) -> ResolvedScenario:
    """Load ``configs/scenarios/NAME.yaml`` (or a path), apply ``key.path=value`` overrides,
    then the profile (:func:`with_profile`). A run folder's ``config.yaml`` (or the folder)
    is a resolved record (:func:`resolved_record`): its scenario, vehicle and formation are
    taken as written, so the run repeats exactly whatever the defaults are today."""
    path = Path(name)
    try:
        if path.is_dir() and (path / RECORD_NAME).is_file():
            path = path / RECORD_NAME
    except OSError:  # a name too long for a path: resolve_config_path says so
        pass
    path = config.resolve_config_path(path, "scenarios")
    source = str(path)
    raw = config.read_yaml(path)
    record = set(raw) == set(_RECORD_KEYS)
    if record:
        raw, vehicle_raw, formation_raw = (raw[key] for key in _RECORD_KEYS)
    for section in _SECTIONS:  # every section's keys can be overridden
        raw.setdefault(section, {})
    raw = with_profile(config.with_overrides(raw, overrides or [], source), source)
    scenario = config.build(Scenario, raw, source)
    if record:
        vehicle = config.build(VehicleConfig, vehicle_raw, source, "vehicle")
        formation = config.build(FormationConfig, formation_raw, source, "formation")
    else:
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
    every = scenario.outer_hz / scenario.link.rate_of("setpoint_hz", scenario.outer_hz)
    if not (every >= 1 and abs(every - round(every)) < 1e-9):
        raise ConfigError(source, "link.setpoint_hz",
                          f"must divide outer_hz ({scenario.outer_hz:g} Hz)")
    check_extent(scenario, source)
    check_obstacles(scenario, source)
    return ResolvedScenario(scenario, vehicle, formation, source)


#: a run folder's record of what it flew, and its sections
RECORD_NAME = "config.yaml"
_RECORD_KEYS = ("scenario", "vehicle", "formation")


def resolved_record(res: ResolvedScenario) -> dict[str, Any]:
    """Every resolved value of ``res`` (defaults, the profile and overrides included) as plain
    data: a run folder's ``config.yaml``, which :func:`load_scenario` reads back."""
    return {"scenario": config.to_dict(res.scenario), "vehicle": config.to_dict(res.vehicle),
            "formation": config.to_dict(res.formation)}


def check_mavlink_fleet(res: ResolvedScenario) -> None:
    """A scenario flown over MAVLink has at most :data:`MAVLINK_VEHICLES` vehicles (their
    system ids); else a :class:`ConfigError` naming ``starts_m``."""
    if res.n_vehicles > MAVLINK_VEHICLES:
        raise ConfigError(res.source, "starts_m", f"{res.n_vehicles} vehicles, but MAVLink "
                          f"system ids give at most {MAVLINK_VEHICLES} (245 is the station's)")


def check_extent(scenario: Scenario, source: str) -> None:
    """Every start, the target and every obstacle within :data:`EXTENT_M` of the origin (x, y
    within +-EXTENT_M, altitudes 0..EXTENT_M), else a :class:`ConfigError` naming the key."""
    points = [(f"starts_m[{i}]", start) for i, start in enumerate(scenario.starts_m)]
    points.append(("mission.target_m", scenario.mission.target_m))
    points += [(f"obstacles[{k}]", (ob.x_m, ob.y_m, ob.height_m))
               for k, ob in enumerate(scenario.obstacles)]
    for key, (x, y, z) in points:
        if not (abs(x) <= EXTENT_M and abs(y) <= EXTENT_M and 0.0 <= z <= EXTENT_M):
            raise ConfigError(source, key, f"({x:g}, {y:g}, {z:g}) is outside the "
                              f"{EXTENT_M:g} m a scenario may span (x, y within +-{EXTENT_M:g}, "
                              f"altitude 0 to {EXTENT_M:g})")
    for k, ob in enumerate(scenario.obstacles):
        if ob.radius_m > EXTENT_M:
            raise ConfigError(source, f"obstacles[{k}].radius_m", f"{ob.radius_m:g} is more "
                              f"than the {EXTENT_M:g} m a scenario may span")


def check_obstacles(scenario: Scenario, source: str) -> None:
    """A start point or the mission target inside an obstacle (within its radius, below its
    top) is a :class:`ConfigError` naming the key."""
    points = [(f"starts_m[{i}]", start) for i, start in enumerate(scenario.starts_m)]
    points.append(("mission.target_m", scenario.mission.target_m))
    for key, (x, y, z) in points:
        for k, ob in enumerate(scenario.obstacles):
            if (x - ob.x_m) ** 2 + (y - ob.y_m) ** 2 <= ob.radius_m**2 and z <= ob.height_m:
                raise ConfigError(source, key, f"({x:g}, {y:g}, {z:g}) is inside obstacles[{k}] "
                                  f"(centre {ob.x_m:g}, {ob.y_m:g}, radius {ob.radius_m:g} m, "
                                  f"height {ob.height_m:g} m)")


#: the scenario's sections (mappings): present in the raw YAML, so overrides can name their keys
_SECTIONS = ("apf", "keeping", "envelope", "index", "mission", "link")


def _under(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top`` with every key it lacks taken from ``base`` (mappings merged key by key)."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = _under(base[key], value)
        else:
            out[key] = value
    return out


def with_profile(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """``raw`` with its ``profile`` (``configs/profiles/NAME.yaml``) filled in under it: the
    scenario's and the overrides' keys win."""
    name = raw.get("profile") or ""
    if not name:
        return raw
    if not isinstance(name, str):
        raise ConfigError(source, "profile", f"expected a profile name, got {name!r}")
    profile = config.read_yaml(config.resolve_config_path(name, "profiles"))
    if "profile" in profile:
        raise ConfigError(name, "profile", "a profile cannot name another profile")
    return _under(profile, raw)

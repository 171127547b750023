"""A realtime run stays on the lockstep path: case I through five ``qswarm sitl`` processes at
``--clock realtime --speed 4``, where late ticks are the rule on a loaded machine. The safety
envelope bounds every setpoint (step, lead, speed, altitude, fence) and the field is smooth
enough that a late tick cannot kick a vehicle: 0 collisions, no vehicle above the cruise
altitude + 5 m, every vehicle within a few metres of the in-process engine's path."""

from __future__ import annotations

import numpy as np
import pytest

from common.launch import free_udp_port
from gcs.sim.engine import fly
from gcs.sim.run_folder import flight_metrics
from gcs.sim.scenario import load_scenario
from gcs.station.launcher import fly_sitl
from gcs.station.options import Options

pytestmark = [pytest.mark.integration, pytest.mark.e2e, pytest.mark.timeout(600)]

OFF_PATH_M = 5.0  #: at most this far from the lockstep path, every vehicle, every second [m]
ABOVE_CRUISE_M = 5.0  #: at most this far above the cruise altitude [m]


def _distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """For each of ``points`` (K, 3) the distance to the nearest sample of ``path`` (P, 3)."""
    return np.array([np.sqrt(((path - p) ** 2).sum(axis=1).min()) for p in points])


def test_realtime_case1_at_speed_4_stays_near_the_lockstep_path(tmp_path):
    res = load_scenario("case1_big_obstacle")
    engine = fly(res)
    options = Options(clock="realtime", speed=4.0, gcs_port=free_udp_port(),
                      swarm="envelope-rt", log_dir=tmp_path)
    flight, report = fly_sitl(res, options)
    metrics = flight_metrics(res, flight)
    cruise = res.scenario.mission.target_m[2]
    positions = flight.states[:, :, :3]
    every_second = positions[:: round(res.scenario.outer_hz)]
    off = [_distance_to_path(every_second[:, i], engine.observed[:, i, :3]).max()
           for i in range(res.n_vehicles)]
    print(f"realtime x4 case I: {report.deadline_misses} late ticks of {report.ticks} (at most "
          f"{report.max_lateness_s * 1e3:.1f} ms), arrival {flight.time_to_target_s} s against "
          f"{engine.time_to_target_s} s, off the lockstep path at most "
          f"{[round(float(d), 2) for d in off]} m, top {positions[:, :, 2].max():.2f} m, "
          f"separation {metrics.min_separation_m:.2f} m, clamps {flight.clamps.sum(axis=0)}")
    assert flight.reached_target
    assert metrics.collisions == 0
    assert positions[:, :, 2].max() < cruise + ABOVE_CRUISE_M
    assert max(off) < OFF_PATH_M

"""The in-process engine: every vehicle and its outer loop in one process (issue 3).

It is the reference a lockstep multi-process run must match and the tool for fast sweeps. Per
outer-loop tick (``scenario.outer_hz``), top to bottom:

1. read every vehicle's state;
2. guidance points of the followers (eq. 21-24) and the formation-keeping scales;
3. position references ``X_ref = X + F_total`` (eq. 25-32), one APF implementation for all;
4. step all vehicles ``control_hz / outer_hz`` inner-loop ticks with the one stepping kernel.

The mission, from the ground: take off vertically to ``mission.takeoff_alt_m``, then the
outer loop forms up, flies and avoids until the leader is within ``arrive_radius_m`` of the
target; optionally land. Deterministic: no clocks, no randomness, fixed summation orders.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gcs import apf
from gcs.formation import (
    formation_extent,
    formation_rotation_rad,
    guidance_points,
    leader_course_rad,
    leader_to_first_follower_distance,
)
from gcs.scenario import ResolvedScenario
from sitl.control import SETPOINT_SIZE, SP_VX, SP_Z
from sitl.dynamics import STATE_SIZE, hover_state
from sitl.simulate import advance, advance_parallel

#: from this many vehicles on, the kernel's threaded variant is used (same results)
PARALLEL_FROM = 64

TAKEOFF, FORMATION, LANDING = "takeoff", "formation", "landing"


@dataclass
class Flight:
    """What one run recorded, one row per outer-loop tick (tick 0 = the start)."""

    t_s: np.ndarray  #: (T,) sim time [s]
    states: np.ndarray  #: (T, N, 13) vehicle states (layout of sitl.dynamics)
    references: np.ndarray  #: (T, N, 3) position references sent [m; ENU]
    guidance: np.ndarray  #: (T, N, 3) guidance points (leader: its own position) [m; ENU]
    phases: list[str]  #: (T,) mission phase at each tick
    rho0_m: np.ndarray  #: (M,) influence distance per obstacle of the chosen strategy
    reached_target: bool
    time_to_target_s: float | None
    wall_time_s: float


@dataclass(frozen=True)
class Avoidance:
    """The strategy's obstacle geometry (paper-notes 7): followers see ``obstacles`` with
    ``rho0``; the leader sees the totally avoided ones inflated by the formation's extent."""

    obstacles: np.ndarray  #: (M, 4)
    rho0: np.ndarray  #: (M,) [m]
    leader_obstacles: np.ndarray  #: (M, 4)
    leader_rho0: np.ndarray  #: (M,) [m]


def avoidance(res: ResolvedScenario) -> Avoidance:
    sc = res.scenario
    obstacles = sc.obstacle_array()
    extent = formation_extent(res.formation)
    lf2 = leader_to_first_follower_distance(res.formation)
    total = apf.uses_total(sc.apf.strategy, obstacles[:, 3], lf2, sc.apf)
    rho0 = apf.rho0_for_obstacles(sc.apf.strategy, obstacles[:, 3], extent, lf2, sc.apf)
    return Avoidance(obstacles, rho0, *apf.leader_obstacles(obstacles, rho0, total, extent))


def fly(res: ResolvedScenario, progress: Callable[[float, float], None] | None = None) -> Flight:
    """Fly the scenario; ``progress(sim_time_s, leader_distance_m)`` is called now and then."""
    sc, veh, form = res.scenario, res.vehicle, res.formation
    n = res.n_vehicles
    air, gains = veh.airframe.as_array(), veh.inner_loop.as_array()
    params = sc.apf.as_array(veh.airframe.half_height_m)
    avoid = avoidance(res)
    guides, offsets = form.guides(), form.offsets()
    target = np.array(sc.mission.target_m, dtype=np.float64)
    kernel = advance_parallel if n >= PARALLEL_FROM else advance
    step_args = (
        air,
        gains,
        veh.rates.physics_dt_s,
        veh.rates.physics_per_control,
        res.control_ticks_per_outer,
    )
    dt_outer = 1.0 / sc.outer_hz

    states = np.array([hover_state(*start) for start in sc.starts_m]).reshape(n, STATE_SIZE)
    setpoints = np.zeros((n, SETPOINT_SIZE))
    takeoff = np.array(sc.starts_m, dtype=np.float64).reshape(n, 3)
    takeoff[:, 2] = np.maximum(takeoff[:, 2], sc.mission.takeoff_alt_m)
    course = math.radians(form.reference_course_deg)

    rows_t, rows_s, rows_ref, rows_g, phases = [], [], [], [], []
    phase, tick, reached_at = TAKEOFF, 0, None
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    wall_start = time.perf_counter()
    while tick <= max_ticks:
        positions = states[:, :3]
        course = leader_course_rad(positions[0], target, course, form.course_hold_m)
        guidance = guidance_points(positions, guides, offsets, formation_rotation_rad(form, course))
        if phase == TAKEOFF and np.all(
            np.abs(positions - takeoff) < sc.mission.takeoff_tolerance_m
        ):
            phase = FORMATION
        if phase == FORMATION:
            targets = guidance.copy()
            targets[0] = target
            scales = apf.xy_scales(positions, guidance, params)
            setpoints[:, :3] = apf.position_references(
                positions, targets, avoid.obstacles, avoid.rho0, scales, params
            )
            setpoints[0, :3] = apf.position_reference(
                positions[0],
                target,
                avoid.leader_obstacles,
                avoid.leader_rho0,
                positions[1:],
                params,
                scales[0],
            )
            # Reference velocity: a follower's guidance point moves with its guide.
            setpoints[:, SP_VX : SP_VX + 3] = 0.0
            setpoints[1:, SP_VX : SP_VX + 3] = states[guides[1:], 3:6]
        elif phase == TAKEOFF:
            setpoints[:, :3] = takeoff
        rows_t.append(tick * dt_outer)
        rows_s.append(states.copy())
        rows_ref.append(setpoints[:, :3].copy())
        rows_g.append(guidance)
        phases.append(phase)
        distance = float(np.linalg.norm(positions[0] - target))
        if progress is not None and tick % round(sc.outer_hz) == 0:
            progress(tick * dt_outer, distance)
        if phase == FORMATION and distance <= sc.mission.arrive_radius_m:
            reached_at = tick * dt_outer
            if not sc.mission.land:
                break
            phase = LANDING
            setpoints[:, SP_VX:] = 0.0
            setpoints[:, :2] = positions[:, :2]
            setpoints[:, SP_Z] = 0.0
        if phase == LANDING and np.all(positions[:, 2] <= 1e-6):
            break
        kernel(states, setpoints, *step_args)
        tick += 1
    return Flight(
        t_s=np.array(rows_t),
        states=np.array(rows_s),
        references=np.array(rows_ref),
        guidance=np.array(rows_g),
        phases=phases,
        rho0_m=avoid.rho0,
        reached_target=reached_at is not None,
        time_to_target_s=reached_at,
        wall_time_s=time.perf_counter() - wall_start,
    )

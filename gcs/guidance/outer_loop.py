"""The outer loop of the mission, written once for one vehicle and for all.

Per outer-loop tick each vehicle is in one phase: ``TAKEOFF`` (climb straight up to its
takeoff point, ``mission.takeoff_alt_m`` above its start) until it is within
``takeoff_tolerance_m`` of that point on every axis, then ``FORMATION``: the guidance route
(eq. 21-24) gives followers their guidance points, the optimal APF (eq. 25-32) gives every
vehicle ``X_ref = X + F_total``, and :mod:`gcs.guidance.keeping` turns that into the
position and velocity setpoint (the leader cruises along the field below the followers'
speed limit; a follower's reference velocity is its guide's plus a feed-forward toward its
guidance point).

One kernel computes the setpoints, :func:`tick_setpoints`: the in-process engine calls it
for all vehicles, a ground station for the vehicles it owns (a vehicle's setpoint is the same
bits whichever others are computed with it). A follower whose guide's state is stale holds
(a mask of the call, ``stale``). :class:`OuterLoop` is what the kernels take: one named
tuple of the run's constants, passed as one argument.

Inputs and outputs cross the MAVLink boundary in both the in-process engine and a
multi-process run, so both round them the same way (:func:`wire`): positions, velocities and
setpoints are float32 on the wire (LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol

import numpy as np
from numba import njit

from common.frames import yaw_enu_to_ned, yaw_ned_to_enu
from gcs.guidance import apf, keeping, neighbours, strategies
from gcs.guidance.apf import APF_HALF_HEIGHT, OB_H, OB_R, OB_X, OB_Y
from gcs.guidance.envelope import CLAMP_KINDS, bounded_setpoint, bounded_step, envelope_array
from gcs.guidance.formation import (
    FormationConfig,
    formation_extent,
    guidance_points,
    ideal_positions,
    leader_to_first_follower_distance,
)
from sitl.model.control import SETPOINT_SIZE, SP_VX, SP_YAW
from sitl.model.params import VehicleConfig

TAKEOFF, FORMATION = 0, 1
PHASE_NAMES = ("takeoff", "formation")


def wire(values: np.ndarray | float) -> np.ndarray:
    """Round float64 values through float32, as MAVLink's position/setpoint fields do."""
    return np.asarray(values, dtype=np.float64).astype(np.float32).astype(np.float64)


class Flight(Protocol):
    """What the outer loop reads of a resolved scenario (the engine's and the stations'
    :class:`gcs.sim.scenario.ResolvedScenario` is one): of ``scenario`` its ``apf``,
    ``keeping``, ``envelope``, ``mission``, ``starts_m``, ``outer_hz`` and
    ``obstacle_array()``; the ``formation``; the ``vehicle``'s airframe and inner loop."""

    scenario: Any
    formation: FormationConfig
    vehicle: VehicleConfig


class OuterLoop(NamedTuple):
    """Everything the outer loop needs that does not change during a run, as the kernels
    take it (one argument: a named tuple of arrays and numbers, whose numba type does not
    depend on the number of vehicles or obstacles)."""

    params: np.ndarray  #: APF kernel parameters (ApfConfig.as_array)
    keeping: np.ndarray  #: formation-keeping parameters (KeepingConfig.as_array)
    formation_distances: np.ndarray  #: (N,) leader-vehicle distances of the ideal formation
    obstacles: np.ndarray  #: (M, 4) as the followers see them
    rho0: np.ndarray  #: (M,) influence distances of the strategy [m]
    leader_obstacles: np.ndarray  #: (M, 4) the leader's view (strategies.leader_obstacles)
    leader_rho0: np.ndarray  #: (M,)
    guides: np.ndarray  #: (N,) guide index per vehicle, -1 for the leader
    offsets: np.ndarray  #: (N, 3) offset from the guide [m; ENU]
    target: np.ndarray  #: (3,) the mission target [m; ENU]
    takeoff: np.ndarray  #: (N, 3) takeoff points [m; ENU]
    takeoff_tolerance_m: float
    #: heading setpoint [rad; ENU] as the vehicle decodes it: ENU 0 sent as a float32 NED
    #: heading, turned back into ENU in float64 (not a float32 value itself)
    yaw_ref: float
    rotate_with_course: bool
    reference_course_rad: float
    course_hold_m: float
    arrive_radius_m: float  #: the mission ends when the leader is this close to the target
    #: the safety envelope's bounds (:func:`gcs.guidance.envelope.envelope_array`)
    envelope: np.ndarray
    #: (N, len(CLAMP_KINDS)) clamps counted by the setpoint kernel (updated in place)
    clamps: np.ndarray
    #: (H, 4) cylinders (the obstacle layout) a follower's guidance point is kept out of:
    #: vehicles held by an operator (:mod:`gcs.station.membership`); none from a scenario
    keep_out: np.ndarray

    @classmethod
    def from_scenario(cls, res: Flight) -> OuterLoop:
        sc, form = res.scenario, res.formation
        return cls(
            params=sc.apf.as_array(res.vehicle.airframe.half_height_m),
            keeping=sc.keeping.as_array(res.vehicle.inner_loop.cruise_speed_mps,
                                        1.0 / sc.outer_hz, sc.apf.k_att),
            formation_distances=np.linalg.norm(ideal_positions(form), axis=1),
            guides=form.guides(),
            offsets=form.offsets(),
            target=np.array(sc.mission.target_m, dtype=np.float64),
            takeoff=wire(_takeoff_points(res)),
            takeoff_tolerance_m=float(sc.mission.takeoff_tolerance_m),
            yaw_ref=yaw_ned_to_enu(float(np.float32(yaw_enu_to_ned(0.0)))),
            rotate_with_course=bool(form.rotate_with_course),
            reference_course_rad=math.radians(form.reference_course_deg),
            course_hold_m=float(form.course_hold_m),
            arrive_radius_m=float(sc.mission.arrive_radius_m),
            clamps=np.zeros((len(sc.starts_m), len(CLAMP_KINDS)), np.int64),
            keep_out=np.zeros((0, 4)),
            **obstacle_fields(res, sc.obstacle_array()),
        )

    def rotation(self, course_rad: float) -> float:
        """Rotation of the formation's offsets for the leader's course [rad]."""
        return _rotation(self, course_rad)

    def initial_course(self) -> float:
        return self.reference_course_rad

    def course(self, positions: np.ndarray, previous_rad: float) -> float:
        """The leader's course (held near the target), for ``rotate_with_course``."""
        return _leader_course(positions[0], self.target, previous_rad, self.course_hold_m)

    def guidance(self, positions: np.ndarray, course_rad: float) -> np.ndarray:
        """(N, 3) guidance points, eq. 21-24 (the leader's row is its own position)."""
        return guidance_points(positions, self.guides, self.offsets, self.rotation(course_rad))

    def next_phase(self, row: int, position: tuple, phase: int) -> int:
        """Vehicle ``row``'s phase this tick at ``position``: take-off ends when the vehicle
        is within the tolerance of its takeoff point on every axis (:func:`update_phases`
        for one vehicle)."""
        phases = np.array([phase], np.int64)
        update_phases(self, np.array([row], np.int64), np.array([position]), phases)
        return phases.item(0)

    def arrived(self, phase: int, leader: np.ndarray) -> bool:
        """Whether the mission is over: the leader is past take-off and its ``leader``
        position within ``arrive_radius_m`` of the target by numpy's norm; plain floats
        decide when it is not near the radius."""
        (x, y, z), (tx, ty, tz) = leader.tolist(), self.target.tolist()
        if phase != FORMATION or math.sqrt((x - tx) ** 2 + (y - ty) ** 2 + (z - tz) ** 2) \
                > self.arrive_radius_m * (1.0 + 1e-9):
            return False
        return float(np.linalg.norm(leader - self.target)) <= self.arrive_radius_m


def _takeoff_points(res: Flight) -> np.ndarray:
    """(N, 3) takeoff points: each start raised to ``mission.takeoff_alt_m``."""
    sc = res.scenario
    takeoff = np.array(sc.starts_m, dtype=np.float64).reshape(-1, 3)
    takeoff[:, 2] = np.maximum(takeoff[:, 2], sc.mission.takeoff_alt_m)
    return takeoff


def obstacle_fields(res: Flight, obstacles: np.ndarray) -> dict:
    """The :class:`OuterLoop` fields that depend on the obstacles, for ``obstacles`` (M, 4):
    ``obstacles``, ``rho0`` (the strategy's, :func:`gcs.guidance.strategies.rho0_for_obstacles`),
    the leader's view (:func:`gcs.guidance.strategies.leader_obstacles`) and the
    ``envelope`` (:func:`gcs.guidance.envelope.envelope_array`, whose default geofence
    surrounds the obstacles). :meth:`OuterLoop.from_scenario` takes them for the scenario's
    obstacles; ``loop._replace(**obstacle_fields(res, more))`` is the same loop
    with other obstacles (vehicles held by an operator, :mod:`gcs.station.membership`)."""
    sc, form = res.scenario, res.formation
    obstacles = np.ascontiguousarray(obstacles, dtype=np.float64).reshape(-1, 4)
    rho0 = strategies.rho0_for_obstacles(sc.apf.strategy, obstacles[:, 3],
                                         formation_extent(form),
                                         leader_to_first_follower_distance(form), sc.apf)
    leader_obstacles, leader_rho0 = strategies.leader_obstacles(obstacles, rho0, sc.apf)
    takeoff = _takeoff_points(res)
    target = np.array(sc.mission.target_m, dtype=np.float64)
    points = np.vstack([np.array(sc.starts_m, dtype=np.float64).reshape(-1, 3), takeoff,
                        target[None]])
    top = max(float(takeoff[:, 2].max()), float(target[2]))
    return {"obstacles": obstacles, "rho0": rho0, "leader_obstacles": leader_obstacles,
            "leader_rho0": leader_rho0,
            "envelope": envelope_array(sc.envelope, points, obstacles, top)}


@njit(cache=True, error_model="numpy")
def update_phases(loop, rows, positions, phases) -> None:
    """The phases ``phases[j]`` of vehicles ``rows[j]`` at ``positions[j]``, in place:
    take-off ends within the tolerance of the takeoff point on every axis (never goes
    back)."""
    takeoff, tolerance = loop.takeoff, loop.takeoff_tolerance_m  # (a field read counts a ref)
    for j in range(rows.size):
        i = rows[j]
        near = (
            abs(positions[j, 0] - takeoff[i, 0]) < tolerance
            and abs(positions[j, 1] - takeoff[i, 1]) < tolerance
            and abs(positions[j, 2] - takeoff[i, 2]) < tolerance
        )
        if phases[j] == TAKEOFF and near:
            phases[j] = FORMATION


@njit(cache=True, error_model="numpy", inline="always")
def may_arrive(loop, phase, positions) -> bool:
    """Whether the leader (row 0 of ``positions``) may have arrived (:meth:`OuterLoop.arrived`:
    within a hair of the radius by a plain sum of squares), for a kernel to stop and ask."""
    squared, target = 0.0, loop.target
    for k in range(3):
        squared += (positions[0, k] - target[k]) ** 2
    return phase == FORMATION and math.sqrt(squared) <= loop.arrive_radius_m * (1.0 + 1e-9)


@njit(cache=True, error_model="numpy")
def _leader_course(leader_m, target_m, previous_rad: float, hold_m: float) -> float:
    """:func:`gcs.guidance.formation.leader_course_rad` as a kernel (the agents' and the engine's).

    numba's ``math.hypot`` is libm's, which can differ from CPython's in the last bit; the
    course is held within ``hold_m`` of the target either way.
    """
    dx, dy = target_m[0] - leader_m[0], target_m[1] - leader_m[1]
    if math.hypot(dx, dy) <= hold_m:
        return previous_rad
    return math.atan2(dy, dx)


@njit(cache=True, error_model="numpy")
def _rotation(loop, course_rad: float) -> float:
    """:meth:`OuterLoop.rotation`."""
    return course_rad - loop.reference_course_rad if loop.rotate_with_course else 0.0


@njit(cache=True, error_model="numpy")
def tick_setpoints(loop, rows, positions, velocities, phases, course_rad, stale, held):
    """The outer loop's tick for vehicles ``rows`` (their ``phases``), on every vehicle's
    ``positions``/``velocities`` (N, 3) as observed over the wire -> ``(setpoints, guidance,
    course)``: their setpoints (len(rows), 10), every vehicle's guidance point (N, 3; the
    leader's row is its own position) and the leader's course after ``course_rad`` (with
    ``rotate_with_course``; else ``course_rad``: only a turned formation uses it).

    The leader's course (:meth:`OuterLoop.course`) turns the formation
    (:meth:`OuterLoop.rotation`); the guidance route (eq. 21-24) and the formation-keeping
    scales give the optimal APF's reference (eq. 25-32; the leader's from its look-ahead
    probe), bounded and shaped by :func:`gcs.guidance.keeping.setpoint_of`, bounded again (the
    envelope, :mod:`gcs.guidance.envelope`). In take-off a vehicle climbs to its takeoff
    point. ``stale`` (N,) marks vehicles a follower cannot follow (state stale, or still
    taking off: callers mark both): a follower past take-off with a vehicle so marked up its
    chain of guides (:func:`_blocked`) holds ``held[j]`` (set to its own position when NaN;
    NaN again when it does not hold) at rest, the envelope aside, as :func:`hold_setpoint`.
    A follower's APF target inside a ``keep_out`` cylinder is moved to its edge
    (:func:`_keep_out`)."""
    k = rows.size
    # each array field read once (a field read counts a reference)
    guides, takeoff, kp, envelope, clamps = (loop.guides, loop.takeoff, loop.keeping,
                                              loop.envelope, loop.clamps)
    course = course_rad  # (used only to turn the formation)
    if loop.rotate_with_course:
        course = _leader_course(positions[0], loop.target, course_rad, loop.course_hold_m)
    guidance = guidance_points(positions, guides, loop.offsets, _rotation(loop, course))
    scales = keeping.xy_scales(positions, guidance, loop.formation_distances, kp)
    flying = np.empty(k, np.int64)  # the followers past take-off that do not hold
    count, leader = 0, -1
    blocked = _blocked(guides, stale)
    for j in range(k):
        i = rows[j]
        g = guides[i]
        if phases[j] == FORMATION and blocked[i]:
            if math.isnan(held[j, 0]):
                for c in range(3):
                    held[j, c] = positions[i, c]
            continue
        held[j, 0] = held[j, 1] = held[j, 2] = math.nan
        if phases[j] == FORMATION:
            if g >= 0:
                flying[count] = i
                count += 1
            else:
                leader = j
    targets = guidance.copy()
    targets[0] = loop.target
    if loop.keep_out.shape[0]:
        for j in range(count):
            _keep_out(flying[j], positions, targets, loop.keep_out, loop.params)
    refs = neighbours.position_references(positions, targets, loop.obstacles, loop.rho0,
                                          scales, loop.params, flying[:count])
    probe = keeping.leader_probe(apf.row3(positions, 0), apf.row3(velocities, 0), kp)
    if leader >= 0:
        refs[0] = apf.position_reference(_vector(probe), loop.target, loop.leader_obstacles,
                                         loop.leader_rho0, positions[1:], loop.params, scales[0])
    setpoints = np.zeros((k, SETPOINT_SIZE))
    for j in range(k):
        i = rows[j]
        x = apf.row3(positions, i)
        if not math.isnan(held[j, 0]):
            hold = (np.float64(np.float32(held[j, 0])), np.float64(np.float32(held[j, 1])),
                    np.float64(np.float32(held[j, 2])))
            _put(setpoints, j, hold, (0.0, 0.0, 0.0), loop.yaw_ref)
            continue
        if phases[j] == TAKEOFF:
            pos, vel = apf.row3(takeoff, i), (0.0, 0.0, 0.0)
        else:
            g = max(guides[i], 0)  # (the leader's guide velocity is not used)
            at = probe if i == 0 else x
            ref = bounded_step(i, at, apf.row3(refs, i), envelope, clamps)
            pos, vel = keeping.setpoint_of(i, x, at, ref, apf.row3(velocities, g), kp)
        pos, vel = bounded_setpoint(i, x, pos, vel, envelope, clamps)
        _put(setpoints, j, pos, vel, loop.yaw_ref)
    return setpoints, guidance, course


@njit(cache=True, error_model="numpy")
def _blocked(guides, stale):
    """(N,) whether a vehicle marked ``stale`` is up vehicle i's chain of guides (its guide,
    its guide's guide, ... to the leader): a follower whose guide waits waits too, so that no
    follower forms up beside a guide that will still fly off to its own place."""
    n = guides.size
    out = np.zeros(n, np.bool_)
    for i in range(n):
        g, steps = guides[i], 0
        while g >= 0 and steps < n:
            if stale[g]:
                out[i] = True
                break
            g, steps = guides[g], steps + 1
    return out


@njit(cache=True, error_model="numpy")
def _keep_out(i: int, positions, targets, keep_out, params) -> None:
    """Follower ``i``'s APF target moved out of each ``keep_out`` cylinder it lies in (at its
    height, the height rule of the repulsion): onto the cylinder's edge on the follower's
    side, so that a guidance point passing through a held vehicle is waited for at the edge
    rather than flown into (the APF's attraction would otherwise pull against the
    repulsion)."""
    for m in range(keep_out.shape[0]):
        cx, cy, r = keep_out[m, OB_X], keep_out[m, OB_Y], keep_out[m, OB_R]
        dx, dy = targets[i, 0] - cx, targets[i, 1] - cy
        if (targets[i, 2] - params[APF_HALF_HEIGHT] > keep_out[m, OB_H]
                or dx * dx + dy * dy >= r * r):
            continue
        sx, sy = positions[i, 0] - cx, positions[i, 1] - cy
        d = math.sqrt(sx * sx + sy * sy)
        if d == 0.0:
            sx, sy, d = 1.0, 0.0, 1.0
        targets[i, 0], targets[i, 1] = cx + r * sx / d, cy + r * sy / d


@njit(cache=True, error_model="numpy", inline="always")
def _put(setpoints, i, pos, vel, yaw_ref) -> None:
    """Row ``i`` of ``setpoints``: the position (scenario frame, float64: each link or the
    engine rounds it in the vehicle's own frame, :func:`to_local`), the velocity as float32
    (the wire) and the heading ``yaw_ref`` (already as the vehicle decodes it, see
    :class:`OuterLoop`); element by element (no array views: they cost refcounting)."""
    for k in range(3):
        setpoints[i, k] = pos[k]
        setpoints[i, SP_VX + k] = np.float64(np.float32(vel[k]))
    for k in range(SP_VX + 3, SETPOINT_SIZE):
        setpoints[i, k] = np.float64(np.float32(setpoints[i, k]))
    setpoints[i, SP_YAW] = yaw_ref


@njit(cache=True, error_model="numpy", inline="always")
def _vector(v) -> np.ndarray:
    """A 3-tuple as a (3,) array."""
    out = np.empty(3)
    out[0], out[1], out[2] = v[0], v[1], v[2]
    return out


def hold_setpoint(loop: OuterLoop, position: np.ndarray) -> np.ndarray:
    """Hold ``position`` at rest (10,), as the vehicle decodes it (float32 values, the
    heading ``loop.yaw_ref``)."""
    setpoint = np.zeros(SETPOINT_SIZE)
    setpoint[:3] = wire(position)
    setpoint[SP_YAW] = loop.yaw_ref
    return setpoint

"""The outer loop of the mission, written once for one vehicle and for all.

Per outer-loop tick each vehicle is in one phase: ``TAKEOFF`` (climb straight up to its
takeoff point, ``mission.takeoff_alt_m`` above its start) until it is within
``takeoff_tolerance_m`` of that point on every axis, then ``FORMATION``: the guidance route
(eq. 21-24) gives followers their guidance points, the optimal APF (eq. 25-32) gives every
vehicle ``X_ref = X + F_total``, and :mod:`gcs.guidance.keeping` turns that into the
position and velocity setpoint (the leader cruises along the field below the followers'
speed limit; a follower's reference velocity is its guide's plus a feed-forward toward its
guidance point).

Inputs and outputs cross the MAVLink boundary in both the in-process engine and a
multi-process run, so both round them the same way (:func:`wire`): positions, velocities and
setpoints are float32 on the wire (LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED).
:func:`all_setpoints` (the engine) and :func:`vehicle_setpoint` (one ground-station agent)
return the same bits for the same inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from gcs.guidance import apf, keeping, neighbours, strategies
from gcs.guidance.envelope import CLAMP_KINDS, bounded_setpoint, bounded_step, envelope_array
from gcs.guidance.formation import (
    formation_extent,
    guidance_points,
    ideal_positions,
    leader_to_first_follower_distance,
)
from gcs.sim.scenario import ResolvedScenario
from sitl.model.control import SETPOINT_SIZE, SP_VX, SP_YAW
from sitl.model.frames import yaw_enu_to_ned, yaw_ned_to_enu

TAKEOFF, FORMATION = 0, 1
PHASE_NAMES = ("takeoff", "formation")


def wire(values: np.ndarray | float) -> np.ndarray:
    """Round float64 values through float32, as MAVLink's position/setpoint fields do."""
    return np.asarray(values, dtype=np.float64).astype(np.float32).astype(np.float64)


@dataclass(frozen=True)
class OuterLoop:
    """Everything the outer loop needs that does not change during a run."""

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
    #: the safety envelope's bounds (:func:`gcs.guidance.envelope.envelope_array`)
    envelope: np.ndarray
    #: (N, len(CLAMP_KINDS)) clamps counted by the setpoint kernels (updated in place)
    clamps: np.ndarray

    @classmethod
    def from_scenario(cls, res: ResolvedScenario) -> OuterLoop:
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
            takeoff_tolerance_m=sc.mission.takeoff_tolerance_m,
            yaw_ref=yaw_ned_to_enu(float(np.float32(yaw_enu_to_ned(0.0)))),
            rotate_with_course=form.rotate_with_course,
            reference_course_rad=math.radians(form.reference_course_deg),
            course_hold_m=form.course_hold_m,
            clamps=np.zeros((len(sc.starts_m), len(CLAMP_KINDS)), np.int64),
            **obstacle_fields(res, sc.obstacle_array()),
        )

    def kernel_args(self) -> tuple:
        """The constant arguments of the setpoint kernels, in their order."""
        return (
            self.params,
            self.keeping,
            self.formation_distances,
            self.obstacles,
            self.rho0,
            self.leader_obstacles,
            self.leader_rho0,
            self.guides,
            self.offsets,
            self.target,
            self.takeoff,
            self.yaw_ref,
            self.envelope,
            self.clamps,
        )

    def rotation(self, course_rad: float) -> float:
        """Rotation of the formation's offsets for the leader's course [rad]."""
        return course_rad - self.reference_course_rad if self.rotate_with_course else 0.0

    def initial_course(self) -> float:
        return self.reference_course_rad

    def course(self, positions: np.ndarray, previous_rad: float) -> float:
        """The leader's course (held near the target), for ``rotate_with_course``."""
        return _leader_course(positions[0], self.target, previous_rad, self.course_hold_m)

    def guidance(self, positions: np.ndarray, course_rad: float) -> np.ndarray:
        """(N, 3) guidance points, eq. 21-24 (the leader's row is its own position)."""
        return guidance_points(positions, self.guides, self.offsets, self.rotation(course_rad))

    def next_phases(
        self, positions: np.ndarray, phases: np.ndarray, rows: slice = slice(None)
    ) -> np.ndarray:
        """Phases this tick of the vehicles ``rows`` (all by default; an agent passes its own
        one-row slice): takeoff ends when the vehicle is within the tolerance of its takeoff
        point on every axis."""
        return _next_phases(positions, phases, self.takeoff[rows], self.takeoff_tolerance_m)


def _takeoff_points(res: ResolvedScenario) -> np.ndarray:
    """(N, 3) takeoff points: each start raised to ``mission.takeoff_alt_m``."""
    sc = res.scenario
    takeoff = np.array(sc.starts_m, dtype=np.float64).reshape(-1, 3)
    takeoff[:, 2] = np.maximum(takeoff[:, 2], sc.mission.takeoff_alt_m)
    return takeoff


def obstacle_fields(res: ResolvedScenario, obstacles: np.ndarray) -> dict:
    """The :class:`OuterLoop` fields that depend on the obstacles, for ``obstacles`` (M, 4):
    ``obstacles``, ``rho0`` (the strategy's, :func:`gcs.guidance.strategies.rho0_for_obstacles`),
    the leader's view (:func:`gcs.guidance.strategies.leader_obstacles`) and the
    ``envelope`` (:func:`gcs.guidance.envelope.envelope_array`, whose default geofence
    surrounds the obstacles). :meth:`OuterLoop.from_scenario` takes them for the scenario's
    obstacles; ``dataclasses.replace(loop, **obstacle_fields(res, more))`` is the same loop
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
def _next_phases(positions, phases, takeoff, tolerance):
    out = phases.copy()
    _update_phases(positions, out, takeoff, tolerance)
    return out


@njit(cache=True, error_model="numpy")
def _update_phases(positions, phases, takeoff, tolerance) -> None:
    """:meth:`OuterLoop.next_phases` in place."""
    for i in range(positions.shape[0]):
        near = (
            abs(positions[i, 0] - takeoff[i, 0]) < tolerance
            and abs(positions[i, 1] - takeoff[i, 1]) < tolerance
            and abs(positions[i, 2] - takeoff[i, 2]) < tolerance
        )
        if phases[i] == TAKEOFF and near:
            phases[i] = FORMATION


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


def all_setpoints(
    loop: OuterLoop,
    positions: np.ndarray,
    velocities: np.ndarray,
    phases: np.ndarray,
    course_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Setpoints (N, 10) and guidance points (N, 3) of every vehicle (the engine's path).

    ``positions``/``velocities`` (N, 3) as observed over the wire; ``phases`` (N,) this tick.
    """
    return _all_setpoints(
        positions,
        velocities,
        phases,
        loop.rotation(course_rad),
        *loop.kernel_args(),
    )


@njit(cache=True, error_model="numpy")
def _all_setpoints(
    positions,
    velocities,
    phases,
    rotation,
    params,
    keeping_params,
    formation_distances,
    obstacles,
    rho0,
    leader_obstacles,
    leader_rho0,
    guides,
    offsets,
    target,
    takeoff,
    yaw_ref,
    envelope,
    clamps,
):
    """:func:`all_setpoints` in one kernel call (no per-tick Python in the engine)."""
    n = positions.shape[0]
    guidance = guidance_points(positions, guides, offsets, rotation)
    targets = guidance.copy()
    targets[0] = target
    scales = keeping.xy_scales(positions, guidance, formation_distances, keeping_params)
    refs = neighbours.position_references(positions, targets, obstacles, rho0, scales, params, 1)
    probe = keeping.leader_probe(apf.row3(positions, 0), apf.row3(velocities, 0), keeping_params)
    refs[0] = apf.position_reference(
        _vector(probe), target, leader_obstacles, leader_rho0, positions[1:], params, scales[0]
    )
    setpoints = np.zeros((n, SETPOINT_SIZE))
    for i in range(n):
        x = apf.row3(positions, i)
        if phases[i] == TAKEOFF:
            pos, vel = apf.row3(takeoff, i), (0.0, 0.0, 0.0)
        else:
            g = max(guides[i], 0)  # (the leader's guide velocity is not used)
            at = probe if i == 0 else x
            ref = bounded_step(i, at, apf.row3(refs, i), envelope, clamps)
            pos, vel = keeping.setpoint_of(i, x, at, ref, apf.row3(velocities, g),
                                           keeping_params)
        pos, vel = bounded_setpoint(i, x, pos, vel, envelope, clamps)
        _put(setpoints, i, pos, vel, yaw_ref)
    return setpoints, guidance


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


def vehicle_setpoint(
    loop: OuterLoop,
    i: int,
    positions: np.ndarray,
    velocities: np.ndarray,
    phase: int,
    course_rad: float,
) -> np.ndarray:
    """Vehicle ``i``'s setpoint (10,): what one ground-station agent computes.

    ``positions``/``velocities`` (N, 3): the agent's own vehicle from MAVLink, the others
    from the neighbour bus (the leader needs its followers' to keep the formation; a follower
    its guide's and its neighbours'). Equal to row ``i`` of :func:`all_setpoints`.
    """
    return _vehicle_setpoint(
        i,
        positions,
        velocities,
        phase,
        loop.rotation(course_rad),
        *loop.kernel_args(),
    )


@njit(cache=True, error_model="numpy")
def _vehicle_setpoint(
    i,
    positions,
    velocities,
    phase,
    rotation,
    params,
    keeping_params,
    formation_distances,
    obstacles,
    rho0,
    leader_obstacles,
    leader_rho0,
    guides,
    offsets,
    target,
    takeoff,
    yaw_ref,
    envelope,
    clamps,
):
    """:func:`vehicle_setpoint` in one kernel call (an agent's hot path): the guidance points
    and APF scales of the formation (:func:`_formation_terms`), then :func:`_setpoint`."""
    guidance, scales = _formation_terms(phase, positions, guides, offsets, rotation,
                                        formation_distances, keeping_params)
    return _setpoint(i, positions, velocities, phase, guidance, scales, params, keeping_params,
                     obstacles, rho0, leader_obstacles, leader_rho0, guides, target, takeoff,
                     yaw_ref, envelope, clamps)


@njit(cache=True, error_model="numpy")
def _formation_terms(phase, positions, guides, offsets, rotation, formation_distances,
                     keeping_params):
    """Past take-off: every vehicle's guidance point (eq. 21-24) and formation-keeping scale
    (section II.D) for the formation turned by ``rotation``; none (empty arrays) in take-off."""
    if phase == TAKEOFF:
        return np.empty((0, 3)), np.empty(0)
    guidance = guidance_points(positions, guides, offsets, rotation)
    return guidance, keeping.xy_scales(positions, guidance, formation_distances, keeping_params)


@njit(cache=True, error_model="numpy")
def _setpoint(i, positions, velocities, phase, guidance, scales, params, keeping_params,
              obstacles, rho0, leader_obstacles, leader_rho0, guides, target, takeoff, yaw_ref,
              envelope, clamps):
    """Vehicle ``i``'s setpoint from the formation's guidance points and scales
    (:func:`_formation_terms`): the APF reference, bounded and shaped by
    :func:`gcs.guidance.keeping.setpoint_of`, bounded again (the envelope,
    :mod:`gcs.guidance.envelope`; the same code as :func:`_all_setpoints`)."""
    setpoints = np.zeros((1, SETPOINT_SIZE))
    x = apf.row3(positions, i)
    if phase == TAKEOFF:
        pos, vel = apf.row3(takeoff, i), (0.0, 0.0, 0.0)
    else:
        scale = scales[i]
        n = positions.shape[0]
        others = np.empty((n - 1, 3))  # the other vehicles, in ascending index
        row = 0
        for j in range(n):
            if j != i:
                for k in range(3):
                    others[row, k] = positions[j, k]
                row += 1
        if i == 0:
            probe = keeping.leader_probe(x, apf.row3(velocities, 0), keeping_params)
            ref = apf.position_reference(
                _vector(probe), target, leader_obstacles, leader_rho0, others, params, scale
            )
        else:
            probe = x
            ref = apf.position_reference(
                positions[i], guidance[i], obstacles, rho0, others, params, scale
            )
        g = max(guides[i], 0)  # (the leader's guide velocity is not used)
        bounded = bounded_step(i, probe, (ref[0], ref[1], ref[2]), envelope, clamps)
        pos, vel = keeping.setpoint_of(i, x, probe, bounded, apf.row3(velocities, g),
                                       keeping_params)
    pos, vel = bounded_setpoint(i, x, pos, vel, envelope, clamps)
    _put(setpoints, 0, pos, vel, yaw_ref)
    return setpoints[0]


def agent_setpoint(
    loop: OuterLoop,
    i: int,
    positions: np.ndarray,
    velocities: np.ndarray,
    phase: int,
    previous_course_rad: float,
) -> tuple[np.ndarray, float]:
    """One ground-station agent's tick in one kernel call (:func:`agent_setpoints` of that
    agent alone): the leader's course (:meth:`OuterLoop.course`) and, with it, vehicle
    ``i``'s setpoint (:func:`vehicle_setpoint`); returns ``(setpoint, course)``."""
    courses = np.array([previous_course_rad], np.float64)
    setpoints = agent_setpoints(loop, np.array([i], np.int64), positions, velocities,
                                np.array([phase], np.int64), courses)
    return setpoints[0], courses.item(0)


def agent_setpoints(loop: OuterLoop, indices: np.ndarray, positions: np.ndarray,
                    velocities: np.ndarray, phases: np.ndarray,
                    courses_rad: np.ndarray) -> np.ndarray:
    """:func:`agent_setpoint` of the agents of vehicles ``indices`` (with their ``phases``
    and previous courses ``courses_rad``, updated in place) on the same bus states, in one
    kernel call: their setpoints, (len(indices), 10)."""
    return _agent_setpoints(indices, positions, velocities, phases, courses_rad,
                            loop.rotate_with_course, loop.reference_course_rad,
                            loop.course_hold_m, *loop.kernel_args())


@njit(cache=True, error_model="numpy")
def _agent_setpoints(indices, positions, velocities, phases, courses_rad, rotate_with_course,
                     reference_course_rad, course_hold_m, params, keeping_params,
                     formation_distances, obstacles, rho0, leader_obstacles, leader_rho0,
                     guides, offsets, target, takeoff, yaw_ref, envelope, clamps):
    """:func:`agent_setpoints`: per agent in turn the leader's course (:meth:`OuterLoop.course`),
    the formation's rotation (:meth:`OuterLoop.rotation`) and :func:`_vehicle_setpoint`'s two
    steps; agents whose formation is turned by the same rotation (to the bit) share its
    guidance points and APF scales (the same function of the same inputs)."""
    setpoints = np.empty((indices.size, SETPOINT_SIZE))
    guidance, scales = np.empty((0, 3)), np.empty(0)
    shared = math.nan  # the rotation the terms were computed for (NaN: none yet)
    for j in range(indices.size):
        course = _leader_course(positions[0], target, courses_rad[j], course_hold_m)
        courses_rad[j] = course
        rotation = course - reference_course_rad if rotate_with_course else 0.0
        phase = phases[j]
        if phase != TAKEOFF and not (rotation == shared and math.copysign(1.0, rotation)
                                     == math.copysign(1.0, shared)):
            guidance, scales = _formation_terms(phase, positions, guides, offsets, rotation,
                                                formation_distances, keeping_params)
            shared = rotation
        setpoints[j] = _setpoint(indices[j], positions, velocities, phase, guidance, scales,
                                 params, keeping_params, obstacles, rho0, leader_obstacles,
                                 leader_rho0, guides, target, takeoff, yaw_ref, envelope,
                                 clamps)
    return setpoints


def hold_setpoint(loop: OuterLoop, position: np.ndarray) -> np.ndarray:
    """Hold ``position`` at rest (10,), as the vehicle decodes it (float32 values, the
    heading ``loop.yaw_ref``)."""
    setpoint = np.zeros(SETPOINT_SIZE)
    setpoint[:3] = wire(position)
    setpoint[SP_YAW] = loop.yaw_ref
    return setpoint

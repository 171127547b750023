"""The outer loop is one implementation: an agent's one-vehicle setpoint equals the engine's."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.guidance.outer_loop import (
    FORMATION,
    TAKEOFF,
    OuterLoop,
    agent_setpoint,
    agent_setpoints,
    all_setpoints,
    vehicle_setpoint,
    wire,
)
from gcs.sim.scenario import load_scenario
from sitl.model.control import SP_YAW
from sitl.model.frames import yaw_enu_to_ned, yaw_ned_to_enu

LOOPS = {
    name: OuterLoop.from_scenario(load_scenario(name))
    for name in ("case1_big_obstacle", "case4_combined")
}


def swarm_state(loop: OuterLoop, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random wire-rounded positions (a 50 m square anywhere in 400 m), velocities, phases."""
    rng = np.random.default_rng(seed)
    n = len(loop.guides)
    centre = rng.uniform(0, 400, 2)
    positions = wire(
        np.column_stack([centre + rng.uniform(-25, 25, (n, 2)), rng.uniform(0, 40, n)])
    )
    return positions, wire(rng.uniform(-5, 5, (n, 3))), rng.choice([TAKEOFF, FORMATION], n)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(LOOPS)), st.integers(0, 2**32 - 1), st.floats(0.0, 6.3))
def test_vehicle_setpoint_equals_the_engines_row(name, seed, course):
    loop = LOOPS[name]
    positions, velocities, phases = swarm_state(loop, seed)
    together, _ = all_setpoints(loop, positions, velocities, phases, course)
    for i in range(len(phases)):
        alone = vehicle_setpoint(loop, i, positions, velocities, phases[i], course)
        assert np.array_equal(alone, together[i]), i


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(LOOPS)), st.integers(0, 2**32 - 1), st.floats(0.0, 6.3))
def test_agent_setpoint_is_course_then_vehicle_setpoint(name, seed, previous):
    loop = LOOPS[name]
    positions, velocities, phases = swarm_state(loop, seed)
    course = loop.course(positions, previous)
    for i, phase in enumerate(phases.tolist()):
        setpoint, got_course = agent_setpoint(loop, i, positions, velocities, phase, previous)
        assert got_course == course
        assert np.array_equal(setpoint, vehicle_setpoint(loop, i, positions, velocities, phase,
                                                         course)), i


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(LOOPS)), st.integers(0, 2**32 - 1), st.booleans(),
       st.lists(st.floats(0.0, 6.3), min_size=1, max_size=3), st.booleans())
def test_agent_setpoints_are_each_agents_setpoint(name, seed, rotate, previous, at_target):
    """One call for several agents (which share the formation's terms where their rotations
    agree to the bit) gives each agent's own agent_setpoint and course."""
    loop = dataclasses.replace(LOOPS[name], rotate_with_course=rotate)
    positions, velocities, phases = swarm_state(loop, seed)
    if at_target:  # the course is held: every agent keeps its own previous one
        positions[0, :2] = loop.target[:2]
    n = len(phases)
    indices = np.random.default_rng(seed).permutation(n)[: max(1, n - 1)]
    courses = np.array([previous[k % len(previous)] for k in range(indices.size)])
    expected = [agent_setpoint(loop, int(i), positions, velocities, int(phases[i]), c)
                for i, c in zip(indices, courses.tolist(), strict=True)]
    got = agent_setpoints(loop, indices, positions, velocities, phases[indices], courses)
    for k, (setpoint, course) in enumerate(expected):
        assert np.array_equal(got[k], setpoint) and courses[k] == course, k


def test_phases_of_one_vehicle_equal_the_engines():
    loop = LOOPS["case1_big_obstacle"]
    positions = loop.takeoff + np.array(
        [[0.0, 0.0, -0.29], [0.0, 0.0, -0.31], [0.2, 0.0, 0.1], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]
    )
    phases = np.array([TAKEOFF, TAKEOFF, TAKEOFF, TAKEOFF, FORMATION])
    together = loop.next_phases(positions, phases)
    assert together.tolist() == [FORMATION, TAKEOFF, FORMATION, TAKEOFF, FORMATION]
    for i in range(5):
        alone = loop.next_phases(positions[i : i + 1], phases[i : i + 1], slice(i, i + 1))
        assert alone.tolist() == [together[i]]


def test_setpoints_are_what_the_wire_carries():
    loop = LOOPS["case1_big_obstacle"]
    positions = wire(
        np.array(
            [
                [1.0, 1.0, 10.0],
                [50.0, 1.0, 9.0],
                [1.0, 50.0, 8.0],
                [25.0, 20.0, 7.0],
                [20.0, 25.0, 6.0],
            ]
        )
    )
    setpoints, _ = all_setpoints(
        loop, positions, np.zeros((5, 3)), np.full(5, FORMATION), loop.initial_course()
    )
    # positions stay float64 in the scenario frame (each link rounds them in its vehicle's
    # own frame); the rest is float32, as the wire carries it
    values = np.delete(setpoints, SP_YAW, axis=1)[:, 3:]
    assert np.array_equal(values, values.astype(np.float32).astype(np.float64))
    # the heading as the vehicle decodes it: float32 NED on the wire, turned into ENU in float64
    decoded = yaw_ned_to_enu(float(np.float32(yaw_enu_to_ned(loop.yaw_ref))))
    assert np.all(setpoints[:, SP_YAW] == decoded)
    climbing, _ = all_setpoints(loop, positions, np.zeros((5, 3)), np.full(5, TAKEOFF), 0.0)
    assert np.array_equal(climbing[:, :3], loop.takeoff)

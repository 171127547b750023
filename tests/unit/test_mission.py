"""The outer loop is one kernel: a vehicle's setpoint is the same bits whichever other
vehicles a call computes with it (one agent, a station's agents, the engine's all)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from common.frames import yaw_enu_to_ned, yaw_ned_to_enu
from gcs.guidance.outer_loop import (
    FORMATION,
    TAKEOFF,
    OuterLoop,
    tick_setpoints,
    update_phases,
    wire,
)
from gcs.sim.scenario import load_scenario
from sitl.model.control import SP_VX, SP_YAW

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


def setpoints(loop, rows, positions, velocities, phases, course, stale=None, held=None):
    """:func:`tick_setpoints` of vehicles ``rows`` (their phases taken from ``phases``, (N,))."""
    rows = np.asarray(rows, np.int64)
    n = positions.shape[0]
    stale = np.zeros(n, np.bool_) if stale is None else stale
    held = np.full((rows.size, 3), np.nan) if held is None else held
    return tick_setpoints(loop, rows, positions, velocities, phases[rows], course, stale, held)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(LOOPS)), st.integers(0, 2**32 - 1), st.booleans(),
       st.floats(0.0, 6.3), st.booleans())
def test_a_vehicles_setpoint_does_not_depend_on_the_others_computed(name, seed, rotate,
                                                                     previous, at_target):
    """Each vehicle alone, any subset in any order, and all of them: the same bits."""
    loop = LOOPS[name]._replace(rotate_with_course=rotate)
    positions, velocities, phases = swarm_state(loop, seed)
    if at_target:  # the course is held
        positions[0, :2] = loop.target[:2]
    n = len(phases)
    together, guidance, course = setpoints(loop, np.arange(n), positions, velocities, phases,
                                           previous)
    assert course == (loop.course(positions, previous) if rotate else previous)
    assert np.array_equal(guidance, loop.guidance(positions, course))
    for i in range(n):
        alone, _, alone_course = setpoints(loop, [i], positions, velocities, phases, previous)
        assert np.array_equal(alone[0], together[i]) and alone_course == course, i
    rows = np.random.default_rng(seed).permutation(n)[: max(1, n - 1)]
    some, _, _ = setpoints(loop, rows, positions, velocities, phases, previous)
    assert np.array_equal(some, together[rows])


def up_the_tree(guides: np.ndarray, i: int) -> list[int]:
    """Vehicle ``i``'s guide, its guide's guide, ... to the leader."""
    chain = []
    while guides[i] >= 0:
        i = int(guides[i])
        chain.append(i)
    return chain


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(sorted(LOOPS)), st.integers(0, 2**32 - 1), st.sampled_from([0, 1]))
def test_a_follower_whose_guide_is_stale_holds_and_the_others_fly_on(name, seed, guide):
    """Vehicle ``guide`` stale (the leader, or vehicle 2 that guides 4): every follower with
    it up its chain of guides holds (a follower whose guide holds holds too), the others fly
    on; the guide back, all fly on."""
    loop = LOOPS[name]
    positions, velocities, _ = swarm_state(loop, seed)
    n = len(loop.guides)
    phases = np.full(n, FORMATION)
    holding = [i for i in range(n) if guide in up_the_tree(loop.guides, i)]
    assert holding == ([1, 2, 3, 4] if guide == 0 else [3])  # (the V of five)
    stale = np.zeros(n, np.bool_)
    stale[guide] = True
    fresh, _, _ = setpoints(loop, np.arange(n), positions, velocities, phases, 0.0)
    held = np.full((n, 3), np.nan)
    held[holding[0]] = (1.0, 2.0, 3.0)  # already holding there
    got, _, _ = setpoints(loop, np.arange(n), positions, velocities, phases, 0.0, stale, held)
    for i in range(n):
        if i not in holding:
            assert np.array_equal(got[i], fresh[i]) and np.isnan(held[i]).all(), i
            continue
        point = (1.0, 2.0, 3.0) if i == holding[0] else positions[i]
        assert np.array_equal(held[i], point), i
        assert np.array_equal(got[i, :3], wire(point)), i
        assert not got[i, SP_VX:SP_YAW].any() and got[i, SP_YAW] == loop.yaw_ref, i
    again, _, _ = setpoints(loop, np.arange(n), positions, velocities, phases, 0.0,
                            np.zeros(n, np.bool_), held)  # the guide is back
    assert np.array_equal(again, fresh) and np.isnan(held).all()


def test_phases_of_one_vehicle_equal_the_engines():
    loop = LOOPS["case1_big_obstacle"]
    positions = loop.takeoff + np.array(
        [[0.0, 0.0, -0.29], [0.0, 0.0, -0.31], [0.2, 0.0, 0.1], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]
    )
    phases = np.array([TAKEOFF, TAKEOFF, TAKEOFF, TAKEOFF, FORMATION])
    together = phases.copy()
    update_phases(loop, np.arange(5), positions, together)
    assert together.tolist() == [FORMATION, TAKEOFF, FORMATION, TAKEOFF, FORMATION]
    for i in range(5):
        assert loop.next_phase(i, tuple(positions[i].tolist()), phases[i]) == together[i]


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
    sent, _, _ = setpoints(loop, np.arange(5), positions, np.zeros((5, 3)),
                           np.full(5, FORMATION), loop.initial_course())
    # positions stay float64 in the scenario frame (each link rounds them in its vehicle's
    # own frame); the rest is float32, as the wire carries it
    values = np.delete(sent, SP_YAW, axis=1)[:, 3:]
    assert np.array_equal(values, values.astype(np.float32).astype(np.float64))
    # the heading as the vehicle decodes it: float32 NED on the wire, turned into ENU in float64
    decoded = yaw_ned_to_enu(float(np.float32(yaw_enu_to_ned(loop.yaw_ref))))
    assert np.all(sent[:, SP_YAW] == decoded)
    climbing, _, _ = setpoints(loop, np.arange(5), positions, np.zeros((5, 3)),
                               np.full(5, TAKEOFF), 0.0)
    assert np.array_equal(climbing[:, :3], loop.takeoff)

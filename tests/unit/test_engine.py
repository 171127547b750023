"""The engine's one kernel flies exactly the tick-by-tick loop of the public functions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcs.guidance.outer_loop import TAKEOFF, OuterLoop, tick_setpoints, wire
from gcs.sim.engine import PARALLEL_FROM, fly, vehicle_origins
from gcs.sim.scenario import ResolvedScenario, load_scenario
from sitl.model.dynamics import STATE_SIZE, hover_state
from sitl.model.stepping import advance, advance_parallel


def tick_by_tick(res: ResolvedScenario) -> dict:
    """The in-process engine written out per outer-loop tick with the functions an agent and
    the SITL call (what :func:`gcs.sim.engine.fly` did before its ticks moved into one kernel)."""
    sc, veh = res.scenario, res.vehicle
    n = res.n_vehicles
    loop = OuterLoop.from_scenario(res)
    kernel = advance_parallel if n >= PARALLEL_FROM else advance
    step = (
        veh.airframe.as_array(),
        veh.inner_loop.as_array(),
        veh.rates.physics_dt_s,
        veh.rates.physics_per_control,
        res.control_ticks_per_outer,
    )
    origins = vehicle_origins(res)  # each vehicle flies in its own frame (common.origin)
    starts = np.array(sc.starts_m).reshape(n, 3) - origins
    states = np.array([hover_state(*start) for start in starts]).reshape(n, STATE_SIZE)
    phases, course = np.full(n, TAKEOFF), loop.initial_course()
    rows: dict[str, list] = {k: [] for k in ("t_s", "states", "references", "guidance", "phases")}
    reached_at, dt = None, 1.0 / sc.outer_hz
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    for tick in range(max_ticks + 1):
        observed = wire(states[:, :6])
        positions, velocities = observed[:, :3] + origins, observed[:, 3:]
        phases = np.array([loop.next_phase(i, tuple(p), phase)
                           for i, (p, phase) in enumerate(zip(positions.tolist(), phases,
                                                              strict=True))])
        setpoints, guidance, course = tick_setpoints(
            loop, np.arange(n), positions, velocities, phases, course, np.zeros(n, np.bool_),
            np.full((n, 3), np.nan))
        scenario_states = states.copy()
        scenario_states[:, :3] += origins
        for key, value in zip(
            rows, (tick * dt, scenario_states, setpoints[:, :3], guidance, phases), strict=True
        ):
            rows[key].append(value)
        if loop.arrived(phases[0], positions[0]):
            reached_at = tick * dt
            break
        if tick < max_ticks:
            local = setpoints.copy()  # the wire: float32 in each vehicle's own frame
            local[:, :3] = wire(setpoints[:, :3] - origins)
            kernel(states, local, *step)
    return {**{key: np.array(value) for key, value in rows.items()}, "reached_at": reached_at}


def case(overrides: list[str], rotate: bool = False) -> ResolvedScenario:
    res = load_scenario("case1_big_obstacle", overrides)
    if rotate:
        formation = dataclasses.replace(res.formation, rotate_with_course=True)
        res = dataclasses.replace(res, formation=formation)
    return res


@pytest.mark.parametrize(
    ("overrides", "rotate"),
    [
        (["mission.max_time_s=8"], False),  # take-off and form-up, stopped at max_time_s
        (["mission.target_m=[20.0, 20.0, 10.0]", "mission.max_time_s=60"], False),  # arrives
        (["mission.target_m=[20.0, 20.0, 10.0]", "mission.max_time_s=60"], True),  # course held
    ],
)
def test_the_kernel_flies_the_tick_by_tick_loop_to_the_bit(overrides, rotate):
    res = case(overrides, rotate)
    expected = tick_by_tick(res)
    flight = fly(res)
    for key in ("states", "references", "guidance", "phases"):
        got = getattr(flight, key)
        assert got.dtype == expected[key].dtype and got.shape == expected[key].shape, key
        assert np.array_equal(got, expected[key]), key
    assert np.array_equal(flight.t_s, expected["t_s"])
    assert flight.time_to_target_s == expected["reached_at"]
    assert flight.reached_target == (expected["reached_at"] is not None)


def test_progress_is_called_every_sim_second_with_the_observed_distance():
    res = case(["mission.target_m=[20.0, 20.0, 10.0]", "mission.max_time_s=60"])
    calls: list[tuple[float, float]] = []
    flight = fly(res, lambda t, d: calls.append((t, d)))
    assert flight.reached_target
    seconds = range(0, len(flight.t_s), round(res.scenario.outer_hz))  # ticks of whole seconds
    assert [t for t, _ in calls] == [float(flight.t_s[k]) for k in seconds]
    target = np.array(res.scenario.mission.target_m)
    for (_, distance), k in zip(calls, seconds, strict=True):
        assert distance == float(np.linalg.norm(flight.observed[k, 0, :3] - target))
    assert np.array_equal(fly(res).states, flight.states)  # the callback changes nothing

"""The sample calls of the ground station's, the engine's and the run folder's kernels: the
``station``, ``engine`` and ``metrics`` rows of :data:`sitl.warmups.KERNELS` name them, and
:func:`sitl.warmups.warm` calls them. Each takes the scenario the command flies (None: the
paper's case I) and calls kernels with the argument types of their real calls."""

from __future__ import annotations

import dataclasses

import numpy as np

from gcs.sim.scenario import ResolvedScenario, load_scenario


def _scenario(res: ResolvedScenario | None) -> ResolvedScenario:
    return res or load_scenario("case1_big_obstacle")


def station_links(res: ResolvedScenario | None = None) -> None:
    """The links' lockstep exchange and the kernels the links call from Python."""
    from common.mavlink.signing import LinkSigning
    from gcs.mavlink import exchange, wire

    links, answers, polls, io = exchange.buffers(1)
    links[0]["framed"] = links[0]["setpoint"] = links[0]["grant"] = 1
    exchange.send_datagrams(links, np.zeros((1, 6)), np.zeros(1), 0.0)
    exchange.next_answer(links[:0], answers[:0], polls[:0], io, 0)
    wire.setpoint_ned(np.zeros(6), 0.0, np.zeros(7))
    wire.ned_rows(np.zeros((1, 10)), np.zeros((1, 3)), np.zeros((1, 6)))
    for data in (np.zeros(0, np.uint8), np.frombuffer(b"", np.uint8)):  # (writable, read-only)
        wire.scan_answer(data, 1, answers, 0, links)
    signing = LinkSigning()
    signing.stream_timestamps[0, 1, 1] = 0
    signing.stream_timestamps.accept(signing, 1 << 8 | 1, 1, 1)  # (a signed answer accepted)


def station_agents(res: ResolvedScenario | None = None) -> None:
    """The agents' outer loop for ``res``'s vehicles: an agent's phase, the leader's course
    from Python and every agent's setpoints (:meth:`gcs.station.agent.AgentGroup.act`)."""
    from gcs.guidance.outer_loop import TAKEOFF, OuterLoop, tick_setpoints

    res = _scenario(res)
    loop = OuterLoop.from_scenario(res)
    n = res.n_vehicles
    starts = np.array(res.scenario.starts_m, np.float64).reshape(n, 3)
    loop.next_phase(0, tuple(starts[0].tolist()), TAKEOFF)
    loop.course(starts, loop.initial_course())
    tick_setpoints(loop, np.arange(n, dtype=np.int64), starts, np.zeros_like(starts),
                   np.zeros(n, np.int64), loop.initial_course(), np.zeros(n, np.bool_),
                   np.full((n, 3), np.nan))


def engine(res: ResolvedScenario | None = None) -> None:
    """The in-process engine's kernels: ``res`` flown for no tick (a time limit shorter than
    half an outer tick)."""
    from gcs.sim.engine import fly

    res = _scenario(res)
    sc = res.scenario
    fly(dataclasses.replace(res, scenario=dataclasses.replace(
        sc, mission=dataclasses.replace(sc.mission, max_time_s=1e-3))))


def metrics(res: ResolvedScenario | None = None) -> None:
    """The run folder's metrics on a two-tick flight of ``res``'s vehicles (the kernels take
    any number of vehicles)."""
    from gcs.sim.engine import Flight
    from gcs.sim.run_folder import flight_metrics
    from sitl.model.dynamics import STATE_SIZE

    res = _scenario(res)
    n, ticks = res.n_vehicles, 2
    flight = Flight(t_s=np.zeros(ticks), states=np.zeros((ticks, n, STATE_SIZE)),
                    references=np.zeros((ticks, n, 3)), guidance=np.zeros((ticks, n, 3)),
                    phases=np.zeros((ticks, n), np.int64), rho0_m=np.zeros(0),
                    reached_target=False, time_to_target_s=None, wall_time_s=0.0)
    flight_metrics(res, flight)

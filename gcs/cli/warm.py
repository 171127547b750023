"""What each command compiles before it starts (:func:`sitl.jit.compile_kernels`).

A role is the set of kernels one part of a run calls: ``vehicle`` (a ``qswarm sitl``
process: :func:`sitl.launch.warm_kernels`), ``station`` (the ground station's links and
agents: :func:`warm_station`), ``engine`` (the in-process engine: :func:`warm_engine`) and
``metrics`` (the run folder's: :func:`warm_metrics`). A command compiles the larger of its
roles in a child process while the others compile in its own, so both cores work. Each
warm-up calls the kernels with the argument types of their real calls, so the flight itself
compiles nothing (a test checks it).
"""

from __future__ import annotations

import numpy as np

from gcs.sim.scenario import ResolvedScenario

VEHICLE = "sitl.launch:warm_kernels"  #: the ``vehicle`` role's warm-up (``module:function``)
METRICS = "gcs.cli.warm:warm_metrics"  #: the ``metrics`` role's


def warm_station(res: ResolvedScenario) -> None:
    """The kernels a ground station flying ``res`` calls: its links' and its agents' (one by
    one and all together)."""
    from gcs.guidance.outer_loop import OuterLoop, agent_setpoints
    from gcs.mavlink import exchange

    exchange.warm()
    loop = OuterLoop.from_scenario(res)
    starts = np.array(res.scenario.starts_m, np.float64).reshape(res.n_vehicles, 3)
    loop.warm_kernels(starts)
    n = res.n_vehicles
    agent_setpoints(loop, np.arange(n, dtype=np.int64), starts, np.zeros_like(starts),
                    np.zeros(n, np.int64), np.full(n, loop.initial_course()))


def warm_engine(res: ResolvedScenario) -> None:
    """The in-process engine's kernels (``res`` flown as it is: give it no sim time)."""
    from gcs.sim.engine import fly

    fly(res)


def warm_metrics(res: ResolvedScenario | None = None) -> None:
    """The run folder's metrics on a two-tick flight of ``res``'s vehicles (default: case I;
    the kernels take any number of vehicles)."""
    from gcs.sim.engine import Flight
    from gcs.sim.run_folder import flight_metrics
    from gcs.sim.scenario import load_scenario
    from sitl.model.dynamics import STATE_SIZE

    res = res or load_scenario("case1_big_obstacle")

    n, ticks = res.n_vehicles, 2
    flight = Flight(t_s=np.zeros(ticks), states=np.zeros((ticks, n, STATE_SIZE)),
                    references=np.zeros((ticks, n, 3)), guidance=np.zeros((ticks, n, 3)),
                    phases=np.zeros((ticks, n), np.int64), rho0_m=np.zeros(0),
                    reached_target=False, time_to_target_s=None, wall_time_s=0.0)
    flight_metrics(res, flight)

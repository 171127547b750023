"""``qswarm run --engine sitl``: one ``qswarm sitl`` process per vehicle, flown in lockstep by
a ground station whose agents share states over Zenoh (issue 5, first part).

Per outer-loop tick, top to bottom (the same order as :mod:`gcs.engine`, so both fly the same
trajectory to the bit):

1. every agent reads its own vehicle's state from MAVLink (LOCAL_POSITION_NED: float32) and
   publishes it on the neighbour bus;
2. every agent takes the others' states from the bus only, decides its phase and computes its
   setpoint with :func:`gcs.mission.vehicle_setpoint`, and sends it;
3. every vehicle is granted ``control_hz / outer_hz`` control ticks (COMMAND_LONG 31010).

The vehicles' internal state is float64 and identical to the engine's; what the station (and
this run's ``trajectory.csv``) sees of it is the float32 telemetry, so the comparison with the
engine is made on the wire-rounded positions (equal to the bit). Attitude is not streamed at
the outer-loop rate: the recorded attitude is the heading alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from gcs.bus import Bus, VehicleState, zenoh_config
from gcs.engine import Flight
from gcs.link import VehicleLink
from gcs.mission import FORMATION, TAKEOFF, OuterLoop, vehicle_setpoint, wire
from gcs.scenario import ResolvedScenario
from sitl.control import SP_VX
from sitl.dynamics import STATE_SIZE
from sitl.launch import free_udp_port, sitl_process, warm_kernels

CONNECT_TIMEOUT_S = 60.0  #: a vehicle process must send its first heartbeat within this


def fly_sitl(
    res: ResolvedScenario,
    progress: Callable[[float, float], None] | None = None,
    log_dir: Path | None = None,
    swarm: str = "qswarm",
) -> Flight:
    """Fly the scenario through N lockstep SITL processes; always stops them."""
    sc = res.scenario
    n = res.n_vehicles
    sysids = list(range(1, n + 1))
    loop = OuterLoop.from_scenario(res)
    ticks = res.control_ticks_per_outer
    warm_kernels()  # children load the compiled kernels instead of compiling them N times
    with ExitStack() as stack:
        gcs_port = free_udp_port()  # the ground-control link: a port nobody needs to read
        links = []
        for i, start in enumerate(sc.starts_m):
            api_port = free_udp_port()
            stack.enter_context(
                sitl_process(
                    api_port,
                    gcs_port,
                    "--clock",
                    "lockstep",
                    "--start",
                    ",".join(map(str, start)),
                    sysid=sysids[i],
                    instance=i,
                    log_dir=str(log_dir) if log_dir else None,
                )
            )
            links.append(
                stack.enter_context(
                    VehicleLink(
                        f"udpin:127.0.0.1:{api_port}",
                        sysid=sysids[i],
                        rate_hz=sc.outer_hz,
                        timeout=CONNECT_TIMEOUT_S,
                    )
                )
            )
        bus = stack.enter_context(Bus(zenoh_config(), swarm=swarm, own=sysids, time_base="sim"))
        bus.subscribe(sysids)
        for i, link in enumerate(links):
            link.arm()
            link.send_setpoint(loop.takeoff[i], np.zeros(3), loop.yaw_ref)
            link.start_offboard()
        return _lockstep(res, loop, links, bus, sysids, ticks, progress)


def _lockstep(
    res,
    loop: OuterLoop,
    links: list[VehicleLink],
    bus: Bus,
    sysids: list[int],
    ticks: int,
    progress,
) -> Flight:
    sc, n = res.scenario, res.n_vehicles
    starts = wire(np.array(sc.starts_m, dtype=np.float64).reshape(n, 3))
    phases = np.full(n, TAKEOFF)
    courses = np.full(n, loop.initial_course())
    rows_t, rows_s, rows_ref, rows_g, rows_phase = [], [], [], [], []
    tick, reached_at = 0, None
    max_ticks = round(sc.mission.max_time_s * sc.outer_hz)
    wall_start = time.perf_counter()
    while True:
        t_s = tick / sc.outer_hz
        own = [_own_state(link, start) for link, start in zip(links, starts, strict=True)]
        for i, (pos, vel, yaw) in enumerate(own):
            bus.publish(VehicleState(sysids[i], tick, t_s, *pos, *vel, yaw))
        seen = _bus_states(bus, sysids, tick)
        setpoints = np.zeros((n, 10))
        for i in range(n):  # agent i: itself from MAVLink, the others from the bus
            positions, velocities = seen[:, :3].copy(), seen[:, 3:6].copy()
            positions[i], velocities[i] = own[i][0], own[i][1]
            phases[i] = loop.next_phases(positions[i : i + 1], phases[i : i + 1], slice(i, i + 1))[
                0
            ]
            courses[i] = loop.course(positions, courses[i])
            setpoints[i] = vehicle_setpoint(loop, i, positions, velocities, phases[i], courses[i])
            links[i].send_setpoint(setpoints[i, :3], setpoints[i, SP_VX : SP_VX + 3], loop.yaw_ref)
        positions = seen[:, :3]
        rows_t.append(t_s)
        rows_s.append(_states(seen))
        rows_ref.append(setpoints[:, :3])
        rows_g.append(loop.guidance(positions, courses[0]))
        rows_phase.append(phases.copy())
        distance = float(np.linalg.norm(positions[0] - loop.target))
        if progress is not None and tick % round(sc.outer_hz) == 0:
            progress(t_s, distance)
        if phases[0] == FORMATION and distance <= sc.mission.arrive_radius_m:
            reached_at = t_s
            break
        if tick == max_ticks:
            break
        for link in links:
            link.grant(ticks)
        tick += 1
    return Flight(
        t_s=np.array(rows_t),
        states=np.array(rows_s),
        references=np.array(rows_ref),
        guidance=np.array(rows_g),
        phases=np.array(rows_phase),
        rho0_m=loop.rho0,
        reached_target=reached_at is not None,
        time_to_target_s=reached_at,
        wall_time_s=time.perf_counter() - wall_start,
    )


def _own_state(link: VehicleLink, start: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Position, velocity and heading of a vehicle from its telemetry; before the first
    LOCAL_POSITION_NED (tick 0: streams are sent as ticks run) it is where it was started,
    at rest, heading east."""
    st = link.state()
    if np.all(np.isfinite(st.pos_enu)) and np.all(np.isfinite(st.vel_enu)):
        return st.pos_enu, st.vel_enu, st.yaw_enu
    return start, np.zeros(3), 0.0


def _bus_states(bus: Bus, sysids: list[int], seq: int, timeout_s: float = 5.0) -> np.ndarray:
    """(N, 7) position, velocity, yaw of every vehicle at sequence ``seq``, from the bus."""
    deadline = time.monotonic() + timeout_s
    while True:
        latest = [bus.latest(s) for s in sysids]
        if all(st is not None and st.seq == seq for st in latest):
            return np.array(
                [
                    (st.x_m, st.y_m, st.z_m, st.vx_mps, st.vy_mps, st.vz_mps, st.yaw_rad)
                    for st in latest
                ]
            )
        if time.monotonic() > deadline:
            missing = [
                s for s, st in zip(sysids, latest, strict=True) if st is None or st.seq != seq
            ]
            raise TimeoutError(
                f"neighbour bus: no state {seq} of vehicles {missing} within {timeout_s:g} s"
            )
        time.sleep(0.0001)


def _states(seen: np.ndarray) -> np.ndarray:
    """State rows (layout of sitl.dynamics) from what the station sees: position, velocity and
    the heading (a yaw-only attitude quaternion); body rates unknown (0)."""
    out = np.zeros((seen.shape[0], STATE_SIZE))
    out[:, :6] = seen[:, :6]
    out[:, 6] = np.cos(0.5 * seen[:, 6])
    out[:, 9] = np.sin(0.5 * seen[:, 6])
    return out

"""One ground-station agent flying a real lockstep SITL vehicle from bus states only.

A follower (vehicle 2) is flown by its agent while the test publishes its guide's (the
leader's) state on a second Zenoh session; when the leader's states stop, the follower holds
where it was, and follows again when they come back."""

from __future__ import annotations

import numpy as np
import pytest

from common.launch import free_tcp_port, free_udp_ports, sitl_process
from gcs.bus import Bus, StateFlags, VehicleState, zenoh_config
from gcs.guidance.outer_loop import FORMATION, OuterLoop, wire
from gcs.mavlink.client import VehicleLink
from gcs.sim.scenario import load_scenario
from gcs.station.agent import Agent, AgentGroup

pytestmark = pytest.mark.integration

HZ = 50


def test_a_follower_holds_while_its_guide_is_stale_and_follows_when_it_is_back():
    res = load_scenario("case1_big_obstacle")
    sc = res.scenario
    loop = OuterLoop.from_scenario(res)
    stale_after = sc.mission.stale_after_s
    start = np.array(sc.starts_m[1])
    leader = np.array([80.0, 80.0, 10.0])  # far from the follower: it has to fly there
    (api, gcs), zport = free_udp_ports(2), free_tcp_port()
    with (
        sitl_process(
            api,
            gcs,
            "--clock",
            "lockstep",
            "--start",
            ",".join(map(str, start)),
            "--local-origin",
            "home",  # (its positions in the scenario frame: the link maps nothing)
            sysid=2,
            instance=1,
        ),
        VehicleLink(f"udpin:127.0.0.1:{api}", sysid=2, rate_hz=HZ, timeout=60) as link,
        Bus(
            zenoh_config(listen=[f"tcp/127.0.0.1:{zport}"]), swarm="stale", own=[2], time_base="sim"
        ) as bus,
        Bus(zenoh_config(connect=[f"tcp/127.0.0.1:{zport}"]), swarm="stale", own=[1]) as guide,
    ):
        bus.subscribe([1])
        agent = Agent(loop, 1, 2, link, bus, start)
        agent.start_mission()
        group = AgentGroup([agent])
        silent = (10.0, 20.0)  # the leader publishes nothing in this window [s]
        log = []
        for tick in range(round(30.0 * HZ)):
            t = tick / HZ
            agent.observe(tick, t)
            if not silent[0] <= t < silent[1]:
                guide.publish(
                    VehicleState(1, tick, t, *leader, 0.0, 0.0, 0.0, 0.0, StateFlags.FORMATION)
                )
                bus.wait_seq([1], tick, 5.0)
            seen = np.zeros((res.n_vehicles, 6))
            seen[:, :3] = sc.starts_m  # vehicles 3-5 are not flying in this test
            latest = bus.latest(1)
            seen[0] = (latest.x_m, latest.y_m, latest.z_m, 0, 0, 0)
            stale = np.array([bus.is_stale(s, t, stale_after) for s in range(1, 6)])
            setpoint = group.act([None] * res.n_vehicles, seen[:, :3].copy(), seen[:, 3:].copy(),
                                 stale)[0]
            log.append(
                (
                    t,
                    agent.phase,
                    agent.held is not None,
                    *setpoint[:3],
                    *agent.position,
                    *agent.velocity,
                )
            )
            link.grant(res.control_ticks_per_outer)
    log = np.array(log)
    t, phase, holding, ref, pos, vel = (
        log[:, 0],
        log[:, 1],
        log[:, 2].astype(bool),
        log[:, 3:6],
        log[:, 6:9],
        log[:, 9:12],
    )
    assert phase[t > 5.0].min() == FORMATION
    expected_hold = (t >= silent[0] + stale_after + 0.05) & (t < silent[1])
    assert not holding[(t > 5.0) & (t < silent[0] + stale_after - 0.05)].any()
    assert holding[expected_hold].all() and not holding[t >= silent[1]].any()
    held = ref[expected_hold]
    assert np.all(held == held[0])  # one fixed hold point
    first = np.argmax(holding & (t > 5.0))
    assert abs(t[first] - (silent[0] + stale_after)) < 0.05  # it went stale then ...
    assert np.array_equal(held[0], wire(pos[first]))  # ... and holds where it was
    moving = np.linalg.norm(vel[first - 5 : first], axis=1).min()
    assert moving > 1.0  # it was on its way to the guidance point when the guide went stale
    end = (t > silent[1] - 1.0) & (t < silent[1])
    assert np.linalg.norm(vel[end], axis=1).max() < 0.3  # ... and it stopped there
    assert np.linalg.norm(pos[end] - held[0], axis=1).max() < 3.0
    after = t >= silent[1] + 5.0  # the guide is back: it flies on toward the guidance point
    goal = loop.guidance(np.array([leader, pos[-1], *sc.starts_m[2:]]), loop.initial_course())[1]
    assert np.linalg.norm(pos[after][-1] - goal) < np.linalg.norm(held[0] - goal) - 3.0

"""An agent on every vehicle's companion computer: ``docker/compose.companions.yaml`` (five
vehicle hosts, each running its vehicle and its own ``qswarm gcs --vehicles I``, the agents'
Zenoh peers meshed over TLS with access control, no router) run with its own commands in
network namespaces (:mod:`gcs.bench.layout`; ``agent-I`` in ``vehicle-I``'s namespace).

* lockstep: case I completes and each agent's view equals the in-process engine, every
  vehicle, every tick;
* realtime (speed 1): agent 3 is killed (SIGKILL) mid-flight: every other agent finds vehicle
  3 lost by its bus liveliness, re-parents its follower 5 to the leader, and reaches the target
  with no collision;
* the peers' access control (``configs/zenoh/peer-tls-acl.json5``): a peer with a certificate
  of the swarm's CA but no agent's name gets into the mesh, and nothing it publishes reaches
  an agent; without the access control the same states are accepted.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.bench.hosts import REPO, compose_commands, compose_hosts, unavailable
from gcs.bench.layout import fly_layout
from gcs.bus import Bus, VehicleState, zenoh_config
from gcs.sim.engine import fly
from gcs.sim.scenario import load_scenario
from tests.e2e.test_multihost import _landed, _positions
from tests.integration.test_bus import free_port
from tests.integration.test_bus_security import make_certificates
from tests.waiting import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.e2e,
              pytest.mark.skipif(shutil.which("openssl") is None,
                                 reason="needs the openssl command")]
COMPANIONS = REPO / "docker" / "compose.companions.yaml"
TEMPLATE = REPO / "configs" / "zenoh" / "peer-tls-acl.json5"
HOSTS = compose_hosts(COMPANIONS)
AGENTS = tuple(name for name, host in HOSTS.items() if host != name)
#: realtime speed of the kill run: ten processes (five vehicles, five agents) on 2 loaded
#: cores; at 3 (test_multihost's, with two stations) the agents' setpoints stalled past the
#: vehicles' offboard-loss time (1 s of sim time) as the flight began
REALTIME_SPEED = "1"
#: the agent killed mid-flight (its follower 5 re-parents to the leader) and when [sim s]
KILLED, KILL_AT_S = "agent-3", 60.0


def peer_folders(root: Path, names: list[str], valid_for: str) -> dict[str, Path]:
    """Per member, ``root/certs/NAME`` with what a peer needs there (the compose file's
    bind mount): the swarm's ``ca.pem``, its ``peer.pem`` / ``peer-key.pem`` (CN = its name,
    valid for ``valid_for``) and a copy of the peer template."""
    made = root / "certs"
    made.mkdir(parents=True)
    make_certificates(made, names, valid_for)
    folders = {}
    for name in names:
        folder = made / name
        folder.mkdir()
        shutil.copy(made / "ca.pem", folder / "ca.pem")
        shutil.copy(made / f"{name}.pem", folder / "peer.pem")
        shutil.copy(made / f"{name}-key.pem", folder / "peer-key.pem")
        shutil.copy(TEMPLATE, folder / TEMPLATE.name)
        folders[name] = folder
    return folders


def fly_companions(folder: Path, env: dict[str, str], **kwargs):
    """The companion layout flown in namespaces, each agent's certificate valid for its
    vehicle host's name."""
    peer_folders(folder, list(AGENTS), ",".join(f"DNS:{HOSTS[a]}" for a in AGENTS))
    return fly_layout(folder, compose_commands(env, COMPANIONS), stations=AGENTS, hosts=HOSTS,
                      **kwargs)


@pytest.fixture
def namespaces(warm_kernels):
    why = unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces: {why}")


def test_case1_lockstep_with_an_agent_per_vehicle_equals_the_engine(tmp_path, namespaces):
    run = fly_companions(tmp_path, {"CLOCK": "lockstep"}, timeout_s=600.0)
    assert run.failure() is None, run.failure()
    expected = fly(load_scenario("case1_big_obstacle")).observed[:, :, :3]
    for agent in AGENTS:
        seen = _positions(tmp_path / "runs" / f"companion-{agent}" / "trajectory.csv")
        assert seen.shape == expected.shape
        assert np.abs(seen - expected).max() < 1e-6, agent  # every vehicle, tick (csv 9 digits)


def test_realtime_one_agent_killed_the_others_re_parent(tmp_path, namespaces):
    run = fly_companions(tmp_path, {"CLOCK": "realtime", "SPEED": REALTIME_SPEED},
                         timeout_s=600.0, kill_after_sim_s=(KILLED, KILL_AT_S))
    survivors = [a for a in AGENTS if a != KILLED]
    landed = {a: _landed(tmp_path / "runs" / f"companion-{a}" / "trajectory.csv")
              for a in survivors if (tmp_path / "runs" / f"companion-{a}").is_dir()}
    assert KILLED not in run.summaries, run.logs[KILLED]  # killed: no summary written
    for agent in survivors:
        summary = run.summaries.get(agent)
        assert summary is not None, run.logs[agent][-1500:]
        assert summary["exit"] == 0 and summary["reached_target"], (agent, summary, landed)
        assert summary["collisions"] == 0, summary
        assert summary["sim_time_s"] < 400.0  # flown, not timed out
        (loss,) = summary["lost_vehicles"]
        assert loss["sysid"] == 3 and loss["cause"] == "bus liveliness lost", loss
        assert "5->1" in run.logs[agent], run.logs[agent]  # 5 follows the leader now


def test_the_peers_access_control_keeps_a_non_member_out(tmp_path):
    """Two agents' peers and an intruder's, on loopback, each listening and connecting to the
    others (the template's TLS and access control; the intruder's certificate is the CA's,
    its common name no agent's, its own configuration without access control): the intruder
    is in the mesh, yet agent-2 never sees its vehicle 9 (neither state nor liveliness) nor
    its claim and states of vehicle 1 (none even dropped: none arrived), while it follows
    agent-1's vehicle 1. With access control off in the agents too, vehicle 9 gets through."""
    members = ["agent-1", "agent-2", "intruder"]
    folders = peer_folders(tmp_path, members, "DNS:localhost")
    text = TEMPLATE.read_text()
    open_text = text.replace("enabled: true,\n    default_permission", "enabled: false,\n"
                             "    default_permission")
    assert open_text != text

    def flight(acl_in_agents: bool) -> tuple[VehicleState | None, set[int], dict, bool]:
        ports = {m: free_port() for m in members}
        buses = []
        for member in members:
            config = folders[member] / TEMPLATE.name
            config.write_text(text if acl_in_agents and member != "intruder" else open_text)
            buses.append(zenoh_config(
                file=str(config), listen=[f"tls/localhost:{ports[member]}"],
                connect=[f"tls/localhost:{p}" for m, p in ports.items() if m != member]))
        with Bus(buses[0], swarm="test", own=[1]) as agent_1, \
                Bus(buses[1], swarm="test") as agent_2, \
                Bus(buses[2], swarm="test", own=[1, 9]) as intruder:
            agent_2.subscribe([1, 9])
            assert wait_for(lambda: intruder.connected() and 1 in agent_2.alive(), 15.0)
            for k in range(150):
                agent_1.publish(VehicleState(1, k, k * 0.02, 1.0, 2.0, 3.0, 0, 0, 0, 0))
                intruder.publish(VehicleState(9, k, k * 0.02, 1.0, 2.0, 3.0, 0, 0, 0, 0))
                intruder.publish(VehicleState(1, 10**5 + k, k * 0.02, 9.0, 2.0, 3.0, 0, 0, 0, 0))
                time.sleep(0.01)
            if acl_in_agents:
                assert wait_for(lambda: (s := agent_2.latest(1)) is not None
                                and s.seq == 149, 10.0)
                assert agent_2.claimants(1) == 1  # agent-1's claim alone
            else:
                assert wait_for(lambda: agent_2.latest(9) is not None, 10.0)
            return agent_2.latest(9), agent_2.alive(), agent_2.dropped, intruder.connected()

    state, alive, dropped, connected = flight(acl_in_agents=True)
    assert connected and state is None and alive == {1}, (state, alive)
    assert dropped["foreign"] == dropped["signature"] == 0, dropped
    state, alive, _, _ = flight(acl_in_agents=False)
    assert state is not None and 9 in alive  # (the check above can fail)

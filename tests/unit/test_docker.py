"""docker/ without a Docker engine (tests/e2e/test_compose.py runs the containers): every
service's command parses with the real ``qswarm`` command line, the vehicle hosts send their
API links to the station that flies those vehicles, every vehicle is flown exactly once, the
namespace layout (:mod:`gcs.bench.layout`) is the compose file's, the ``zenohd`` override
replaces only the router and keeps its endpoint and lease, the companion layout puts each
vehicle's agent on its vehicle's host meshed with every other one, and the Dockerfile copies
what exists."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest
import yaml
import zenoh

from gcs.bench.hosts import compose_commands, compose_hosts
from gcs.bench.layout import SERVICES, STATIONS, VEHICLE_HOSTS, scaled_commands
from gcs.bus.config import LEASE_MS
from gcs.cli.main import SUBCOMMANDS, _entry_points
from tests.containers import ComposeLoader

DOCKER = Path(__file__).resolve().parents[2] / "docker"


def _load(name: str) -> dict:
    text = (DOCKER / name).read_text()
    text = re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", text)  # compose's default substitution
    return yaml.load(text, Loader=ComposeLoader)["services"]


def services() -> dict:
    return _load("compose.yaml")


def parse(command: list[str]) -> argparse.Namespace:
    name, *argv = command
    assert name in SUBCOMMANDS
    add, _ = _entry_points(name)
    parser = argparse.ArgumentParser(prog=f"qswarm {name}")
    add(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize("service", sorted(services()))
def test_every_service_command_parses(service):
    parse(services()[service]["command"])


def test_vehicles_go_to_the_station_that_flies_them():
    flown: dict[int, str] = {}
    sent: dict[int, str] = {}
    for name, svc in services().items():
        args = parse(svc["command"])
        if svc["command"][0] == "gcs":
            for sysid in args.vehicles:
                assert sysid not in flown, f"vehicle {sysid} flown twice"
                flown[sysid] = name
            assert args.zenoh_connect == ["tcp/router:7447"]
        elif svc["command"][0] == "vehicles":
            assert args.clock == "lockstep"
            for sysid in args.vehicles:
                sent[sysid] = args.api_host
            assert args.api_host in svc["depends_on"]
    assert flown == sent and sorted(flown) == [1, 2, 3, 4, 5]


def test_the_namespace_layout_is_the_compose_layout():
    commands = compose_commands({"CLOCK": "lockstep"})
    assert tuple(commands) == SERVICES  # the harness starts the compose services ...
    assert set(STATIONS) | set(VEHICLE_HOSTS) | {"router"} == set(commands)
    # ... and its scaled layout of compose's own scenario and count is compose's
    assert scaled_commands("case1_big_obstacle", 5, {"CLOCK": "lockstep"}) == commands


def test_a_scaled_layout_splits_the_vehicles_like_compose():
    extra = ("--set", "mission.max_time_s=10")
    commands = scaled_commands("grid.yaml", 25, {"CLOCK": "realtime"}, extra)
    ids = {name: parse(argv).vehicles for name, argv in commands.items()
           if "--vehicles" in argv}
    assert ids["vehicles-a"] == ids["gcs-a"] == list(range(1, 14))
    assert ids["vehicles-b"] == ids["gcs-b"] == list(range(14, 26))
    for name in (*STATIONS, *VEHICLE_HOSTS):
        assert commands[name][1] == "grid.yaml" and commands[name][-2:] == list(extra)
        assert parse(commands[name]).clock == "realtime"
    assert commands["router"] == compose_commands()["router"]


def test_the_zenohd_override_replaces_only_the_router():
    base, override = services(), _load("compose.zenohd.yaml")
    assert set(override) == {"router"}
    router = override["router"]
    assert router["image"].startswith("eclipse/zenoh:")
    assert router["build"] == "!reset"  # not built from our Dockerfile
    args = router["command"]
    listen = args[args.index("--listen") + 1]
    assert listen == base["router"]["command"][base["router"]["command"].index("--listen") + 1]
    port = listen.rsplit(":", 1)[1]
    for svc in base.values():
        if svc["command"][0] == "gcs":
            assert parse(svc["command"]).zenoh_connect == [f"tcp/router:{port}"]
    assert f"transport/link/tx/lease:{LEASE_MS}" in args
    assert "--no-multicast-scouting" in args
    # zenohd's own flags only (its command line: -c, -l, -e, --cfg, ...)
    known = {"--listen", "--connect", "--config", "--cfg", "--no-multicast-scouting",
             "--rest-http-port", "--no-timestamp", "--adminspace-permissions", "--id"}
    assert {a for a in args if a.startswith("--")} <= known


def test_each_companion_agent_flies_its_host_s_vehicle_meshed_with_the_others():
    path = DOCKER / "compose.companions.yaml"
    specs, hosts = _load(path.name), compose_hosts(path)
    commands = compose_commands({}, path)
    vehicle_hosts = sorted(h for h in set(hosts.values()))
    assert len(vehicle_hosts) == 5 and len(hosts) == 10  # a vehicle and its agent per host
    flown = []
    for name, argv in commands.items():
        args = parse(argv)
        (sysid,) = args.vehicles
        if argv[0] == "vehicles":
            assert hosts[name] == name and args.api_host == "127.0.0.1"  # to its own agent
            assert args.clock == "lockstep"
            continue
        host = hosts[name]
        assert specs[name]["network_mode"] == f"service:{host}"
        assert parse(commands[host]).vehicles == [sysid]  # the vehicle of its host
        assert args.zenoh_mode is None and args.zenoh_listen is None  # the template's
        assert args.zenoh_config == f"certs/{name}/peer-tls-acl.json5"
        # the certificates from a folder outside the checkout, required (no default)
        certs = [v for v in specs[name]["volumes"] if v.endswith(f":/app/certs/{name}:ro")]
        assert len(certs) == 1 and certs[0].startswith("${QSWARM_CERTS:?"), specs[name]
        assert certs[0].split("}", 1)[1].startswith(f"/{name}:")
        assert sorted(args.zenoh_connect) == [f"tls/{h}:7447" for h in vehicle_hosts
                                              if h != host]
        flown.append(sysid)
    assert sorted(flown) == [1, 2, 3, 4, 5]
    template = zenoh.Config.from_file(str(DOCKER.parent / "configs" / "zenoh" /
                                          "peer-tls-acl.json5"))
    assert json.loads(template.get_json("mode")) == "peer"
    assert json.loads(template.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
    (subject,) = json.loads(template.get_json("access_control/subjects"))
    assert subject["cert_common_names"] == sorted(n for n, h in hosts.items() if h != n)


def test_dockerfile_copies_what_exists():
    root = DOCKER.parent
    for line in (DOCKER / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY "):
            *sources, _ = line.split()[1:]
            for source in sources:
                assert (root / source).exists(), source


def test_the_image_warms_every_role():
    """The image build runs ``qswarm warm`` with no role: every role's kernels."""
    text = (DOCKER / "Dockerfile").read_text()
    assert "&& qswarm warm\n" in text

"""docker/: no Docker engine runs here, so check what can be checked without one: every
service's command parses with the real ``qswarm`` command line, the vehicle hosts send their
API links to the station that flies those vehicles, every vehicle is flown exactly once, and
the Dockerfile copies what exists."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest
import yaml

from gcs.cli.main import SUBCOMMANDS, _entry_points

DOCKER = Path(__file__).resolve().parents[2] / "docker"


def services() -> dict:
    text = (DOCKER / "compose.yaml").read_text()
    text = re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", text)  # compose's default substitution
    return yaml.safe_load(text)["services"]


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


def test_dockerfile_copies_what_exists():
    root = DOCKER.parent
    for line in (DOCKER / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY "):
            *sources, _ = line.split()[1:]
            for source in sources:
                assert (root / source).exists(), source

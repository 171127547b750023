"""``docker/compose.yaml`` run as containers, as its header says: a Docker engine (started
here where none runs), the image built from ``docker/Dockerfile`` (on ``python:3.11-slim``,
or where no registry serves it on ``docker/base-image.sh``'s stand-in; kept for the next run,
:mod:`tests.containers`), then ``compose up --abort-on-container-exit`` in lockstep.

What the namespace test (``tests/e2e/test_multihost.py``) checks, of the containers: both
stations exit 0 having reached the target with no collision, each station's view equals the
in-process engine (every vehicle, every tick), and each station's run folder and each vehicle
host's tlogs (both links of each of its vehicles, the whole flight) are on the host through
the compose file's bind mount. The same with ``docker/compose.zenohd.yaml`` (the official
router, ``zenohd``, in place of ``qswarm router``) where its image can be pulled. And
``docker/compose.companions.yaml`` (an agent on every vehicle's host, the peers meshed over
TLS, no router) in lockstep: every agent exits 0 at the target with no collision, its view
equal to the engine's, every vehicle's tlogs on the host. Each test skips with a one-line
reason where no container engine can run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.bench.hosts import COMPOSE, compose_commands, compose_hosts
from gcs.bench.layout import STATIONS, LayoutRun
from gcs.sim.engine import fly
from gcs.sim.scenario import load_scenario
from tests.containers import DOCKER, UnavailableError, engine
from tests.e2e.test_companions import AGENTS, COMPANIONS, peer_folders
from tests.e2e.test_multihost import _positions

pytestmark = [pytest.mark.integration, pytest.mark.e2e, pytest.mark.timeout(2400)]
ENV = {"CLOCK": "lockstep"}
UP_S = 900.0  #: longest wait for the flight (compose up) [s]


@pytest.fixture(scope="module")
def docker(tmp_path_factory):
    try:
        with engine(tmp_path_factory.mktemp("dockerd") / "dockerd.log") as found:
            yield found
    except UnavailableError as why:
        pytest.skip(f"no container engine: {why}")


@pytest.fixture(scope="module")
def image(docker) -> str:
    try:
        return docker.project_image()
    except UnavailableError as why:
        pytest.skip(str(why))


def _folder(root: Path, argv: list[str], flag: str) -> Path:
    """Where a service's ``--out``/``--log-dir`` (under the image's /app) is on the host."""
    return root / argv[argv.index(flag) + 1]


def _fly_compose(docker, image: str, folder: Path, files: list[str], env: dict[str, str],
                 stations=STATIONS) -> LayoutRun:
    """``compose up`` of ``docker/FILES`` (the first one's commands, ``env`` their variables):
    each service's log and each of ``stations``' summary."""
    commands = compose_commands(env, DOCKER / files[0])
    with docker.compose(folder, files, image, env) as project:
        project.up(UP_S)
        run = LayoutRun(stations=stations,
                        logs={name: project.logs(name)[-4000:] for name in commands})
        for station in stations:
            summary = _folder(folder, commands[station], "--out") / "summary.json"
            if summary.is_file():
                run.summaries[station] = (json.loads(summary.read_text())
                                          | {"exit": project.exit_code(station)})
    return run


def _tlog(path: Path) -> tuple[float, set[str]]:
    """A tlog's span [s] (first to last stamp) and its message types."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    types, first, last = set(), None, None
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
        first = m._timestamp if first is None else first
        last = m._timestamp
    log.close()
    return (last - first if first is not None else 0.0), types


def _check(folder: Path, run: LayoutRun, path: Path = COMPOSE) -> None:
    """Every station of ``run`` flew to the end and saw the engine's flight; every vehicle's
    tlogs (of the services of ``path`` that run ``qswarm vehicles``) span it."""
    assert run.failure() is None, run.failure()
    commands = compose_commands(ENV, path)
    expected = fly(load_scenario(commands[run.stations[0]][1])).observed[:, :, :3]
    for station in run.stations:
        out = _folder(folder, commands[station], "--out")
        seen = _positions(out / "trajectory.csv")
        assert seen.shape == expected.shape
        assert np.abs(seen - expected).max() < 1e-6, station  # every vehicle, tick (csv 9 digits)
    flight_s = run.summaries[run.stations[0]]["sim_time_s"]
    for host in (name for name, argv in commands.items() if argv[0] == "vehicles"):
        argv = commands[host]
        logs = _folder(folder, argv, "--log-dir")
        for sysid in argv[argv.index("--vehicles") + 1].split(","):
            for link, sent in (("api", "SET_POSITION_TARGET_LOCAL_NED"), ("gcs", "HEARTBEAT")):
                span, types = _tlog(logs / f"sitl-{sysid}-{link}.tlog")
                assert span >= flight_s - 1.0 and sent in types, (host, sysid, link, span, types)


def test_compose_case1_lockstep_equals_the_engine(docker, image, tmp_path):
    run = _fly_compose(docker, image, tmp_path, ["compose.yaml"], ENV)
    _check(tmp_path, run)


def test_compose_with_zenohd_case1_lockstep_equals_the_engine(docker, image, tmp_path):
    # the router image's version: the Zenoh the stations in the image speak
    env = ENV | {"ZENOH_VERSION": docker.package_version(image, "eclipse-zenoh")}
    router = f"eclipse/zenoh:{env['ZENOH_VERSION']}"
    why = docker.pull(router)
    if why is not None:
        pytest.skip(f"{router} cannot be pulled: {why}")
    if docker.compose_command() == ["docker-compose"]:
        pytest.skip("docker/compose.zenohd.yaml needs compose v2 (`!reset`); only "
                    "docker-compose v1 here")
    run = _fly_compose(docker, image, tmp_path, ["compose.yaml", "compose.zenohd.yaml"], env)
    _check(tmp_path, run)


def test_compose_companions_case1_lockstep_equals_the_engine(docker, image, tmp_path):
    hosts = compose_hosts(COMPANIONS)
    folders = peer_folders(tmp_path, list(AGENTS), ",".join(f"DNS:{hosts[a]}" for a in AGENTS))
    # the compose file's own mounts, from the folder its QSWARM_CERTS names
    (certs,) = {folder.parent for folder in folders.values()}
    run = _fly_compose(docker, image, tmp_path, [COMPANIONS.name],
                       ENV | {"QSWARM_CERTS": str(certs)}, AGENTS)
    _check(tmp_path, run, COMPANIONS)

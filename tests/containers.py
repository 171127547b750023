"""A Docker engine for the tests: the daemon, the images and compose, or the one-line reason
why none can run here.

:func:`engine` finds the ``docker`` command and a daemon answering it, starting ``dockerd``
(as root, no iptables rules: storage driver overlay2, else vfs) where none runs and stopping
it again at the end. :meth:`Engine.project_image` builds ``docker/Dockerfile`` once per
content: its tag is a hash of the Dockerfile, what it copies and the base image, so a second
run finds it and builds nothing; the base is ``python:3.11-slim`` where a registry serves it,
else the stand-in ``docker/base-image.sh`` makes from Debian's packages. :meth:`Engine.compose`
runs compose (``docker compose``, else ``docker-compose``) on the repository's compose files
with an override of our own (that image, the run folders bind-mounted from a test folder) and
removes its containers and network afterwards.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import subprocess
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from common.launch import REPO
from gcs.bench.hosts import COMPOSE, stop
from tests.waiting import wait_for

DOCKER = REPO / "docker"
OFFICIAL_BASE = "python:3.11-slim"
STAND_IN_BASE = "qswarm-base:bookworm"  #: docker/base-image.sh's image
IMAGE = "qswarm-test"  #: the project image's name; its tag is a hash of what it is built from
PULL_S = 60.0  #: longest wait for a registry's answer to a pull [s]


class UnavailableError(Exception):
    """No Docker engine, image or compose can be had here; the message says why in a line."""


def _run(argv: Sequence[str], timeout: float = 60.0, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout, **kw)


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "(no output)"


@dataclass
class Engine:
    """A Docker daemon answering the ``docker`` command here."""

    docker: str  #: the docker command
    started: subprocess.Popen | None = None  #: the dockerd this process started, if any
    _compose: list[str] | None = field(default=None, repr=False)

    # ---------------------------------------------------------------- images
    def has_image(self, name: str) -> bool:
        return _run([self.docker, "image", "inspect", name]).returncode == 0

    def image_id(self, name: str) -> str:
        return _run([self.docker, "image", "inspect", "--format", "{{.Id}}", name]).stdout.strip()

    def pull(self, name: str) -> str | None:
        """Pull ``name`` (at most :data:`PULL_S`); None, else why it could not be had."""
        if self.has_image(name):
            return None
        try:
            done = _run([self.docker, "pull", name], timeout=PULL_S)
        except subprocess.TimeoutExpired:
            return f"no answer from a registry within {PULL_S:g} s"
        return None if done.returncode == 0 else _last_line(done.stderr)

    def base_image(self) -> str:
        """``python:3.11-slim`` where a registry serves it, else docker/base-image.sh's
        stand-in (made once, then kept)."""
        if self.pull(OFFICIAL_BASE) is None:
            return OFFICIAL_BASE
        if not self.has_image(STAND_IN_BASE):
            if shutil.which("debootstrap") is None:
                raise UnavailableError(f"{OFFICIAL_BASE} cannot be pulled and there is no "
                                  "debootstrap to make a stand-in (apt-get install debootstrap)")
            done = _run(["sh", str(DOCKER / "base-image.sh"), STAND_IN_BASE], timeout=1200.0)
            if done.returncode != 0:
                raise UnavailableError(f"docker/base-image.sh failed: {_last_line(done.stderr)}")
        return STAND_IN_BASE

    def project_image(self) -> str:
        """``docker/Dockerfile`` built on :meth:`base_image`, tagged by the hash of what it is
        built from; built only when that tag is missing (the other tags of :data:`IMAGE` are
        removed then: one project image on disk)."""
        base = self.base_image()
        tag = f"{IMAGE}:{_build_hash(self.image_id(base))}"
        if self.has_image(tag):
            return tag
        done = _run([self.docker, "build", "--network", "host", "--build-arg", f"BASE={base}",
                     "-f", str(DOCKER / "Dockerfile"), "-t", tag, str(REPO)], timeout=1800.0)
        if done.returncode != 0:
            raise AssertionError(f"docker build failed:\n{done.stdout[-3000:]}{done.stderr}")
        listed = _run([self.docker, "image", "ls", "--format", "{{.Repository}}:{{.Tag}}", IMAGE])
        old = [name for name in listed.stdout.split() if name != tag]
        if old:  # (with their layers no other image uses)
            _run([self.docker, "image", "rm", *old])
        return tag

    # ---------------------------------------------------------------- compose
    def compose_command(self) -> list[str]:
        """``docker compose`` (v2) where it answers, else ``docker-compose`` (v1)."""
        if self._compose is None:
            if _run([self.docker, "compose", "version"]).returncode == 0:
                self._compose = [self.docker, "compose"]
            elif shutil.which("docker-compose"):
                self._compose = ["docker-compose"]
            else:
                raise UnavailableError("no compose: neither `docker compose` nor docker-compose "
                                  "(apt-get install docker-compose)")
        return self._compose

    def package_version(self, image: str, package: str) -> str:
        """The version of the Python distribution ``package`` installed in ``image``."""
        done = _run([self.docker, "run", "--rm", "--network", "none", "--entrypoint", "python",
                     image, "-c", f"import importlib.metadata as m; print(m.version({package!r}))"])
        if done.returncode != 0:
            raise AssertionError(f"{package} in {image}: {_last_line(done.stderr)}")
        return done.stdout.strip()

    @contextlib.contextmanager
    def compose(self, folder: Path, files: Sequence[str], image: str,
                env: Mapping[str, str]) -> Iterator[ComposeProject]:
        """A compose project of ``docker/FILES`` plus an override that runs every service whose
        image is docker/compose.yaml's own from ``image``, with ``/app/runs`` bind-mounted
        from ``folder/runs`` (``env``: the compose file's variables); its containers, network
        and anonymous volumes are removed on exit."""
        runs = folder / "runs"
        runs.mkdir(parents=True, exist_ok=True)
        ours = {spec["image"] for spec in compose_services(COMPOSE).values()}
        images: dict[str, str] = {}
        for name in files:
            images |= {service: spec["image"] for service, spec
                       in compose_services(DOCKER / name).items() if "image" in spec}
        override = {"services": {service: {"image": image, "volumes": [f"{runs}:/app/runs"]}
            for service, used in images.items() if used in ours}}
        path = folder / "compose.override.yaml"
        path.write_text(yaml.safe_dump(override))
        argv = [*self.compose_command(), "--project-name", f"qswarm-test-{os.getpid()}"]
        for name in [*(DOCKER / f for f in files), path]:
            argv += ["-f", str(name)]
        project = ComposeProject(self, argv, folder, {**os.environ, **env})
        try:
            yield project
        finally:
            _run([*argv, "down", "--volumes", "--remove-orphans"], timeout=120.0,
                 env=project.env)


class ComposeLoader(yaml.SafeLoader):
    """YAML with compose's ``!reset`` tag (an override that clears a merged value)."""


ComposeLoader.add_constructor("!reset", lambda loader, node: "!reset")


def compose_services(path: Path) -> dict:
    """The ``services`` of a compose file, ``${NAME:-default}`` left as written."""
    return yaml.load(path.read_text(), Loader=ComposeLoader)["services"]


@dataclass
class ComposeProject:
    """One compose project (:meth:`Engine.compose`)."""

    engine: Engine
    argv: list[str]  #: the compose command with its project name and files
    folder: Path
    env: dict[str, str]

    def up(self, timeout_s: float) -> str:
        """``up --abort-on-container-exit`` with the images as they are (no build); its
        output (also in ``FOLDER/compose.log``)."""
        log = self.folder / "compose.log"
        with log.open("w") as out:
            subprocess.run([*self.argv, "up", "--no-build", "--abort-on-container-exit"],
                           stdout=out, stderr=subprocess.STDOUT, env=self.env,
                           timeout=timeout_s, check=False)
        return log.read_text()

    def exit_code(self, service: str) -> int | None:
        """``service``'s container's exit code (None: it has none, or still runs)."""
        ids = _run([*self.argv, "ps", "-q", service], env=self.env).stdout.split()
        if not ids:
            return None
        state = json.loads(_run([self.engine.docker, "inspect", "--format",
                                 "{{json .State}}", ids[0]]).stdout)
        return None if state["Running"] else state["ExitCode"]

    def logs(self, service: str) -> str:
        return _run([*self.argv, "logs", "--no-color", service], env=self.env).stdout


def _build_hash(base_id: str) -> str:
    """Hash of docker/Dockerfile, every file it copies (less .dockerignore's caches) and the
    base image's id: the project image's tag."""
    digest = hashlib.sha256(base_id.encode())
    dockerfile = DOCKER / "Dockerfile"
    digest.update(dockerfile.read_bytes())
    sources = [s for line in dockerfile.read_text().splitlines() if line.startswith("COPY ")
               for s in line.split()[1:-1]]
    for source in sources:
        root = REPO / source
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for path in files:
            if "__pycache__" in path.parts or any(p.endswith(".egg-info") for p in path.parts):
                continue
            digest.update(str(path.relative_to(REPO)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


DOCKERD_FLAGS = ["--iptables=false", "--ip-forward=false", "--ip-masq=false"]
DOCKERD_START_S = 60.0  #: longest wait for a started dockerd to answer [s]


@contextlib.contextmanager
def engine(log: Path) -> Iterator[Engine]:
    """A Docker engine: the running daemon, else a ``dockerd`` started here (its log in
    ``log``; stopped on exit). :class:`UnavailableError` says why there is none."""
    docker = shutil.which("docker")
    if docker is None:
        raise UnavailableError("no docker command (apt-get install docker.io)")
    def answers() -> bool:
        return _run([docker, "info"], timeout=30.0).returncode == 0

    if answers():
        yield Engine(docker)
        return
    if shutil.which("dockerd") is None:
        raise UnavailableError(f"no Docker daemon answers and no dockerd to start: "
                          f"{_last_line(_run([docker, 'info']).stderr)}")
    if os.geteuid() != 0:
        raise UnavailableError("no Docker daemon answers and starting dockerd needs root")
    proc = None
    for driver in ("overlay2", "vfs"):
        with log.open("a") as out:
            proc = subprocess.Popen(["dockerd", f"--storage-driver={driver}", *DOCKERD_FLAGS],
                                    stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        if wait_for(lambda p=proc: answers() or p.poll() is not None, DOCKERD_START_S, 0.5) \
                and proc.poll() is None:
            break
        stop(proc, 20.0)
        proc = None
    if proc is None:
        raise UnavailableError(f"dockerd did not start: {_last_line(log.read_text())}")
    try:
        yield Engine(docker, started=proc)
    finally:
        stop(proc, 30.0)

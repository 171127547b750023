"""Several hosts on one machine: Linux network namespaces on one virtual bridge, running the
compose layout's commands with real addresses.

``docker/compose.yaml`` is the one description of the multi-host layout (a Zenoh router, two
vehicle hosts, two ground stations). Where a Docker engine runs, compose starts it as
containers; here :class:`VirtualHosts` starts the same commands, each in a network namespace
of its own whose ``/etc/hosts`` maps the compose service names to the namespaces' addresses,
so ``--api-host gcs-a`` and ``tcp/router:7447`` resolve as they do on a Docker network. The
tests (``tests/e2e/test_multihost.py``) and ``qswarm bench swarm``'s multi-host rows use it.
``docker/compose.companions.yaml`` (an agent on every vehicle's host, no router) is read the
same way; :func:`compose_hosts` says which services share a host's namespace. Needs root
(``ip netns``); :func:`unavailable` says why not where it cannot run.
"""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "docker" / "compose.yaml"
#: The compose file's name for the Docker host (QGroundControl's machine).
DOCKER_HOST = "host.docker.internal"
_INSTANCES = itertools.count()
_VARIABLE = re.compile(r"\$\{(\w+)(?::-([^}]*))?\}")


def compose_commands(env: Mapping[str, str] | None = None,
                     path: Path = COMPOSE) -> dict[str, list[str]]:
    """Each compose service's ``qswarm`` arguments, ``${NAME:-default}`` substituted from
    ``env`` (else the default)."""
    env = env or {}
    services = yaml.safe_load(path.read_text())["services"]

    def substitute(arg: str) -> str:
        return _VARIABLE.sub(lambda m: env.get(m[1], m[2] or ""), str(arg))

    return {name: [substitute(a) for a in spec["command"]] for name, spec in services.items()}


def compose_hosts(path: Path = COMPOSE) -> dict[str, str]:
    """The host (network namespace) of each compose service: the service whose network it
    shares (``network_mode: service:NAME``), else its own."""
    services = yaml.safe_load(path.read_text())["services"]
    out = {}
    for name, spec in services.items():
        mode = str(spec.get("network_mode", ""))
        out[name] = mode.removeprefix("service:") if mode.startswith("service:") else name
    return out


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    probe = f"qsprobe{os.getpid() % 100000}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class VirtualHosts:
    """Network namespaces ``hosts`` on one bridge, each with one address of ``subnet`` (the
    bridge, i.e. this machine, is :data:`DOCKER_HOST` at the first address); every host knows
    the others by name. Use as a context manager: namespaces, bridge, their ``/etc/netns``
    files and every process started with :meth:`start` are removed on exit."""

    def __init__(self, hosts: Sequence[str], subnet: str | None = None) -> None:
        self.names = list(hosts)
        instance = next(_INSTANCES)
        # names and subnet of their own: one after the other in a process (a deleted
        # namespace's links may linger a moment) and beside another process's hosts
        tag = (os.getpid() * 8 + instance) % 100000
        net = ipaddress.ip_network(subnet or f"10.213.{tag % 250}.0/24")
        addresses = [str(a) for a in net.hosts()]
        self.prefix = net.prefixlen
        self.bridge_address = addresses[0]
        self.addresses = dict(zip(self.names, addresses[1:], strict=False))
        self._bridge = f"qsb{tag}"
        self._ns = {name: f"qs{tag}-{i}" for i, name in enumerate(self.names)}
        self._procs: list[subprocess.Popen] = []
        self._made: list[list[str]] = []  # undo commands, run in reverse order

    # ---------------------------------------------------------------- set-up
    def __enter__(self) -> VirtualHosts:
        try:
            self._ip("link", "add", self._bridge, "type", "bridge")
            self._made.append(["ip", "link", "del", self._bridge])
            self._ip("addr", "add", f"{self.bridge_address}/{self.prefix}", "dev", self._bridge)
            self._ip("link", "set", self._bridge, "up")
            hosts_file = "".join(f"{a} {n}\n" for n, a in self.addresses.items())
            hosts_file = f"127.0.0.1 localhost\n{self.bridge_address} {DOCKER_HOST}\n" + hosts_file
            for i, (name, ns) in enumerate(self._ns.items()):
                self._ip("netns", "add", ns)
                self._made.append(["ip", "netns", "del", ns])
                etc = Path("/etc/netns") / ns
                etc.mkdir(parents=True, exist_ok=True)
                self._made.append(["rm", "-rf", str(etc)])
                (etc / "hosts").write_text(hosts_file)
                inside, outside = f"qv{ns[2:]}", f"qw{ns[2:]}"
                if len(outside) > 15:  # interface names are at most 15 characters
                    inside, outside = f"qv{i}x{ns[2:7]}", f"qw{i}x{ns[2:7]}"
                self._ip("link", "add", inside, "type", "veth", "peer", "name", outside)
                self._made.append(["ip", "link", "del", outside])  # (both ends, at once)
                self._ip("link", "set", inside, "netns", ns)
                self._ip("link", "set", outside, "master", self._bridge)
                self._ip("link", "set", outside, "up")
                run = ["ip", "netns", "exec", ns, "ip"]
                self._run([*run, "addr", "add", f"{self.addresses[name]}/{self.prefix}",
                           "dev", inside])
                self._run([*run, "link", "set", inside, "up"])
                self._run([*run, "link", "set", "lo", "up"])
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *_exc) -> None:
        for proc in self._procs:
            stop(proc)
        self._procs.clear()
        for undo in reversed(self._made):
            subprocess.run(undo, capture_output=True)
        self._made.clear()

    @staticmethod
    def _run(argv: list[str]) -> None:
        done = subprocess.run(argv, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip()}")

    def _ip(self, *args: str) -> None:
        self._run(["ip", *args])

    # ---------------------------------------------------------------- processes
    def start(self, host: str, argv: Sequence[str], **popen) -> subprocess.Popen:
        """Start ``argv`` in ``host``'s namespace (``popen``: :class:`subprocess.Popen`'s
        keywords); stopped on exit if it still runs."""
        proc = subprocess.Popen(["ip", "netns", "exec", self._ns[host], *argv], **popen)
        self._procs.append(proc)
        return proc

    def qswarm(self, host: str, args: Sequence[str], **popen) -> subprocess.Popen:
        """``qswarm ARGS`` (this interpreter, ``python -m gcs``) in ``host``'s namespace."""
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **popen.pop("env", {})}
        return self.start(host, [sys.executable, "-m", "gcs", *args], env=env, **popen)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; its exit code."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode

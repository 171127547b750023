"""Start SITL vehicle processes and pick free local ports (tests, benchmarks, launchers).

:func:`sitl_process` is a context manager over one ``qswarm sitl`` child that is always
stopped on exit (SIGTERM, then SIGKILL after 3 s); ports come from the OS
(:func:`free_udp_port`, :func:`free_tcp_port`) so parallel runs never collide. The fixed PX4
convention's ports (:data:`API_BASE_PORT` + instance, :data:`GCS_PORT`) are here, for the
vehicle's defaults and the ground station's; its sysid (instance + 1) is :mod:`sitl.app`'s.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Collection, Iterator
from pathlib import Path

from common.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]

API_BASE_PORT = 14540  #: API link remote port = API_BASE_PORT + instance (PX4 convention)
GCS_PORT = 14550  #: ground-control link remote port, shared by all vehicles


def free_udp_port() -> int:
    """A UDP port the OS just handed out (bind port 0, then release it)."""
    return free_udp_ports(1)[0]


def free_udp_ports(n: int, exclude: Collection[int] = ()) -> list[int]:
    """``n`` distinct UDP ports, none in ``exclude`` (released on return: see
    :func:`reserve_udp_ports` to keep them from other sockets of this host meanwhile)."""
    sockets = reserve_udp_ports(n, exclude)
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def reserve_udp_ports(n: int, exclude: Collection[int] = ()) -> list[socket.socket]:
    """``n`` bound UDP sockets on distinct ports, none in ``exclude``: hold them while child
    processes start (their own sockets could otherwise take a chosen port) and close each
    just before the port is bound for real."""
    sockets: list[socket.socket] = []
    try:
        while len(sockets) < n:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            if s.getsockname()[1] in exclude:
                s.close()
                continue
            sockets.append(s)
    except BaseException:
        for s in sockets:
            s.close()
        raise
    return sockets


def port_is_free(port: int, kind: int = socket.SOCK_DGRAM) -> bool:
    """Whether no socket of this host holds ``port`` on loopback, UDP (``SOCK_DGRAM``) or TCP
    (``SOCK_STREAM``): binding it works (nothing connects to a TCP listener)."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_tcp_port() -> int:
    """A TCP port the OS just handed out (bind port 0, then release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def sitl_process(api_port: int, gcs_port: int, *extra: str, sysid: int = 1,
                 instance: int = 0, log_dir: str | None = None,
                 env: dict | None = None) -> Iterator[subprocess.Popen]:
    """Start ``qswarm sitl`` sending to the given local UDP ports; always stopped at exit.

    ``extra`` are more command-line arguments (e.g. ``"--clock", "lockstep"``).
    """
    args = ["--api-url", f"udpout:127.0.0.1:{api_port}",
            "--gcs-url", f"udpout:127.0.0.1:{gcs_port}", *extra]
    if log_dir:
        args += ["--log-dir", log_dir]
    with sitl_command(args, sysid=sysid, instance=instance, env=env) as proc:
        yield proc


@contextlib.contextmanager
def sitl_command(args: list[str], *, sysid: int = 1, instance: int = 0,
                 env: dict | None = None) -> Iterator[subprocess.Popen]:
    """Start ``qswarm sitl --instance I --sysid S *args`` (this interpreter's ``python -m gcs``);
    stopped at exit (SIGTERM, then SIGKILL after 3 s, then waited for), and by itself if this
    process dies first (``--exit-with-parent``)."""
    cmd = [sys.executable, "-m", "gcs", "sitl", "--instance", str(instance), "--sysid", str(sysid),
           "--exit-with-parent", *args]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env or os.environ.copy(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()  # (SIGKILL always ends it; an overloaded machine may take > 3 s)
        if proc.stderr:
            proc.stderr.close()


def refuse_taken_port(url: str) -> None:
    """A ``udpin:``/``udp:`` link's port must be free: pymavlink binds it with SO_REUSEADDR,
    which on Linux lets a second process (a second station on the same vehicles) share it
    silently. A bind without it fails at once where any socket holds the port: a
    :class:`~common.errors.ConfigError` (one line, exit 2)."""
    kind, _, where = url.partition(":")
    host, _, port = where.rpartition(":")
    if kind not in ("udpin", "udp") or not port.isdigit() or int(port) == 0:
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", int(port)))
    except OSError as exc:
        if exc.errno != errno.EADDRINUSE:
            raise
        raise ConfigError(url, "(port)", f"UDP port {port} is held by {_holder(int(port))} "
                          "(a second station on the same vehicles?)") from None
    finally:
        probe.close()


def _holder(port: int) -> str:
    """Which process holds UDP ``port`` (Linux ``/proc``), in words."""
    inodes = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            if len(fields) > 9 and int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{fields[9]}]")
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) in inodes for fd in (proc / "fd").iterdir()):
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
                return f"process {proc.name} ({cmd[:80]})"
        except OSError:
            continue
    return "another process"

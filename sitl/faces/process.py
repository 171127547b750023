"""What every face process shares: its command line, its stop signals, its listening socket
and the file of the true trajectory."""

from __future__ import annotations

import argparse
import signal
import socket
import sys
from collections.abc import Callable

from common.errors import ConfigError

TRAJECTORY_HZ = 50.0  #: --trajectory rows per second of sim time


def parser(prog: str, doc: str, port_help: str) -> argparse.ArgumentParser:
    """The arguments every face takes (more are added by the face)."""
    p = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    a = p.add_argument
    a("--instance", type=int, default=0, help=f"the firmware's instance ({port_help})")
    a("--port", type=int, default=None, help=f"port to listen on (default {port_help})")
    a("--vehicle", default="qdrone", help="vehicle config name or path (configs/vehicle/)")
    a("--heading-deg", type=float, default=0.0, help="initial heading [deg from north]")
    a("--trajectory", default=None, metavar="FILE",
      help="write the true position (t,x,y,z: ENU [m] from home) here at 50 Hz")
    return p


def main(p: argparse.ArgumentParser, run: Callable[[argparse.Namespace], int],
         argv: list[str] | None) -> int:
    """Parse ``argv`` and ``run``: a :class:`ConfigError` is one line and exit code 2."""
    args = p.parse_args(argv)
    try:
        return run(args)
    except ConfigError as exc:
        print(f"{p.prog}: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130


def listen(kind: int, port: int) -> socket.socket:
    """A socket of ``kind`` (``SOCK_DGRAM``, ``SOCK_STREAM``: listening) bound to loopback
    ``port``; :class:`ConfigError` if it cannot be."""
    if not 0 < port < 65536:
        raise ConfigError("--port/--instance", str(port), "gives no port (1..65535)")
    sock = socket.socket(socket.AF_INET, kind)
    if kind == socket.SOCK_STREAM:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        raise ConfigError("--port", str(port), f"cannot listen there: {exc.strerror}") from None
    if kind == socket.SOCK_STREAM:
        sock.listen(1)
    return sock


def stop_on_signals() -> list:
    """A list that SIGINT and SIGTERM append to (the face's loop stops when it is not empty)."""
    stop: list = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    return stop


class Trajectory:
    """``--trajectory``: ``t,x,y,z`` of the true state every :data:`TRAJECTORY_HZ` th of a
    second of sim time, each line written out at once (nothing without a file)."""

    def __init__(self, path: str | None) -> None:
        self.file = open(path, "w", buffering=1) if path else None  # noqa: SIM115 (close())
        self.next_s = 0.0

    def add(self, t_s: float, s) -> None:
        if self.file is None or t_s < self.next_s:
            return
        self.file.write(f"{t_s:.3f},{s[0]:.4f},{s[1]:.4f},{s[2]:.4f}\n")
        self.next_s = t_s + 1.0 / TRAJECTORY_HZ - 1e-9

    def close(self) -> None:
        if self.file is not None:
            self.file.close()

"""A serial cable for the tests: two pseudo-terminals joined like a null modem.

Run as a script, it opens two pseudo-terminal pairs, sets both terminal ends raw, prints their
paths on one line and then copies every byte written to one terminal to the other, both ways
(as ``socat pty,raw,echo=0 pty,raw,echo=0`` does), until it is stopped. Each side of a test
opens its terminal as a real serial port (pymavlink's ``mavserial`` through pyserial,
ArduPilot's ``uart:`` driver). :func:`null_modem` runs it as its own process.

With ``--tcp PORT`` it joins a TCP client to one terminal instead (as ``socat
tcp-listen:PORT pty,raw,echo=0`` does): it listens on loopback ``PORT``, prints the
terminal's path once listening, and copies bytes between the terminal and the client
connected at the time; what the terminal's side writes while no client is connected is lost,
as on a serial line nobody listens to. :func:`tcp_to_serial` runs it as its own process.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import subprocess
import sys
import tty
from collections.abc import Iterator


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _relay() -> None:
    """Open the two terminals, print their paths, copy bytes between them forever."""
    masters, names = [], []
    for _ in range(2):
        master, slave = os.openpty()
        tty.setraw(slave)  # (kept open: the master never reads EIO when a side closes)
        masters.append(master)
        names.append(os.ttyname(slave))
    print(" ".join(names), flush=True)
    other = {masters[0]: masters[1], masters[1]: masters[0]}
    while True:
        readable, _, _ = select.select(masters, [], [])
        for fd in readable:
            _write_all(other[fd], os.read(fd, 65536))


def _tcp_relay(port: int) -> None:
    """Listen on ``port``, open one terminal, print its path, copy bytes between the terminal
    and the connected client forever."""
    master, slave = os.openpty()
    tty.setraw(slave)  # (kept open, as in _relay)
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", port))
    server.listen(1)
    print(os.ttyname(slave), flush=True)
    client: socket.socket | None = None
    while True:
        readable, _, _ = select.select([master, client or server], [], [])
        if master in readable:
            data = os.read(master, 65536)
            if client is not None:
                with contextlib.suppress(OSError):
                    client.sendall(data)
        if client is None and server in readable:
            client, _ = server.accept()
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        elif client is not None and client in readable:
            try:
                data = client.recv(65536)
            except OSError:
                data = b""
            if not data:
                client.close()
                client = None
                continue
            _write_all(master, data)


@contextlib.contextmanager
def _relay_process(*args: str) -> Iterator[list[str]]:
    """This script run with ``args``; the paths it prints; stopped at exit."""
    proc = subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True)
    try:
        yield proc.stdout.readline().split()
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


@contextlib.contextmanager
def tcp_to_serial(port: int) -> Iterator[str]:
    """The path of a terminal joined to whatever TCP client connects to loopback ``port``
    (module docstring), listening when this yields; the relay stops at exit."""
    with _relay_process("--tcp", str(port)) as paths:
        (path,) = paths
        yield path


@contextlib.contextmanager
def null_modem() -> Iterator[tuple[str, str]]:
    """The paths of two joined terminals (module docstring); the relay stops at exit."""
    with _relay_process() as (a, b):
        yield a, b


if __name__ == "__main__":
    if sys.argv[1:2] == ["--tcp"]:
        _tcp_relay(int(sys.argv[2]))
    else:
        _relay()

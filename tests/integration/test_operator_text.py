"""Operator text names no Python class: a vehicle link's reset, a study point whose Dask
worker died, and the held-signal line of :mod:`common.stopping`, which starts a line of its
own on a terminal showing a progress line."""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import dask
import distributed  # noqa: F401 (its config defaults in place before one is set below)
import pytest

from gcs.mavlink.client import VehicleLink
from gcs.mavlink.watch import RESET
from gcs.sim.runner import Point, run_points

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]


def test_a_reset_tcp_link_says_connection_lost_in_words():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    with server, VehicleLink(f"tcp:127.0.0.1:{server.getsockname()[1]}", sysid=1,
                             wait=False) as link:
        peer, _ = server.accept()
        peer.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        peer.close()  # (linger 0: the close resets the connection)
        events, deadline = [], time.monotonic() + 5.0
        while not events and time.monotonic() < deadline:
            link.poll(0.05)
            events = link.events()
    assert [e.kind for e in events] == [RESET]
    assert events[0].text == "connection lost: Connection reset by peer"


def test_a_point_whose_worker_died_is_recorded_in_words():
    def die(_point: Point) -> dict:
        os._exit(1)

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        got = run_points([Point(0, "case1_big_obstacle")], scheduler="local", workers=1,
                         fly=die)
    error = got[0]["error"]
    assert error.startswith("lost with the Dask worker flying it: ") and "Error" not in error
    assert "KilledWorker" not in error


_HELD = """
import os, signal, sys, time
from common import stopping
stopping.install()
sys.stderr.write("\\r  sim     1.0 s   leader to target   700.0 m ")
sys.stderr.flush()
try:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(10.0)
except KeyboardInterrupt:
    os.kill(os.getpid(), signal.SIGINT)  # held: said in one line
    time.sleep(0.1)
"""


def test_the_held_signal_line_starts_a_line_of_its_own_on_a_terminal():
    main, terminal = os.openpty()
    proc = subprocess.Popen([sys.executable, "-c", _HELD], stdin=subprocess.DEVNULL,
                            stdout=terminal, stderr=terminal,
                            env=os.environ | {"PYTHONPATH": str(REPO)})
    os.close(terminal)
    out = b""
    try:
        while chunk := os.read(main, 4096):
            out += chunk
    except OSError:  # (EIO: the process is gone and the terminal closed)
        pass
    finally:
        os.close(main)
    assert proc.wait(timeout=10.0) == 0
    text = out.decode()
    assert "700.0 m \r\x1b[Kqswarm: stopping: the run folder is being written" in text, text

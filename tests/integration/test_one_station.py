"""One station per vehicle: a second station started on the ports the first holds is refused
at once, in one line naming the port and the process that holds it."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from common.launch import REPO, free_udp_port

pytestmark = pytest.mark.integration


def _held(port: int) -> bool:
    """Whether some socket holds UDP ``port`` (a bind without SO_REUSEADDR fails)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", port))
    except OSError:
        return True
    finally:
        probe.close()
    return False


def test_a_second_station_on_the_same_vehicle_ports_is_refused_in_one_line(tmp_path):
    port = free_udp_port()
    args = [sys.executable, "-m", "gcs", "gcs", "case1_big_obstacle", "--vehicles", "1",
            "--quiet", "--no-plots", "--connect", f"1=udpin:127.0.0.1:{port}"]
    first = subprocess.Popen([*args, "--out", str(tmp_path / "a")], cwd=REPO,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _held(port):  # the first station waits for its vehicle on the port
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first station never bound its port"
            time.sleep(0.05)
        second = subprocess.run([*args, "--out", str(tmp_path / "b")], cwd=REPO,
                                capture_output=True, text=True, timeout=60)
        assert first.poll() is None  # the first one is not disturbed
    finally:
        first.kill()
        first.communicate()
    assert second.returncode == 2, second.stderr
    lines = [line for line in second.stderr.splitlines() if line.startswith("qswarm:")]
    assert len(lines) == 1, second.stderr
    assert f"UDP port {port} is held by process {first.pid}" in lines[0], lines
    assert "Traceback" not in second.stderr

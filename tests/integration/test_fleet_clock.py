"""The fleet clock between the station (:class:`gcs.station.fleet.FaceClocks`) and a face
(:class:`sitl.faces.process.FleetClock`) over loopback UDP: a face's loop, stepping its sim
time 4 ms at a time as a face does, runs free until the station holds it, then delivers
exactly up to each grant and no further; a firmware that exits before the hold is a one-line
LinkError (the fleet's time 0 needs every face), one that exits later is gone (its vehicle
lost) and no longer granted."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.launch import free_udp_port
from gcs.mavlink.errors import LinkError
from gcs.sim.scenario import load_scenario
from gcs.station.firmware import FirmwareVehicle
from gcs.station.fleet import FaceClocks
from sitl.faces.process import FleetClock, Pace
from tests.waiting import wait_until

pytestmark = pytest.mark.integration
STEP_US = 4000  #: the face's step (PX4's IMU period)
RES = load_scenario("case1_big_obstacle")  #: (the clocks take the outer-loop period from it)


def _face(port: int, stop: list, delivered: list) -> threading.Thread:
    """A face's loop in a thread: before delivering each time, it asks the clock."""
    clock = FleetClock(port, Pace(None), stop)

    def run() -> None:
        t_us = 0
        try:
            while not stop:
                t_us += STEP_US
                clock.wait(t_us / 1e6)
                delivered.append(t_us)
        finally:
            clock.close()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _last(delivered: list) -> int:
    return delivered[-1] if delivered else 0


def _firmware(tmp_path: Path) -> FirmwareVehicle:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    return FirmwareVehicle(1, proc, tmp_path, tmp_path / "trajectory.csv", "fw.log")


def test_a_held_face_delivers_exactly_to_each_grant(tmp_path: Path):
    port, stop, delivered = free_udp_port(), [], []
    firmware = _firmware(tmp_path)
    face = _face(port, stop, delivered)
    try:
        with FaceClocks({1: port}, [firmware], RES) as clocks:
            base = clocks.hold(10.0)[1]  # (0 if the face is held before its first step)
            assert base >= 0 and base % STEP_US == 0
            wait_until(lambda: _last(delivered) == base, 5.0, "the face at the held time")
            time.sleep(0.2)  # (a held face must not move meanwhile)
            assert _last(delivered) == base
            for k in (1, 2, 7):
                clocks.run_until(k * 100_000, 10.0)
                wait_until(lambda k=k: _last(delivered) == base + k * 100_000, 5.0,
                           f"the face at grant {k}")
                time.sleep(0.05)  # (and no further)
                assert _last(delivered) == base + k * 100_000
    finally:
        stop.append(1)
        face.join(5.0)
        firmware.proc.kill()
        firmware.proc.wait()


def test_a_firmware_that_exits_after_the_hold_is_gone_and_no_longer_granted(tmp_path: Path):
    port, stop, delivered = free_udp_port(), [], []
    firmware = _firmware(tmp_path)
    face = _face(port, stop, delivered)
    try:
        with FaceClocks({1: port}, [firmware], RES) as clocks:
            base = clocks.hold(10.0)[1]
            firmware.proc.kill()
            firmware.proc.wait()
            clocks.run_until(100_000, 10.0)  # (no LinkError: the others would fly on)
            assert list(clocks.gone) == [1] and "the firmware exited" in clocks.gone[1]
            clocks.run_until(200_000, 0.5)  # not granted, nothing waited for
            assert _last(delivered) == base
    finally:
        stop.append(1)
        face.join(5.0)


def test_a_firmware_exited_before_the_hold_ends_the_lockstep(tmp_path: Path):
    port, stop, delivered = free_udp_port(), [], []
    firmware = _firmware(tmp_path)
    firmware.proc.kill()
    firmware.proc.wait()
    face = _face(port, stop, delivered)
    try:
        with FaceClocks({1: port}, [firmware], RES) as clocks, \
                pytest.raises(LinkError, match="vehicle 1: the firmware exited"):
            clocks.hold(10.0)
    finally:
        stop.append(1)
        face.join(5.0)

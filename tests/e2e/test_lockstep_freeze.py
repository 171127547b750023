"""A lockstep vehicle frozen mid-flight (SIGSTOP) where the station does not own its process:
``qswarm vehicles`` plus ``qswarm gcs``, the layout of several hosts and of the compose file.

* frozen for 3 s and resumed: it is waited for, nobody is lost and the station flies the
  in-process engine's trajectory to the bit;
* frozen past ``--lockstep-lost-after`` (12 s, longer than any per-tick wait of a station):
  that vehicle alone is lost, on the station that flies it and on the other one, and the others
  reach the target; the same where the station owns the vehicle processes (``qswarm run``'s
  :func:`gcs.station.launcher.fly_sitl`) and the frozen one is still running.

"Mid-flight" is the frozen vehicle's own sim time, read from its ground-control link
(``time_boot_ms`` counts sim time in lockstep).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import time
from contextlib import ExitStack, contextmanager, suppress
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import REPO, free_tcp_port, free_udp_port, free_udp_ports
from gcs.sim.engine import fly
from gcs.sim.scenario import load_scenario
from gcs.station.launcher import fly_sitl
from gcs.station.options import Options
from tests.e2e.test_faults import SHORT, assert_completed_without, qswarm
from tests.e2e.test_faults import vehicle_pid as own_vehicle_pid
from tests.e2e.test_multihost import _positions

pytestmark = [pytest.mark.integration, pytest.mark.e2e]
SCENARIO = "case1_big_obstacle"
FROZEN = 3  #: the vehicle frozen (a follower; vehicle 5 follows it)
FREEZE_AT_S = 20.0  #: its sim time when it is frozen: past take-off, cruising [s]


class SimClock:
    """The vehicles' sim time, read from their ground-control links on a socket of ours."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def wait_past(self, sysid: int, t_s: float, timeout_s: float) -> None:
        """Return once vehicle ``sysid`` has sent a message stamped ``t_s`` or later."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                break
            for msg in self.parser.parse_buffer(data) or []:
                if (msg.get_srcSystem() == sysid and hasattr(msg, "time_boot_ms")
                        and msg.time_boot_ms >= t_s * 1000.0):
                    return
        raise AssertionError(f"vehicle {sysid} did not reach sim {t_s} s in {timeout_s} s")


def waited_s(cause: str) -> float:
    """How long a vehicle lost for silence was waited for, from its loss's cause."""
    found = re.fullmatch(r"no answer to the tick grant for ([0-9.]+) s", cause)
    assert found is not None, cause
    return float(found[1])


def vehicle_pid(parent: int, sysid: int) -> int:
    """The pid of ``qswarm vehicles`` ``parent``'s ``qswarm sitl`` of system ``sysid``."""
    for task in os.listdir(f"/proc/{parent}/task"):
        for child in Path(f"/proc/{parent}/task/{task}/children").read_text().split():
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            if b"--sysid" in cmd and cmd[cmd.index(b"--sysid") + 1] == str(sysid).encode():
                return int(child)
    raise LookupError(f"no vehicle {sysid} under {parent}")


@contextmanager
def layout(tmp_path: Path, stations: dict[str, str], extra: list[str]):
    """``qswarm vehicles`` with every vehicle of the short mission and one ``qswarm gcs`` per
    item of ``stations`` (name: its ``--vehicles``; the first listens for the others' Zenoh
    sessions), each with ``extra``; yields the vehicles' process, the stations' processes by
    name (stderr in ``tmp_path/NAME.log``) and the sim clock. Everything is stopped at exit."""
    clock = SimClock()
    ports = free_udp_ports(5)
    zenoh_port = free_tcp_port()
    overrides = [arg for item in SHORT for arg in ("--set", item)]
    with ExitStack() as stack:
        stack.callback(clock.sock.close)
        vehicles = subprocess.Popen(
            qswarm("vehicles", SCENARIO, *overrides, "--clock", "lockstep",
                   "--gcs-url", f"udpout:127.0.0.1:{clock.port}",
                   *[f"--api-url={s}=udpout:127.0.0.1:{p}" for s, p in enumerate(ports, 1)]),
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        stack.callback(_stop, vehicles)
        procs = {}
        for k, (name, own) in enumerate(stations.items()):
            zenoh = ["--zenoh-listen" if k == 0 else "--zenoh-connect",
                     f"tcp/127.0.0.1:{zenoh_port}"]
            connect = [f"--connect={s}=udpin:127.0.0.1:{ports[s - 1]}"
                       for s in map(int, own.split(","))]
            log = stack.enter_context((tmp_path / f"{name}.log").open("w"))
            procs[name] = subprocess.Popen(
                qswarm("gcs", SCENARIO, *overrides, "--clock", "lockstep", "--vehicles", own,
                       "--quiet", "--no-plots", "--out", str(tmp_path / name),
                       "--swarm", f"freeze-{os.getpid()}", *zenoh, *connect, *extra),
                cwd=REPO, stdout=subprocess.DEVNULL, stderr=log)
            stack.callback(_stop, procs[name])
        yield vehicles, procs, clock


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.1)


def _summary(tmp_path: Path, name: str, proc: subprocess.Popen) -> dict:
    proc.wait(90.0)
    log = (tmp_path / f"{name}.log").read_text()
    assert proc.returncode == 0, log
    return json.loads((tmp_path / name / "summary.json").read_text())


def test_a_vehicle_frozen_for_3_s_is_waited_for_and_the_run_equals_the_engine(tmp_path):
    engine = fly(load_scenario(SCENARIO, SHORT))
    with layout(tmp_path, {"gcs": "1,2,3,4,5"}, []) as (vehicles, procs, clock):
        clock.wait_past(FROZEN, FREEZE_AT_S, 90.0)
        pid = vehicle_pid(vehicles.pid, FROZEN)
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(3.0)  # (the freeze itself, the fault under test)
            assert procs["gcs"].poll() is None  # the station waited: the flight is not over
        finally:
            os.kill(pid, signal.SIGCONT)
        summary = _summary(tmp_path, "gcs", procs["gcs"])
    assert summary["lost_vehicles"] == [], summary["lost_vehicles"]
    assert summary["reached_target"]
    seen = _positions(tmp_path / "gcs" / "trajectory.csv")
    expected = engine.observed[:, :, :3]
    assert seen.shape == expected.shape
    assert np.abs(seen - expected).max() < 1e-6  # every vehicle, every tick (csv: 9 digits)


def test_a_freeze_past_the_bound_loses_that_vehicle_and_the_others_fly_on(tmp_path):
    bound_s = 12.0  # (longer than the per-tick wait a station had for a vehicle or a state)
    stations = {"gcs-a": "1,2,3", "gcs-b": "4,5"}
    with layout(tmp_path, stations, ["--lockstep-lost-after", str(bound_s)]) as (
            vehicles, procs, clock):
        clock.wait_past(FROZEN, FREEZE_AT_S, 90.0)
        pid = vehicle_pid(vehicles.pid, FROZEN)
        os.kill(pid, signal.SIGSTOP)
        try:
            _wait_for(lambda: f"vehicle {FROZEN} lost" in (tmp_path / "gcs-a.log").read_text()
                      or procs["gcs-a"].poll() is not None, 3 * bound_s + 30.0,
                      f"vehicle {FROZEN} never declared lost")
        finally:
            os.kill(pid, signal.SIGCONT)  # (resumed after its loss: it flies no more)
        summaries = {name: _summary(tmp_path, name, procs[name]) for name in stations}
    for name, summary in summaries.items():
        lost = summary["lost_vehicles"]
        assert [loss["sysid"] for loss in lost] == [FROZEN], (name, lost)
        assert summary["reached_target"] and summary["collisions"] == 0, (name, summary)
        assert lost[0]["t_s"] >= FREEZE_AT_S
    (a,), (b,) = (summaries[name]["lost_vehicles"] for name in stations)
    assert a["t_s"] == b["t_s"]  # at the same tick on both stations
    assert waited_s(a["cause"]) >= bound_s
    assert b["cause"] == "declared lost by its station"


def test_an_owned_vehicle_frozen_past_the_bound_is_lost_and_the_others_fly_on():
    """``qswarm run``'s layout: the station started the processes and sees the frozen one
    running; past the bound it is lost all the same, the mission goes on without it."""
    bound_s = 12.0
    res = load_scenario(SCENARIO, SHORT)
    frozen: list[int] = []

    def progress(t_s: float, _distance: float) -> None:
        if not frozen and t_s >= FREEZE_AT_S:
            frozen.append(own_vehicle_pid(FROZEN))
            os.kill(frozen[0], signal.SIGSTOP)

    def event(text: str) -> None:
        print("station:", text)
        if f"vehicle {FROZEN} lost" in text:
            os.kill(frozen[0], signal.SIGCONT)  # (resumed after its loss: it flies no more)

    try:
        options = Options(gcs_port=free_udp_port(), lockstep_lost_after_s=bound_s)
        flight, report = fly_sitl(res, options, progress, events=event)
    finally:
        if frozen:
            with suppress(ProcessLookupError):  # (stopped by fly_sitl once resumed)
                os.kill(frozen[0], signal.SIGCONT)
    formation = assert_completed_without(res, flight, report, FROZEN)
    (loss,) = formation["lost_vehicles"]
    assert loss["t_s"] >= FREEZE_AT_S
    assert waited_s(loss["cause"]) >= bound_s

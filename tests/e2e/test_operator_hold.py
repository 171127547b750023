"""An operator takes a vehicle from the formation and gives it back, as from QGroundControl:
``qswarm run --signing-key FILE --allow-commands-from 255``, realtime, our own vehicles, and a
signed ground-control client on the ground-control port."""

from __future__ import annotations

import json
import select
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import REPO, free_udp_port
from common.mavlink.constants import PX4_HOLD, PX4_OFFBOARD
from common.mavlink.signing import read_key_file
from gcs.sim.scenario import load_scenario
from tests.e2e.test_faults import progress_lines, qswarm
from tests.e2e.test_sitl_swarm import processes_mentioning
from tests.waiting import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.e2e]
#: (the vehicle held, what the station's held line says of the formation): a follower (5 then
#: follows the leader) and the leader (the next vehicle of the tree leads while it is held)
HELD = [(3, "formation now led by 1: 2->1, 4->2, 5->1"),
        (1, "formation now led by 2: 3->2, 4->2, 5->3")]
MARGIN_M = 0.5  # how far inside the held vehicle's obstacle radius another may come [m]


class Operator:
    """A signed ground-control client (system 255) on the port every vehicle's ground-control
    link sends to: it learns the vehicles' addresses and modes from their heartbeats and sets
    a vehicle's mode (DO_SET_MODE, resent until the heartbeat shows it)."""

    def __init__(self, port: int, key: bytes) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        signing = self.mav.signing
        signing.secret_key, signing.sign_outgoing, signing.link_id = key, True, 1
        signing.timestamp = int((time.time() - 1420070400) * 100_000)
        self.addresses: dict[int, tuple] = {}
        self.modes: dict[int, int] = {}
        self.wanted: tuple[int, int] | None = None  # (sysid, custom_mode) to set
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def set_mode(self, sysid: int, custom_mode: int) -> None:
        self.wanted = (sysid, custom_mode)

    def _run(self) -> None:
        sent = -1.0
        while not self.stop.is_set():
            if select.select([self.sock], [], [], 0.05)[0]:
                data, address = self.sock.recvfrom(65535)
                for msg in self.mav.parse_buffer(data) or []:
                    if msg.get_type() == "HEARTBEAT" and msg.autopilot != 8:
                        self.addresses[msg.get_srcSystem()] = address
                        self.modes[msg.get_srcSystem()] = msg.custom_mode
            want = self.wanted
            if want is None or self.modes.get(want[0]) == want[1] \
                    or time.monotonic() - sent < 0.5 or want[0] not in self.addresses:
                continue
            sysid, mode = want
            frame = self.mav.command_long_encode(
                sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (mode >> 16) & 0xFF,
                (mode >> 24) & 0xFF, 0, 0, 0, 0).pack(self.mav)
            self.sock.sendto(frame, self.addresses[sysid])
            sent = time.monotonic()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.sock.close()


def trajectory(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t (T,), positions (T, N, 3), guidance points (T, N, 3))`` of a run's trajectory.csv."""
    rows = [line.split(",") for line in path.read_text().splitlines()[1:]]
    n = len({r[1] for r in rows})
    t = np.array([float(r[0]) for r in rows[::n]])
    values = np.array([[float(x) for x in r[3:6] + r[15:18]] for r in rows]).reshape(-1, n, 6)
    return t, values[:, :, :3], values[:, :, 3:]


@pytest.mark.parametrize(("held_sysid", "held_tree"), HELD, ids=["follower", "leader"])
def test_an_operator_holds_a_vehicle_and_hands_it_back(held_sysid, held_tree, tmp_path):
    """A vehicle switched to Hold (AUTO.LOITER) mid-flight by a signed client: the station
    says it is held (one line) and how the formation flies without it (a held leader hands the
    lead to the next vehicle), the others fly on around it; switched back to OFFBOARD it
    rejoins, the original tree again, and flies to its guidance point; the leader reaches the
    target, 0 collisions, nobody lost, the hold in summary.json."""
    res = load_scenario("case1_big_obstacle")
    key_file = tmp_path / "swarm.key"
    assert subprocess.run(qswarm("keygen", str(key_file)), cwd=REPO, timeout=60).returncode == 0
    gcs_port = free_udp_port()
    operator = Operator(gcs_port, read_key_file(key_file))
    out, err = tmp_path / "run", tmp_path / "stderr"
    with err.open("w") as sink:
        proc = subprocess.Popen(
            qswarm("run", "--clock", "realtime", "--speed", "2", "--lost-after", "3",
                   "--no-plots", "--out", str(out), "--gcs-port", str(gcs_port),
                   "--signing-key", str(key_file), "--allow-commands-from", "255",
                   "--set", "mission.target_m=[260.0,150.0,30.0]"),
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=sink, text=True)
    try:
        def at(sim_s: float):
            return lambda: proc.poll() is not None or (
                bool(lines := progress_lines(err)) and lines[-1][0] >= sim_s)

        wait_until(at(30.0), 300.0, "sim time 30 s")
        operator.set_mode(held_sysid, PX4_HOLD)
        wait_until(lambda: proc.poll() is not None or "held by an operator" in err.read_text(),
                   60.0, f"the station saying vehicle {held_sysid} is held")
        held_at = progress_lines(err)[-1][0]
        wait_until(at(held_at + 20.0), 120.0, "20 s of sim time held")
        operator.set_mode(held_sysid, PX4_OFFBOARD)
        proc.wait(600)
    finally:
        operator.close()
        if proc.poll() is None:
            proc.kill()
    stderr = err.read_text()
    assert proc.returncode == 0, stderr
    held_lines = [line for line in stderr.splitlines() if "held by an operator" in line]
    assert len(held_lines) == 1, stderr
    assert held_lines[0].startswith(f"qswarm: vehicle {held_sysid} held by an operator at sim ")
    assert "AUTO.LOITER" in held_lines[0] and held_lines[0].endswith(held_tree), held_lines
    back = [line for line in stderr.splitlines() if f"vehicle {held_sysid} handed back" in line]
    assert len(back) == 1, stderr
    assert back[0].endswith("formation now led by 1: 2->1, 3->1, 4->2, 5->3"), back
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reached_target"] and summary["collisions"] == 0, summary
    assert summary["lost_vehicles"] == []
    (hold,) = summary["held_vehicles"]
    assert hold["sysid"] == held_sysid and hold["from_s"] < hold["to_s"], hold
    t, positions, guidance = trajectory(out / "trajectory.csv")
    i = held_sysid - 1
    during = (t >= hold["from_s"]) & (t < hold["to_s"])
    assert np.isfinite(positions[during, i]).all()  # still seen while held
    others = np.delete(positions[during], i, axis=1)
    separation = np.linalg.norm(others - positions[during, i][:, None], axis=2).min()
    print(f"held {hold['from_s']:.1f}-{hold['to_s']:.1f} s, closest other {separation:.2f} m")
    assert separation > res.scenario.mission.held_radius_m - MARGIN_M
    after = t >= hold["to_s"]
    place = np.linalg.norm(positions[after, i] - guidance[after, i], axis=1)
    print(f"back at its place: {place.min():.2f} m at the closest, {place[-1]:.2f} m at the end")
    assert place.min() < 1.0  # rejoined: at its guidance point before the end
    assert not processes_mentioning(str(out))

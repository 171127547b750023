"""One station per vehicle: a second station started on the ports the first holds is refused
at once, in one line naming the port and the process that holds it; one that reaches the
vehicle from another address, with the station's ids and the signing key, is refused by the
vehicle (DENIED, the holder named), its setpoints and grants not obeyed, and a second
``qswarm gcs`` so refused exits 2 in one line while the first flies on."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import REPO, free_udp_port, sitl_command, sitl_process
from common.mavlink.constants import CMD_LOCKSTEP_GRANT, PX4_OFFBOARD
from common.mavlink.signing import read_key_file, sign_link
from gcs.sim.scenario import load_scenario
from sitl.probe import Client
from sitl.warmups import VEHICLE, warm
from tests.waiting import wait_until

pytestmark = pytest.mark.integration
DENIED, ACCEPTED = mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED
HZ = 500  # (the vehicle's control ticks per second)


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


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("key") / "swarm.key"
    made = subprocess.run([sys.executable, "-m", "gcs", "keygen", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    return path


def _signed_client(key: bytes, link_id: int = 0) -> Client:
    client = Client()  # (245:190, the station's ids)
    sign_link(client.conn, client.parser, key, link_id=link_id)
    return client


def _datagram(client: Client, *msgs) -> bytes:
    return b"".join(msg.pack(client.mav) for msg in msgs)


def _setpoint(client: Client, n: float, e: float, d: float):
    return client.mav.set_position_target_local_ned_encode(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000, n, e, d,
        0, 0, 0, 0, 0, 0, 0.0, 0.0)


def _grant(client: Client, ticks: int):
    return client.mav.command_long_encode(1, 1, CMD_LOCKSTEP_GRANT, 0, float(ticks),
                                          0, 0, 0, 0, 0, 0)


def test_a_second_station_from_another_port_is_refused_and_not_obeyed(key_file, tmp_path):
    """Lockstep, signed: the station on the API link flies the vehicle in OFFBOARD; a second
    program with the station's ids and key, sending to the same vehicle socket from another
    port, gets DENIED and the holder named for its mode change, its land command and its
    standard setpoint-and-grant datagram (the one the compiled path serves); none is obeyed,
    and the station's next grant runs from where its own left the vehicle."""
    warm(VEHICLE)
    key = read_key_file(key_file)
    # (the second one signs as link 1: a stream of its own, which the station's timestamps
    # do not have to stay ahead of)
    api, gcs, rogue = _signed_client(key), _signed_client(key), _signed_client(key, 1)
    with sitl_process(api.port, gcs.port, "--clock", "lockstep", "--station", "245:190",
                      "--signing-key", str(key_file), log_dir=str(tmp_path)) as proc:
        api.wait("HEARTBEAT", 60.0)
        api.conn.port.sendto(_datagram(api, _setpoint(api, 0.0, 0.0, -3.0)),
                             next(iter(api.conn.clients)))
        assert api.command(400, 1.0).result == ACCEPTED  # arm
        assert api.command(176, 1, 6).result == ACCEPTED  # OFFBOARD
        for _ in range(10):  # 4 s up to 3 m
            api.conn.port.sendto(_datagram(api, _setpoint(api, 0.0, 0.0, -3.0),
                                           _grant(api, HZ * 2 // 5)),
                                 next(iter(api.conn.clients)))
            ticks = api.wait("COMMAND_ACK", 5.0,
                             lambda m: m.command == CMD_LOCKSTEP_GRANT).result_param2
        vehicle = next(iter(api.conn.clients))  # the vehicle's API socket
        for msgs in ([rogue.mav.command_long_encode(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)],
                     [rogue.mav.command_long_encode(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)],
                     [_setpoint(rogue, 80.0, 80.0, -3.0), _grant(rogue, HZ)]):
            rogue.conn.port.sendto(_datagram(rogue, *msgs), vehicle)
            ack = rogue.wait("COMMAND_ACK", 5.0)
            assert ack.result == DENIED, ack
            time.sleep(1.0)  # (the holder is named to one address at most once a second)
        texts = [m.text for m in rogue.log if m.get_type() == "STATUSTEXT"]
        assert f"held by station 245:190 at 127.0.0.1:{api.port}" in texts, texts
        api.log.clear()
        ack = api.grant(HZ // 5)  # (no new setpoint: the station's last one holds)
        assert ack.result == ACCEPTED and ack.result_param2 == ticks + HZ // 5
        pos = [m for m in api.log if m.get_type() == "LOCAL_POSITION_NED"][-1]
        api.command(512, 0)  # (REQUEST_MESSAGE HEARTBEAT)
        beat = api.wait("HEARTBEAT", 5.0)
        assert beat.custom_mode == PX4_OFFBOARD and beat.base_mode & 128  # armed, OFFBOARD
        assert math.hypot(pos.x, pos.y) < 0.5 and math.hypot(pos.vx, pos.vy) < 0.5, pos
        proc.terminate()
        proc.wait(10)
    for client in (api, gcs, rogue):
        client.close()
    stats = json.loads((tmp_path / "sitl-1-stats.json").read_text())
    assert stats["refused_held"] == 4, stats  # two commands, a setpoint and a grant


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "same-key"])
def test_a_second_qswarm_gcs_through_another_port_exits_2_naming_the_holder(signed, tmp_path):
    """Realtime: ``qswarm gcs`` flies a vehicle over its API link; a second
    ``qswarm gcs`` reaches the vehicle's ground-control link (another
    socket, another port), unsigned or with the same key as the first: it exits 2 with one
    line naming the vehicle and the holder; the first one flies on to its time limit (with
    the same key, the second one's frames never make the first one's look like replays)."""
    res = load_scenario("case1_big_obstacle")
    api_port = free_udp_port()
    gcs_url = f"udpin:127.0.0.1:{free_udp_port()}"
    start = ",".join(map(str, res.scenario.starts_m[0]))
    key = []
    if signed:
        key = ["--signing-key", str(tmp_path / "swarm.key")]
        made = subprocess.run([sys.executable, "-m", "gcs", "keygen", key[1]], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert made.returncode == 0, made.stderr
    station = [sys.executable, "-m", "gcs", "gcs", "case1_big_obstacle", "--vehicles", "1",
               "--clock", "realtime", "--no-plots", *key]
    with sitl_command(["--start=" + start, "--api-url", f"udpout:127.0.0.1:{api_port}",
                       "--gcs-url", gcs_url, "--station", "245:190", *key]):
        log = tmp_path / "first.stderr"
        with log.open("w") as sink:
            first = subprocess.Popen(
                [*station, "--out", str(tmp_path / "first"), "--set", "mission.max_time_s=40",
                 "--connect", f"1=udpin:127.0.0.1:{api_port}"],
                cwd=REPO, stdout=subprocess.DEVNULL, stderr=sink, text=True)
        try:
            wait_until(lambda: "leader to target" in log.read_text() or first.poll() is not None,
                       120.0, "the first station flying")
            second = subprocess.run(
                [*station, "--out", str(tmp_path / "second"),
                 "--connect", f"1=udpout:{gcs_url.removeprefix('udpin:')}"],
                cwd=REPO, capture_output=True, text=True, timeout=120)
            assert first.poll() is None, log.read_text()  # flying on
            first.wait(120)
        finally:
            if first.poll() is None:
                first.kill()
                first.wait()
    lines = [line for line in second.stderr.splitlines() if line.startswith("qswarm:")]
    assert second.returncode == 2, second.stderr
    assert len(lines) == 1 and "vehicle 1" in lines[0], second.stderr
    assert f"held by station 245:190 at 127.0.0.1:{api_port}" in lines[0], lines
    assert "Traceback" not in second.stderr
    assert "could not switch" not in second.stderr  # (it leaves the vehicle to its holder)
    summary = json.loads((tmp_path / "first" / "summary.json").read_text())
    assert first.returncode == 1 and summary["completed"], (summary, log.read_text())
    assert not summary["lost_vehicles"] and not summary["held_vehicles"], summary

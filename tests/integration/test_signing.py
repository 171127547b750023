"""MAVLink 2 signing of a vehicle process and of ``qswarm run``: a key file from ``qswarm
keygen``, replays refused on every link of a vehicle, a spoofed station refused, a default run
signed from end to end."""

import json
import os
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import REPO, free_udp_port, sitl_process
from common.mavlink.signing import read_key_file, sign_link
from sitl.probe import Client
from sitl.warmups import VEHICLE, warm
from tests.waiting import wait_until

pytestmark = pytest.mark.integration
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def qswarm(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=REPO, capture_output=True,
                          text=True, **kwargs)


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("key") / "swarm.key"
    made = qswarm("keygen", str(path), timeout=60)
    assert made.returncode == 0, made.stderr
    return path


def test_keygen_writes_a_key_only_its_owner_reads_and_never_overwrites(key_file):
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    assert len(read_key_file(key_file)) == 32
    again = qswarm("keygen", str(key_file), timeout=60)
    assert again.returncode == 2 and "keygen" in again.stderr and "Traceback" not in again.stderr


@pytest.fixture()
def signed_vehicle(key_file, tmp_path):
    """(station client on the API link, client on the ground-control link, process) of a
    lockstep vehicle that signs with ``key_file`` and takes commands from 245:190 only; both
    clients sign as the station does (link id 0)."""
    warm(VEHICLE)
    key = read_key_file(key_file)
    api, gcs = Client(), Client()
    for client in (api, gcs):
        sign_link(client.conn, client.parser, key, link_id=0)
    with sitl_process(api.port, gcs.port, "--clock", "lockstep", "--station", "245:190",
                      "--signing-key", str(key_file), log_dir=str(tmp_path)) as proc:
        api.wait("HEARTBEAT", 60.0)
        gcs.wait("HEARTBEAT", 5.0)
        yield api, gcs, proc
    api.close()
    gcs.close()


def _stats(tmp_path) -> dict:
    return json.loads((tmp_path / "sitl-1-stats.json").read_text())


def _armed(api) -> bool:
    api.grant(1)
    return bool(api.wait("HEARTBEAT", 5.0).base_mode & ARMED)


def _vehicle_address(client) -> tuple:
    return next(iter(client.conn.clients))  # (learned from the vehicle's datagrams)


def test_a_signed_command_replayed_on_any_link_is_refused_and_counted(signed_vehicle,
                                                                      tmp_path):
    """The station's signed ARM, captured byte for byte, replayed after a DISARM on the API
    link and on the ground-control link: neither arms the vehicle, both are counted."""
    api, gcs, _ = signed_vehicle
    captured = api.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(api.mav)
    api.conn.write(captured)
    assert api.wait("COMMAND_ACK", 5.0, lambda m: m.command == ARM).result == ACCEPTED
    assert api.command(ARM, 0).result == ACCEPTED
    assert not _armed(api)
    gcs.drain()
    gcs.conn.port.sendto(captured, _vehicle_address(gcs))  # the other link of the vehicle
    api.conn.write(captured)  # the link it was captured on
    assert not _armed(api)
    with pytest.raises(TimeoutError):
        gcs.wait("COMMAND_ACK", 1.0)
    assert api.command(ARM, 1).result == ACCEPTED  # the station's next command still counts
    signed_vehicle[2].terminate()
    signed_vehicle[2].wait(10)
    signing = _stats(tmp_path)["signing"]
    assert signing["api"]["replayed"] == 1 and signing["gcs"]["replayed"] == 1, signing


def test_a_forged_far_future_timestamp_does_not_lock_the_station_out(signed_vehicle,
                                                                     tmp_path):
    """A frame of the station's stream with the last possible timestamp and a wrong key is
    refused and does not move the stream on: the station's next command is accepted."""
    api, gcs, _ = signed_vehicle
    forger = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    forger.signing.secret_key, forger.signing.sign_outgoing = os.urandom(32), True
    forger.signing.link_id, forger.signing.timestamp = 0, (1 << 48) - 2
    frame = forger.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(forger)
    for client in (api, gcs):
        client.conn.port.sendto(frame, _vehicle_address(client))
    assert not _armed(api)
    assert api.command(ARM, 1).result == ACCEPTED
    signed_vehicle[2].terminate()
    signed_vehicle[2].wait(10)
    signing = _stats(tmp_path)["signing"]
    assert signing["api"]["bad_signature"] == 1 and signing["gcs"]["bad_signature"] == 1


def test_a_vehicle_without_a_key_says_in_one_line_that_it_runs_unsigned(tmp_path):
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep") as proc:
        api.wait("HEARTBEAT", 60.0)
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    api.close()
    gcs.close()
    lines = [line for line in err.decode().splitlines() if "unsigned" in line]
    assert len(lines) == 1 and "--signing-key" in lines[0], err


@pytest.mark.parametrize("command", ["vehicles", "gcs"])
def test_a_layout_without_a_key_says_in_one_line_that_it_runs_unsigned(command, tmp_path):
    """``qswarm vehicles`` and ``qswarm gcs`` (the layouts over several processes or hosts)
    without ``--signing-key``: one line, at start, saying what that means and how to sign."""
    port = free_udp_port()
    args = (["--api-url", f"1=udpout:127.0.0.1:{port}", "--gcs-url",
             f"udpout:127.0.0.1:{free_udp_port()}"] if command == "vehicles"
            else ["--connect", f"1=udpin:127.0.0.1:{port}", "--out", str(tmp_path / "run")])
    err = tmp_path / "stderr"
    with err.open("w") as sink:
        proc = subprocess.Popen([sys.executable, "-m", "gcs", command, "case1_big_obstacle",
                                 "--vehicles", "1", *args], cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=sink)
    try:
        wait_until(lambda: proc.poll() is not None or "unsigned" in err.read_text(), 120.0,
                   f"qswarm {command} saying it runs unsigned")
    finally:
        proc.terminate()
        proc.wait(30)
    lines = [line for line in err.read_text().splitlines() if "unsigned" in line]
    assert len(lines) == 1, err.read_text()
    assert lines[0].startswith(f"qswarm {command}: MAVLink unsigned") \
        and "--signing-key" in lines[0], lines


class _Attacker:
    """A program that runs :meth:`_run` in a thread while its ``with`` block lasts, then
    closes its sockets."""

    def __init__(self, *sockets: socket.socket) -> None:
        self._sockets = sockets
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for sock in self._sockets:
            sock.close()

    def _run(self) -> None:
        raise NotImplementedError


class SpoofedStation(_Attacker):
    """A program on the ground-control port that writes the station's ids (245:190): to every
    vehicle whose heartbeat says it is armed it sends an unsigned forced DISARM and a
    DO_SET_MODE (PX4 Hold), again and again (a thread)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.mav.robust_parsing = True
        self.armed_seen: set[int] = set()
        self.sent = 0
        self.acks: list[int] = []
        super().__init__(self.sock)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, address = self.sock.recvfrom(65535)
            except OSError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "COMMAND_ACK":
                    self.acks.append(msg.result)
                elif kind == "HEARTBEAT" and msg.base_mode & ARMED:
                    sysid = msg.get_srcSystem()
                    self.armed_seen.add(sysid)
                    for body in (
                            self.mav.command_long_encode(sysid, 1, ARM, 0, 0, 21196,
                                                         0, 0, 0, 0, 0),
                            self.mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_DO_SET_MODE,
                                                         0, 1, 4, 3, 0, 0, 0, 0)):
                        self.sock.sendto(body.pack(self.mav), address)
                        self.sent += 1


def _frames(tlog) -> list[bytes]:
    """The frames of a ``.tlog`` (8-byte stamp, then the frame)."""
    data, out, k = tlog.read_bytes(), [], 0
    while k < len(data):
        k += 8
        size = (12 + data[k + 1] + (13 if data[k + 2] & 1 else 0)) if data[k] == 0xFD \
            else 8 + data[k + 1]
        out.append(data[k:k + size])
        k += size
    return out


def test_a_default_qswarm_run_signs_every_link_and_refuses_a_spoofed_station(tmp_path):
    """``qswarm run`` without ``--signing-key``: a program on the ground-control port with
    the station's ids force-disarms and sets Hold on every armed vehicle: refused and
    counted, nothing answered, nobody lost; every frame in the API tlogs, the station's and
    the vehicle's, is signed."""
    out, port = tmp_path / "run", free_udp_port()
    with SpoofedStation(port) as spoof:
        done = qswarm("run", "case2_small_obstacle", "--quiet", "--no-plots", "--out", str(out),
                      "--set", "mission.max_time_s=8", "--gcs-port", str(port), timeout=300)
    assert done.returncode == 1, done.stderr  # (8 s is too short to arrive)
    assert "unsigned" not in done.stderr
    assert spoof.armed_seen == {1, 2, 3, 4, 5} and spoof.sent >= 10
    assert not spoof.acks
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outer_ticks"] == 401 and not summary.get("lost_vehicles")
    for sysid in range(1, 6):
        stats = json.loads((out / f"sitl-{sysid}-stats.json").read_text())
        assert stats["signing"]["gcs"]["refused"] >= 1 and stats["refused_commands"] == 0
        frames = _frames(out / f"sitl-{sysid}-api.tlog")
        from_station = [f for f in frames if f[5:7] == bytes([245, 190])]
        assert len(from_station) > 400 and len(frames) > len(from_station)
        assert all(f[0] == 0xFD and f[2] & 1 for f in frames)  # MAVLink 2, signed


class Replayer(_Attacker):
    """An attacker on the loopback (root, a raw packet socket): it captures the station's
    signed datagrams to every vehicle's API link and, :data:`DELAY_S` later, sends each
    captured one back byte for byte to that vehicle on both its links (the API socket it was
    sent to and the vehicle's ground-control socket, learned from its datagrams to
    ``gcs_port``). (Sent at once, a copy on the ground-control link can be read before the
    original waiting on the API link: the copy is then the first of its stream, and the
    original the replay.)"""

    CAPTURE = 30  #: station datagrams captured before the replays start
    DELAY_S = 0.3  #: from the last capture to the replays [s wall]

    def __init__(self, gcs_port: int) -> None:
        self.sniff = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800))
        self.sniff.bind(("lo", 0x0800))
        self.sniff.settimeout(0.05)
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_port = gcs_port
        self.api_port: dict[int, int] = {}  # sysid -> its API socket's port
        self.gcs_addr: dict[int, int] = {}  # sysid -> its ground-control socket's port
        self.captured: list[tuple[int, bytes]] = []  # (destination port, datagram)
        self.delivered = {"api": {}, "gcs": {}}  # link -> sysid -> station frames replayed
        super().__init__(self.sniff, self.out)

    @staticmethod
    def _udp(packet: bytes) -> tuple[int, int, bytes] | None:
        """(source port, destination port, payload) of an IPv4 UDP packet."""
        ihl = (packet[0] & 0x0F) * 4
        if len(packet) < ihl + 8 or packet[9] != 17:
            return None
        sport, dport = int.from_bytes(packet[ihl:ihl + 2]), int.from_bytes(packet[ihl + 2:ihl + 4])
        return sport, dport, packet[ihl + 8:]

    @staticmethod
    def _station_frames(data: bytes) -> int:
        """How many signed MAVLink 2 frames from 245:190 ``data`` holds (0 if any other)."""
        k = count = 0
        while k + 12 <= len(data):
            if data[k] != 0xFD or not data[k + 2] & 1 or data[k + 5:k + 7] != bytes([245, 190]):
                return 0
            k += 12 + data[k + 1] + 13
            count += 1
        return count if k == len(data) else 0

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                packet, (_, _, kind, *_rest) = self.sniff.recvfrom(65535)
            except OSError:
                continue
            udp = self._udp(packet) if kind == socket.PACKET_HOST else None
            if udp is None:
                continue
            sport, dport, data = udp
            if data[:1] == b"\xfd" and len(data) > 7 and 1 <= data[5] <= 5 and data[6] == 1:
                (self.gcs_addr if dport == self.gcs_port else self.api_port)[data[5]] = sport
            elif len(self.captured) < self.CAPTURE and self._station_frames(data):
                self.captured.append((dport, data))
            if len(self.captured) == self.CAPTURE and len(self.gcs_addr) == 5:
                time.sleep(self.DELAY_S)
                self._replay()
                self.captured.append((0, b""))  # (once)

    def _replay(self) -> None:
        vehicle_of = {port: sysid for sysid, port in self.api_port.items()}
        for dport, data in self.captured:
            sysid = vehicle_of.get(dport)
            if sysid is None:
                continue
            frames = self._station_frames(data)
            for link, port in (("api", dport), ("gcs", self.gcs_addr[sysid])):
                self.out.sendto(data, ("127.0.0.1", port))
                self.delivered[link][sysid] = self.delivered[link].get(sysid, 0) + frames


def test_a_default_qswarm_runs_signed_frames_replayed_on_both_links_are_refused(tmp_path):
    """``qswarm run`` without ``--signing-key``, an attacker sniffing the loopback: the
    station's signed frames captured early in the flight and replayed byte for byte to their
    vehicle on its API link and on its ground-control link are refused and counted as replays
    on each, and the flight is the same to the byte as one nobody attacked."""
    def run(out, port) -> subprocess.CompletedProcess:
        # (60 s of sim time: a few seconds of wall time, the replays land in flight)
        return qswarm("run", "case2_small_obstacle", "--quiet", "--no-plots", "--out", str(out),
                      "--set", "mission.max_time_s=60", "--gcs-port", str(port), timeout=300)

    try:
        attacker = Replayer(free_udp_port())
    except PermissionError:
        pytest.skip("no raw packet socket here (needs root)")
    with attacker:
        attacked = run(tmp_path / "attacked", attacker.gcs_port)
    assert attacked.returncode in (0, 1), attacked.stderr
    clean = run(tmp_path / "clean", free_udp_port())
    assert clean.returncode == attacked.returncode, clean.stderr
    delivered = attacker.delivered
    assert set(delivered["api"]) == set(delivered["gcs"]) and delivered["gcs"], delivered
    for sysid in delivered["gcs"]:
        stats = json.loads((tmp_path / f"attacked/sitl-{sysid}-stats.json").read_text())
        for link in ("api", "gcs"):
            assert stats["signing"][link]["replayed"] >= delivered[link][sysid], (link, stats)
    assert (tmp_path / "attacked/trajectory.csv").read_bytes() == \
        (tmp_path / "clean/trajectory.csv").read_bytes()

"""Faults met as an operator meets them, on real processes: a vehicle killed (lockstep and
realtime), the leader killed (each policy), the station killed and restarted while the swarm
flies, a lossy link (loss, duplication, reordering), a telemetry radio per vehicle (narrow,
late, losing bursts), a foreign command and a forged bus state, SIGTERM mid-flight, and two
vehicles on one port."""

from __future__ import annotations

import collections
import contextlib
import heapq
import json
import math
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest
import zenoh
from pymavlink.dialects.v20 import common as mavlink

from common.launch import REPO, free_tcp_port, free_udp_port, free_udp_ports, sitl_command
from gcs.bus import Bus, VehicleState, zenoh_config
from gcs.bus.codec import StateFlags, state_key
from gcs.guidance.outer_loop import OuterLoop
from gcs.mavlink.budget import RADIO_57600
from gcs.mavlink.client import VehicleLink
from gcs.mavlink.startup import wait_ready
from gcs.sim.engine import fly
from gcs.sim.run_folder import flight_metrics
from gcs.sim.scenario import load_scenario
from gcs.station.agent import Agent, start_all
from gcs.station.launcher import fly_sitl, start_vehicles
from gcs.station.loop import fly_station
from gcs.station.options import Options
from tests.e2e.test_sitl_swarm import LossyRelay, processes_mentioning
from tests.waiting import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.e2e]
SHORT = ["mission.target_m=[200.0,120.0,30.0]"]  # 232 m, clear of the obstacle: ~70 s of sim


def qswarm(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs", *args]


def progress_lines(path: Path) -> list[tuple[float, float]]:
    """(sim time, leader distance to the target) of every progress line ``qswarm run`` /
    ``qswarm gcs`` wrote to the stderr file ``path`` so far."""
    text = path.read_text() if path.exists() else ""
    return [(float(t), float(d)) for t, d in
            re.findall(r"sim\s+([\d.]+) s\s+leader to target\s+([\d.]+) m", text)]


def vehicle_pid(sysid: int) -> int:
    """The pid of this process's child ``qswarm sitl`` of system ``sysid``."""
    me = os.getpid()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid == me and b"sitl" in cmd and b"--sysid" in cmd \
                and cmd[cmd.index(b"--sysid") + 1] == str(sysid).encode():
            return int(entry.name)
    raise LookupError(f"no vehicle {sysid}")


class Killer:
    """A progress callback that kills vehicle ``sysid`` with SIGKILL at sim time ``at_s``;
    the events of the station are kept with their wall times."""

    def __init__(self, sysid: int, at_s: float) -> None:
        self.sysid, self.at_s = sysid, at_s
        self.killed_at: float | None = None
        self.events: list[tuple[float, str]] = []

    def progress(self, t_s: float, _distance: float) -> None:
        if self.killed_at is None and t_s >= self.at_s:
            os.kill(vehicle_pid(self.sysid), signal.SIGKILL)
            self.killed_at = time.monotonic()

    def event(self, text: str) -> None:
        self.events.append((time.monotonic(), text))
        print("station:", text)

    def detected_after_s(self) -> float:
        first = next(t for t, text in self.events if f"vehicle {self.sysid} lost" in text)
        return first - self.killed_at


def assert_completed_without(res, flight, report, sysid: int) -> dict:
    """Reached, no collision, ``sysid`` listed lost; the summary keys."""
    metrics = flight_metrics(res, flight)
    lost = report.formation["lost_vehicles"]
    assert [loss["sysid"] for loss in lost] == [sysid]
    assert flight.reached_target, lost
    assert metrics.collisions == 0
    return report.formation


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_killed_follower_is_detected_and_the_formation_re_parents(clock):
    """kill -9 of follower 3 (its follower 5 hangs on it): the station says so within 1.5 s,
    5 follows the leader with the composed offset and catches up with its place, the
    mission completes with 0 collisions."""
    res = load_scenario("case1_big_obstacle", SHORT if clock == "realtime" else [])
    killer = Killer(3, 30.0)
    # (realtime on a loaded machine: twice real time, and a silence of 3 s before a live
    # vehicle counts as lost; the killed one is found by its exit)
    options = Options(clock=clock, speed=2.0, gcs_port=free_udp_port(),
                      lost_after_s=3.0 if clock == "realtime" else 1.0)
    flight, report = fly_sitl(res, options, killer.progress, events=killer.event)
    assert_completed_without(res, flight, report, 3)
    delay = killer.detected_after_s()
    print(f"{clock}: vehicle 3 lost {delay * 1000:.0f} ms after kill -9")
    assert delay < 1.5
    assert any("5->1" in text for _, text in killer.events)  # 5 follows the leader now
    end = flight.states[-1, 4, :3] - flight.guidance[-1, 4]
    assert np.linalg.norm(end) < 1.0  # 5 back at its place in the formation
    assert np.isnan(flight.states[-1, 2, :3]).all()  # 3 is no longer tracked


def test_lockstep_runs_with_the_same_kill_tick_fly_the_same_trajectory():
    """Deterministic: the loss takes effect at the tick the station found it. Vehicle 4 is
    killed (SIGKILL) right after the grant of tick 500 went out: the station finds it at tick
    501 (it died before answering that grant) or 502 (after), so of three runs two lose it at
    the same tick; those two agree to the bit over the whole flight, and every run agrees
    with the others up to the first tick a loss can take effect."""
    res = load_scenario("case1_big_obstacle", ["mission.max_time_s=20"])
    hz = res.scenario.outer_hz
    kill = round(10.0 * hz)
    runs = []
    for _ in range(3):
        killer = Killer(4, kill / hz)
        flight, report = fly_sitl(res, Options(gcs_port=free_udp_port()), killer.progress,
                                  events=killer.event)
        (loss,) = report.formation["lost_vehicles"]
        runs.append((round(loss["t_s"] * hz), flight))
    ticks = [tick for tick, _ in runs]
    print("vehicle 4 lost at ticks", ticks)
    assert set(ticks) <= {kill + 1, kill + 2}
    (_, a), (_, b) = next((x, y) for x, y in combinations(runs, 2) if x[0] == y[0])
    np.testing.assert_array_equal(a.states, b.states)
    assert a.t_s[-1] == 20.0  # the whole flight, to max_time_s
    for _, other in runs[1:]:
        np.testing.assert_array_equal(other.states[:kill + 1], runs[0][1].states[:kill + 1])


@pytest.mark.parametrize("policy", ["continue", "land"])
def test_a_killed_leader_is_followed_by_the_policy(policy):
    """kill -9 of the leader: ``continue``: vehicle 2 leads to the target, 0 collisions;
    ``land``: every survivor lands and the run ends early, saying why."""
    res = load_scenario("case1_big_obstacle", ["mission.max_time_s=300"])
    killer = Killer(1, 30.0)
    flight, report = fly_sitl(res, Options(gcs_port=free_udp_port(), leader_policy=policy),
                              killer.progress, events=killer.event)
    formation = report.formation
    assert [loss["sysid"] for loss in formation["lost_vehicles"]] == [1]
    assert killer.detected_after_s() < 1.5
    assert formation["leader_lost_policy"] == policy
    assert flight_metrics(res, flight).collisions == 0
    if policy == "continue":
        assert formation["leader_sysid"] == 2 and flight.reached_target
        assert "ended_early" not in formation
    else:
        assert formation["ended_early"] == "leader lost: land" and not flight.reached_target
        assert (flight.states[-1, 1:, 2] < 0.2).all()  # all four on the ground
        assert flight.t_s[-1] < 150.0  # ended when they had landed, not at max_time_s


class FaultyRelay(LossyRelay):
    """The UDP relay of :class:`LossyRelay` that, once :attr:`faulty` is set, drops ``loss``
    of the datagrams in each direction, duplicates ``dup`` and holds ``reorder`` back behind
    the next one (a seeded RNG per relay)."""

    def __init__(self, station_port: int, seed: int, loss: float = 0.10, dup: float = 0.02,
                 reorder: float = 0.02) -> None:
        super().__init__(station_port)
        self.faulty = self.lossy
        self.rng = random.Random(seed)
        self.loss, self.dup, self.reorder = loss, dup, reorder
        self.counts = {"passed": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._held: dict[str, tuple | None] = {"up": None, "down": None}

    def _forward(self, direction: str, data: bytes, sock: socket.socket, to: tuple) -> None:
        if not self.faulty.is_set():
            sock.sendto(data, to)
            return
        r = self.rng.random()
        held = self._held[direction]
        if r < self.loss:
            self.counts["dropped"] += 1
            return
        if r < self.loss + self.reorder and held is None:
            self._held[direction] = (data, sock, to)  # goes out after the next one
            self.counts["reordered"] += 1
            return
        sock.sendto(data, to)
        self.counts["passed"] += 1
        if r > 1.0 - self.dup:
            sock.sendto(data, to)
            self.counts["duplicated"] += 1
        if held is not None:
            self._held[direction] = None
            held[1].sendto(held[0], held[2])

    def _run(self) -> None:
        ends = {self.vehicle_side: "down", self.station_side: "up"}
        while not self._stop.is_set():
            for sock in select.select(list(ends), [], [], 0.05)[0]:
                try:
                    data, addr = sock.recvfrom(65535)
                    if ends[sock] == "down":
                        self._vehicle = addr
                        self._forward("down", data, self.station_side, self.station)
                    elif self._vehicle is not None:
                        self._forward("up", data, self.vehicle_side, self._vehicle)
                except OSError:
                    pass


class RadioRelay(LossyRelay):
    """The UDP relay of :class:`LossyRelay` as a 57,600-baud telemetry radio pair, each way:
    a token bucket of ``rate_bytes_s`` (``depth_bytes`` deep; a datagram goes out whole
    once the bucket is not in debt, and its bytes are its debt) behind a queue of at most
    ``queue_s`` of its traffic (the oldest datagrams dropped when more arrives, as a radio's
    buffer overflows), a latency drawn per datagram from ``latency_s`` (the order
    kept), and burst loss: a datagram on the air starts a burst with ``burst_start``, a burst
    loses each datagram with ``burst_loss`` and ends after each with ``burst_end`` (one seeded
    RNG per relay). :attr:`offered` keeps the time and bytes of every datagram each side sent
    into the radio, for :meth:`bytes_s`."""

    def __init__(self, station_port: int, seed: int, rate_bytes_s: float = 5700.0,
                 depth_bytes: int = 512, queue_s: float = 1.0,
                 latency_s: tuple[float, float] = (0.02, 0.10), burst_start: float = 0.01,
                 burst_loss: float = 0.7, burst_end: float = 0.3) -> None:
        super().__init__(station_port)
        self.rng = random.Random(seed)
        self.rate, self.depth, self.queue_s = rate_bytes_s, depth_bytes, queue_s
        self.latency_s, self.burst = latency_s, (burst_start, burst_loss, burst_end)
        self.offered: dict[str, list[tuple[float, bytes]]] = {"up": [], "down": []}
        self.counts = {"passed": 0, "lost": 0, "overflowed": 0}
        now = time.monotonic()
        self._tokens = {"up": float(depth_bytes), "down": float(depth_bytes)}
        self._filled_at = {"up": now, "down": now}
        self._queue: dict[str, collections.deque] = {"up": collections.deque(),
                                                     "down": collections.deque()}
        self._in_burst = {"up": False, "down": False}
        self._air: list[tuple[float, int, bytes, str]] = []  # (arrival, n, data, direction)
        self._last_arrival = {"up": 0.0, "down": 0.0}
        self._sent = 0

    def bytes_s(self, direction: str, t0: float, t1: float) -> float:
        """Bytes per second offered to the radio in ``direction`` between the monotonic
        times ``t0`` and ``t1``."""
        return sum(len(d) for t, d in self.offered[direction] if t0 <= t < t1) / (t1 - t0)

    def _offer(self, direction: str, data: bytes, now: float) -> None:
        """A datagram into the radio's queue, the oldest ones dropped while it holds more than
        ``queue_s`` of traffic."""
        self.offered[direction].append((now, data))
        queue = self._queue[direction]
        queue.append(data)
        while sum(len(d) for d in queue) > self.rate * self.queue_s:
            queue.popleft()
            self.counts["overflowed"] += 1

    def _transmit(self, direction: str, now: float) -> float:
        """Send what the bucket lets through now; when the next datagram can go (inf: none
        queued)."""
        tokens = min(self.depth, self._tokens[direction]
                     + (now - self._filled_at[direction]) * self.rate)
        self._filled_at[direction] = now
        queue = self._queue[direction]
        while queue and tokens >= 0.0:  # (a datagram goes whole; the next waits off its debt)
            data = queue.popleft()
            tokens -= len(data)
            start, loss, end = self.burst
            in_burst = self._in_burst[direction] or self.rng.random() < start
            lost = in_burst and self.rng.random() < loss
            self._in_burst[direction] = in_burst and self.rng.random() >= end
            if lost:
                self.counts["lost"] += 1
                continue
            arrival = max(self._last_arrival[direction], now + self.rng.uniform(*self.latency_s))
            self._last_arrival[direction] = arrival
            self._sent += 1
            heapq.heappush(self._air, (arrival, self._sent, data, direction))
        self._tokens[direction] = tokens
        return now - tokens / self.rate if queue else math.inf

    def _deliver(self, now: float) -> float:
        """Hand over every datagram whose latency has passed; when the next one lands."""
        air = self._air
        while air and air[0][0] <= now:
            _, _, data, direction = heapq.heappop(air)
            self.counts["passed"] += 1
            with contextlib.suppress(OSError):
                if direction == "down":
                    self.station_side.sendto(data, self.station)
                elif self._vehicle is not None:
                    self.vehicle_side.sendto(data, self._vehicle)
        return air[0][0] if air else math.inf

    def _run(self) -> None:
        ends = {self.vehicle_side: "down", self.station_side: "up"}
        wake = math.inf
        while not self._stop.is_set():
            wait = min(0.05, max(0.0, wake - time.monotonic()))
            for sock in select.select(list(ends), [], [], wait)[0]:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if ends[sock] == "down":
                    self._vehicle = addr
                self._offer(ends[sock], data, time.monotonic())
            now = time.monotonic()
            wake = min(self._transmit("up", now), self._transmit("down", now),
                       self._deliver(now))


def _fly_through(res, relay, clock: str = "lockstep", speed: float = 1.0) -> tuple:
    """A flight through a relay per vehicle (``relay(station_port, k)`` for vehicle ``k``,
    started as each vehicle's only link), the station's links at the scenario's ``link``
    rates; the flight, the report, the monotonic times of the start, of the flight's first
    tick and of its end, and the relays."""
    sysids = list(range(1, res.n_vehicles + 1))
    loop = OuterLoop.from_scenario(res)
    station_ports = free_udp_ports(len(sysids))
    sc = res.scenario
    with ExitStack() as stack:
        # (the station's ports bound first: a relay's own sockets, bound to port 0, cannot
        # be handed one of them)
        links = [stack.enter_context(VehicleLink(
            f"udpin:127.0.0.1:{port}", sysid=sysid, timeout=60.0, frame_origin=sc.origin,
            rate_hz=sc.link.rate_of("telemetry_hz", sc.outer_hz), wait=False,
            heartbeat_s=None if clock == "lockstep" else 1.0))
            for port, sysid in zip(station_ports, sysids, strict=True)]
        relays = [stack.enter_context(relay(port, k)) for k, port in enumerate(station_ports)]
        t0 = time.monotonic()
        start_vehicles(stack, res, [f"udpout:127.0.0.1:{r.port}" for r in relays],
                       f"udpout:127.0.0.1:{free_udp_port()}", Options(clock=clock, speed=speed))
        for link in links:
            link.connect(60.0)
        wait_ready(links, say=lambda _line: None)  # (each vehicle's origin read)
        bus = stack.enter_context(Bus(zenoh_config(), swarm="faulty", own=sysids,
                                      time_base="sim" if clock == "lockstep" else "wall"))
        agents = [Agent(loop, i, s, link, bus, start) for i, (s, link, start)
                  in enumerate(zip(sysids, links, sc.starts_m, strict=True))]
        start_all(agents)  # (the station's start-up: setpoints kept alive while others start)
        t1 = time.monotonic()
        flight, report = fly_station(res, agents, bus, sysids, clock=clock, speed=speed,
                                     lost_after_s=3.0)
        t2 = time.monotonic()
    return flight, report, (t0, t1, t2), relays


def _fly_through_relays(res, seed: int | None, clock: str = "lockstep",
                        speed: float = 1.0) -> tuple:
    """A flight through a :class:`FaultyRelay` per vehicle (faulty from the first heartbeat
    on, start-up included, unless ``seed`` is None); the flight, the report, the wall times
    to connect and start and to fly, and the relays' counts."""
    def faulty(port: int, k: int) -> FaultyRelay:
        out = FaultyRelay(port, (seed or 0) * 100 + k)
        if seed is not None:  # (from the first heartbeat on)
            out.faulty.set()
        return out

    flight, report, (t0, t1, t2), relays = _fly_through(res, faulty, clock, speed)
    counts = {k: sum(r.counts[k] for r in relays) for k in relays[0].counts}
    return flight, report, (t1 - t0, t2 - t1), counts


def test_lockstep_through_loss_duplication_and_reordering_equals_the_loss_free_run():
    """10 % loss, 2 % duplication and 2 % reordering each way on every vehicle's link: the
    trajectory is the loss-free one (and the engine's) to the bit; the wall-time cost is
    printed."""
    res = load_scenario("case1_big_obstacle", ["mission.max_time_s=30"])
    clean, clean_report, clean_wall, _ = _fly_through_relays(res, None)
    lossy, report, lossy_wall, counts = _fly_through_relays(res, 7)
    engine = fly(res)
    np.testing.assert_array_equal(lossy.states, clean.states)
    np.testing.assert_array_equal(lossy.states[:, :, :6], clean.states[:, :, :6])
    assert len(engine.t_s) == len(lossy.t_s) == report.ticks
    print(f"30 s of case I, wall time to connect and start, then to fly: loss-free "
          f"{clean_wall[0]:.2f} + {clean_wall[1]:.2f} s, lossy {lossy_wall[0]:.2f} + "
          f"{lossy_wall[1]:.2f} s; "
          f"relays {counts}; grants resent {report.grant_resends} (loss-free: "
          f"{clean_report.grant_resends})")
    assert counts["dropped"] > 0.05 * (counts["passed"] + counts["dropped"])
    assert counts["duplicated"] and counts["reordered"]


def test_realtime_through_loss_duplication_and_reordering_reaches_the_target():
    """The same faulty links in real time (twice real time), from the first heartbeat on:
    the start-up completes (no vehicle drops out of OFFBOARD while the others arm), the
    mission completes with 0 collisions and nobody lost; the wall time is printed."""
    res = load_scenario("case1_big_obstacle", [*SHORT, "mission.max_time_s=150"])
    flight, report, wall, counts = _fly_through_relays(res, 11, "realtime", 2.0)
    print(f"realtime x2 through faulty relays: {wall[0]:.2f} s to connect and start, "
          f"{wall[1]:.2f} s to fly {flight.t_s[-1]:.1f} s; relays {counts}; "
          f"deadlines missed {report.deadline_misses}")
    assert flight.reached_target and flight_metrics(res, flight).collisions == 0
    assert report.formation["lost_vehicles"] == []
    assert counts["dropped"] > 0.05 * (counts["passed"] + counts["dropped"])


def test_realtime_through_a_radio_per_vehicle_reaches_the_target_within_the_budget():
    """Case I in real time (its 206 s of flight past the big obstacle, at speed 1: the
    radio's bytes are wall-time bytes), every vehicle behind its own emulated radio
    (5.7 kB/s each way, 20-100 ms, burst loss) and the station on the radio plan: the
    mission completes with 0 collisions and nobody lost, and the bytes per second each
    vehicle's radio was offered each way during the flight stay within
    ``link.budget_bytes_s`` (the outer-rate plan, 4 kB/s of telemetry, does not)."""
    res = load_scenario("case1_big_obstacle", [*RADIO_57600, "mission.max_time_s=300"])
    flight, report, (t0, t1, t2), relays = _fly_through(
        res, lambda port, k: RadioRelay(port, 300 + k), "realtime")
    budget = res.scenario.link.budget_bytes_s
    rates = [(r.bytes_s("up", t1, t2), r.bytes_s("down", t1, t2)) for r in relays]
    counts = {k: sum(r.counts[k] for r in relays) for k in relays[0].counts}
    print(f"radio plan, realtime: {t1 - t0:.1f} s to connect and start, {t2 - t1:.1f} s to "
          f"fly {flight.t_s[-1]:.1f} s; bytes/s per vehicle (up, down): "
          + ", ".join(f"({up:.0f}, {down:.0f})" for up, down in rates)
          + f"; radios {counts}; deadlines missed {report.deadline_misses}")
    assert flight.reached_target and flight_metrics(res, flight).collisions == 0
    assert report.formation["lost_vehicles"] == []
    assert counts["lost"] > 0  # (the bursts happened)
    for up, down in rates:
        assert 0 < up <= budget and 0 < down <= budget


@pytest.fixture
def key_file(tmp_path) -> Path:
    path = tmp_path / "swarm.key"
    path.write_text(os.urandom(32).hex() + "\n")
    return path


class ForeignGcs:
    """A process on the ground-control port (where QGroundControl listens) that learns the
    vehicles' addresses from their heartbeats and sends each one a forced DISARM."""

    def __init__(self, port: int, srcsystem: int = 255) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = mavlink.MAVLink(None, srcSystem=srcsystem, srcComponent=190)
        self.mav.robust_parsing = True
        self.addresses: dict[int, tuple] = {}
        self.acks: list[int] = []

    def listen(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], min(left, 0.05))[0]:
                continue
            data, address = self.sock.recvfrom(65535)
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    self.addresses[msg.get_srcSystem()] = address
                elif msg.get_type() == "COMMAND_ACK":
                    self.acks.append(msg.result)

    def disarm_all(self) -> None:
        for sysid, address in self.addresses.items():
            frame = self.mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                                 0, 0, 21196, 0, 0, 0, 0, 0).pack(self.mav)
            self.sock.sendto(frame, address)

    def close(self) -> None:
        self.sock.close()


@pytest.mark.parametrize("signed", [True, False])
def test_a_foreign_disarm_is_refused_and_the_mission_completes(tmp_path, key_file, signed):
    """A foreign process on the ground-control port sends every vehicle a forced DISARM in
    mid-flight: refused (signed swarm: unsigned; unsigned swarm: not the station's ids,
    answered DENIED) and counted; the mission completes."""
    gcs_port = free_udp_port()
    foreign = ForeignGcs(gcs_port)
    res = load_scenario("case1_big_obstacle", SHORT)

    def progress(t_s: float, _d: float) -> None:
        if t_s in (20.0, 21.0):
            foreign.listen(0.3)
            foreign.disarm_all()
            foreign.listen(0.3)

    try:
        options = Options(gcs_port=gcs_port, log_dir=tmp_path,
                          signing_key=str(key_file) if signed else None, signed=signed)
        flight, _ = fly_sitl(res, options, progress)
    finally:
        foreign.close()
    assert len(foreign.addresses) == 5
    assert flight.reached_target and flight_metrics(res, flight).collisions == 0
    stats = [json.loads((tmp_path / f"sitl-{s}-stats.json").read_text()) for s in range(1, 6)]
    if signed:
        assert all(st["signing"]["gcs"]["refused"] >= 1 for st in stats), stats
        assert not foreign.acks  # nothing answered to an unsigned sender
    else:
        assert all(st["refused_commands"] >= 1 for st in stats)
        assert foreign.acks and set(foreign.acks) == {mavlink.MAV_RESULT_DENIED}


def test_a_forged_high_sequence_leader_state_is_dropped(tmp_path):
    """Another Zenoh session reaches the station's bus and puts leader states far from the
    leader with a huge sequence number for 20 s of the flight (with and without a liveliness
    token of its own for the leader): every one is dropped and counted, the mission
    completes."""
    port = free_tcp_port()
    config = zenoh_config(listen=[f"tcp/127.0.0.1:{port}"])
    res = load_scenario("case1_big_obstacle", SHORT)
    stop = threading.Event()
    sent = [0]

    def forge() -> None:
        cfg = zenoh_config(connect=[f"tcp/127.0.0.1:{port}"], listen=[])
        with zenoh.open(cfg) as session:
            token = session.liveliness().declare_token(
                f"qswarm/forged/vehicle/1/alive/{session.zid()}")
            key = state_key("forged", 1)
            seq = 4_000_000_000
            t_end = time.monotonic() + 20.0
            while not stop.is_set() and time.monotonic() < t_end:
                state = VehicleState(1, seq, 1e6, 480.0, 480.0, 2.0, 0.0, 0.0, 0.0, 0.0,
                                     StateFlags.ARMED | StateFlags.FORMATION)
                session.put(key, state.encode(), attachment=b"\0" * 16)
                seq += 1
                sent[0] += 1
                time.sleep(0.002)  # (a stream of forged states, about 500 per second)
            token.undeclare()

    forger = threading.Thread(target=forge, daemon=True)
    started = [False]

    def progress(t_s: float, _d: float) -> None:
        if not started[0] and t_s >= 5.0:
            started[0] = True
            forger.start()

    try:
        options = Options(gcs_port=free_udp_port(), swarm="forged", bus_config=config)
        flight, report = fly_sitl(res, options, progress)
    finally:
        stop.set()
        if started[0]:
            forger.join(5.0)
    dropped = report.formation["bus_dropped"]
    print("forged states sent:", sent[0], "dropped:", dropped)
    assert sent[0] > 100 and dropped["foreign"] + dropped["unowned"] >= 1
    assert flight.reached_target and flight_metrics(res, flight).collisions == 0


def test_sigterm_mid_flight_leaves_a_partial_run_folder(tmp_path):
    """SIGTERM to ``qswarm run`` in flight (once its progress line says sim time 2 s has
    passed): exit 143, a parseable summary.json with ``completed: false`` and the reason, the
    trajectory so far (at least as far as the progress line said); no vehicle left running."""
    out = tmp_path / "run"
    err = tmp_path / "stderr"
    with err.open("w") as sink:
        proc = subprocess.Popen(
            qswarm("run", "--clock", "realtime", "--speed", "2", "--no-plots", "--out",
                   str(out), "--gcs-port", str(free_udp_port())),
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=sink, text=True)
    try:
        def flying() -> bool:
            lines = progress_lines(err)
            return proc.poll() is not None or (bool(lines) and lines[-1][0] > 2.0)

        wait_until(flying, 180.0, "a progress line past sim time 2 s")
        assert proc.poll() is None, err.read_text()
        flown_s = progress_lines(err)[-1][0]
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
    stderr = err.read_text()
    assert proc.returncode == 143, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and "SIGTERM" in summary["reason"]
    assert summary["sim_time_s"] >= flown_s and summary["outer_ticks"] > 50 * flown_s
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 5 * summary["outer_ticks"]
    assert "partial run folder" in stderr
    assert not processes_mentioning(str(out))


def test_a_station_restarted_in_flight_takes_the_swarm_over_where_it_is(tmp_path):
    """Realtime: vehicles flown by ``qswarm gcs``; the station is killed with SIGKILL in
    flight, once its progress line says the leader came 40 m closer to the target (the
    vehicles hold: offboard lost), a new ``qswarm gcs`` takes them over where they are: no
    re-arming, no take-off, no return to the start."""
    res = load_scenario("case1_big_obstacle")
    ports = free_udp_ports(5)
    gcs_port = free_udp_port()

    def station(out: Path, seconds: float) -> subprocess.Popen:
        with out.with_suffix(".stderr").open("w") as sink:  # (beside: --out must be new)
            return subprocess.Popen(
                qswarm("gcs", "--clock", "realtime", "--no-plots", "--out", str(out),
                       "--set", f"mission.max_time_s={seconds}",
                       *[f"--connect={s}=udpin:127.0.0.1:{p}"
                         for s, p in zip(range(1, 6), ports, strict=True)]),
                cwd=REPO, stdout=subprocess.DEVNULL, stderr=sink, text=True)

    def cruising() -> bool:  # (the leader's distance to the target, at tick 0 and now)
        lines = progress_lines(tmp_path / "first.stderr")
        return first.poll() is not None or (len(lines) > 1 and lines[-1][1] < lines[0][1] - 40)

    with ExitStack() as stack:
        for sysid, port in zip(range(1, 6), ports, strict=True):
            start = ",".join(map(str, res.scenario.starts_m[sysid - 1]))
            stack.enter_context(sitl_command(
                ["--start=" + start, "--api-url", f"udpout:127.0.0.1:{port}",
                 "--gcs-url", f"udpout:127.0.0.1:{gcs_port}", "--station", "245:190",
                 # (a slow machine must not land them before the new station is up)
                 "--param", "COM_OF_LAND_T=30"], sysid=sysid, instance=sysid - 1))
        first = station(tmp_path / "first", 120)
        try:
            wait_until(cruising, 180.0, "the first station's leader 40 m on its way")
            assert first.poll() is None, (tmp_path / "first.stderr").read_text()
            first.kill()
            first.wait(10)
            second = station(tmp_path / "second", 15)
            second.wait(120)
        finally:
            for proc in (first, locals().get("second")):
                if proc is not None and proc.poll() is None:
                    proc.kill()
    stderr = (tmp_path / "second.stderr").read_text()
    assert "taking over airborne vehicles [1, 2, 3, 4, 5]" in stderr, stderr
    rows = [line.split(",") for line in
            (tmp_path / "second" / "trajectory.csv").read_text().splitlines()[1:]]
    leader = np.array([[float(x) for x in r[3:6]] for r in rows if r[1] == "1"])
    start = np.array(res.scenario.starts_m[0])
    away = np.linalg.norm(leader[:, :2] - start[:2], axis=1)
    assert leader[0, 2] > 1.5 and (leader[:, 2] > 1.5).all()  # never back on the ground
    assert away[0] > 20.0 and (away > away[0] - 2.0).all()  # never back toward its start
    assert {r[2] for r in rows} == {"formation"}  # no take-off phase


def test_two_vehicles_on_one_port_get_a_clear_error():
    api, gcs = free_udp_port(), free_udp_port()
    args = ["--api-url", f"udpout:127.0.0.1:{api}", "--gcs-url", f"udpout:127.0.0.1:{gcs}"]
    with sitl_command(args) as first:
        claim = f"@qswarm-sitl-link:udp:127.0.0.1:{api}"  # (sitl.claim: the first one's)
        wait_until(lambda: claim in Path("/proc/net/unix").read_text(), 60.0,
                   "the first vehicle's claim of its link")
        second = subprocess.run([sys.executable, "-m", "sitl", *args], cwd=REPO,
                                capture_output=True, text=True, timeout=120)
        assert first.poll() is None
    assert second.returncode == 2
    assert "already uses this link" in second.stderr and "Traceback" not in second.stderr

"""The paper's missions flown by N ``qswarm sitl`` processes and a ground station
whose agents share states over Zenoh: equal to the in-process engine, deterministic, live in
real time, spread over several station processes, and always cleaned up."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from common.launch import (
    REPO,
    free_tcp_port,
    free_udp_port,
    free_udp_ports,
    port_is_free,
    sitl_process,
)
from gcs.bus import Bus, zenoh_config
from gcs.guidance.outer_loop import OuterLoop
from gcs.mavlink.client import VehicleLink
from gcs.mavlink.startup import wait_ready
from gcs.sim.engine import fly
from gcs.sim.run_folder import flight_metrics, write_trajectory
from gcs.sim.scenario import PAPER_RUNS as CASES
from gcs.sim.scenario import load_scenario
from gcs.station.agent import Agent
from gcs.station.launcher import fly_sitl, start_vehicles
from gcs.station.loop import fly_station
from gcs.station.options import Options
from tests.waiting import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.e2e]



def _children() -> list[int]:
    """Pids of this process's live child processes."""
    return [int(pid) for task in Path("/proc/self/task").iterdir()
            for pid in (task / "children").read_text().split()]


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is no zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def processes_mentioning(*texts: str) -> list[int]:
    """Pids of live processes whose command line contains every one of ``texts``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if all(t in cmdline for t in texts) and state != "Z":
            pids.append(int(entry.name))
    return pids


def qswarm(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs", *args]


def assert_same_as_engine(sitl, engine) -> None:
    """Every position and velocity the station saw equals what the engine observes (each
    vehicle's own frame as the wire rounds it, float32, mapped into the scenario frame by
    its origin's offset), at every tick; same setpoints, same phases, same end."""
    assert sitl.t_s.shape == engine.t_s.shape
    assert np.abs(sitl.states[:, :, :6] - engine.observed).max() == 0.0
    assert np.array_equal(sitl.references, engine.references)
    assert np.array_equal(sitl.phases, engine.phases)
    assert sitl.time_to_target_s == engine.time_to_target_s


@pytest.mark.parametrize(("case", "strategy"), CASES)
def test_lockstep_sitl_run_of_every_case_equals_the_engine(case, strategy, tmp_path):
    res = load_scenario(case, [f"apf.strategy={strategy}"])
    engine = fly(res)
    options = Options(log_dir=tmp_path, gcs_port=free_udp_port(), swarm="t" + case[4])
    sitl, clock = fly_sitl(res, options)
    assert sitl.reached_target
    assert flight_metrics(res, sitl).collisions == 0
    assert_same_as_engine(sitl, engine)
    assert clock.ticks == len(sitl.t_s)
    assert clock.deadline_misses == 0 and clock.max_lateness_s == 0.0  # lockstep: no deadlines
    assert len(list(tmp_path.glob("sitl-*-api.tlog"))) == res.n_vehicles
    assert not processes_mentioning(str(tmp_path))  # every vehicle process was stopped


def test_two_lockstep_runs_write_identical_trajectories(tmp_path):
    res = load_scenario("case2_small_obstacle", ["mission.max_time_s=20"])
    for name in ("a", "b"):
        flight, _ = fly_sitl(res, Options(gcs_port=free_udp_port(), swarm=name))
        write_trajectory(tmp_path / f"{name}.csv", flight)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_run_cli_defaults_to_sitl_and_leaves_nothing_behind(tmp_path):
    """A run that fails (too short to arrive): reported with exit code 1, a full run folder
    with one tlog per vehicle, then no child process and every port free."""
    out = tmp_path / "run"
    gcs_port = free_udp_port()
    proc = subprocess.run(
        qswarm(
            "run",
            "case2_small_obstacle",
            "--quiet",
            "--no-plots",
            "--out",
            str(out),
            "--set",
            "mission.max_time_s=6",
            "--gcs-port",
            str(gcs_port),
        ),
        capture_output=True,
        text=True,
        timeout=240,
        cwd=REPO,
    )
    assert proc.returncode == 1, proc.stderr  # 6 s is too short to arrive: reported
    assert "/ sitl" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "sitl" and summary["clock"] == "lockstep"
    assert summary["outer_ticks"] == 301
    assert len(list(out.glob("sitl-*-api.tlog"))) == 5
    assert not processes_mentioning(str(out))
    assert port_is_free(gcs_port)


@pytest.mark.parametrize(
    ("signum", "code"),
    [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -signal.SIGKILL)],
)
def test_an_interrupted_run_stops_every_vehicle_and_frees_every_port(signum, code, tmp_path):
    """Ctrl-C and SIGTERM: the run stops its vehicles and spinners; SIGKILL (no clean-up
    possible): they notice their parent is gone and stop by themselves."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        qswarm("run", "case1_big_obstacle", "--quiet", "--no-plots", "--out", str(out),
               "--gcs-port", str(free_udp_port()), "--idle-cpus", "spin"),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_until(lambda: proc.poll() is not None or (
            len(tlogs := list(out.glob("sitl-*-api.tlog"))) == 5
            and all(p.stat().st_size > 10000 for p in tlogs)), 120.0, "five vehicles flying")
        assert proc.poll() is None
        children = processes_mentioning(str(out), "-m gcs sitl")
        cmdlines = [Path(f"/proc/{p}/cmdline").read_bytes().decode() for p in children]
        ports = [int(m) for c in cmdlines for m in re.findall(r"udpout:127.0.0.1:(\d+)", c)]
        assert len(children) == 5 and len(ports) == 10
        spinners = processes_mentioning("-m gcs.station.scheduling", f" {proc.pid} ")
        assert len(spinners) == len(os.sched_getaffinity(0))
        proc.send_signal(signum)
        assert proc.wait(30) == code
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    wait_until(lambda: not processes_mentioning(str(out)) and not any(map(_alive, spinners)),
               5.0, "every vehicle and spinner stopped")
    assert all(port_is_free(p) for p in ports)


def test_realtime_run_keeps_its_schedule_and_qgc_sees_every_vehicle(tmp_path):
    """5 vehicles at speed 1 for 20 s: a pymavlink client on the ground-control port (where
    QGroundControl listens) sees all five system ids; the run is paced by the wall clock
    (missed deadlines are printed: how many a loaded machine misses is no test's business;
    that a miss is counted is the next test's)."""
    gcs_port = free_udp_port()
    watcher = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}")
    out = tmp_path / "run"
    proc = subprocess.Popen(
        qswarm(
            "run",
            "case1_big_obstacle",
            "--clock",
            "realtime",
            "--quiet",
            "--no-plots",
            "--out",
            str(out),
            "--set",
            "mission.max_time_s=20",
            "--gcs-port",
            str(gcs_port),
        ),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    seen: set[int] = set()
    try:
        while proc.poll() is None:
            msg = watcher.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None:
                seen.add(msg.get_srcSystem())
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        watcher.close()
    assert proc.returncode == 1, stderr  # 20 s: not arrived, reported
    assert seen == {1, 2, 3, 4, 5}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clock"] == "realtime" and summary["outer_ticks"] == 1001
    print(  # timings on a shared machine: logged, not asserted
        "realtime deadline misses:",
        summary["deadline_misses"],
        "of 1001 ticks,",
        f"max lateness {summary['max_lateness_s'] * 1000:.1f} ms,",
        f"wall time {summary['wall_time_s']:.2f} s for 20 s of sim time",
    )
    assert summary["wall_time_s"] > 19.5  # paced by the wall clock, never ahead of it
    assert not processes_mentioning(str(out))


def test_a_realtime_tick_whose_work_overruns_the_next_deadline_is_counted_missed():
    """Realtime: the station held up for 0.3 s in one tick's progress call (at sim 3 s) ends
    that tick's work after the next tick's deadline: counted as missed, and the next tick
    starts at least 0.3 s less one period late; the flight goes on, every tick flown and
    nobody lost."""
    res = load_scenario("case1_big_obstacle", ["mission.max_time_s=6"])
    held = []

    def progress(t_s: float, _distance: float) -> None:
        if t_s >= 3.0 and not held:
            held.append(t_s)
            time.sleep(0.3)  # (the overrun under test: the station busy for 0.3 s)

    flight, report = fly_sitl(res, Options(clock="realtime", gcs_port=free_udp_port()), progress)
    print(f"deadline misses {report.deadline_misses}, max lateness "
          f"{report.max_lateness_s * 1000:.0f} ms")
    assert report.deadline_misses >= 1
    assert report.max_lateness_s >= 0.3 - 1.0 / res.scenario.outer_hz
    assert report.ticks == len(flight.t_s) == 301
    assert report.formation["lost_vehicles"] == []


@pytest.mark.parametrize(("layout", "late_s"), [(False, 0.0), (True, 0.0), (False, 6.0)],
                         ids=["unpinned", "station-layout", "listener-late"])
def test_agents_in_two_station_processes_fly_the_engines_trajectory(tmp_path, layout, late_s):
    """``qswarm gcs --vehicles 1,2,3`` and ``--vehicles 4,5`` as two processes (two Zenoh
    peers, one connecting to the other), five lockstep SITL vehicles: each station's view of
    the whole swarm equals the in-process engine's. Without a layout each station says in one
    line that the bus owners are not pinned; with one (``qswarm stations``, a key file per
    station signing its MAVLink links and its bus states) each flies its own vehicles and
    takes every state of the other's as signed by its owner. ``listener-late``: the station
    that listens starts ``late_s`` after the one that connects to it (the staged fault: the
    other's first states go out before the sessions meet, and the first station to have the
    other's tick-0 states moves on): neither is left without a tick it missed."""
    overrides = ["mission.max_time_s=25"]
    res = load_scenario("case1_big_obstacle", overrides)
    engine = fly(res)
    *api_ports, gcs_port = free_udp_ports(6)
    zenoh_port = free_tcp_port()
    common = ["case1_big_obstacle", "--quiet", "--no-plots", "--set", overrides[0]]
    common += [
        "--swarm",
        "two",
        *[f"--connect={i + 1}=udpin:127.0.0.1:{p}" for i, p in enumerate(api_ports)],
    ]
    keys = {name: tmp_path / f"{name}.key" for name in ("a", "b")}
    own_flags = {"a": ["--vehicles", "1,2,3"], "b": ["--vehicles", "4,5"]}
    vehicle_flags: list[list[str]] = [[] for _ in api_ports]
    if layout:
        for key in keys.values():
            key.write_text(os.urandom(32).hex())
        printed = subprocess.run(qswarm("stations", f"a:1,2,3:{keys['a']}",
                                        f"b:4,5:{keys['b']}"),
                                 cwd=REPO, capture_output=True, text=True, check=True)
        (tmp_path / "stations.yaml").write_text(printed.stdout)
        for name in keys:  # each station flies its layout's vehicles (no --vehicles)
            own_flags[name] = ["--signing-key", str(keys[name]),
                               "--stations", str(tmp_path / "stations.yaml")]
        vehicle_flags = [["--signing-key", str(keys["a" if i < 3 else "b"])]
                         for i in range(len(api_ports))]
    with ExitStack() as stack:
        for i, port in enumerate(api_ports):
            stack.enter_context(
                sitl_process(
                    port,
                    gcs_port,
                    "--clock",
                    "lockstep",
                    "--start",
                    ",".join(map(str, res.scenario.starts_m[i])),
                    *vehicle_flags[i],
                    sysid=i + 1,
                    instance=i,
                )
            )
        started = {}
        for name, zenoh in (("b", ["--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}"]),
                            ("a", ["--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"])):
            started[name] = subprocess.Popen(
                qswarm("gcs", *common, *own_flags[name], "--out", str(tmp_path / name), *zenoh),
                cwd=REPO,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            if name == "b":
                time.sleep(late_s)  # the fault under test: the listener starts late
        stations = [started["a"], started["b"]]
        try:
            results = [s.communicate(timeout=240) for s in stations]
        finally:
            for s in stations:
                if s.poll() is None:
                    s.kill()
    for s, (_, err) in zip(stations, results, strict=True):
        assert s.returncode == 1, err  # 25 s: not arrived, reported
        assert err.count("bus owners not pinned") == (0 if layout else 1), err
    expected = engine.observed
    for (name, own), (_, err) in zip((("a", [0, 1, 2]), ("b", [3, 4])), results, strict=True):
        rows = np.loadtxt(
            tmp_path / name / "trajectory.csv", delimiter=",", skiprows=1, usecols=range(3, 9)
        )
        assert rows.shape == (len(engine.t_s) * 5, 6), f"station {name}: {err}"
        rows = rows.reshape(len(engine.t_s), 5, 6)
        assert np.abs(rows - expected).max() < 1e-6  # csv: 9 significant digits
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["own_vehicles"] == [i + 1 for i in own]
        assert summary["deadline_misses"] == 0  # lockstep: no deadlines
        if layout:  # (a state ahead of its owner's token is unowned; a re-queried one old)
            dropped = summary["bus_dropped"]
            assert dropped["foreign"] == dropped["signature"] == 0, dropped


class LossyRelay:
    """A UDP relay on 127.0.0.1 between one vehicle's API link and the station (a thread):
    the vehicle sends to :attr:`port`, the relay forwards to the station's port from its own
    socket and the station's answers back to the vehicle. Once :attr:`lossy` is set it drops
    every ``drop_every``-th datagram in each direction (counted per direction)."""

    def __init__(self, station_port: int, drop_every: int = 7) -> None:
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.station_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.station_side.bind(("127.0.0.1", 0))
        self.station = ("127.0.0.1", station_port)
        self.port = self.vehicle_side.getsockname()[1]
        self.drop_every = drop_every
        self.lossy = threading.Event()
        self.counted = {"up": 0, "down": 0}  # datagrams seen while lossy, per direction
        self.dropped = {"up": 0, "down": 0}  # up: station -> vehicle
        self._vehicle: tuple | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> LossyRelay:
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vehicle_side.close()
        self.station_side.close()

    def _passes(self, direction: str) -> bool:
        if not self.lossy.is_set():
            return True
        self.counted[direction] += 1
        if self.counted[direction] % self.drop_every:
            return True
        self.dropped[direction] += 1
        return False

    def _run(self) -> None:
        socks = [self.vehicle_side, self.station_side]
        while not self._stop.is_set():
            for sock in select.select(socks, [], [], 0.05)[0]:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:  # e.g. the station's port refused a datagram
                    continue
                if sock is self.vehicle_side:
                    self._vehicle = addr
                    if self._passes("down"):
                        self.station_side.sendto(data, self.station)
                elif self._vehicle is not None and self._passes("up"):
                    self.vehicle_side.sendto(data, self._vehicle)


def test_lockstep_run_through_a_lossy_link_equals_the_engine():
    """Grant protocol version 2: with a relay between the station and every vehicle that
    drops every 7th datagram in both directions during the flight (setpoint + grant one way,
    telemetry + ACK the other), the resent grants run no tick twice and the telemetry of a
    lost answer comes again: the trajectory is the engine's to the bit."""
    res = load_scenario("case1_big_obstacle", ["mission.max_time_s=6"])
    engine = fly(res)
    sysids = list(range(1, res.n_vehicles + 1))
    loop = OuterLoop.from_scenario(res)
    station_ports = free_udp_ports(len(sysids))
    with ExitStack() as stack:
        relays = [stack.enter_context(LossyRelay(port)) for port in station_ports]
        start_vehicles(stack, res, [f"udpout:127.0.0.1:{r.port}" for r in relays],
                       f"udpout:127.0.0.1:{free_udp_port()}", Options(clock="lockstep"))
        links = [
            stack.enter_context(VehicleLink(f"udpin:127.0.0.1:{port}", sysid=sysid,
                                            rate_hz=res.scenario.outer_hz, timeout=60.0,
                                            grant_resend_s=0.02,
                                            frame_origin=res.scenario.origin))
            for port, sysid in zip(station_ports, sysids, strict=True)
        ]
        wait_ready(links, say=lambda _line: None)  # (each vehicle's origin read)
        bus = stack.enter_context(Bus(zenoh_config(), swarm="lossy", own=sysids,
                                      time_base="sim"))
        agents = [Agent(loop, i, s, link, bus, start) for i, (s, link, start)
                  in enumerate(zip(sysids, links, res.scenario.starts_m, strict=True))]
        for agent in agents:
            agent.start_mission()
        for relay in relays:
            relay.lossy.set()
        sitl, clock = fly_station(res, agents, bus, sysids)
    assert_same_as_engine(sitl, engine)
    assert clock.ticks == len(engine.t_s) == 301
    for relay in relays:  # every vehicle lost datagrams both ways, about one in seven
        assert relay.dropped["up"] >= 301 // 7 and relay.dropped["down"] >= 301 // 7


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="Linux scheduling policies")
@pytest.mark.parametrize(("clock", "scheduling", "idle_cpus", "policy", "spinners"), [
    ("lockstep", None, None, "SCHED_OTHER", False),
    ("realtime", None, None, "SCHED_OTHER", False),
    ("lockstep", "batch", "halt", "SCHED_BATCH", False),
    ("lockstep", None, "spin", "SCHED_OTHER", True),
    ("realtime", "batch", "spin", "SCHED_BATCH", True),
])
def test_vehicles_and_spinners_are_scheduled_as_the_clock_or_the_flags_say(
        clock, scheduling, idle_cpus, policy, spinners):
    """Only the processes this test starts are looked at (an earlier test's child may still
    be exiting)."""
    res = load_scenario("case1_big_obstacle")
    urls = [f"udpout:127.0.0.1:{port}" for port in free_udp_ports(res.n_vehicles)]
    before = set(_children())
    with ExitStack() as stack:
        procs = start_vehicles(stack, res, urls, f"udpout:127.0.0.1:{free_udp_port()}",
                               Options(clock=clock, scheduling=scheduling, idle_cpus=idle_cpus))
        assert {os.sched_getscheduler(p.pid) for p in procs} == {getattr(os, policy)}
        others = set(_children()) - before - {p.pid for p in procs}
        if spinners:  # one per CPU, pinned to it, idle priority (set by each once it runs)
            wait_until(lambda: {os.sched_getscheduler(pid) for pid in others} == {os.SCHED_IDLE},
                       10.0, "every spinner at idle priority")
            assert sorted(next(iter(os.sched_getaffinity(pid))) for pid in others) == sorted(
                os.sched_getaffinity(0))
            assert all(len(os.sched_getaffinity(pid)) == 1 for pid in others)
        else:
            assert not others
    assert not set(_children()) & others  # the spinners stop with the vehicles

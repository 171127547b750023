"""The bus between real processes on loopback: states, liveliness, staleness, the router.

Every endpoint is 127.0.0.1 on a port the OS found free; children are started with
``subprocess`` (never fork once a session exists) and killed in a finaliser.
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from gcs.bus import Bus, StateFlags, VehicleState, state_key, zenoh_config
from tests import waiting

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

REPO = Path(__file__).resolve().parents[2]
SWARM = "test"

#: A child vehicle: publishes sysid argv[3] at 50 Hz and prints "got <seq> <x hex>" once it
#: has a state of sysid argv[4]; exits by itself after 30 s so it can never be orphaned long.
CHILD = """
import sys, time
from gcs.bus import Bus, StateFlags, VehicleState, zenoh_config
mode, endpoint, own, other = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
config = zenoh_config(mode=mode, connect=[endpoint], listen=[] if mode == "client" else None)
with Bus(config, swarm="test", own=[own]) as bus:
    bus.subscribe([other])
    reported, seq, end = False, 0, time.monotonic() + 30.0
    while time.monotonic() < end:
        bus.publish(VehicleState(own, seq, seq * 0.02, 1 / 3, -2.5e-300, 1e300, 0.1, 0.2, 0.3,
                                 3.141592653589793, StateFlags.ARMED | StateFlags.IN_AIR))
        seq += 1
        state = bus.latest(other)
        if state is not None and not reported:
            print("got", state.seq, state.x_m.hex(), flush=True)
            reported = True
        time.sleep(0.02)
"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Child:
    """A child process whose stdout lines are collected by a reader thread."""

    def __init__(self, args: tuple[str, ...]) -> None:
        env = os.environ | {"PYTHONPATH": str(REPO)}
        self.process = subprocess.Popen(
            [sys.executable, *args], cwd=REPO, env=env, text=True,
            stdout=subprocess.PIPE,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.put(line.strip())

    def read_line(self, timeout_s: float) -> str:
        """The next line of output, failing after ``timeout_s``."""
        try:
            return self.lines.get(timeout=timeout_s)
        except queue.Empty:
            pytest.fail(f"no output from child within {timeout_s} s")

    def signal(self, sig: signal.Signals) -> None:
        self.process.send_signal(sig)

    def stop(self) -> None:
        """Kill the child (resuming it first if stopped) and reap it."""
        self.process.send_signal(signal.SIGCONT)
        self.process.kill()
        self.process.wait(timeout=10)
        self._reader.join(timeout=10)
        assert self.process.stdout is not None
        self.process.stdout.close()


Spawn = Callable[..., Child]


@pytest.fixture
def spawn() -> Iterator[Callable[..., Child]]:
    """Start child processes (``python ARGS...``); every one is killed afterwards."""
    children: list[Child] = []

    def start(*args: str) -> Child:
        children.append(Child(args))
        return children[-1]

    yield start
    for child in children:
        child.stop()


def wait_until(condition: Callable[[], bool], timeout_s: float) -> float:
    """:func:`tests.waiting.wait_until` polling every 2 ms; the seconds it took."""
    return waiting.wait_until(condition, timeout_s, "bus condition", step=0.002)


def child_vehicle(spawn: Spawn, mode: str, to: str, own: int,
                  other: int) -> Child:  # fmt: skip
    return spawn("-c", CHILD, mode, to, str(own), str(other))


def publish_own(bus: Bus, sysid: int, seq: int) -> None:
    bus.publish(VehicleState(sysid, seq, seq * 0.02, 2.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0))


def test_two_processes_exchange_bit_identical_states(spawn: Spawn) -> None:
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM, own=[2]) as bus:
        bus.subscribe([1])
        publish_own(bus, 2, 0)  # before the child exists: served later by the queryable
        child = child_vehicle(spawn, "peer", endpoint(port), own=1, other=2)
        assert bus.wait_for([1], timeout_s=10.0)
        state = bus.latest(1)
        assert state is not None
        assert (state.x_m, state.y_m, state.z_m) == (1 / 3, -2.5e-300, 1e300)
        assert (state.vx_mps, state.vy_mps, state.vz_mps) == (0.1, 0.2, 0.3)
        assert state.yaw_rad == 3.141592653589793
        assert state.t_s == state.seq * 0.02
        assert state.flags == StateFlags.ARMED | StateFlags.IN_AIR
        assert bus.wait_for([1, 2], timeout_s=5.0, need="alive")
        assert child.read_line(timeout_s=10.0) == f"got 0 {(2.0).hex()}"
        seq = state.seq
        wait_until(lambda: bus.latest(1).seq > seq + 5, timeout_s=5.0)  # type: ignore[union-attr]


def test_killed_publisher_disappears_within_1_s(spawn: Spawn) -> None:
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM) as bus:
        bus.subscribe([1])
        child = child_vehicle(spawn, "peer", endpoint(port), own=1, other=2)
        assert bus.wait_for([1], timeout_s=10.0, need="alive")
        child.stop()
        assert wait_until(lambda: 1 not in bus.alive(), timeout_s=1.0) < 1.0


def test_hung_publisher_goes_stale_then_its_lease_expires(spawn: Spawn) -> None:
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM) as bus:
        bus.subscribe([1])
        child = child_vehicle(spawn, "peer", endpoint(port), own=1, other=2)
        assert bus.wait_for([1], timeout_s=10.0)
        assert not bus.is_stale(1, time.monotonic(), max_age_s=0.5)
        child.signal(signal.SIGSTOP)
        hung_s = time.monotonic()
        wait_until(lambda: bus.is_stale(1, time.monotonic(), max_age_s=0.2), timeout_s=1.0)
        assert 1 in bus.alive()  # its socket is open: only the lease can tell
        wait_until(lambda: 1 not in bus.alive(), timeout_s=3.0)
        expired_s = time.monotonic() - hung_s
        print(f"lease expired {expired_s:.2f} s after the publisher hung (lease 1000 ms)")
        assert expired_s > 0.5  # not before the lease (wait_until bounds it at 3 s)
        assert bus.latest(1) is not None  # the last known state is kept


def test_sim_time_staleness(spawn: Spawn) -> None:
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM, time_base="sim") as bus:
        bus.subscribe([1, 3])
        child_vehicle(spawn, "peer", endpoint(port), own=1, other=2)
        assert bus.wait_for([1], timeout_s=10.0)
        t_s = bus.latest(1).t_s  # type: ignore[union-attr]
        assert bus.age_s(1, t_s + 0.25) == pytest.approx(0.25)
        assert not bus.is_stale(1, t_s + 0.01, max_age_s=0.05)
        assert bus.is_stale(1, t_s + 1.0, max_age_s=0.05)
        assert bus.is_stale(3, t_s, max_age_s=1e9)  # never heard of
        assert not bus.wait_for([3], timeout_s=0.2)


def test_restarted_publisher_is_accepted_from_seq_0(spawn: Spawn) -> None:
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM) as bus:
        bus.subscribe([1])
        first = child_vehicle(spawn, "peer", endpoint(port), own=1, other=2)
        assert bus.wait_for([1], timeout_s=10.0)
        wait_until(lambda: bus.latest(1).seq >= 30, timeout_s=5.0)  # type: ignore[union-attr]
        first.stop()
        wait_until(lambda: 1 not in bus.alive(), timeout_s=1.0)
        child_vehicle(spawn, "peer", endpoint(port), own=1, other=2)
        wait_until(lambda: bus.latest(1).seq < 30, timeout_s=10.0)  # type: ignore[union-attr]


def test_one_process_bus_and_garbage_payloads() -> None:
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM, own=[1, 2]) as bus:
        bus.subscribe([1, 2])
        publish_own(bus, 1, 0)
        publish_own(bus, 2, 4)
        assert bus.wait_for([1, 2], timeout_s=5.0)
        wait_until(lambda: bus.alive() == {1, 2}, timeout_s=5.0)  # (own tokens: asynchronous)
        with pytest.raises(ValueError, match="seq 4 after 4"):
            publish_own(bus, 2, 4)
        with pytest.raises(ValueError, match="not one of"):
            publish_own(bus, 3, 0)
        with zenoh.open(zenoh_config(listen=[], connect=[endpoint(port)])) as other:
            # a put before the sessions have matched goes nowhere: wait for the queryable
            wait_until(lambda: any(r.ok is not None for r in other.get(
                state_key(SWARM, 1), timeout=0.5)), timeout_s=5.0)
            other.put(state_key(SWARM, 1), b"garbage")
            other.put(state_key(SWARM, 1), VehicleState(2, 99, *[0.0] * 8).encode())
            wait_until(lambda: bus.rejected == 2, timeout_s=5.0)
        assert bus.latest(1).seq == 0  # type: ignore[union-attr]
        publish_own(bus, 1, 1)
        wait_until(lambda: bus.latest(1).seq == 1, timeout_s=5.0)  # type: ignore[union-attr]


def test_own_states_are_recorded_at_publish_once_and_still_reach_other_sessions() -> None:
    port = free_port()
    seen: list[tuple[int, int]] = []
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM, own=[1],
             on_state=lambda st, _t: seen.append((st.sysid, st.seq))) as bus:  # fmt: skip
        bus.subscribe([1])
        with Bus(zenoh_config(listen=[], connect=[endpoint(port)]), swarm=SWARM) as other:
            other.subscribe([1])
            assert other.wait_for([1], timeout_s=5.0, need="alive")
            wait_until(bus.connected, 5.0)  # (own states go out while a peer is linked)
            # a put before the other's subscriber is matched reaches nobody
            wait_until(lambda: bus._publishers[1].matching_status.matching, 5.0)
            for seq in range(20):
                publish_own(bus, 1, seq)
                assert bus.wait_seq([1], seq, timeout_s=0.0)[0].seq == seq  # no waiting
            wait_until(lambda: (st := other.latest(1)) is not None and st.seq == 19, 5.0)
            assert other.wait_seq([1], 19, timeout_s=1.0)[0] == bus.latest(1)
        time.sleep(0.1)  # a duplicate through Zenoh would arrive by now
    assert seen == [(1, seq) for seq in range(20)]  # each own state exactly once


def test_a_station_that_starts_late_gets_the_very_tick_it_missed() -> None:
    """Lockstep start-up: the owner moves on to state k + 1 as soon as it has a late station's
    state k, perhaps before the late station had the owner's k (its puts went out before the
    sessions matched). The late one asks for k by number: the owner serves each of its last
    HISTORY states, and the asking bus takes one older than its latest into its history."""
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM, own=[1]) as bus:
        for seq in range(3):
            publish_own(bus, 1, seq)
        with Bus(zenoh_config(listen=[], connect=[endpoint(port)]), swarm=SWARM,
                 time_base="sim") as other:
            other.subscribe([1])
            assert other.wait_for([1], timeout_s=5.0)
            assert other.latest(1).seq == 2  # type: ignore[union-attr]
            assert [other.wait_seq([1], k, timeout_s=5.0)[0].seq for k in (0, 1)] == [0, 1]
            assert other.wait_seq([1], 0, timeout_s=0.0)[0] == VehicleState(
                1, 0, 0.0, 2.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0)
            assert other.latest(1).seq == 2  # type: ignore[union-attr]  # (history only)
            assert other.dropped["old"] == 0
            with pytest.raises(TimeoutError):  # never published: nothing to serve
                other.wait_seq([1], 5, timeout_s=0.5)


def test_a_state_published_with_no_other_session_reaches_a_later_one_signed() -> None:
    """Nobody else listens while the states go out (none is signed then); a session that
    comes later gets the last one from the queryable, signed: its guard accepts it."""
    port = free_port()
    with Bus(zenoh_config(listen=[endpoint(port)]), swarm=SWARM, own=[1]) as bus:
        for seq in range(5):
            publish_own(bus, 1, seq)
        with Bus(zenoh_config(listen=[], connect=[endpoint(port)]), swarm=SWARM) as other:
            other.subscribe([1])
            assert other.wait_for([1], timeout_s=5.0)
            assert other.latest(1) == VehicleState(1, 4, 4 * 0.02, 2.0, 0.0, 1.5, 0.0, 0.0,
                                                   0.0, 0.0)
            assert other.dropped["signature"] == other.dropped["foreign"] == 0


def test_router_relays_between_two_clients(spawn: Spawn) -> None:
    port = free_port()
    router = spawn("-m", "gcs", "router", "--listen", endpoint(port))
    lines = [router.read_line(timeout_s=10.0) for _ in range(3)]
    assert lines[1] == f"qswarm router: listening on {endpoint(port)}"
    assert lines[2].startswith("qswarm router: ready")
    config = zenoh_config(mode="client", listen=[], connect=[endpoint(port)])
    with Bus(config, swarm=SWARM, own=[2]) as bus:
        bus.subscribe([1])
        publish_own(bus, 2, 0)
        child = child_vehicle(spawn, "client", endpoint(port), own=1, other=2)
        assert bus.wait_for([1], timeout_s=10.0)
        assert bus.wait_for([1], timeout_s=5.0, need="alive")
        assert child.read_line(timeout_s=10.0).startswith("got 0 ")
        child.stop()
        wait_until(lambda: 1 not in bus.alive(), timeout_s=1.0)
    router.signal(signal.SIGTERM)
    assert router.read_line(timeout_s=10.0) == "qswarm router: stopped"
    assert router.process.wait(timeout=10) == 0

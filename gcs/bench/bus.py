"""Benchmark: one-way state propagation latency over the bus between two processes.

A child process publishes N vehicles at R Hz, stamping each state's ``t_s`` with
``time.monotonic()`` just before the put; this process receives them on a :class:`Bus` and
takes ``receive time - t_s``. CLOCK_MONOTONIC is one clock for every process of a host, so
the difference is the one-way latency: encode, Zenoh over loopback TCP, the callback thread
hop and decode. Both sessions are peers with explicit loopback endpoints.

:func:`measure` also takes another path: :mod:`gcs.bench.multihost` runs the publisher in a
network namespace of its own and both sessions as clients of a router in a third (network
namespaces share the kernel's monotonic clock).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from gcs.bus import Bus, VehicleState, zenoh_config

#: (vehicles, rate [Hz]) of each case.
CASES = ((5, 50.0), (50, 50.0))
DURATION_S = 3.0
_SWARM = "bench"
_WARMUP_S = 0.5


def bench_bus(duration_s: float = DURATION_S) -> list[dict]:
    """Latency p50/p99 [ms] of each case in :data:`CASES`, one dict per case."""
    return [measure(vehicles, rate_hz, duration_s) for vehicles, rate_hz in CASES]


def measure(vehicles: int, rate_hz: float, duration_s: float, *,
            config: zenoh.Config | None = None, endpoint: str | None = None,
            start: Callable[[list[str]], subprocess.Popen] | None = None,
            path: str = "2 processes (loopback)") -> dict:
    """One case: ``vehicles`` states at ``rate_hz`` for ``duration_s``. Default: this
    process listens on a free loopback port and the publisher connects to it; else this
    process opens ``config`` and ``start(argv)`` starts the publisher ``argv``, which connects
    to ``endpoint`` as a client. ``path`` names the route in the row."""
    latencies: list[float] = []
    lock = threading.Lock()

    def on_state(state: VehicleState, received_s: float) -> None:
        with lock:
            latencies.append(received_s - state.t_s)

    mode = "client"
    if config is None:
        endpoint, mode = f"tcp/127.0.0.1:{_free_port()}", "peer"
        config = zenoh_config(listen=[endpoint])
    sysids = range(1, vehicles + 1)
    with Bus(config, swarm=_SWARM, on_state=on_state) as bus:
        bus.subscribe(sysids)
        args = [sys.executable, "-m", "gcs.bench.bus", endpoint, str(vehicles), str(rate_hz),
                str(duration_s), mode]
        if start is None:
            env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[2])}
            child = subprocess.Popen(args, env=env)
        else:
            child = start(args)
        try:
            if not bus.wait_for(sysids, timeout_s=10.0, need="alive"):
                raise RuntimeError("bench_bus: the publisher process did not join")
            child.wait(timeout=duration_s + _WARMUP_S + 10.0)
            time.sleep(0.1)  # the last states in flight
        finally:
            child.kill()
            child.wait()
    with lock:
        ms = np.array(latencies) * 1e3
    expected = int(vehicles * rate_hz * duration_s)
    return {
        "name": f"bus latency, {rate_hz:g} Hz x {vehicles} vehicles, {path}",
        "vehicles": vehicles,
        "rate_hz": rate_hz,
        "received": int(ms.size),
        "expected": expected,
        "p50_ms": float(np.percentile(ms, 50)) if ms.size else float("nan"),
        "p99_ms": float(np.percentile(ms, 99)) if ms.size else float("nan"),
    }


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _publish(endpoint: str, vehicles: int, rate_hz: float, duration_s: float,
             mode: str = "peer") -> None:
    """The child: publish ``vehicles`` states every 1/rate_hz s for ``duration_s``, as a
    ``mode`` session connected to ``endpoint``."""
    sysids = range(1, vehicles + 1)
    config = zenoh_config(mode=mode, listen=[], connect=[endpoint])
    with Bus(config, swarm=_SWARM, own=sysids) as bus:
        time.sleep(_WARMUP_S)  # let the subscriptions reach this session
        period_s = 1.0 / rate_hz
        start = time.monotonic()
        for seq in range(int(duration_s * rate_hz)):
            time.sleep(max(0.0, start + seq * period_s - time.monotonic()))
            for sysid in sysids:
                bus.publish(VehicleState(sysid, seq, time.monotonic(), *[0.0] * 7))


if __name__ == "__main__":
    _publish(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]),
             *sys.argv[5:6])

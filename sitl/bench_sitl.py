"""SITL vehicle benchmarks, plus the small launcher and lockstep client they (and the
integration tests) use.

:func:`bench_sitl` returns rows ``{"name": ..., "values": {...}}``:

* CPU share of one realtime vehicle at the default stream rates (process CPU time / wall);
* lockstep grants per second through a pymavlink client (1 tick per grant, and 10);
* setpoint-received-to-applied latency p50/p99 in realtime (measured inside the vehicle from
  the datagram's arrival to the start of the control tick that uses it; stats JSON).
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl.link import CMD_LOCKSTEP_GRANT

REPO = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    """A UDP port the OS just handed out (bind port 0, then release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """A pymavlink ground station on a UDP socket bound to an OS-chosen port."""

    def __init__(self, sysid: int = 245, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=sysid, source_component=compid, dialect="common"
        )
        self.port = self.conn.port.getsockname()[1]
        self.mav = self.conn.mav
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.log: list = []  # every message received, in order
        self.pending: collections.deque = collections.deque()  # received, not yet waited on

    def recv(self, timeout: float = 1.0) -> list:
        """Messages of the next datagram(s) within ``timeout`` (possibly empty)."""
        r, _, _ = select.select([self.conn.port], [], [], timeout)
        if not r:
            return []
        out = []
        while True:
            try:
                data, addr = self.conn.port.recvfrom(65535)
            except BlockingIOError:
                break
            self.conn.clients.add(addr)
            out.extend(m for m in (self.parser.parse_buffer(data) or [])
                       if m.get_type() != "BAD_DATA")
        self.log.extend(out)
        self.pending.extend(out)
        return out

    def wait(self, mtype: str, timeout: float = 5.0, cond=None):
        """The first message of type ``mtype`` (satisfying ``cond``) within ``timeout``."""
        end = time.monotonic() + timeout
        while True:
            while self.pending:
                m = self.pending.popleft()
                if m.get_type() == mtype and (cond is None or cond(m)):
                    return m
            left = end - time.monotonic()
            if left <= 0:
                break
            self.recv(left)
        raise TimeoutError(f"no {mtype} within {timeout} s")

    def command(self, cmd: int, *params: float, target: int = 1, timeout: float = 5.0):
        """COMMAND_LONG; returns its COMMAND_ACK."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(target, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def drain(self) -> None:
        """Forget what was received but not waited on."""
        self.pending.clear()

    def grant(self, ticks: int, target: int = 1, timeout: float = 5.0):
        """Lockstep: advance ``ticks`` control ticks; returns the done ACK."""
        ack = self.command(CMD_LOCKSTEP_GRANT, float(ticks), target=target, timeout=timeout)
        self.pending.clear()  # the interval's telemetry stays in ``log``
        return ack

    def close(self) -> None:
        self.conn.close()


@contextlib.contextmanager
def sitl_process(api_port: int, gcs_port: int, *extra: str, sysid: int = 1,
                 instance: int = 0, log_dir: str | None = None, env=None):
    """Start ``python -m sitl`` sending to the given local ports; always killed at exit."""
    cmd = [sys.executable, "-m", "sitl", "--instance", str(instance), "--sysid", str(sysid),
           "--api-url", f"udpout:127.0.0.1:{api_port}",
           "--gcs-url", f"udpout:127.0.0.1:{gcs_port}", *extra]
    if log_dir:
        cmd += ["--log-dir", log_dir]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env or os.environ.copy(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(3.0)
        if proc.stderr:
            proc.stderr.close()


def warm_kernels() -> None:
    """Compile (or load) the numba kernels once, so child processes start fast."""
    import numpy as np

    from sitl.dynamics import hover_state
    from sitl.params import load_vehicle
    from sitl.simulate import advance

    cfg = load_vehicle()
    s = hover_state()[None, :].copy()
    advance(s, np.zeros((1, 10)), cfg.airframe.as_array(), cfg.inner_loop.as_array(),
            1e-3, 2, 1)


def _lockstep_rate(ticks_per_grant: int, seconds: float = 3.0) -> tuple[float, float]:
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep"):
        api.wait("HEARTBEAT", 30.0)
        api.grant(1)
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            api.grant(ticks_per_grant)
            n += 1
            api.log.clear()
        dt = time.perf_counter() - t0
    api.close()
    gcs.close()
    return n / dt, n * ticks_per_grant / dt


def _realtime_stats(seconds: float) -> dict:
    api, gcs = Client(), Client()
    with tempfile.TemporaryDirectory() as tmp:
        with sitl_process(api.port, gcs.port, log_dir=tmp):
            api.wait("HEARTBEAT", 30.0)
            # Setpoints at 50 Hz (position hold at the start: nothing moves, all is measured).
            t_end = time.perf_counter() + seconds
            while time.perf_counter() < t_end:
                api.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 0.0, 0.0, 0.0,
                    0, 0, 0, 0, 0, 0, 0.0, 0.0)
                api.recv(0.02)
                api.log.clear()
                api.drain()
        stats = json.loads(next(Path(tmp).glob("*-stats.json")).read_text())
    api.close()
    gcs.close()
    return stats


def bench_sitl(realtime_s: float = 8.0, lockstep_s: float = 3.0) -> list[dict]:
    """Measure one SITL vehicle; see the module docstring for the rows."""
    warm_kernels()
    stats = _realtime_stats(realtime_s)
    g1, t1 = _lockstep_rate(1, lockstep_s)
    g10, t10 = _lockstep_rate(10, lockstep_s)
    lat = stats["setpoint_latency_s"]

    def ms(x):
        return None if x is None else round(1e3 * x, 3)

    return [
        {"name": "sitl realtime CPU share (default rates, 1 vehicle)",
         "values": {"cpu_percent": round(100.0 * stats["cpu_s"] / stats["wall_s"], 2),
                    "wall_s": round(stats["wall_s"], 2)}},
        {"name": "sitl lockstep grants through pymavlink",
         "values": {"grants_per_s_1tick": round(g1), "ticks_per_s_1tick": round(t1),
                    "grants_per_s_10tick": round(g10), "ticks_per_s_10tick": round(t10)}},
        {"name": "sitl setpoint received -> applied latency (realtime)",
         "values": {"p50_ms": ms(lat["p50"]), "p99_ms": ms(lat["p99"]), "n": lat["n"]}},
    ]


if __name__ == "__main__":
    for row in bench_sitl():
        print(row["name"], json.dumps(row["values"]))

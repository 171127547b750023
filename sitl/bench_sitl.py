"""``qswarm bench sitl``: what one SITL vehicle process costs and how fast it answers.

:func:`bench_sitl` returns rows ``{"name": ..., <number columns>}`` (the format of
:mod:`gcs.bench`):

* ``sitl/cpu_realtime_resting`` and ``sitl/cpu_realtime_hovering``: CPU share of one
  realtime vehicle at the default stream rates (process CPU time / wall time, %, over a
  window after start-up; resting = disarmed on the ground with 50 Hz setpoints arriving,
  hovering = armed and holding 2.5 m after a takeoff);
* ``sitl/lockstep_1tick`` and ``sitl/lockstep_10tick``: lockstep grants and control ticks
  per second through a pymavlink client (one grant in flight at a time);
* ``sitl/setpoint_latency``: setpoint datagram received -> start of the control tick that
  uses it, p50/p99 [ms], measured inside the vehicle (stats JSON) in realtime.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink.dialects.v20 import common as mavlink

from sitl.client import Client
from sitl.launch import sitl_process, warm_kernels

_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _process_cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` [s] (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def _serve(api: Client, gcs: Client, seconds: float, setpoint_z_ned: float | None) -> None:
    """Act as a station for ``seconds``: read both links, stream setpoints at 50 Hz."""
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        if setpoint_z_ned is not None:
            api.mav.set_position_target_local_ned_send(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 0.0, 0.0, setpoint_z_ned,
                0, 0, 0, 0, 0, 0, math.nan, 0.0)
        api.recv(0.02)
        gcs.recv(0.0)
        for c in (api, gcs):
            c.log.clear()
            c.drain()


def _realtime(seconds: float, hover: bool) -> tuple[float, dict]:
    """(CPU share [%] after start-up, stats JSON) of one realtime vehicle."""
    api, gcs = Client(), Client()
    with tempfile.TemporaryDirectory() as tmp:
        with sitl_process(api.port, gcs.port, log_dir=tmp) as proc:
            api.wait("HEARTBEAT", 60.0)
            if hover:
                api.command(400, 1.0, timeout=60.0)
                api.command(22, *[math.nan] * 7, timeout=60.0)  # to MIS_TAKEOFF_ALT
                _serve(api, gcs, 5.0, None)
            else:
                _serve(api, gcs, 1.0, 0.0)
            cpu0, wall0 = _process_cpu_s(proc.pid), time.perf_counter()
            _serve(api, gcs, seconds, None if hover else 0.0)
            share = 100.0 * (_process_cpu_s(proc.pid) - cpu0) / (time.perf_counter() - wall0)
        stats = json.loads(next(Path(tmp).glob("*-stats.json")).read_text())
    api.close()
    gcs.close()
    return share, stats


def _lockstep_rate(ticks_per_grant: int, seconds: float) -> tuple[float, float]:
    """(grants per second, ticks per second) of back-to-back grants."""
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep"):
        api.wait("HEARTBEAT", 60.0)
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


def bench_sitl(realtime_s: float = 10.0, lockstep_s: float = 3.0) -> list[dict]:
    """Measure one SITL vehicle; see the module docstring for the rows."""
    warm_kernels()
    rest_cpu, stats = _realtime(realtime_s, hover=False)
    hover_cpu, _ = _realtime(realtime_s, hover=True)
    rows = [
        {"name": "sitl/cpu_realtime_resting", "cpu_percent": round(rest_cpu, 2),
         "wall_s": realtime_s},
        {"name": "sitl/cpu_realtime_hovering", "cpu_percent": round(hover_cpu, 2),
         "wall_s": realtime_s},
    ]
    for ticks in (1, 10):
        grants, tick_rate = _lockstep_rate(ticks, lockstep_s)
        rows.append({"name": f"sitl/lockstep_{ticks}tick", "grants_per_s": round(grants),
                     "ticks_per_s": round(tick_rate)})
    lat = stats["setpoint_latency_s"]
    rows.append({"name": "sitl/setpoint_latency",
                 "p50_ms": round(1e3 * lat["p50"], 3) if lat["n"] else math.nan,
                 "p99_ms": round(1e3 * lat["p99"], 3) if lat["n"] else math.nan,
                 "n": lat["n"]})
    return rows


if __name__ == "__main__":
    for row in bench_sitl():
        print(json.dumps(row))

"""``qswarm bench sitl``: what one SITL vehicle process costs and how fast it answers.

:func:`bench_sitl` returns rows ``{"name": ..., <number columns>}`` (the format of
:mod:`gcs.bench`):

* ``sitl/cpu_realtime_resting`` and ``sitl/cpu_realtime_hovering``: CPU share of one
  realtime vehicle at the default stream rates (process CPU time / wall time, %, over a
  window after start-up; resting = disarmed on the ground with 50 Hz setpoints arriving,
  hovering = armed and holding 2.5 m after a takeoff);
* ``sitl/lockstep_1tick`` and ``sitl/lockstep_10tick``: lockstep grants and control ticks
  per second through a lean pymavlink station (:class:`_Station`; one grant in flight at a
  time; the vehicle rests disarmed on the ground);
* ``sitl/lockstep_outer_loop``: outer-loop ticks per second of one vehicle hovering in
  OFFBOARD, one tick = one SET_POSITION_TARGET_LOCAL_NED + one grant of 10 control ticks
  (a 50 Hz outer loop), the station reading the vehicle's LOCAL_POSITION_NED of each tick;
* the lockstep rows also give ``vehicle_cpu_us``: CPU time of the vehicle process per grant
  (per outer tick) [us], what N vehicles sharing the cores cost;
* ``sitl/setpoint_latency``: setpoint datagram received -> start of the control tick that
  uses it, p50/p99 [ms], measured inside the vehicle (stats JSON) in realtime.
"""

from __future__ import annotations

import json
import math
import os
import select
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink.dialects.v20 import common as mavlink

from sitl.client import Client
from sitl.commands import CMD_LOCKSTEP_GRANT
from sitl.endpoint import install_fast_pack
from sitl.launch import sitl_process, warm_kernels
from sitl.mavframes import FrameReader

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


class _Station:
    """The lean lockstep ground station of the benchmark (one grant in flight at a time).

    It sends pre-built message objects packed by :func:`sitl.endpoint.fast_pack` (pymavlink's
    bytes) and reads with the station's frame stepper (:class:`sitl.mavframes.FrameReader`,
    the one :class:`gcs.link.VehicleLink` uses): of what arrives it decodes only what a 50 Hz
    outer loop needs, COMMAND_ACK (the grant is done) and LOCAL_POSITION_NED (the position to
    act on); the other frames are stepped over by their MAVLink 2 header.
    """

    def __init__(self, client: Client) -> None:
        self.sock = client.conn.port
        self.addr = next(iter(client.conn.clients))  # the vehicle (it has sent to us)
        self.mav = client.mav
        self.reader = FrameReader(messages=(_ACK,), fields=(_LPN,))
        self.m_grant = install_fast_pack(mavlink.MAVLink_command_long_message(
            1, 1, CMD_LOCKSTEP_GRANT, 0, 0, 0, 0, 0, 0, 0, 0))
        self.m_sp = install_fast_pack(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0,
            math.pi / 2, 0.0))
        #: the latest LOCAL_POSITION_NED: (time_boot_ms, x, y, z, vx, vy, vz)
        self.lpn: tuple | None = None

    def _send(self, msg) -> None:
        mav = self.mav
        self.sock.sendto(msg.pack(mav), self.addr)
        mav.seq = (mav.seq + 1) % 256

    def setpoint(self, n: float, e: float, d: float) -> None:
        m = self.m_sp
        m.x, m.y, m.z = n, e, d
        self._send(m)

    def grant(self, ticks: int, timeout: float = 5.0):
        """Grant ``ticks`` control ticks; returns the done COMMAND_ACK."""
        self.m_grant.param1 = float(ticks)
        self._send(self.m_grant)
        end = time.perf_counter() + timeout
        while True:
            if not select.select([self.sock], [], [], max(0.0, end - time.perf_counter()))[0]:
                raise TimeoutError("no COMMAND_ACK for the grant")
            while True:
                try:
                    data = self.sock.recv(65535)
                except BlockingIOError:
                    break
                ack = None
                for msg_id, _src, _comp, body in self.reader.read(data):
                    if msg_id == _LPN:
                        self.lpn = body
                    elif msg_id == _ACK and body.command == CMD_LOCKSTEP_GRANT:
                        ack = body
                if ack is not None:
                    return ack


_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_LPN_Z = 3  # index of z in a LOCAL_POSITION_NED field tuple


def _lockstep_rate(ticks_per_grant: int, seconds: float) -> tuple[float, float, float]:
    """(grants per second, ticks per second, vehicle CPU per grant [us]) of back-to-back
    grants."""
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep") as proc:
        api.wait("HEARTBEAT", 60.0)
        api.grant(1)
        station = _Station(api)
        n = 0
        cpu0, t0 = _process_cpu_s(proc.pid), time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            station.grant(ticks_per_grant)
            n += 1
        dt, cpu = time.perf_counter() - t0, _process_cpu_s(proc.pid) - cpu0
    api.close()
    gcs.close()
    return n / dt, n * ticks_per_grant / dt, 1e6 * cpu / n


def _outer_loop_rate(seconds: float, ticks_per_grant: int = 10) -> tuple[float, float, float]:
    """(outer-loop ticks per second, control ticks per second, vehicle CPU per outer tick
    [us]) of a hovering vehicle in OFFBOARD: per outer tick a position setpoint, then a grant
    of ``ticks_per_grant``."""
    api, gcs = Client(), Client()
    hz = 500
    with sitl_process(api.port, gcs.port, "--clock", "lockstep") as proc:
        api.wait("HEARTBEAT", 60.0)
        api.command(400, 1.0, timeout=30.0)
        api.command(22, *[math.nan] * 7, timeout=30.0)  # to MIS_TAKEOFF_ALT (2.5 m)
        for _ in range(100):
            api.grant(hz // 5)
            if any(m.get_type() == "STATUSTEXT" and m.text == "Takeoff complete"
                   for m in api.log):
                break
            api.log.clear()
        station = _Station(api)
        for _ in range(5):
            station.setpoint(0.0, 0.0, -2.5)
        if api.command(176, 1, 6, 0, timeout=30.0).result != 0:  # OFFBOARD
            raise RuntimeError("the vehicle refused OFFBOARD")
        api.log.clear()
        n = 0
        cpu0, t0 = _process_cpu_s(proc.pid), time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            station.setpoint(0.0, 0.0, -2.5)  # hold 2.5 m; station.lpn is the latest position
            station.grant(ticks_per_grant)
            n += 1
        dt, cpu = time.perf_counter() - t0, _process_cpu_s(proc.pid) - cpu0
        if station.lpn is None or abs(station.lpn[_LPN_Z] + 2.5) > 0.5:
            raise RuntimeError("the vehicle did not hover during the outer-loop benchmark")
    api.close()
    gcs.close()
    return n / dt, n * ticks_per_grant / dt, 1e6 * cpu / n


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
        grants, tick_rate, cpu_us = _lockstep_rate(ticks, lockstep_s)
        rows.append({"name": f"sitl/lockstep_{ticks}tick", "grants_per_s": round(grants),
                     "ticks_per_s": round(tick_rate), "vehicle_cpu_us": round(cpu_us)})
    outer, tick_rate, cpu_us = _outer_loop_rate(lockstep_s)
    rows.append({"name": "sitl/lockstep_outer_loop", "outer_ticks_per_s": round(outer),
                 "ticks_per_s": round(tick_rate), "vehicle_cpu_us": round(cpu_us)})
    lat = stats["setpoint_latency_s"]
    rows.append({"name": "sitl/setpoint_latency",
                 "p50_ms": round(1e3 * lat["p50"], 3) if lat["n"] else math.nan,
                 "p99_ms": round(1e3 * lat["p99"], 3) if lat["n"] else math.nan,
                 "n": lat["n"]})
    return rows


if __name__ == "__main__":
    for row in bench_sitl():
        print(json.dumps(row))

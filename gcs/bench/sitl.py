"""``qswarm bench sitl``: what one SITL vehicle process costs and how fast it answers.

:func:`bench_sitl` returns rows ``{"name": ..., <number columns>}`` (the format of
:mod:`gcs.bench.suites`):

* family ``realtime``: ``sitl/cpu_realtime_resting`` and ``sitl/cpu_realtime_hovering``: CPU
  share of one realtime vehicle at the default stream rates with 50 Hz setpoints arriving
  (process CPU time / wall time, %, over a window after start-up; resting = disarmed on the
  ground, hovering = armed, holding 2.5 m in OFFBOARD after a takeoff);
* family ``lockstep``: ``sitl/lockstep_1tick`` and ``sitl/lockstep_10tick``: lockstep grants and
  control ticks per second through a lean pymavlink station (:class:`_Station`; one grant in
  flight at a time; the vehicle rests disarmed on the ground);
* ``sitl/lockstep_outer_loop`` (family ``lockstep``): outer-loop ticks per second of one vehicle
  hovering in OFFBOARD, one tick = one datagram of a SET_POSITION_TARGET_LOCAL_NED and a grant
  (protocol version 2, with its end tick) of 10 control ticks (a 50 Hz outer loop), the station
  reading the vehicle's LOCAL_POSITION_NED of each tick; on the API link only HEARTBEAT (1 Hz),
  LOCAL_POSITION_NED and ATTITUDE (50 Hz) stream, the GCS link keeps its defaults (what a
  lockstep station asks for); ``sitl/lockstep_outer_loop_default_streams``: the same with the
  default API streams;
* the lockstep rows also give ``vehicle_cpu_us``: CPU time of the vehicle process per grant (per
  outer tick) [us], what N vehicles sharing the cores cost;
* ``sitl/setpoint_latency`` (family ``realtime``): setpoint datagram received -> start of the
  control tick that uses it, p50/p99 [ms], measured inside the vehicle (stats JSON) in realtime,
  hovering.
"""

from __future__ import annotations

import json
import math
import os
import select
import tempfile
import time
from collections.abc import Collection
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from common.launch import sitl_process
from common.mavlink.constants import CMD_LOCKSTEP_GRANT, END_SPLIT, TICKS_MASK
from common.mavlink.framing import install_fast_pack
from common.mavlink.reader import FrameReader
from gcs.bench.suites import FAMILIES
from sitl.mavlink.streams import API, DEFAULT_RATES_HZ
from sitl.probe import Client
from sitl.warmups import VEHICLE, warm

_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
_SETPOINT_S = 0.02  #: the realtime station's setpoint period [s] (50 Hz)


def _process_cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` [s] (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def _serve(api: Client, gcs: Client, seconds: float, setpoint_z_ned: float | None) -> None:
    """Act as a station for ``seconds``: read both links and, with ``setpoint_z_ned``, send a
    position setpoint (0, 0, z) every 20 ms of wall time (50 Hz)."""
    now = time.perf_counter()
    t_end, next_sp = now + seconds, now
    while now < t_end:
        if setpoint_z_ned is not None and now >= next_sp:
            api.mav.set_position_target_local_ned_send(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 0.0, 0.0, setpoint_z_ned,
                0, 0, 0, 0, 0, 0, math.pi / 2, 0.0)
            next_sp += _SETPOINT_S
        api.recv(max(0.0, min(next_sp if setpoint_z_ned is not None else t_end, t_end) - now))
        gcs.recv(0.0)
        for c in (api, gcs):
            c.log.clear()
            c.drain()
        now = time.perf_counter()


def _realtime(seconds: float, hover: bool) -> tuple[float, dict]:
    """(CPU share [%] after start-up, stats JSON) of one realtime vehicle receiving 50 Hz
    setpoints: resting disarmed on the ground, or (``hover``) hovering at 2.5 m in OFFBOARD."""
    api, gcs = Client(), Client()
    with tempfile.TemporaryDirectory() as tmp:
        with sitl_process(api.port, gcs.port, log_dir=tmp) as proc:
            api.wait("HEARTBEAT", 60.0)
            if hover:
                api.command(400, 1.0, timeout=60.0)
                api.command(22, *[math.nan] * 7, timeout=60.0)  # to MIS_TAKEOFF_ALT (2.5 m)
                api.wait("STATUSTEXT", 30.0, lambda m: m.text == "Takeoff complete")
                _serve(api, gcs, 0.5, -2.5)
                if api.command(176, 1, 6, 0, timeout=30.0).result != 0:  # OFFBOARD
                    raise RuntimeError("the vehicle refused OFFBOARD")
            _serve(api, gcs, 1.0, -2.5 if hover else 0.0)
            cpu0, wall0 = _process_cpu_s(proc.pid), time.perf_counter()
            _serve(api, gcs, seconds, -2.5 if hover else 0.0)
            share = 100.0 * (_process_cpu_s(proc.pid) - cpu0) / (time.perf_counter() - wall0)
        stats = json.loads(next(Path(tmp).glob("*-stats.json")).read_text())
    api.close()
    gcs.close()
    return share, stats


class _Station:
    """The lean lockstep ground station of the benchmark (one grant in flight at a time).

    It sends pre-built message objects packed by :func:`sitl.mavlink.endpoint.fast_pack`
    (pymavlink's
    bytes) and reads with the station's frame stepper (:class:`common.mavlink.reader.FrameReader`,
    the one :class:`gcs.mavlink.client.VehicleLink` uses): of what arrives it decodes only what a
    50 Hz
    outer loop needs, COMMAND_ACK (the grant is done) and LOCAL_POSITION_NED (the position to
    act on); the other frames are stepped over by their MAVLink 2 header. An outer tick
    (:meth:`step`) is grant protocol version 2 as the station flies it: the setpoint and a
    grant with its end tick in one datagram.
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
        self.ticks = 0  #: the vehicle's tick count, from the latest grant's ACK

    def _frame(self, msg) -> bytes:
        mav = self.mav
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def setpoint(self, n: float, e: float, d: float) -> None:
        m = self.m_sp
        m.x, m.y, m.z = n, e, d
        self.sock.sendto(self._frame(m), self.addr)

    def grant(self, ticks: int, timeout: float = 5.0):
        """A relative grant (protocol version 1) of ``ticks``; returns the done COMMAND_ACK."""
        g = self.m_grant
        g.param1, g.param2, g.param3 = float(ticks), 0.0, 0.0
        self.sock.sendto(self._frame(g), self.addr)
        ack = self._wait_ack(None, timeout)
        self.ticks = ack.result_param2
        return ack

    def step(self, n: float, e: float, d: float, ticks: int, timeout: float = 5.0) -> None:
        """One outer tick: the setpoint and a grant of ``ticks`` ending at ``self.ticks +
        ticks``, in one datagram; returns once that grant's ACK is in."""
        end = self.ticks + ticks
        m, g = self.m_sp, self.m_grant
        m.x, m.y, m.z = n, e, d
        g.param1, g.param2, g.param3 = float(ticks), float(end % END_SPLIT), float(
            end // END_SPLIT)
        self.sock.sendto(self._frame(m) + self._frame(g), self.addr)
        self._wait_ack(end & TICKS_MASK, timeout)
        self.ticks = end

    def _wait_ack(self, ticks: int | None, timeout: float):
        """The grant's COMMAND_ACK (with ``result_param2 == ticks`` unless None), reading
        LOCAL_POSITION_NED on the way."""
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
                    elif (msg_id == _ACK and body.command == CMD_LOCKSTEP_GRANT
                          and (ticks is None or body.result_param2 == ticks)):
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


def _lean_api_streams(api: Client) -> None:
    """What a lockstep station keeps on the API link: HEARTBEAT (1 Hz), LOCAL_POSITION_NED and
    ATTITUDE (50 Hz); every other stream off (SET_MESSAGE_INTERVAL -1)."""
    keep = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1e6, _LPN: 2e4,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 2e4}  # message id -> interval [us]
    for mid in (mid for mid, hz in DEFAULT_RATES_HZ.items() if hz[API] > 0):
        if api.command(511, mid, keep.get(mid, -1), timeout=30.0).result != 0:
            raise RuntimeError(f"the vehicle refused SET_MESSAGE_INTERVAL {mid}")


def _outer_loop_rate(seconds: float, lean: bool, ticks_per_grant: int = 10
                     ) -> tuple[float, float, float]:
    """(outer-loop ticks per second, control ticks per second, vehicle CPU per outer tick
    [us]) of a hovering vehicle in OFFBOARD: per outer tick one datagram of a position
    setpoint and a grant (protocol version 2) of ``ticks_per_grant``; ``lean``: only the
    API streams a lockstep station keeps (:func:`_lean_api_streams`), else the defaults."""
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
        if lean:
            _lean_api_streams(api)
        station = _Station(api)
        for _ in range(5):
            station.setpoint(0.0, 0.0, -2.5)
        if api.command(176, 1, 6, 0, timeout=30.0).result != 0:  # OFFBOARD
            raise RuntimeError("the vehicle refused OFFBOARD")
        api.log.clear()
        station.grant(0)  # learn the tick count
        n = 0
        cpu0, t0 = _process_cpu_s(proc.pid), time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            station.step(0.0, 0.0, -2.5, ticks_per_grant)  # hold 2.5 m; lpn: the position
            n += 1
        dt, cpu = time.perf_counter() - t0, _process_cpu_s(proc.pid) - cpu0
        if station.lpn is None or abs(station.lpn[_LPN_Z] + 2.5) > 0.5:
            raise RuntimeError("the vehicle did not hover during the outer-loop benchmark")
    api.close()
    gcs.close()
    return n / dt, n * ticks_per_grant / dt, 1e6 * cpu / n


def bench_sitl(realtime_s: float = 10.0, lockstep_s: float = 3.0,
               families: Collection[str] = tuple(FAMILIES["sitl"])) -> list[dict]:
    """Measure one SITL vehicle; see the module docstring for the rows."""
    warm(VEHICLE)
    rows = []
    if "realtime" in families:
        rest_cpu, _ = _realtime(realtime_s, hover=False)
        hover_cpu, stats = _realtime(realtime_s, hover=True)
        rows += [
            {"name": "sitl/cpu_realtime_resting", "cpu_percent": round(rest_cpu, 2),
             "wall_s": realtime_s},
            {"name": "sitl/cpu_realtime_hovering", "cpu_percent": round(hover_cpu, 2),
             "wall_s": realtime_s},
        ]
    if "lockstep" in families:
        for ticks in (1, 10):
            grants, tick_rate, cpu_us = _lockstep_rate(ticks, lockstep_s)
            rows.append({"name": f"sitl/lockstep_{ticks}tick", "grants_per_s": round(grants),
                         "ticks_per_s": round(tick_rate), "vehicle_cpu_us": round(cpu_us)})
        for name, lean in (("", True), ("_default_streams", False)):
            outer, tick_rate, cpu_us = _outer_loop_rate(lockstep_s, lean)
            rows.append({"name": f"sitl/lockstep_outer_loop{name}",
                         "outer_ticks_per_s": round(outer), "ticks_per_s": round(tick_rate),
                         "vehicle_cpu_us": round(cpu_us)})
    if "realtime" in families:
        lat = stats["setpoint_latency_s"]
        rows.append({"name": "sitl/setpoint_latency",
                     "p50_ms": round(1e3 * lat["p50"], 3) if lat["n"] else math.nan,
                     "p99_ms": round(1e3 * lat["p99"], 3) if lat["n"] else math.nan,
                     "n": lat["n"]})
    return rows

if __name__ == "__main__":
    for row in bench_sitl():
        print(json.dumps(row))

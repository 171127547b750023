"""The flight of ``qswarm run --autopilot px4|ardupilot``: the firmware vehicles
(:mod:`gcs.station.firmware`) flown by the station, on the wall clock x ``--speed`` or on the
fleet clock (:class:`FaceClocks`: docs/firmware-faces.md, "The fleet clock"), by the station's
own loop (:func:`gcs.station.loop.fly_station`); the run folder's firmware logs, version and
step response."""

from __future__ import annotations

import math
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

from common.launch import GCS_PORT, free_udp_ports, reserve_udp_ports
from common.origin import origin_point, vehicle_origin
from common.terminal import say
from gcs.mavlink.errors import LinkError
from gcs.sim.engine import Flight
from gcs.sim.run_folder import TrajectoryFile
from gcs.sim.scenario import ResolvedScenario
from gcs.station.firmware import (
    CONNECT_S,
    FirmwareVehicle,
    firmware_version,
    keep_logs,
    log_tails,
    px4_bundle,
    start_vehicle,
    write_leader_step_response,
)
from gcs.station.loop import ClockReport
from gcs.station.options import Options


def fly_fleet(
    res: ResolvedScenario,
    autopilot: str,
    options: Options,
    progress: Callable[[float, float], None] | None = None,
    *,
    trajectory: TrajectoryFile | None = None,
) -> tuple[Flight, ClockReport, dict]:
    """Fly the scenario with one ``autopilot`` firmware and face per vehicle (module
    docstring), the clock ``options.clock``: realtime on the wall clock x ``options.speed``;
    lockstep brought up on the wall clock x speed, then flown on the fleet clock
    (:class:`FaceClocks`); always stops them, then keeps their logs in
    ``options.log_dir`` (:func:`keep_logs`, also when the flight ended early) and, after a whole
    flight, the leader's step response there. Returns the flight, the clock report and the
    summary's extra keys: ``autopilot``, ``version`` (the leader's firmware) and
    ``firmware_logs``. A vehicle whose firmware exits mid-flight, or whose face stops
    answering the fleet clock, is lost (the others fly on, as with our own vehicles); the
    links are unsigned (real firmware: say so)."""
    from common.mavlink.signing import unsigned_line
    from gcs.bus import Bus, zenoh_config
    from gcs.mavlink.budget import say_budget
    from gcs.mavlink.client import VehicleLink
    from gcs.station.loop import fly_station
    from gcs.station.takeover import bring_up
    from gcs.station.watch import LinkWatch
    from sitl.warming import compile_kernels
    from sitl.warmups import FACE

    speed, lost_after_s = options.speed, options.lost_after_s
    lockstep_lost_after_s, log_dir = options.lockstep_lost_after_s, options.log_dir
    sc = res.scenario
    sysids = list(range(1, res.n_vehicles + 1))
    print(unsigned_line(f"qswarm run --autopilot {autopilot}"), file=sys.stderr, flush=True)
    say_budget(sc, False, False)
    compile_kernels(children=(FACE,))  # (the faces load them instead of compiling N times)
    vehicles: list[FirmwareVehicle] = []
    with tempfile.TemporaryDirectory(prefix=f"qswarm-{autopilot}-") as tmp:
        try:
            with ExitStack() as stack:
                root = stack.enter_context(px4_bundle()) if autopilot == "px4" else None
                links = {}
                for sysid, sock in zip(sysids, reserve_udp_ports(len(sysids), {GCS_PORT}),
                                       strict=True):
                    port = sock.getsockname()[1]
                    sock.close()  # the link binds the port at once
                    links[sysid] = stack.enter_context(VehicleLink(
                        f"udpin:127.0.0.1:{port}", sysid=sysid,
                        rate_hz=sc.link.rate_of("telemetry_hz", sc.outer_hz), wait=False,
                        frame_origin=sc.origin, heartbeat_s=1.0))
                lockstep = options.lockstep
                clock_ports = (dict(zip(sysids, free_udp_ports(len(sysids)), strict=True))
                               if lockstep else {})
                for sysid, link in links.items():
                    home = origin_point(vehicle_origin(sc.origin, sc.starts_m[sysid - 1]))
                    vehicles.append(start_vehicle(
                        stack, autopilot, sysid, home, link.conn.port.getsockname()[1], speed,
                        Path(tmp) / f"vehicle{sysid}", root, clock_ports.get(sysid)))
                for v in vehicles:
                    print(f"vehicle {v.sysid}: {autopilot} started, waiting for its heartbeat",
                          file=sys.stderr, flush=True)
                    _connect(links[v.sysid], v)
                version = firmware_version(links[1])
                print(f"qswarm run: {autopilot} {version}", file=sys.stderr, flush=True)
                bus = stack.enter_context(Bus(options.bus_config or zenoh_config(),
                                              swarm=options.swarm,
                                              own=sysids,
                                              time_base="sim" if lockstep else "wall"))
                res, agents = bring_up(res, links, bus, lockstep=False)
                start_s = links[1].state().time_s
                clocks = (stack.enter_context(FaceClocks(clock_ports, vehicles, res))
                          if lockstep else None)
                watches = {v.sysid: LinkWatch(links[v.sysid], v.proc, lost_after_s,
                                              lockstep_lost_after_s) for v in vehicles}
                flight, report = fly_station(
                    res, agents, bus, sysids, clock=options.clock, speed=speed,
                    progress=progress, watches=watches, leader_policy=options.leader_policy,
                    lost_after_s=lost_after_s, lockstep_lost_after_s=lockstep_lost_after_s,
                    safe_mode=None, trajectory=trajectory, lockstep_time=clocks)
                if clocks is not None:
                    start_s = clocks.started_s
                end_s = links[1].state().time_s
        finally:
            kept = keep_logs(vehicles, Path(log_dir))
        write_leader_step_response(Path(log_dir), autopilot, res, vehicles[0], flight,
                                   start_s, end_s)
    return flight, report, {"autopilot": autopilot, "version": version, "firmware_logs": kept}


def _connect(link, vehicle: FirmwareVehicle) -> None:
    """The firmware's first heartbeat within :data:`CONNECT_S`; a :class:`LinkError` with
    its log's and its face's last lines if none comes."""
    from gcs.mavlink.errors import LinkTimeoutError

    try:
        link.connect(CONNECT_S)
    except LinkTimeoutError as exc:
        state = ("running" if vehicle.proc.poll() is None
                 else f"exited with code {vehicle.proc.returncode}")
        raise LinkError(f"{exc}; the firmware {state}\n"
                        f"{log_tails(vehicle.workdir, vehicle.log, 'face.log', lines=10)}"
                        ) from None


#: the fleet clock: an unanswered grant is resent after this [wall s]
GRANT_RESEND_S = 0.5
#: lockstep: wait this long for a firmware's telemetry of a tick, then take its latest [wall s]
TELEMETRY_WAIT_S = 0.5
#: lockstep: a LOCAL_POSITION_NED stamped within this many telemetry periods before the
#: tick is the tick's (the firmware's stream scheduler sends in its own loop's slots)
TELEMETRY_WINDOW = 2.0
#: lockstep, at the first grant: the firmware's telemetry has settled when nothing came for
#: this long (its clock stands still) [wall s]
SETTLE_S = 0.2


class FaceClocks:
    """The station's side of the fleet clock (docs/firmware-faces.md, "The fleet clock"), the
    lockstep time of a firmware fleet (:class:`gcs.station.loop.LockstepTime`): one loopback
    UDP socket that grants each face (``ports``: sysid -> its ``--clock-port``) a sim time to
    run until and collects the answers (:mod:`sitl.faces.process`'s ``GRANT``/``ANSWER``
    datagrams).

    :meth:`start` stops every face where it is (:meth:`hold`) and takes those times as the
    fleet's sim time 0. :meth:`advance` lets every face run its firmware ``seq`` outer-loop
    periods past it (:meth:`run_until`), then awaits each firmware's LOCAL_POSITION_NED of
    that time (stamped within :data:`TELEMETRY_WINDOW` telemetry periods before it, at most
    :data:`TELEMETRY_WAIT_S`; a later one counts in ``late_telemetry``) before its agent
    observes. The setpoints carry no grant (real firmware would not read one). A vehicle
    whose firmware exits, or whose face does not answer a grant within the tick's timeout,
    is lost; the others fly on."""

    ticks_per_grant = None

    def __init__(self, ports: dict[int, int], vehicles: list[FirmwareVehicle],
                 res: ResolvedScenario) -> None:
        sc = res.scenario
        self.ports = ports
        self.by_port = {port: sysid for sysid, port in ports.items()}
        self.vehicles = {v.sysid: v for v in vehicles}
        self.period_us = round(1e6 / sc.outer_hz)
        self.telemetry_ms = 1000.0 / sc.link.rate_of("telemetry_hz", sc.outer_hz)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.base_us: dict[int, int] = {}  #: each face's sim time at the fleet's time 0
        self.offset_ms: dict[int, float] = {}  #: each firmware's stamp at time 0 - its face's
        self.started_s = math.nan  #: the leader's firmware time at the fleet's time 0 [s]
        self.late = 0  #: telemetry that came after TELEMETRY_WAIT_S
        self.gone: dict[int, str] = {}  #: sysid -> why its face is no longer granted

    def __enter__(self) -> FaceClocks:
        return self

    def __exit__(self, *_exc) -> None:
        self.sock.close()

    def hold(self, timeout_s: float) -> dict[int, int]:
        """Stop every face at its current sim time; those times [us] (:attr:`base_us`, the
        fleet's time 0). A :class:`LinkError` if a face cannot be held (the fleet's time 0
        needs every one)."""
        from sitl.faces.process import HOLD

        self.base_us = self._grant(dict.fromkeys(self.ports, HOLD), timeout_s)
        if self.gone:
            raise LinkError("; ".join(f"vehicle {s}: {why}" for s, why in self.gone.items()))
        return self.base_us

    def run_until(self, t_us: int, timeout_s: float) -> None:
        """Every face not :attr:`gone` runs until its :attr:`base_us` + ``t_us``."""
        self._grant({s: base + t_us for s, base in self.base_us.items()
                     if s not in self.gone}, timeout_s)

    def start(self, group, timeout_s: float, lost) -> list[tuple[object, str]]:
        """:meth:`hold`, then each firmware's clock offset once its telemetry has settled;
        state 0."""
        self.hold(timeout_s)
        self.offset_ms = {a.sysid: _settled_ms(a.link) - self.base_us[a.sysid] / 1000.0
                          for a in group.agents}
        if 1 in self.offset_ms:
            self.started_s = (self.base_us[1] / 1000.0 + self.offset_ms[1]) / 1000.0
        return self.advance(group, 0, 0.0, timeout_s, lost)

    def advance(self, group, seq: int, t_s: float, timeout_s: float,
                _lost) -> list[tuple[object, str]]:
        """Every face still granted runs to ``seq`` periods past its time 0
        (:meth:`run_until`); each agent observes its firmware's telemetry of that time; the
        agents whose face is gone now are declared lost."""
        t_us = seq * self.period_us
        if seq:
            self.run_until(t_us, timeout_s)
        out = []
        for agent in group.agents:
            if agent.sysid in self.gone:
                agent.declare_lost(seq, t_s)
                out.append((agent, self.gone[agent.sysid]))
                continue
            due = (self.base_us[agent.sysid] + t_us) / 1000.0 + self.offset_ms[agent.sysid]
            self.late += not _fresh(agent.link, due - TELEMETRY_WINDOW * self.telemetry_ms)
            agent.observe(seq, t_s)
        return out

    def summary(self) -> dict:
        return {"late_telemetry": self.late}

    def _grant(self, until: dict[int, int], timeout_s: float) -> dict[int, int]:
        """Send each face its grant, resent every :data:`GRANT_RESEND_S`, and wait for every
        answer: sysid -> the sim time the face delivered last [us]. A face whose firmware
        exits, or that does not answer within ``timeout_s``, is :attr:`gone` (with why, its
        log's last lines in the events) and no longer waited for."""
        import select

        from sitl.faces.process import ANSWER, GRANT, HOLD

        waiting, got = dict(until), {}
        deadline = time.monotonic() + timeout_s
        resend_at = 0.0
        while waiting:
            now = time.monotonic()
            if now >= resend_at:
                for sysid, t_us in list(waiting.items()):
                    v = self.vehicles[sysid]
                    if v.proc.poll() is not None:
                        self._lose(sysid, f"the firmware exited with code {v.proc.returncode}"
                                          " in lockstep")
                        del waiting[sysid]
                        continue
                    self.sock.sendto(GRANT.pack(t_us), ("127.0.0.1", self.ports[sysid]))
                resend_at = now + GRANT_RESEND_S
            if now >= deadline:
                for sysid in waiting:
                    self._lose(sysid, f"the face did not reach its grant within {timeout_s:g} s")
                break
            if not waiting:
                break
            if not select.select([self.sock], [], [], min(resend_at, deadline) - now)[0]:
                continue
            data, sender = self.sock.recvfrom(64)
            sysid = self.by_port.get(sender[1])
            if sysid not in waiting or len(data) != ANSWER.size:
                continue
            answered, at_us = ANSWER.unpack(data)
            if waiting[sysid] == HOLD or answered >= waiting[sysid]:
                got[sysid] = at_us
                del waiting[sysid]
        return got

    def _lose(self, sysid: int, why: str) -> None:
        v = self.vehicles[sysid]
        self.gone[sysid] = why
        say(f"vehicle {sysid}: {why}\n{log_tails(v.workdir, v.log, 'face.log', lines=10)}")


def _settled_ms(link) -> int:
    """The stamp of ``link``'s latest LOCAL_POSITION_NED once nothing arrived for
    :data:`SETTLE_S` (its firmware stands still), within :data:`TELEMETRY_WAIT_S`."""
    end = time.monotonic() + TELEMETRY_WAIT_S
    while link.poll(SETTLE_S) and time.monotonic() < end:
        pass
    return link.state().time_boot_ms


def _fresh(link, stamp_ms: float) -> bool:
    """Read ``link`` until its LOCAL_POSITION_NED is stamped at or after ``stamp_ms``, for at
    most :data:`TELEMETRY_WAIT_S`; whether it got there."""
    end = time.monotonic() + TELEMETRY_WAIT_S
    while link.state().time_boot_ms < stamp_ms:
        if time.monotonic() >= end:
            return False
        link.poll(0.002)
    return True

"""What every face process shares: its command line, its stop signals, its listening socket,
the pacing of its sim time (``--speed``), the station's fleet clock (``--clock-port``) and
the file of the true trajectory."""

from __future__ import annotations

import argparse
import math
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable

from common.errors import ConfigError

TRAJECTORY_HZ = 50.0  #: --trajectory rows per second of sim time
CATCH_UP_S = 0.1  #: --speed: a face this far behind the wall clock [s] stops catching up


def parser(prog: str, doc: str, port_help: str) -> argparse.ArgumentParser:
    """The arguments every face takes (more are added by the face)."""
    p = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    a = p.add_argument
    a("--instance", type=int, default=0, help=f"the firmware's instance ({port_help})")
    a("--port", type=int, default=None, help=f"port to listen on (default {port_help})")
    a("--vehicle", default="qdrone", help="vehicle config name or path (configs/vehicle/)")
    a("--heading-deg", type=float, default=0.0, help="initial heading [deg from north]")
    a("--trajectory", default=None, metavar="FILE",
      help="write the true position (t,x,y,z: ENU [m] from home) here at 50 Hz")
    a("--speed", type=float, default=None,
      help="keep sim time at most wall time x this (default: as fast as the firmware answers)")
    a("--clock-port", type=int, default=None, metavar="PORT",
      help="take the station's fleet clock on this loopback UDP port (FleetClock: free "
      "running at --speed until the first grant, then only as far as each grant allows)")
    return p


def main(p: argparse.ArgumentParser, run: Callable[[argparse.Namespace], int],
         argv: list[str] | None) -> int:
    """Parse ``argv`` and ``run``: a :class:`ConfigError` is one line and exit code 2."""
    args = p.parse_args(argv)
    try:
        if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
            raise ConfigError("--speed", str(args.speed), "must be > 0")
        return run(args)
    except ConfigError as exc:
        print(f"{p.prog}: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130


def listen(kind: int, port: int) -> socket.socket:
    """A socket of ``kind`` (``SOCK_DGRAM``, ``SOCK_STREAM``: listening) bound to loopback
    ``port``, said in one line (:func:`listening_line`); :class:`ConfigError` if it cannot
    be."""
    if not 0 < port < 65536:
        raise ConfigError("--port/--instance", str(port), "gives no port (1..65535)")
    sock = socket.socket(socket.AF_INET, kind)
    if kind == socket.SOCK_STREAM:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        raise ConfigError("--port", str(port), f"cannot listen there: {exc.strerror}") from None
    if kind == socket.SOCK_STREAM:
        sock.listen(1)
    print(listening_line(kind, port), flush=True)
    return sock


def listening_line(kind: int, port: int) -> str:
    """What a face prints once it listens (a launcher waits for it)."""
    return f"listening on {'TCP' if kind == socket.SOCK_STREAM else 'UDP'} 127.0.0.1:{port}"


def stop_on_signals() -> list:
    """A list that SIGINT and SIGTERM append to (the face's loop stops when it is not empty)."""
    stop: list = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    return stop


class Pace:
    """``--speed``: :meth:`wait` holds the face until the wall clock has caught up with its
    sim time (wall time x ``speed`` since the first call >= sim time since then), so that a
    firmware driven by the face's clock runs at ``speed`` times real time, or slower when
    either cannot keep up: a face more than :data:`CATCH_UP_S` of wall time behind takes
    now as the new start instead of running flat out to catch up; ``speed`` None: never
    waits."""

    def __init__(self, speed: float | None) -> None:
        self.speed = speed
        self.epoch: float | None = None  #: the wall time of sim time 0 at this speed

    def wait(self, sim_s: float) -> None:
        if self.speed is None:
            return
        now = time.monotonic()
        if self.epoch is None:
            self.epoch = now - sim_s / self.speed
        ahead = self.epoch + sim_s / self.speed - now
        if ahead > 0.0:
            time.sleep(ahead)
        elif ahead < -CATCH_UP_S:
            self.epoch = now - sim_s / self.speed


UNPACED = Pace(None)  #: a :class:`Pace` that never waits

#: the fleet clock's datagrams: the station's grant (``until_us``: run until this sim time
#: [us]; :data:`HOLD`: stop where you are) and the face's answer (``until_us, at_us``: the
#: grant it answers and the sim time it delivered last)
GRANT, ANSWER = struct.Struct("<q"), struct.Struct("<qq")
HOLD = -1  #: a grant's ``until_us``: hold at the current sim time and answer it
CLOCK_SLICE_S = 0.1  #: a held face looks for its stop signal this often [wall s]


class FleetClock:
    """``--clock-port``: the station's clock for a face (docs/firmware-faces.md, "The fleet
    clock"). :meth:`wait` is called before the face delivers anything stamped ``sim_s`` to
    its firmware (a sensor message, a state): until the station's first grant it paces as
    ``pace`` does; from then on it returns only while ``sim_s`` is within the granted time,
    and when the face would pass it, it answers the grant (to the grant's sender) and waits
    for the next. The firmware, whose clock the face drives, has then run exactly to the last
    delivered time. A repeated grant (the station resends) is answered again."""

    def __init__(self, port: int, pace: Pace, stop: list) -> None:
        self.sock = listen(socket.SOCK_DGRAM, port)
        self.sock.setblocking(False)
        self.pace, self.stop = pace, stop
        self.until_us: int | None = None  #: the granted sim time; None: free running
        self.at_us = 0  #: the sim time delivered last [us]
        self.answered: int | None = None  #: the grant answered last
        self.station: tuple | None = None

    def wait(self, sim_s: float) -> None:
        us = round(sim_s * 1e6)
        if self.until_us is None:
            self.pace.wait(sim_s)
            self._read(0.0)
        while self.until_us is not None and us > self.until_us and not self.stop:
            if self.answered != self.until_us:
                self.sock.sendto(ANSWER.pack(self.until_us, self.at_us), self.station)
                self.answered = self.until_us
            self._read(CLOCK_SLICE_S)
        self.at_us = us

    def _read(self, wait_s: float) -> None:
        """Take the grants that arrive within ``wait_s``."""
        import select

        while select.select([self.sock], [], [], wait_s)[0]:
            wait_s = 0.0
            try:
                data, self.station = self.sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                continue
            if len(data) != GRANT.size:
                continue
            (until,) = GRANT.unpack(data)
            if until == HOLD:
                until = self.at_us if self.until_us is None else self.until_us
            if self.until_us is not None and until <= self.until_us:
                self.answered = None  # (a repeat: answer it again)
            self.until_us = max(until, self.until_us or 0)

    def close(self) -> None:
        self.sock.close()


def clock_of(args: argparse.Namespace, stop: list) -> Pace | FleetClock:
    """The face's clock: the fleet clock of ``--clock-port``, else ``--speed``'s pace."""
    pace = Pace(args.speed)
    return pace if args.clock_port is None else FleetClock(args.clock_port, pace, stop)


class Trajectory:
    """``--trajectory``: ``t,x,y,z`` of the true state every :data:`TRAJECTORY_HZ` th of a
    second of sim time, each line written out at once (nothing without a file)."""

    def __init__(self, path: str | None) -> None:
        self.file = open(path, "w", buffering=1) if path else None  # noqa: SIM115 (close())
        self.next_s = 0.0

    def add(self, t_s: float, s) -> None:
        if self.file is None or t_s < self.next_s:
            return
        self.file.write(f"{t_s:.3f},{s[0]:.4f},{s[1]:.4f},{s[2]:.4f}\n")
        self.next_s = t_s + 1.0 / TRAJECTORY_HZ - 1e-9

    def close(self) -> None:
        if self.file is not None:
            self.file.close()

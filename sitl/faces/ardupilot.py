"""``python -m sitl.faces.ardupilot``: the Qdrone as ArduPilot's JSON physics (``arducopter
--model JSON:127.0.0.1``), one vehicle per process.

Protocol (ArduPilot's SITL JSON interface): ArduPilot sends each servo frame as one UDP
datagram to port ``9002 + 10 I`` (its instance ``-I I``), little-endian ``uint16 magic``
(18458 for 16 channels, 29569 for 32), ``uint16 frame_rate`` [Hz], ``uint32 frame_count``,
``uint16 pwm[16 or 32]`` [us]; the physics answers each, to the sender, with one JSON line::

    {"timestamp": s, "imu": {"gyro": [p, q, r], "accel_body": [x, y, z]},
     "position": [n, e, d], "quaternion": [w, x, y, z], "velocity": [n, e, d]}

gyro [rad/s] and specific force [m/s^2] in body FRD, position [m] from ArduPilot's home and
velocity [m/s] in NED, the attitude FRD -> NED. ArduPilot waits for the answer and takes its
time from ``timestamp``, so the face drives its clock (with ``--speed S`` at most S times
real time, :class:`sitl.faces.process.Pace`; with ``--clock-port`` only as far as the station
grants, :class:`sitl.faces.process.FleetClock`): a new frame advances the physics one
step (``rates.physics_hz`` of the vehicle config; ``configs/ardupilot/qdrone.parm`` sets
ArduPilot's frame rate to match), a repeated frame (ArduPilot re-sends after a second
without an answer) is answered with the same state, a frame count that goes back (ArduPilot
restarted) starts the vehicle again.

Outputs 1-4 are the rotors in ArduPilot's quad X order (:mod:`sitl.model.rotors`), PWM
1000-2000 us mapped to commands 0..1. ArduPilot simulates the barometer, compass and GPS
itself from the position and attitude, with its own ``SIM_*`` noise.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import struct
import sys

import numpy as np

from common.errors import ConfigError
from sitl.faces import process
from sitl.faces.process import UNPACED, Pace, Trajectory

BASE_PORT = 9002  #: ArduPilot's JSON physics port for instance 0 (+ 10 per instance)
MAGIC_16, MAGIC_32 = 18458, 29569
_HEAD = struct.Struct("<HHI")
PWM_MIN_US, PWM_MAX_US = 1000.0, 2000.0  #: PWM of command 0 and 1
RECV_TIMEOUT_S = 0.1  #: the loop checks for a stop signal at least this often


def pwm_frame(datagram: bytes) -> tuple[int, int, np.ndarray] | None:
    """``(frame_rate, frame_count, pwm)`` of one servo datagram; None if it is not one."""
    if len(datagram) < _HEAD.size:
        return None
    magic, rate, count = _HEAD.unpack_from(datagram)
    channels = {MAGIC_16: 16, MAGIC_32: 32}.get(magic)
    if channels is None or len(datagram) != _HEAD.size + 2 * channels:
        return None
    return rate, count, np.frombuffer(datagram, "<u2", channels, _HEAD.size).astype(np.float64)


class JsonFace:
    """One Qdrone answering ArduPilot's servo frames (:meth:`answer`)."""

    def __init__(self, cfg, heading_deg: float = 0.0) -> None:
        from sitl.model.dynamics import QW, QZ, hover_state

        self.cfg = cfg
        self.air, self.rotors = cfg.airframe.as_array(), cfg.rotors.as_array()
        self.dt_s = cfg.rates.physics_dt_s
        yaw_enu = math.pi / 2.0 - math.radians(heading_deg)
        self.s = hover_state()
        self.s[QW], self.s[QZ] = math.cos(0.5 * yaw_enu), math.sin(0.5 * yaw_enu)
        self.start = self.s.copy()
        self.speed = np.zeros(4)
        self.command = np.zeros(4)
        self.accel_enu = np.zeros(3)
        self.steps = 0
        self.frame: int | None = None
        self.last: bytes = b""

    @property
    def time_s(self) -> float:
        return self.steps * self.dt_s

    def reset(self) -> None:
        self.s[:] = self.start
        self.speed[:] = 0.0
        self.accel_enu[:] = 0.0
        self.steps = 0

    def answer(self, datagram: bytes) -> bytes | None:
        """The JSON line that answers a servo datagram (None: not one; no answer)."""
        frame = pwm_frame(datagram)
        if frame is None:
            return None
        _, count, pwm = frame
        if self.frame is not None and count == self.frame:
            return self.last
        if self.frame is not None and count < self.frame:
            self.reset()
        self.frame = count
        self.command[:] = np.clip((pwm[:4] - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US), 0.0, 1.0)
        self.step()
        self.last = self.state_line()
        return self.last

    def step(self) -> None:
        """One physics step with the rotors at the held command."""
        from sitl.model.dynamics import VX, VZ
        from sitl.model.rotors import fly

        v0 = self.s[VX:VZ + 1].copy()
        fly(self.s, self.speed, self.command, self.rotors, self.air, self.dt_s, 1)
        self.accel_enu[:] = (self.s[VX:VZ + 1] - v0) / self.dt_s
        self.steps += 1

    def state_line(self) -> bytes:
        """The state as ArduPilot's JSON line (NED, FRD; no spaces after the colons: its
        parser reads a value right after ``"key":``)."""
        from common.frames import quat_enu_flu_to_ned_frd_fast, quat_to_rotmat
        from sitl.model.dynamics import QW, QZ, VX, VZ, P, R, X, Z

        s = self.s
        g = self.air[1]
        force_world = self.accel_enu + np.array([0.0, 0.0, g])  # specific force, ENU
        fx, fy, fz = quat_to_rotmat(s[QW:QZ + 1]).T @ force_world  # body FLU
        p, q, r = s[P:R + 1]
        x, y, z = s[X:Z + 1]
        vx, vy, vz = s[VX:VZ + 1]
        state = {
            "timestamp": self.time_s,
            "imu": {"gyro": [p, -q, -r], "accel_body": [fx, -fy, -fz]},
            "position": [y, x, -z],
            "quaternion": list(quat_enu_flu_to_ned_frd_fast(*s[QW:QZ + 1])),
            "velocity": [vy, vx, -vz],
        }
        return b"\n" + json.dumps(state, separators=(",", ":")).encode() + b"\n"


def serve(face: JsonFace, sock: socket.socket, stop: list, trajectory: Trajectory,
          pace: Pace | process.FleetClock = UNPACED) -> None:
    """Answer servo frames on ``sock`` until ``stop`` is not empty, the true position going to
    ``trajectory``, each answer held back by ``pace`` until the wall clock (or the station's
    fleet clock) allows its time."""
    sock.settimeout(RECV_TIMEOUT_S)
    while not stop:
        try:
            datagram, sender = sock.recvfrom(512)
        except (TimeoutError, InterruptedError):
            continue
        line = face.answer(datagram)
        if line is None:
            continue
        pace.wait(face.time_s)
        sock.sendto(line, sender)
        trajectory.add(face.time_s, face.s)


def main(argv: list[str] | None = None) -> int:
    return process.main(process.parser("python -m sitl.faces.ardupilot", __doc__,
                                       "UDP 9002 + 10 I"), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from sitl.model.params import load_vehicle
    from sitl.warming import compile_kernels
    from sitl.warmups import FACE

    if not math.isfinite(args.heading_deg):
        raise ConfigError("--heading-deg", str(args.heading_deg), "must be a finite number")
    face = JsonFace(load_vehicle(args.vehicle), args.heading_deg)
    compile_kernels((FACE,))
    port = BASE_PORT + 10 * args.instance if args.port is None else args.port
    sock = process.listen(socket.SOCK_DGRAM, port)
    stop = process.stop_on_signals()
    trajectory = Trajectory(args.trajectory)
    clock = process.clock_of(args, stop)
    try:
        serve(face, sock, stop, trajectory, clock)
    finally:
        sock.close()
        trajectory.close()
        if isinstance(clock, process.FleetClock):
            clock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

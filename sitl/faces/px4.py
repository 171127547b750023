"""``python -m sitl.faces.px4``: the Qdrone as PX4's MAVLink simulator (the interface jMAVSim
and Gazebo use), one vehicle per process.

Protocol (PX4's ``simulator_mavlink``): PX4 SITL with a simulator airframe (10016
``none_iris``) connects as a TCP client to port ``4560 + I`` (its instance ``I``); the face
listens there and, once PX4 connected, sends HIL_SENSOR every IMU period (accelerometer,
gyroscope; magnetometer and barometer every :data:`SLOW_EVERY` th, ``fields_updated`` saying
which) and HIL_GPS every :data:`GPS_EVERY` th, and reads HIL_ACTUATOR_CONTROLS: ``controls[0..3]``
are the rotors in PX4's quad X order (:mod:`sitl.model.rotors`) in 0..1, ``mode`` bit 128 armed,
``flags`` bit 0 lockstep. PX4 sets its clock to each HIL_SENSOR's ``time_usec`` (lockstep):
until its first actuator message the face sends on the wall clock (PX4 starts up), then it
waits for one answer per sensor message and advances the physics one IMU period with the
rotors at the commands it got, so PX4 never runs ahead of the physics and runs as fast as
both can, or with ``--speed S`` at most S times real time (:class:`sitl.faces.process.Pace`),
or with ``--clock-port`` only as far as the station grants (:class:`sitl.faces.process.FleetClock`).

HITL (``--serial DEVICE[,BAUD]``): PX4 runs on a flight controller with ``SYS_HITL`` and
speaks the same messages over its USB serial port; the face opens the port instead of
listening. PX4 in HIL mode keeps its own clock (it stamps each HIL_SENSOR as it arrives and
its ``flags`` are a motor bitmask, not lockstep), so over serial the face stays on the wall
clock throughout: HIL_SENSOR every IMU period of real time, the physics advanced by the
periods that passed, the latest actuator message holding.

Sensors come from the true state with seeded Gaussian noise (:class:`Noise`): specific force
and body rates in FRD, the magnetic field of :func:`magnetic_field_ned` rotated into the
body, static pressure of the standard atmosphere at the true altitude (hPa) with the
temperature there, and GPS (position in 1e-7 deg and mm, velocity in cm/s) from the
equirectangular tangent plane of :mod:`common.frames` at the home point.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import select
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.errors import ConfigError
from sitl.app import floats
from sitl.faces import process, serial_port
from sitl.faces.process import UNPACED, Pace, Trajectory

BASE_PORT = 4560  #: PX4's simulator TCP port for instance 0 (+ 1 per instance)
IMU_HZ = 250.0  #: HIL_SENSOR rate (PX4's IMU_INTEG_RATE for simulators)
SLOW_EVERY = 5  #: magnetometer and barometer in every this many HIL_SENSOR (50 Hz)
GPS_EVERY = 25  #: HIL_GPS with every this many HIL_SENSOR (10 Hz)
ANSWER_TIMEOUT_S = 5.0  #: wall time to wait for PX4's answer before sending the next
ACCEL, GYRO, MAG, BARO = 0b111, 0b111000, 0b111000000, 0b1101000000000  #: fields_updated
ARMED = 128  #: HIL_ACTUATOR_CONTROLS.mode: armed
#: IGRF-14 degree-1 (dipole) Gauss coefficients at 2025.0 [nT]: g10, g11, h11
DIPOLE_NT = (-29350.0, -1410.3, 4545.5)


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the sensors' white noise (designer's choice: small, of a good
    flight controller's sensors); a seed makes runs repeat."""

    accel_mps2: float = 0.02
    gyro_rad_s: float = 0.002
    mag_gauss: float = 0.001
    baro_hpa: float = 0.005  #: about 4 cm of altitude
    gps_m: float = 0.02
    gps_mps: float = 0.01
    seed: int = 1

    def scaled(self, k: float) -> Noise:
        return Noise(*(k * v for v in (self.accel_mps2, self.gyro_rad_s, self.mag_gauss,
                                       self.baro_hpa, self.gps_m, self.gps_mps)), self.seed)


def magnetic_field_ned(lat_deg: float, lon_deg: float) -> np.ndarray:
    """The Earth's field [gauss] north, east, down at a point on the surface: the tilted
    dipole of :data:`DIPOLE_NT` (sphere of the mean radius; docs/firmware-faces.md gives its
    error against the World Magnetic Model)."""
    g10, g11, h11 = DIPOLE_NT
    theta, lam = math.radians(90.0 - lat_deg), math.radians(lon_deg)
    horizontal = g11 * math.cos(lam) + h11 * math.sin(lam)
    north = -g10 * math.sin(theta) + horizontal * math.cos(theta)
    east = g11 * math.sin(lam) - h11 * math.cos(lam)
    down = -2.0 * (g10 * math.cos(theta) + horizontal * math.sin(theta))
    return np.array([north, east, down]) * 1e-5  # nT -> gauss


def declination_deg(lat_deg: float, lon_deg: float) -> float:
    """The declination of :func:`magnetic_field_ned` [deg, east positive]."""
    n, e, _ = magnetic_field_ned(lat_deg, lon_deg)
    return math.degrees(math.atan2(e, n))


def atmosphere(alt_m: float) -> tuple[float, float]:
    """``(pressure [hPa], temperature [deg C])`` of the standard atmosphere at ``alt_m`` AMSL
    (troposphere: 15 deg C and 1013.25 hPa at sea level, -6.5 K per km)."""
    t_k = 288.15 - 0.0065 * alt_m
    return 1013.25 * (t_k / 288.15) ** 5.25588, t_k - 273.15


class Px4Face:
    """One Qdrone as PX4's simulator: :meth:`sensor` / :meth:`gps` messages out,
    :meth:`actuate` in, :meth:`step` one IMU period."""

    def __init__(self, cfg, home, heading_deg: float = 0.0, noise: Noise = Noise()) -> None:
        from sitl.model.dynamics import QW, QZ, hover_state

        self.air, self.rotors = cfg.airframe.as_array(), cfg.rotors.as_array()
        self.dt_s = cfg.rates.physics_dt_s
        self.per_imu = max(1, round(1.0 / (IMU_HZ * self.dt_s)))
        self.home = tuple(float(v) for v in home)
        self.noise = noise
        self.rng = np.random.default_rng(noise.seed)
        self.field_ned = magnetic_field_ned(self.home[0], self.home[1])
        yaw_enu = math.pi / 2.0 - math.radians(heading_deg)
        self.s = hover_state()
        self.s[QW], self.s[QZ] = math.cos(0.5 * yaw_enu), math.sin(0.5 * yaw_enu)
        self.speed = np.zeros(4)
        self.command = np.zeros(4)
        self.accel_enu = np.zeros(3)
        self.steps = 0
        self.sent = 0

    @property
    def time_us(self) -> int:
        return round(self.steps * self.dt_s * 1e6) + 1

    def actuate(self, controls, mode: int) -> None:
        """Hold the rotor commands of a HIL_ACTUATOR_CONTROLS (zero when disarmed)."""
        armed = bool(mode & ARMED)
        self.command[:] = np.clip(controls[:4], 0.0, 1.0) if armed else 0.0

    def step(self, periods: int = 1) -> None:
        """``periods`` IMU periods of physics with the held commands (the next HIL_SENSOR
        carries the mean acceleration over them)."""
        from sitl.model.dynamics import VX, VZ
        from sitl.model.rotors import fly

        n = self.per_imu * periods
        v0 = self.s[VX:VZ + 1].copy()
        fly(self.s, self.speed, self.command, self.rotors, self.air, self.dt_s, n)
        self.accel_enu[:] = (self.s[VX:VZ + 1] - v0) / (self.dt_s * n)
        self.steps += n

    def _gauss(self, sigma: float, n: int = 3) -> np.ndarray:
        return self.rng.normal(0.0, sigma, n) if sigma > 0.0 else np.zeros(n)

    def sensor(self, mav):
        """The HIL_SENSOR of now (magnetometer and barometer every :data:`SLOW_EVERY` th)."""
        from common.frames import T_ENU_NED, quat_to_rotmat
        from sitl.model.dynamics import QW, QZ, P, R, Z

        s, nz = self.s, self.noise
        r_t = quat_to_rotmat(s[QW:QZ + 1]).T  # world ENU -> body FLU
        force = r_t @ (self.accel_enu + np.array([0.0, 0.0, self.air[1]]))
        acc = force * [1.0, -1.0, -1.0] + self._gauss(nz.accel_mps2)
        gyro = s[P:R + 1] * [1.0, -1.0, -1.0] + self._gauss(nz.gyro_rad_s)
        mag = (r_t @ (T_ENU_NED @ self.field_ned)) * [1.0, -1.0, -1.0] + self._gauss(nz.mag_gauss)
        alt = self.home[2] + s[Z]
        pressure, temperature = atmosphere(alt)
        pressure += self._gauss(nz.baro_hpa, 1)[0]
        fields = ACCEL | GYRO
        if self.sent % SLOW_EVERY == 0:
            fields |= MAG | BARO
        self.sent += 1
        return mav.hil_sensor_encode(self.time_us, *acc, *gyro, *mag, pressure, 0.0, alt,
                                     temperature, fields, 0)

    def gps(self, mav):
        """The HIL_GPS of now: a 3D fix, 10 satellites, 0.3 m / 0.4 m accuracy."""
        from common.frames import local_enu_to_global
        from sitl.model.dynamics import VX, VZ, X, Z

        nz = self.noise
        lat, lon, alt = local_enu_to_global(self.s[X:Z + 1] + self._gauss(nz.gps_m),
                                            *self.home).tolist()
        ve, vn, vu = self.s[VX:VZ + 1] + self._gauss(nz.gps_mps)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0
        return mav.hil_gps_encode(self.time_us, 3, round(lat * 1e7), round(lon * 1e7),
                                  round(alt * 1e3), 30, 40,
                                  round(math.hypot(vn, ve) * 100.0), round(vn * 100.0),
                                  round(ve * 100.0), round(-vu * 100.0),
                                  round(cog * 100.0) % 36000, 10)


def serve(face: Px4Face, fd: int, stop: list, trajectory: Trajectory,
          lockstep_allowed: bool = True, pace: Pace | process.FleetClock = UNPACED) -> None:
    """Drive PX4 over the connected file descriptor ``fd`` (a TCP socket's, a serial port's)
    until ``stop`` or the peer goes away: sensors out, actuators in (module docstring), the
    true position to ``trajectory``.

    On the wall clock (PX4 starting; always with ``lockstep_allowed`` False, HITL) the n-th
    HIL_SENSOR leaves at n IMU periods from the start, the latest actuator message read in
    between holds, and the physics advances by the periods due, several at once when the
    face fell behind. Once an answer says lockstep (allowed only), the face waits for one
    answer per HIL_SENSOR and advances one period per answer, each HIL_SENSOR held back by
    ``pace`` until the wall clock (or the station's fleet clock) allows its time."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    mav.robust_parsing = True
    lockstep = False
    period_s = face.per_imu * face.dt_s
    epoch = time.monotonic()
    n = periods = 0
    while not stop:
        if lockstep:
            pace.wait(face.steps * face.dt_s)
        out = face.sensor(mav).pack(mav)
        if n % GPS_EVERY == 0:
            out += face.gps(mav).pack(mav)
        n += 1
        if not _write(fd, out):
            return
        deadline = epoch + (periods + 1) * period_s
        answered = False
        while not stop and not answered:
            wait = ANSWER_TIMEOUT_S if lockstep else max(0.0, deadline - time.monotonic())
            data = _read(fd, wait)
            if data is None:
                break
            if not data:
                return  # PX4 closed the connection, the port is gone
            for msg in mav.parse_buffer(data) or ():
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                    face.actuate(msg.controls, msg.mode)
                    lockstep |= lockstep_allowed and bool(msg.flags & 1)
                    answered = lockstep
        due = 1 if lockstep else max(1, int((time.monotonic() - epoch) / period_s) - periods)
        face.step(due)
        periods += due
        trajectory.add(face.steps * face.dt_s, face.s)


def _read(fd: int, wait_s: float) -> bytes | None:
    """What ``fd`` holds within ``wait_s`` (None: nothing; empty: the peer closed, or the port
    failed)."""
    readable, _, _ = select.select([fd], [], [], wait_s)
    if not readable:
        return None
    try:
        return os.read(fd, 65536)
    except OSError:  # (a reset connection; EIO: a serial port unplugged, a terminal closed)
        return b""


def _write(fd: int, data: bytes) -> bool:
    """Write all of ``data`` to ``fd``; False if the peer is gone."""
    view = memoryview(data)
    try:
        while view:
            view = view[os.write(fd, view):]
    except OSError:
        return False
    return True


def px4_parameters(home, path: str | Path | None = None) -> dict[str, str]:
    """The PX4 parameters that fly the Qdrone through this face at ``home`` (lat, lon, ...):
    the ``NAME VALUE`` lines of ``path`` (default ``configs/px4/qdrone.params``; ``#``
    comments) and ``EKF2_MAG_DECL``, the declination of :func:`magnetic_field_ned` at home. A
    launcher gives each to PX4 as the environment variable ``PX4_PARAM_NAME``."""
    from common.config import CONFIG_ROOT

    path = Path(path) if path is not None else CONFIG_ROOT / "px4" / "qdrone.params"
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), "(file)", exc.strerror or str(exc)) from None
    params = {}
    for number, line in enumerate(text.splitlines(), 1):
        words = line.partition("#")[0].split()
        if not words:
            continue
        try:
            if len(words) != 2 or not words[0].replace("_", "").isalnum():
                raise ValueError
            float(words[1])
        except ValueError:
            raise ConfigError(str(path), f"line {number}", "expected NAME VALUE") from None
        params[words[0]] = words[1]
    params["EKF2_MAG_DECL"] = f"{declination_deg(home[0], home[1]):.3f}"
    return params


def main(argv: list[str] | None = None) -> int:
    p = process.parser("python -m sitl.faces.px4", __doc__, "TCP 4560 + I")
    a = p.add_argument
    a("--home", type=lambda s: floats(s, 3, "--home"), required=True, metavar="LAT,LON,ALT",
      help="the vehicle's start (deg, deg, m AMSL): PX4_HOME_LAT/LON/ALT")
    a("--serial", default=None, metavar="DEVICE[,BAUD]",
      help="HITL: speak to PX4 over this serial port (baud rate default "
      f"{serial_port.DEFAULT_BAUD}) on the wall clock, instead of listening on TCP")
    a("--noise", type=float, default=1.0, help="scale of the sensor noise (0: none)")
    a("--seed", type=int, default=1, help="seed of the sensor noise")
    return process.main(p, _run, argv)


def _run(args: argparse.Namespace) -> int:
    from sitl.model.params import load_vehicle
    from sitl.warming import compile_kernels
    from sitl.warmups import FACE

    if not (math.isfinite(args.noise) and args.noise >= 0.0):
        raise ConfigError("--noise", str(args.noise), "must be >= 0")
    if not math.isfinite(args.heading_deg):
        raise ConfigError("--heading-deg", str(args.heading_deg), "must be a finite number")
    if args.serial is not None and args.port is not None:
        raise ConfigError("--serial", args.serial, "give --serial or --port, not both")
    noise = Noise(seed=args.seed).scaled(args.noise)
    face = Px4Face(load_vehicle(args.vehicle), args.home, args.heading_deg, noise)
    device = serial_port.parse(args.serial) if args.serial is not None else None
    fd = serial_port.open_port(*device) if device is not None else None
    with contextlib.ExitStack() as cleanup:
        if fd is not None:
            cleanup.callback(os.close, fd)
        compile_kernels((FACE,))
        stop = process.stop_on_signals()
        trajectory = cleanup.enter_context(contextlib.closing(Trajectory(args.trajectory)))
        if fd is None:
            clock = process.clock_of(args, stop)
            if isinstance(clock, process.FleetClock):
                cleanup.callback(clock.close)
            _serve_tcp(face, BASE_PORT + args.instance if args.port is None else args.port,
                       stop, trajectory, clock)
        else:
            print(f"python -m sitl.faces.px4: HITL over {device[0]} at {device[1]} baud",
                  flush=True)
            serve(face, fd, stop, trajectory, lockstep_allowed=False)
    return 0


def _serve_tcp(face: Px4Face, port: int, stop: list, trajectory: Trajectory,
               pace: Pace | process.FleetClock) -> None:
    """Listen on TCP ``port``; serve the first PX4 that connects (lockstep)."""
    server = process.listen(socket.SOCK_STREAM, port)
    server.settimeout(0.1)
    try:
        while not stop:
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            conn.setblocking(True)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with conn:
                serve(face, conn.fileno(), stop, trajectory, pace=pace)
            break
    finally:
        server.close()


if __name__ == "__main__":
    sys.exit(main())

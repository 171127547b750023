"""The PX4 simulator face without PX4: its sensor and GPS messages from the true state (FRD,
NED, units PX4 reads), seeded noise, the field and atmosphere models, its parameter file, its
serial port (a pseudo-terminal) and its timing there."""

from __future__ import annotations

import math
import os
import threading
import time
import tty

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.errors import ConfigError
from sitl.faces import serial_port
from sitl.faces.process import Trajectory
from sitl.faces.px4 import (
    ACCEL,
    BARO,
    GYRO,
    MAG,
    SLOW_EVERY,
    Noise,
    Px4Face,
    atmosphere,
    declination_deg,
    magnetic_field_ned,
    px4_parameters,
    serve,
)
from sitl.model.params import load_vehicle

CFG = load_vehicle()
HOME = (47.397742, 8.545594, 488.0)
MAV = mavlink.MAVLink(None)


def test_at_rest_the_sensors_read_gravity_the_field_and_the_home_pressure():
    face = Px4Face(CFG, HOME, heading_deg=0.0, noise=Noise().scaled(0.0))
    msg = face.sensor(MAV)
    assert msg.fields_updated == ACCEL | GYRO | MAG | BARO
    assert (msg.xacc, msg.yacc, msg.zacc) == pytest.approx((0.0, 0.0, -9.81))
    assert (msg.xgyro, msg.ygyro, msg.zgyro) == (0.0, 0.0, 0.0)
    # facing north, level: the body field is the NED field
    assert (msg.xmag, msg.ymag, msg.zmag) == pytest.approx(tuple(magnetic_field_ned(*HOME[:2])))
    assert msg.abs_pressure == pytest.approx(atmosphere(488.0)[0])
    assert [face.sensor(MAV).fields_updated for _ in range(SLOW_EVERY - 1)] == \
        [ACCEL | GYRO] * (SLOW_EVERY - 1)
    gps = face.gps(MAV)
    assert (gps.lat, gps.lon, gps.alt, gps.fix_type) == (473977420, 85455940, 488000, 3)


def test_facing_east_the_field_turns_in_the_body():
    face = Px4Face(CFG, HOME, heading_deg=90.0, noise=Noise().scaled(0.0))
    msg = face.sensor(MAV)
    north, east, down = magnetic_field_ned(*HOME[:2])
    assert (msg.xmag, msg.ymag, msg.zmag) == pytest.approx((east, -north, down))


def test_noise_is_small_and_seeded():
    a, b, c = (Px4Face(CFG, HOME, noise=Noise(seed=s)) for s in (7, 7, 8))
    xs = [[m.xacc for m in (f.sensor(MAV) for _ in range(200))] for f in (a, b, c)]
    assert xs[0] == xs[1] != xs[2]
    assert 0.01 < np.std(xs[0]) < 0.03


def test_climbing_under_full_thrust_reads_more_than_gravity():
    face = Px4Face(CFG, HOME, noise=Noise().scaled(0.0))
    face.actuate([1.0] * 4 + [0.0] * 12, 128)
    for _ in range(50):
        face.step()
    msg = face.sensor(MAV)
    assert msg.zacc < -9.81 and msg.pressure_alt > HOME[2]
    assert face.gps(MAV).vd < 0  # climbing: down velocity negative
    face.actuate([1.0] * 16, 0)  # disarmed: rotors off
    assert not face.command.any()


def test_the_field_and_the_atmosphere():
    n, e, d = magnetic_field_ned(*HOME[:2])
    strength = math.sqrt(n * n + e * e + d * d)
    inclination = math.degrees(math.atan2(d, math.hypot(n, e)))
    # the dipole at Zurich; PX4's tables there: 0.482 G, 63.2 deg, +3.3 deg (docs)
    assert strength == pytest.approx(0.485, abs=0.005)
    assert inclination == pytest.approx(65.7, abs=0.3)
    assert declination_deg(*HOME[:2]) == pytest.approx(-13.7, abs=0.1)
    assert atmosphere(0.0) == pytest.approx((1013.25, 15.0))
    assert atmosphere(1000.0)[0] == pytest.approx(898.75, abs=0.05)


def test_the_parameter_file_and_its_errors(tmp_path):
    params = px4_parameters(HOME)
    assert params["CA_ROTOR0_KM"] == "0.016" and params["EKF2_DECL_TYPE"] == "0"
    assert float(params["EKF2_MAG_DECL"]) == pytest.approx(declination_deg(*HOME[:2]), abs=1e-3)
    bad = tmp_path / "bad.params"
    bad.write_text("# fine\nMPC_THR_HOVER 0.49\nMPC_XY_P\n")
    with pytest.raises(ConfigError, match=r"bad.params: line 3: expected NAME VALUE"):
        px4_parameters(HOME, bad)


def test_bad_input_is_one_line_and_exit_2(capsys):
    from sitl.faces import ardupilot, px4

    assert px4.main(["--home", "47,8,488", "--noise", "-1"]) == 2
    assert ardupilot.main(["--port", "70000"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["python -m sitl.faces.px4: --noise: -1.0: must be >= 0",
                   "python -m sitl.faces.ardupilot: --port/--instance: 70000: gives no port "
                   "(1..65535)"]


def test_serial_port_strings_and_their_errors(tmp_path, capsys):
    from sitl.faces import px4

    assert serial_port.parse("/dev/ttyACM0") == ("/dev/ttyACM0", serial_port.DEFAULT_BAUD)
    assert serial_port.parse("/dev/ttyACM0,57600") == ("/dev/ttyACM0", 57600)
    with pytest.raises(ConfigError, match=r"--serial: /dev/ttyACM0,12345: expected DEVICE"):
        serial_port.parse("/dev/ttyACM0,12345")
    plain = tmp_path / "plain"
    plain.write_text("")
    with pytest.raises(ConfigError, match=r"not a serial port"):
        serial_port.open_port(str(plain), 921600)
    with pytest.raises(ConfigError, match=r"cannot open it"):
        serial_port.open_port(str(tmp_path / "absent"), 921600)
    assert px4.main(["--home", "47,8,488", "--serial", f"{tmp_path / 'absent'},921600"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"python -m sitl.faces.px4: --serial: {tmp_path / 'absent'}: cannot open it: "
        "No such file or directory"]


def _messages(master: int, parser, want: str, count: int, deadline_s: float) -> list:
    """``count`` messages of type ``want`` read from ``master`` (fewer at ``deadline_s``)."""
    got, end = [], time.monotonic() + deadline_s
    while len(got) < count and time.monotonic() < end:
        data = os.read(master, 4096)
        got += [m for m in parser.parse_buffer(data) or () if m.get_type() == want]
    return got


def test_over_serial_the_face_keeps_the_wall_clock_whatever_the_flags_say():
    """HITL: PX4's HIL_ACTUATOR_CONTROLS flags are a motor bitmask there (bit 0 set for a
    quad), not lockstep: answered once with flags 1 and then no more, the face over serial
    keeps sending (in lockstep it would wait 5 s for each answer), its sensor clock one IMU
    period a message or more, the commands of the answer held."""
    master, slave = os.openpty()
    tty.setraw(slave)
    face = Px4Face(CFG, HOME, noise=Noise().scaled(0.0))
    stop: list = []
    runner = threading.Thread(target=serve, args=(face, slave, stop, Trajectory(None)),
                              kwargs={"lockstep_allowed": False})
    runner.start()
    try:
        parser = mavlink.MAVLink(None)
        first = _messages(master, parser, "HIL_SENSOR", 1, 10.0)
        assert first
        answer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        os.write(master, answer.hil_actuator_controls_encode(
            0, [0.5] * 4 + [0.0] * 12, 128, 0b1111).pack(answer))
        later = _messages(master, parser, "HIL_SENSOR", 50, 30.0)
        assert len(later) == 50  # no answer needed
        stamps = np.diff([m.time_usec for m in first + later])
        assert stamps.min() >= round(1e6 * face.per_imu * face.dt_s)
        assert face.command.tolist() == [0.5] * 4
    finally:
        stop.append(1)
        runner.join(10.0)
        os.close(master)
        os.close(slave)

"""The ArduPilot JSON face without ArduPilot: servo frames in, one JSON state line out, in
ArduPilot's frames (NED, FRD), each new frame one physics step, repeats answered alike."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from sitl.faces.ardupilot import MAGIC_16, MAGIC_32, JsonFace, pwm_frame
from sitl.model.params import load_vehicle

CFG = load_vehicle()


def _frame(count: int, pwm, magic: int = MAGIC_16) -> bytes:
    channels = 16 if magic == MAGIC_16 else 32
    pwm = list(pwm) + [0] * (channels - len(pwm))
    return struct.pack(f"<HHI{channels}H", magic, 1000, count, *pwm)


def _state(line: bytes) -> dict:
    assert line.startswith(b"\n") and line.endswith(b"\n")  # ArduPilot parses between newlines
    assert b": " not in line  # its parser reads the value right after '"key":'
    return json.loads(line)


def test_servo_frames_of_16_and_32_channels_and_nothing_else():
    rate, count, pwm = pwm_frame(_frame(7, [1100, 1200, 1300, 1400]))
    assert (rate, count, pwm[:4].tolist(), len(pwm)) == (1000, 7, [1100, 1200, 1300, 1400], 16)
    assert len(pwm_frame(_frame(7, [1500], MAGIC_32))[2]) == 32
    assert pwm_frame(b"\x00" * 40) is None
    assert pwm_frame(_frame(7, [1500])[:-2]) is None


def test_at_rest_it_reports_gravity_in_frd_and_its_heading():
    face = JsonFace(CFG, heading_deg=90.0)  # facing east
    state = _state(face.answer(_frame(1, [1000] * 4)))
    assert state["timestamp"] == pytest.approx(CFG.rates.physics_dt_s)
    assert state["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -CFG.airframe.gravity_mps2])
    assert state["position"] == [0.0, 0.0, 0.0]
    w, x, y, z = state["quaternion"]
    yaw_ned = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    assert yaw_ned == pytest.approx(math.pi / 2.0)


def test_each_new_frame_is_one_step_and_a_repeat_the_same_answer():
    face = JsonFace(CFG)
    full = [2000] * 4
    first = face.answer(_frame(1, full))
    assert face.answer(_frame(1, full)) == first  # re-sent: no step
    for count in range(2, 501):
        line = face.answer(_frame(count, full))
    state = _state(line)
    assert state["timestamp"] == pytest.approx(500 * CFG.rates.physics_dt_s)
    assert state["position"][2] < -0.1 and state["velocity"][2] < 0.0  # climbing: down < 0
    assert state["imu"]["accel_body"][2] < -CFG.airframe.gravity_mps2  # thrust above weight
    assert np.allclose(state["position"][:2], 0.0, atol=1e-9)  # all rotors alike: straight up
    face.answer(_frame(1, full))  # the count went back: ArduPilot restarted
    assert face.steps == 1


def test_rotor_order_is_arducopter_quad_x():
    face = JsonFace(CFG)
    hover = 1000 + 1000 * CFG.rotors.hover_command(CFG.airframe)
    pwm = [hover + 50, hover + 50, hover - 50, hover - 50]  # motors 1, 2 (CCW) faster
    for count in range(1, 201):
        state = _state(face.answer(_frame(count, [round(p) for p in pwm])))
    assert state["imu"]["gyro"][2] > 0.0  # yaw right (FRD z down): counter-clockwise rotors
    face = JsonFace(CFG)
    pwm = [hover - 50, hover + 50, hover + 50, hover - 50]  # motors 2, 3 (left) faster
    for count in range(1, 201):
        state = _state(face.answer(_frame(count, [round(p) for p in pwm])))
    assert state["imu"]["gyro"][0] > 0.0  # roll right (FRD x forward)

"""The rotor model: hover holds the weight, symmetric commands exert no torque, a differential
turns the vehicle the way its rotor layout says, the motor lag is first order."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.model.dynamics import P, R, Z, hover_state
from sitl.model.params import load_vehicle
from sitl.model.rotors import fly, rotor_inputs, spin_up

CFG = load_vehicle()
AIR, ROT = CFG.airframe.as_array(), CFG.rotors.as_array()
DT = CFG.rates.physics_dt_s
W_MAX = CFG.rotors.speed_max_rad_s
HOVER = CFG.rotors.hover_command(CFG.airframe)
FRONT_RIGHT, BACK_LEFT, FRONT_LEFT, BACK_RIGHT = range(4)  # ArduPilot's and PX4's quad X

command = st.floats(0.05, 1.0)


def _inputs(commands) -> np.ndarray:
    """U1..U4 with the rotors at the steady speeds of ``commands``."""
    u = np.empty(4)
    rotor_inputs(np.asarray(commands, np.float64) * W_MAX, ROT, AIR, u)
    return u


def test_hover_command_holds_the_weight_and_the_vehicle_stays():
    u = _inputs([HOVER] * 4)
    assert math.isclose(u[0], CFG.airframe.mass_kg * CFG.airframe.gravity_mps2, rel_tol=1e-12)
    assert np.allclose(u[1:], 0.0, atol=1e-12)
    s, speed = hover_state(z_m=10.0), np.full(4, HOVER * W_MAX)
    fly(s, speed, np.full(4, HOVER), ROT, AIR, DT, 2000)  # 2 s
    assert abs(s[Z] - 10.0) < 1e-6 and np.allclose(s[P:R + 1], 0.0, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(command)
def test_equal_commands_exert_no_torque(c):
    u = _inputs([c] * 4)
    assert u[0] > 0.0
    assert np.allclose(u[1:], 0.0, atol=1e-9 * u[0])


@settings(max_examples=50, deadline=None)
@given(command, st.floats(0.01, 0.3))
def test_a_differential_turns_the_right_way(c, dc):
    base = np.full(4, c)
    left = base.copy()
    left[[BACK_LEFT, FRONT_LEFT]] += dc
    assert _inputs(left)[1] > 0.0  # left side up: roll right (positive about FLU x)
    assert abs(_inputs(left)[2]) < 1e-9 * _inputs(left)[0]
    front = base.copy()
    front[[FRONT_RIGHT, FRONT_LEFT]] += dc
    assert _inputs(front)[2] < 0.0  # nose up: negative about FLU y (left)
    assert abs(_inputs(front)[1]) < 1e-9 * _inputs(front)[0]
    clockwise = base.copy()
    clockwise[[FRONT_LEFT, BACK_RIGHT]] += dc
    u = _inputs(clockwise)
    assert u[3] > 0.0  # clockwise rotors' reaction turns the frame counter-clockwise (yaw left)
    assert np.allclose(u[1:3], 0.0, atol=1e-9 * u[0])


def test_the_vehicle_yaws_and_rolls_as_its_inputs_say():
    s, speed = hover_state(z_m=10.0), np.full(4, HOVER * W_MAX)
    cmd = np.full(4, HOVER)
    cmd[[FRONT_LEFT, BACK_RIGHT]] += 0.05  # clockwise rotors faster
    fly(s, speed, cmd, ROT, AIR, DT, 200)
    assert s[R] > 0.0  # yaw rate left (ENU, counter-clockwise)
    s, speed = hover_state(z_m=10.0), np.full(4, HOVER * W_MAX)
    cmd = np.full(4, HOVER)
    cmd[[BACK_LEFT, FRONT_LEFT]] += 0.05
    fly(s, speed, cmd, ROT, AIR, DT, 200)
    assert s[P] > 0.0


def test_the_motor_lag_is_first_order_with_the_time_constant():
    speed = np.zeros(4)
    tau = CFG.rotors.time_constant_s
    n = round(tau / DT)
    for _ in range(n):
        spin_up(speed, np.ones(4), ROT, DT)
    assert np.allclose(speed / W_MAX, 1.0 - math.exp(-n * DT / tau), rtol=1e-12)
    spin_up(speed, np.array([2.0, -1.0, 0.5, 0.5]), ROT, 10.0)  # clipped to 0..1, settled
    assert np.allclose(speed / W_MAX, [1.0, 0.0, 0.5, 0.5])

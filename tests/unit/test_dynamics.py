"""Eq. 1-7 against equilibria, closed-form solutions and the integrator's order."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.model.dynamics import (
    QW,
    STATE_SIZE,
    VX,
    VZ,
    Z,
    attitude_terms,
    derivative,
    euler_rates,
    hover_state,
    rk4_step,
)
from sitl.model.params import Airframe


def integrate(s: np.ndarray, u: np.ndarray, air: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """Open-loop integration with inputs held (the kernel's RK4 step, called from Python)."""
    s = s.copy()
    for _ in range(steps):
        rk4_step(s, u, air, dt)
    return s


def test_hover_is_an_equilibrium(air):
    start = hover_state(3.0, -4.0, 25.0)
    u = np.array([air[0] * air[1], 0.0, 0.0, 0.0])  # U1 = m g, zero torques
    end = integrate(start, u, air, 1e-3, 10_000)  # 10 s
    assert np.max(np.abs(end[:3] - start[:3])) <= 1e-9
    assert np.max(np.abs(end[3:] - start[3:])) <= 1e-9


@pytest.mark.parametrize("thrust_n", [0.0, 4.0, 15.0])
def test_vertical_motion_matches_closed_form_of_eq7(thrust_n):
    # A visible drag (d = 0.5 /s) so that the drag term of eq. 7 is really tested.
    air = dataclasses.replace(Airframe(), drag=0.5).as_array()
    m, g, d = air[0], air[1], air[6]
    z0, v0, t = 1000.0, 2.0, 5.0
    end = integrate(
        hover_state(0.0, 0.0, z0) + np.eye(STATE_SIZE)[VZ] * v0,
        np.array([thrust_n, 0.0, 0.0, 0.0]),
        air,
        1e-3,
        5000,
    )
    a = thrust_n / m - g  # Zdd = a - d Zd
    v_inf = a / d
    decay = math.exp(-d * t)
    v_exact = v_inf + (v0 - v_inf) * decay
    z_exact = z0 + v_inf * t + (v0 - v_inf) * (1.0 - decay) / d
    assert end[VZ] == pytest.approx(v_exact, abs=1e-9)
    assert end[Z] == pytest.approx(z_exact, abs=1e-9)


def test_free_fall_with_paper_drag(air):
    d, g = air[6], air[1]
    t = 3.0
    end = integrate(hover_state(0.0, 0.0, 500.0), np.zeros(4), air, 1e-3, 3000)
    v_exact = -g / d * -math.expm1(-d * t)
    z_exact = 500.0 - g / d * t + g / d * -math.expm1(-d * t) / d
    assert end[VZ] == pytest.approx(v_exact, rel=1e-10)
    assert end[Z] == pytest.approx(z_exact, rel=1e-10)
    assert end[VZ] > -g * t  # the drag slows the fall


def test_rk4_is_fourth_order(air):
    start = hover_state(0.0, 0.0, 50.0)
    start[10:13] = (0.3, -0.2, 0.5)
    u = np.array([11.0, 0.02, -0.015, 300.0])  # a smooth tumbling climb
    t = 2.0
    ref = integrate(start, u, air, t / 6400, 6400)
    errors = [np.max(np.abs(integrate(start, u, air, t / n, n) - ref)) for n in (50, 100, 200)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for ratio in ratios:
        assert 14.0 < ratio < 18.0, (errors, ratios)


def test_ground_is_a_floor(air):
    end = integrate(hover_state(0.0, 0.0, 2.0), np.zeros(4), air, 1e-3, 3000)
    assert end[Z] == 0.0 and end[VZ] == 0.0
    tipped = hover_state()
    tipped[QW : QW + 4] = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)  # rolled, on the ground
    tipped[VX] = 1.0
    rest = integrate(tipped, np.array([1.0, 0.0, 0.0, 0.0]), air, 1e-3, 10)
    assert rest[Z] == 0.0 and rest[VX] == 0.0
    assert attitude_terms(rest)[0] == pytest.approx(0.0, abs=1e-12)  # lies level


def test_quaternion_kinematics_is_the_euler_rate_transform(air):
    rng = np.random.default_rng(7)
    for _ in range(20):
        s = hover_state()
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3)
        cy, sy = math.cos(psi / 2), math.sin(psi / 2)
        cp, sp = math.cos(theta / 2), math.sin(theta / 2)
        cr, sr = math.cos(phi / 2), math.sin(phi / 2)
        s[QW : QW + 4] = (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
        s[10:13] = rng.uniform(-2, 2, 3)
        ds = np.empty(STATE_SIZE)
        derivative(s, np.zeros(4), air, ds)
        h = 1e-6
        angles = [np.array(_euler(s + k * h * ds)) for k in (1, -1)]
        numeric = (angles[0] - angles[1]) / (2 * h)
        sin_p, cos_p, sin_t, cos_t, _ = attitude_terms(s)
        exact = euler_rates(sin_p, cos_p, sin_t, cos_t, *s[10:13])
        assert np.allclose(numeric, exact, rtol=1e-6, atol=1e-7)


def _euler(s: np.ndarray) -> tuple[float, float, float]:
    s = s.copy()
    s[QW : QW + 4] /= np.linalg.norm(s[QW : QW + 4])
    sin_p, cos_p, sin_t, cos_t, psi = attitude_terms(s)
    return math.atan2(sin_p, cos_p), math.atan2(sin_t, cos_t), psi

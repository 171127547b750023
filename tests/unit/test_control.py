"""The inner loop against its design equations: eq. 9 and the attitude loop as second-order
systems, Table III's rules, the 50 m step, and properties that hold for any state."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.model.control import (
    SETPOINT_SIZE,
    _mod_two_pi,
    attitude_inputs,
    fuzzy_output,
    heading_error,
    inner_loop,
)
from sitl.model.dynamics import VX, VY, Z, attitude_terms, hover_state, rk4_step
from sitl.model.params import InnerLoop, Rates, VehicleConfig
from sitl.model.stepping import advance, advance_parallel

DT = 1e-3
TWO_PI = 2.0 * math.pi
#: where ``_mod_two_pi`` changes formula, their neighbours, and the values fmod treats apart
EDGES = [
    v
    for k in (-3, -2, -1, 0, 1, 2, 3)
    for v in (k * TWO_PI, math.nextafter(k * TWO_PI, math.inf), math.nextafter(k * TWO_PI, -1e9))
] + [-0.0, 5e-324, -5e-324, 1e308, -1.7e308, math.inf, -math.inf, math.nan]


def second_order_step(k: float, damping: float, step: float, t: np.ndarray) -> np.ndarray:
    """x'' = k (step - x) - l x', x(0) = x'(0) = 0 (overdamped for Table II's gains)."""
    return linear_response(k, damping, step, 0.0, 0.0, t)[0]


def linear_response(k: float, damping: float, target: float, x0: float, v0: float, t: np.ndarray):
    """Closed-form (x, x', x'') of x'' = k (target - x) - l x' from (x0, v0) (overdamped)."""
    disc = math.sqrt(damping * damping - 4 * k)
    s1, s2 = (-damping + disc) / 2, (-damping - disc) / 2
    e0 = x0 - target
    c1 = (v0 - s2 * e0) / (s1 - s2)
    c2 = e0 - c1
    e1, e2 = np.exp(s1 * t), np.exp(s2 * t)
    return (
        target + c1 * e1 + c2 * e2,
        c1 * s1 * e1 + c2 * s2 * e2,
        c1 * s1 * s1 * e1 + c2 * s2 * s2 * e2,
    )


def altitude_step_exact(k: float, damping: float, g: float, d: float, target: float, t: np.ndarray):
    """Eq. 9 with the thrust limit U1 >= 0: linear phase, ballistic phase (eq. 7 with U1 = 0)
    while the law asks for negative thrust, then the linear phase again. Switching times by
    bisection on the closed forms."""

    def thrust_sign(z, v):  # sign of U1 in eq. 8 with a step reference
        return g + k * (target - z) - damping * v + d * v

    def bisect(f, lo, hi):
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
        return lo

    def lin(t0, z0, v0):
        return lambda tt: linear_response(k, damping, target, z0, v0, np.asarray(tt - t0))

    def fall(t0, z0, v0):
        def f(tt):
            tau = np.asarray(tt - t0)
            decay = np.exp(-d * tau)
            v = -g / d + (v0 + g / d) * decay
            return z0 - g / d * tau + (v0 + g / d) * (1 - decay) / d, v

        return f

    phase1 = lin(0.0, 0.0, 0.0)
    grid = np.linspace(0, t[-1], 100_001)
    z, v, _ = phase1(grid)
    sign = thrust_sign(z, v)
    if np.all(sign >= 0):
        return phase1(t)[0]
    i = int(np.argmax(sign < 0))
    t1 = bisect(lambda tt: thrust_sign(*phase1(tt)[:2]), grid[i - 1], grid[i])
    z1, v1 = (float(a) for a in phase1(t1)[:2])
    phase2 = fall(t1, z1, v1)
    z, v = phase2(grid)
    j = int(np.argmax((grid > t1) & (thrust_sign(z, v) > 0)))
    t2 = bisect(lambda tt: -thrust_sign(*phase2(tt)), grid[j - 1], grid[j])
    z2, v2 = (float(a) for a in phase2(t2))
    phase3 = lin(t2, z2, v2)
    return np.where(t < t1, phase1(t)[0], np.where(t < t2, phase2(t)[0], phase3(t)[0]))


def fly(
    start: np.ndarray,
    sp: np.ndarray,
    qdrone: VehicleConfig,
    seconds: float,
    sample_s: float = 0.02,
    gains: np.ndarray | None = None,
) -> np.ndarray:
    """Closed-loop flight through the stepping kernel; states sampled every ``sample_s``."""
    rates = qdrone.rates
    gains = qdrone.inner_loop.as_array() if gains is None else gains
    ticks = round(sample_s * rates.control_hz)
    s, sp = start[None].copy(), sp[None].copy()
    out = [s[0].copy()]
    for _ in range(round(seconds / sample_s)):
        advance(
            s,
            sp,
            qdrone.airframe.as_array(),
            gains,
            rates.physics_dt_s,
            rates.physics_per_control,
            ticks,
        )
        out.append(s[0].copy())
    return np.array(out)


def test_altitude_step_follows_eq9(qdrone):
    """0 -> 30 m: K1 = 16 asks for 480 m/s^2 at first, then for negative thrust, so the exact
    response is eq. 9 / ballistic (U1 = 0) / eq. 9. The simulation converges to it at first
    order in the control period (the zero-order hold), and the default rates stay close."""
    sp = np.zeros(SETPOINT_SIZE)
    sp[Z] = 30.0
    il, af = qdrone.inner_loop, qdrone.airframe
    errors = []
    for hz in (1000.0, 4000.0, 16000.0):
        cfg = dataclasses.replace(qdrone, rates=Rates(physics_hz=hz, control_hz=hz))
        traj = fly(hover_state(), sp, cfg, 8.0)
        t = np.arange(len(traj)) * 0.02
        exact = altitude_step_exact(il.k1, il.l1, af.gravity_mps2, af.drag, 30.0, t)
        errors.append(np.max(np.abs(traj[:, Z] - exact)))
    assert 3.5 < errors[0] / errors[1] < 4.5 and 3.5 < errors[1] / errors[2] < 4.5, errors
    assert errors[2] < 0.03
    settled = fly(hover_state(), sp, qdrone, 20.0)
    assert settled[-1, Z] == pytest.approx(30.0, abs=1e-3)


def test_attitude_loop_follows_second_order_response(qdrone, air, gains):
    """s7 = cos(phi) sin(theta) -> s7_ref with K2, L2 (paper-notes 3), thrust balancing weight."""
    step = 0.02
    s = hover_state(0.0, 0.0, 100.0)
    u = np.zeros(4)
    samples = []
    for _ in range(1000):  # 1 s, torques at the physics rate
        _, cos_p, _, cos_t, _ = attitude_terms(s)
        u[0] = air[0] * air[1] / (cos_p * cos_t)
        u[1:] = attitude_inputs(s, step, 0.0, heading_error(s, 0.0), air, gains)
        rk4_step(s, u, air, DT)
        _, cos_p, sin_t, _, _ = attitude_terms(s)
        samples.append(cos_p * sin_t)
    t = np.arange(1, 1001) * DT
    exact = second_order_step(qdrone.inner_loop.k2, qdrone.inner_loop.l2, step, t)
    assert np.max(np.abs(np.array(samples) - exact)) < 0.01 * step


@pytest.mark.parametrize(
    ("distance_m", "closing_mps", "expected", "rule"),
    [
        (40.0, 0.0, 0.5, "far & slow"),
        (40.0, 9.0, 0.5, "far & fast"),
        (15.0, 9.0, 0.3, "middle & fast"),
        (2.0, 9.0, -0.5, "close & fast"),
        (0.0, 0.0, 0.0, "close & slow"),
        (15.0, 0.0, 0.5, "middle & slow (gap-fill)"),
    ],
)
def test_table_iii_rules_at_their_cores(gains, distance_m, closing_mps, expected, rule):
    assert fuzzy_output(distance_m, closing_mps, gains) == pytest.approx(expected), rule


@given(st.floats(0, 1e6), st.floats(-1e3, 1e3))
def test_fuzzy_output_is_saturated(gains, distance, closing):
    assert abs(fuzzy_output(distance, closing, gains)) <= 0.5


def test_50m_step_settles_without_oscillation(qdrone):
    sp = np.zeros(SETPOINT_SIZE)
    sp[0], sp[Z] = 50.0, 10.0
    traj = fly(hover_state(0.0, 0.0, 10.0), sp, qdrone, 40.0)
    error = traj[:, 0] - 50.0
    significant = np.sign(error[np.abs(error) > 0.01])
    overshoots = int(np.sum(significant[1:] != significant[:-1]))
    assert overshoots <= 1
    assert np.all(np.abs(error[-250:]) <= 0.5)  # settled for the last 5 s
    assert abs(error[-1]) <= 0.5
    speed = np.hypot(traj[:, VX], traj[:, VY])
    assert speed.max() <= qdrone.inner_loop.cruise_speed_mps
    assert speed.max() > 0.95 * qdrone.inner_loop.cruise_speed_mps  # the limit is reached
    headings = [attitude_terms(s)[4] for s in traj]
    assert np.max(np.abs(headings)) < 1e-9
    assert np.max(np.abs(traj[:, 1])) < 1e-9  # no cross-track motion


@pytest.mark.parametrize("yaw_deg", [90.0, -90.0, 180.0])
def test_position_control_does_not_depend_on_heading(qdrone, yaw_deg):
    """Eq. 13/18 assume psi = 0; the tilt references are rotated by the heading, so a vehicle
    holding any heading flies the same path. Along one world axis at these headings the
    manoeuvre is a pure roll or a pure pitch, and s7 = cos phi sin theta, s8 = sin phi are then
    the same function of the tilt, so the paths agree to rounding. (A diagonal leg mixes roll
    and pitch, where the ZYX Euler parameterisation of s7/s8 is not symmetric: close, not equal.)
    """
    sp = np.zeros(SETPOINT_SIZE)
    sp[0], sp[Z] = 30.0, 10.0
    level = fly(hover_state(0.0, 0.0, 10.0), sp, qdrone, 20.0, sample_s=0.5)
    start = hover_state(0.0, 0.0, 10.0)
    half = math.radians(yaw_deg) / 2
    start[6], start[9] = math.cos(half), math.sin(half)
    sp[9] = math.radians(yaw_deg)
    turned = fly(start, sp, qdrone, 20.0, sample_s=0.5)
    assert np.max(np.abs(turned[:, :6] - level[:, :6])) < 1e-6
    assert (
        abs(attitude_terms(turned[-1])[4] - math.remainder(math.radians(yaw_deg), 2 * math.pi))
        < 1e-6
    )


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=13, max_size=13), st.lists(finite, min_size=10, max_size=10))
def test_controller_is_finite_and_saturated_for_any_finite_state(air, gains, state, setpoint):
    s = np.array(state)
    quat = s[6:10]
    s[6:10] = quat / np.linalg.norm(quat) if np.linalg.norm(quat) > 1e-6 else (1, 0, 0, 0)
    u = np.array(inner_loop(s, np.array(setpoint), air, gains))
    assert np.all(np.isfinite(u))
    assert 0.0 <= u[0] <= air[7]


@settings(max_examples=25, deadline=None)
@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(0, 200))
def test_model_is_invariant_to_a_translation(qdrone, dx, dy, dz):
    start = hover_state(1.0, 2.0, 5.0)
    sp = np.zeros(SETPOINT_SIZE)
    sp[:3] = (30.0, -20.0, 12.0)
    base = fly(start, sp, qdrone, 3.0, sample_s=0.5)
    shift = np.array([dx, dy, dz])
    start[:3] += shift
    sp[:3] += shift
    moved = fly(start, sp, qdrone, 3.0, sample_s=0.5)
    # Equal up to the rounding of the shifted coordinates themselves.
    assert np.allclose(
        moved[:, :3] - shift, base[:, :3], rtol=0, atol=1e-9 * (1 + np.abs(shift).max())
    )
    assert np.allclose(moved[:, 3:], base[:, 3:], rtol=0, atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_vehicles_stepped_together_equal_each_alone(qdrone, seed, n):
    rng = np.random.default_rng(seed)
    states = np.array([hover_state(*rng.uniform(-50, 50, 2), rng.uniform(0, 20)) for _ in range(n)])
    states[:, 3:6] = rng.uniform(-3, 3, (n, 3))
    setpoints = np.zeros((n, SETPOINT_SIZE))
    setpoints[:, :3] = rng.uniform(-60, 60, (n, 3))
    setpoints[:, 9] = rng.uniform(-3, 3, n)
    air, gains, r = qdrone.airframe.as_array(), qdrone.inner_loop.as_array(), qdrone.rates
    args = (air, gains, r.physics_dt_s, r.physics_per_control, 100)
    together = states.copy()
    advance(together, setpoints, *args)
    threaded = states.copy()
    advance_parallel(threaded, setpoints, *args)
    for i in range(n):
        alone = states[i : i + 1].copy()
        advance(alone, setpoints[i : i + 1].copy(), *args)
        assert np.array_equal(alone[0], together[i])
        assert np.array_equal(alone[0], threaded[i])


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 9))
def test_the_vectorised_kernel_equals_the_scalar_functions(qdrone, seed, n):
    """``advance`` runs the vehicles in SIMD lanes; every bit equals the one-vehicle functions
    (inner loop, RK4 step with the ground) called in a plain loop, ground contacts included."""
    rng = np.random.default_rng(seed)
    states = np.array([hover_state(*rng.uniform(-50, 50, 2), rng.uniform(0, 3)) for _ in range(n)])
    states[:, 3:6] = rng.uniform(-3, 3, (n, 3))
    setpoints = np.zeros((n, SETPOINT_SIZE))
    setpoints[:, :3] = rng.uniform(-60, 60, (n, 3))
    setpoints[:, 2] = rng.uniform(-5, 5, n)  # some sink into the floor
    setpoints[:, 9] = rng.uniform(-20, 20, n)  # headings far outside (-pi, pi]
    air, gains, r = qdrone.airframe.as_array(), qdrone.inner_loop.as_array(), qdrone.rates
    ticks = 200
    together = states.copy()
    advance(together, setpoints, air, gains, r.physics_dt_s, r.physics_per_control, ticks)
    for i in range(n):
        s = states[i].copy()
        for _ in range(ticks):
            u = np.array(inner_loop(s, setpoints[i], air, gains))
            for _ in range(r.physics_per_control):
                rk4_step(s, u, air, r.physics_dt_s)
        assert np.array_equal(s, together[i]), i


@settings(max_examples=500, deadline=None)
@given(st.one_of(st.floats(-30.0, 30.0), st.floats(allow_nan=True), st.sampled_from(EDGES)))
def test_the_heading_wrap_is_pythons_modulo_to_the_bit(x):
    """``_mod_two_pi`` (no fmod call) equals Python's ``x % (2 pi)``, signed zeros included."""
    got, expected = _mod_two_pi(x), x % TWO_PI
    assert np.array(got).view(np.int64) == np.array(expected).view(np.int64) or (
        math.isnan(got) and math.isnan(expected)
    )


@settings(max_examples=100, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-20.0, 20.0))
def test_heading_error_wraps_psi_ref_minus_psi(qz, qw, yaw_ref):
    norm = math.hypot(qw, qz)
    s = hover_state()
    s[6], s[9] = (qw / norm, qz / norm) if norm > 1e-6 else (1.0, 0.0)
    expected = (yaw_ref - attitude_terms(s)[4] + math.pi) % TWO_PI - math.pi
    assert heading_error(s, yaw_ref) == expected


def test_the_kernels_constant_tuples_hold_every_parameter(air, gains):
    from sitl.model import stepping as simulate

    assert simulate._air(air) == tuple(air)
    assert simulate._gains(gains) == tuple(gains)


def test_kernel_layouts_match_the_dataclasses():
    """Every index constant picks its own field out of ``as_array`` (unique values)."""
    from sitl.model import params as layout

    names = {
        "K1": "k1",
        "L1": "l1",
        "K2": "k2",
        "L2": "l2",
        "K3": "k3",
        "L3": "l3",
        "K4": "k4",
        "L4": "l4",
        "TILT_MAX": "tilt_ref_max",
        "CRUISE": "cruise_speed_mps",
        "CRUISE_GAIN": "cruise_gain",
        "LATERAL_DAMPING": "lateral_damping",
        "CANCEL_GYRO": "cancel_gyroscopic",
    }
    fuzzy_fields = [f.name for f in dataclasses.fields(layout.Fuzzy)]
    loop_fields = [f.name for f in dataclasses.fields(InnerLoop) if f.name != "fuzzy"]
    arr = InnerLoop().as_array()
    assert len(arr) == len(loop_fields) + len(fuzzy_fields)
    for const, field in names.items():
        assert getattr(layout, f"GAIN_{const}") == loop_fields.index(field), const
    for const in [c for c in dir(layout) if c.startswith("FZ_")]:
        field = const[3:].lower()
        field = {
            "close": "close_m",
            "far": "far_m",
            "close_overlap": "close_overlap_m",
            "far_overlap": "far_overlap_m",
            "fast": "fast_mps",
            "speed_overlap": "speed_overlap_mps",
        }.get(field, field)
        assert getattr(layout, const) == len(loop_fields) + fuzzy_fields.index(field), const
    air_fields = [f.name for f in dataclasses.fields(layout.Airframe)]
    for const, field in {
        "M": "mass_kg",
        "G": "gravity_mps2",
        "JXX": "jxx_kgm2",
        "JYY": "jyy_kgm2",
        "JZZ": "jzz_kgm2",
        "L": "arm_m",
        "D": "drag",
        "THRUST_MAX": "thrust_max_n",
        "HALF_HEIGHT": "half_height_m",
    }.items():
        assert getattr(layout, f"AIR_{const}") == air_fields.index(field), const

"""common.frames: known values and round trips (Hypothesis)."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from common import frames as f

fin = st.floats(-1e4, 1e4, allow_nan=False)
ang = st.floats(-math.pi, math.pi, allow_nan=False)
pitch = st.floats(-1.5, 1.5, allow_nan=False)


def test_enu_ned_known():
    assert np.array_equal(f.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    assert np.array_equal(f.ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    assert np.array_equal(f.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


def test_yaw_known():
    assert math.isclose(f.yaw_enu_to_ned(0.0), math.pi / 2)  # east
    assert math.isclose(f.yaw_enu_to_ned(math.pi / 2), 0.0, abs_tol=1e-15)  # north
    assert math.isclose(f.yaw_ned_to_enu(math.pi / 2), 0.0, abs_tol=1e-15)


def test_level_attitude_in_ned_heads_east():
    q = f.quat_enu_flu_to_ned_frd([1.0, 0.0, 0.0, 0.0])
    roll, pitch_, yaw = f.quat_to_euler(q)
    assert abs(roll) < 1e-12 and abs(pitch_) < 1e-12
    assert math.isclose(yaw, math.pi / 2)


def test_global_known():
    g = f.local_enu_to_global([0.0, 1000.0, 10.0], 47.0, 8.0, 400.0)
    assert math.isclose(g[0] - 47.0, math.degrees(1000.0 / f.EARTH_RADIUS_M))
    assert g[1] == 8.0 and g[2] == 410.0


@given(fin, fin, fin)
def test_enu_ned_round_trip(x, y, z):
    v = np.array([x, y, z])
    assert np.array_equal(f.ned_to_enu(f.enu_to_ned(v)), v)
    assert np.array_equal(f.frd_to_flu(f.flu_to_frd(v)), v)


@given(ang)
def test_yaw_round_trip(yaw):
    back = f.yaw_ned_to_enu(f.yaw_enu_to_ned(yaw))
    assert abs(f.wrap_pi(back - yaw)) < 1e-12


@given(ang, pitch, ang)
def test_euler_quat_matrix_round_trip(r, p, y):
    q = f.euler_to_quat(r, p, y)
    assert math.isclose(np.linalg.norm(q), 1.0, rel_tol=1e-12)
    e = f.quat_to_euler(q)
    assert np.allclose([f.wrap_pi(e[0] - r), e[1] - p, f.wrap_pi(e[2] - y)], 0.0, atol=1e-9)
    m = f.quat_to_rotmat(q)
    assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)
    q2 = f.rotmat_to_quat(m)
    assert np.allclose(q2, q if q[0] >= 0 else -q, atol=1e-9)
    assert np.allclose(f.euler_to_rotmat(r, p, y), m, atol=1e-12)


@given(ang, pitch, ang)
def test_ned_attitude_matches_euler_rule(r, p, y):
    q_ned = f.quat_enu_flu_to_ned_frd(f.euler_to_quat(r, p, y))
    fast = np.array(f.quat_enu_flu_to_ned_frd_fast(*f.euler_to_quat(r, p, y)))
    assert np.allclose(fast, q_ned, atol=1e-12) or np.allclose(fast, -q_ned, atol=1e-12)
    expect = f.euler_enu_flu_to_ned_frd(r, p, y)
    got = f.quat_to_euler(q_ned)
    assert abs(f.wrap_pi(got[0] - expect[0])) < 1e-8
    assert abs(got[1] - expect[1]) < 1e-8
    assert abs(f.wrap_pi(got[2] - expect[2])) < 1e-8
    back = f.quat_ned_frd_to_enu_flu(q_ned)
    q = f.euler_to_quat(r, p, y)
    # q and -q are one rotation; where w ~ 0 the sign the conversion picks is arbitrary
    assert np.allclose(back, q, atol=1e-9) or np.allclose(back, -q, atol=1e-9)


@given(ang, pitch, ang, fin, fin, fin)
def test_ned_attitude_rotates_vectors_consistently(r, p, y, a, b, c):
    """A body vector mapped to the world gives the same point in both conventions."""
    q = f.euler_to_quat(r, p, y)
    v_flu = np.array([a, b, c])
    world_enu = f.quat_to_rotmat(q) @ v_flu
    world_ned = f.quat_to_rotmat(f.quat_enu_flu_to_ned_frd(q)) @ f.flu_to_frd(v_flu)
    assert np.allclose(f.ned_to_enu(world_ned), world_enu, atol=1e-6)


@given(
    st.floats(-80, 80), st.floats(-179, 179), st.floats(-100, 3000), fin, fin, st.floats(-100, 1000)
)
def test_global_round_trip(lat0, lon0, alt0, x, y, z):
    g = f.local_enu_to_global([x, y, z], lat0, lon0, alt0)
    back = f.global_to_local_enu(g[0], g[1], g[2], lat0, lon0, alt0)
    assert np.allclose(back, [x, y, z], atol=1e-6)

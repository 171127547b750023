"""Frames and attitude conventions, stated once for the whole project.

World frames
    **ENU** (the paper's and the simulator's): X east, Y north, Z up [m].
    **NED** (MAVLink's ``LOCAL_NED``): north = Y, east = X, down = -Z. The map is its own
    inverse, so :func:`enu_to_ned` and :func:`ned_to_enu` are the same permutation.
Body frames
    **FLU** (simulator): x forward, y left, z up. **FRD** (MAVLink): x forward, y right,
    z down. FLU <-> FRD negates y and z (its own inverse too).
Attitude
    Quaternions are ``[w, x, y, z]`` (scalar first, as MAVLink's ATTITUDE_QUATERNION) and
    rotate body vectors into the world frame: ``v_world = R(q) v_body``. Euler angles are
    ZYX (yaw psi, then pitch theta, then roll phi): ``R = Rz(psi) Ry(theta) Rx(phi)``.
    Between the two conventions roll is unchanged, pitch changes sign and
    ``yaw_ned = pi/2 - yaw_enu`` (wrapped to [-pi, pi)).
Global positions
    A local tangent plane at a geodetic origin (the ``--home`` of ``qswarm sitl``):
    equirectangular (flat-earth) projection on a sphere of radius :data:`EARTH_RADIUS_M`
    (PX4's ``CONSTANTS_RADIUS_OF_EARTH``). At the scales of the scenarios (< 2 km) its error
    against a proper azimuthal projection is below a centimetre per kilometre squared of
    offset, far under GPS noise; it is exactly invertible, which the tests check.

All functions take scalars or NumPy arrays whose last axis is the vector (3 or 4 wide) and
return float64 arrays (or floats for scalar yaw/latitude helpers).
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

#: Sphere radius of the tangent-plane projection [m] (PX4 CONSTANTS_RADIUS_OF_EARTH).
EARTH_RADIUS_M = 6371000.0

#: ENU <-> NED as a matrix (symmetric and its own inverse).
T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: FLU <-> FRD as a matrix (its own inverse).
T_FLU_FRD = np.diag([1.0, -1.0, -1.0])


@register_jitable
def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi) (also compiled into kernels:
    :func:`sitl.mavlink.setpoints.to_enu`)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def enu_to_ned(v_enu) -> np.ndarray:
    """World vector(s) ENU -> NED: ``[north, east, down] = [y, x, -z]``."""
    v = np.asarray(v_enu, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned) -> np.ndarray:
    """World vector(s) NED -> ENU: ``[x, y, z] = [east, north, -down]``."""
    v = np.asarray(v_ned, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def flu_to_frd(v_flu) -> np.ndarray:
    """Body vector(s) FLU -> FRD (negate y and z)."""
    v = np.asarray(v_flu, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


frd_to_flu = flu_to_frd  # the map is its own inverse


@register_jitable
def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw (from east, counter-clockwise) -> NED yaw (from north, clockwise)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


@register_jitable
def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading: NED yaw -> ENU yaw (the same formula: the map is an involution)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def euler_to_quat(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """ZYX Euler angles -> unit quaternion ``[w, x, y, z]`` (body -> world)."""
    cr, sr = np.cos(np.multiply(roll_rad, 0.5)), np.sin(np.multiply(roll_rad, 0.5))
    cp, sp = np.cos(np.multiply(pitch_rad, 0.5)), np.sin(np.multiply(pitch_rad, 0.5))
    cy, sy = np.cos(np.multiply(yaw_rad, 0.5)), np.sin(np.multiply(yaw_rad, 0.5))
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_to_euler(q) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` -> ZYX Euler ``[roll, pitch, yaw]`` [rad].

    Pitch is in [-pi/2, pi/2] (clipped against rounding); at exactly +-90 deg roll and yaw are
    not separable and the split is arbitrary.
    """
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - x * z), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_rotmat(q) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` -> rotation matrix (body -> world), shape (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    r[..., 0, 1] = 2.0 * (x * y - w * z)
    r[..., 0, 2] = 2.0 * (x * z + w * y)
    r[..., 1, 0] = 2.0 * (x * y + w * z)
    r[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    r[..., 1, 2] = 2.0 * (y * z - w * x)
    r[..., 2, 0] = 2.0 * (x * z - w * y)
    r[..., 2, 1] = 2.0 * (y * z + w * x)
    r[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return r


def rotmat_to_quat(r) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion ``[w, x, y, z]`` with ``w >= 0``.

    Shepperd's method (picks the largest diagonal term, numerically safe everywhere).
    """
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[0] < 0.0 else out


def euler_to_rotmat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles -> rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    return quat_to_rotmat(euler_to_quat(roll_rad, pitch_rad, yaw_rad))


def rotmat_to_euler(r) -> np.ndarray:
    """Rotation matrix -> ZYX Euler ``[roll, pitch, yaw]``."""
    return quat_to_euler(rotmat_to_quat(r))


def quat_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    """Attitude FLU -> ENU as ``[w, x, y, z]`` -> attitude FRD -> NED (MAVLink's).

    ``R_ned_frd = T_ENU_NED R_enu_flu T_FLU_FRD`` (both constant maps are their own
    inverses); the result has ``w >= 0``.
    """
    r = T_ENU_NED @ quat_to_rotmat(q_enu_flu) @ T_FLU_FRD
    return rotmat_to_quat(r)


def quat_enu_flu_to_ned_frd_fast(w: float, x: float, y: float, z: float):
    """Scalar closed form of :func:`quat_enu_flu_to_ned_frd` for the telemetry path.

    ``q_ned = q_T (x) q (x) q_B`` with ``q_B = [0, 1, 0, 0]`` (pi about x: FLU -> FRD) and
    ``q_T = [0, 1, 1, 0] / sqrt 2`` (pi about the north-east diagonal: ENU -> NED), which
    gives ``[w + z, x + y, x - y, w - z] / sqrt 2`` (up to the sign of ``q``, which the MAVLink
    quaternion does not care about). Returns a tuple; no arrays.
    """
    k = 0.7071067811865476
    return (w + z) * k, (x + y) * k, (x - y) * k, (w - z) * k


def quat_ned_frd_to_enu_flu(q_ned_frd) -> np.ndarray:
    """Attitude FRD -> NED ``[w, x, y, z]`` -> attitude FLU -> ENU (inverse of the above)."""
    r = T_ENU_NED @ quat_to_rotmat(q_ned_frd) @ T_FLU_FRD
    return rotmat_to_quat(r)


def euler_enu_flu_to_ned_frd(roll_rad: float, pitch_rad: float, yaw_rad: float):
    """ZYX Euler of the simulator's attitude -> ZYX Euler as MAVLink reports it.

    ``(roll, -pitch, pi/2 - yaw)`` (yaw wrapped).
    """
    return roll_rad, -pitch_rad, yaw_enu_to_ned(yaw_rad)


RAD_TO_DEG = 180.0 / math.pi  #: radians -> degrees (math.degrees and np.degrees multiply by it)


def metres_per_radian_lon(origin_lat_deg: float) -> float:
    """Metres east per radian of longitude on the tangent plane at ``origin_lat_deg``."""
    return EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))


@register_jitable
def enu_to_geodetic(east, north, up, lat0: float, lon0: float, alt0: float,
                    m_per_rad_lon: float):
    """ENU [m] (scalars or arrays) -> ``(lat_deg, lon_deg, alt_m)`` on the equirectangular
    tangent plane at the origin ``lat0, lon0, alt0`` (``m_per_rad_lon``:
    :func:`metres_per_radian_lon` of ``lat0``): ``lat = lat0 + north / R``,
    ``lon = lon0 + east / (R cos lat0)``, ``alt = alt0 + up``. The one implementation; compiled
    code (the hot telemetry) calls it too."""
    return (lat0 + north / EARTH_RADIUS_M * RAD_TO_DEG,
            lon0 + east / m_per_rad_lon * RAD_TO_DEG, alt0 + up)


def local_enu_to_global(
    enu_m, origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float
) -> np.ndarray:
    """Local ENU [m] -> ``[lat_deg, lon_deg, alt_m]`` (:func:`enu_to_geodetic`); ``alt`` is
    above mean sea level when ``origin_alt_m`` is."""
    v = np.asarray(enu_m, dtype=np.float64)
    geo = enu_to_geodetic(v[..., 0], v[..., 1], v[..., 2], origin_lat_deg, origin_lon_deg,
                          origin_alt_m, metres_per_radian_lon(origin_lat_deg))
    return np.stack(geo, axis=-1)


def global_to_local_enu(
    lat_deg, lon_deg, alt_m, origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float
) -> np.ndarray:
    """``(lat_deg, lon_deg, alt_m)`` -> local ENU [m] (inverse of :func:`local_enu_to_global`).

    Longitude differences are wrapped to [-180, 180) so the antimeridian does not jump.
    """
    dlat = np.radians(np.subtract(lat_deg, origin_lat_deg))
    dlon = np.radians((np.subtract(lon_deg, origin_lon_deg) + 180.0) % 360.0 - 180.0)
    east = dlon * EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))
    north = dlat * EARTH_RADIUS_M
    return np.stack(
        [east, north, np.subtract(alt_m, origin_alt_m)], axis=-1
    ).astype(np.float64)

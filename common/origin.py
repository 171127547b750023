"""A vehicle's own local origin, as a real autopilot has one, and its place in a shared frame.

A PX4 or ArduPilot vehicle reports LOCAL_POSITION_NED relative to its own EKF origin, the
geodetic point it reports as GPS_GLOBAL_ORIGIN (latitude and longitude in 1e-7 degrees,
altitude in millimetres AMSL). A ``qswarm sitl`` vehicle does the same by default: its origin
is the geodetic point of its start (:func:`vehicle_origin`), quantised as GPS_GLOBAL_ORIGIN
carries it, so the origin it reports is exactly the one it flies in.

A ground station maps each vehicle into the scenario's frame (its own geodetic origin) with
:func:`origin_offset`: the ENU position of the vehicle's origin in that frame. The SITL
vehicle, the station and the in-process engine all call these functions on the same integers,
so they get the same offsets to the bit. The projection is
:func:`common.frames.global_to_local_enu` (equirectangular tangent plane).
"""

from __future__ import annotations

import numpy as np

from common.frames import global_to_local_enu, local_enu_to_global

Origin = tuple[int, int, int]  #: latitude, longitude [1e-7 deg], altitude AMSL [mm]


def vehicle_origin(frame_origin, start_enu) -> Origin:
    """The origin of a vehicle whose local frame starts at ``start_enu`` [m; ENU] of the frame
    whose geodetic origin is ``frame_origin`` (lat, lon [deg], alt AMSL [m]), as
    GPS_GLOBAL_ORIGIN carries it."""
    lat, lon, alt = local_enu_to_global(np.asarray(start_enu, np.float64), *frame_origin).tolist()
    return round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0)


def origin_point(origin: Origin) -> tuple[float, float, float]:
    """An :data:`Origin` as degrees and metres: ``(lat, lon, alt)``."""
    return origin[0] / 1e7, origin[1] / 1e7, origin[2] / 1000.0


def origin_offset(origin: Origin, frame_origin) -> np.ndarray:
    """The ENU position [m] of a vehicle's local origin ``origin`` in the frame whose
    geodetic origin is ``frame_origin``: position in that frame = this + local ENU position."""
    return global_to_local_enu(*origin_point(origin), *frame_origin).reshape(3)


def home_origin_offset(home: tuple[int, int, int], home_local_enu, frame_origin) -> np.ndarray:
    """:func:`origin_offset` from HOME_POSITION instead (for a vehicle that does not report
    GPS_GLOBAL_ORIGIN): ``home`` as its integers, ``home_local_enu`` its local position."""
    return origin_offset(home, frame_origin) - np.asarray(home_local_enu, np.float64)

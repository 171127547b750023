"""The vehicle's plan as MAVLink items: mission, geofence and rally items, checked one by one
as the mission protocol receives them, and what the vehicle flies, enforces and returns to
of them (world ENU: :mod:`sitl.vehicle.mission`, :mod:`sitl.vehicle.fence`).

An :class:`Item` keeps the fields of MISSION_ITEM_INT as received (a MISSION_ITEM's float
latitude and longitude are stored as degrees * 1e7 for the global frames), so a download
gives back what was uploaded. :func:`check` answers the MAV_MISSION_RESULT of one item,
:func:`check_plan` that of a whole list (fence polygons), :func:`steps`, :func:`zones` and
:func:`rally_points` convert, :func:`obstacle_circles` makes exclusion circles of obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from common import frames
from sitl.mavlink.setpoints import alt_to_z
from sitl.vehicle import mission as ms
from sitl.vehicle.fence import Circle, Polygon, Zones

m = mavlink
MISSION, FENCE, RALLY = (m.MAV_MISSION_TYPE_MISSION, m.MAV_MISSION_TYPE_FENCE,
                         m.MAV_MISSION_TYPE_RALLY)
TYPES = (MISSION, FENCE, RALLY)
#: The most items of each type the vehicle stores (a larger MISSION_COUNT: NO_SPACE).
CAPACITY = {MISSION: 1000, FENCE: 256, RALLY: 32}
#: Frames of positions: latitude and longitude, altitude above mean sea level or home
#: (terrain frames are taken as above home: the world is flat).
GLOBAL_FRAMES = frozenset((m.MAV_FRAME_GLOBAL, m.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           m.MAV_FRAME_GLOBAL_INT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                           m.MAV_FRAME_GLOBAL_TERRAIN_ALT, m.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT))
#: Commands each type accepts: command -> whether it needs a position (a global frame).
COMMANDS = {
    MISSION: {m.MAV_CMD_NAV_WAYPOINT: True, m.MAV_CMD_NAV_LOITER_UNLIM: True,
              m.MAV_CMD_NAV_LOITER_TIME: True, m.MAV_CMD_NAV_RETURN_TO_LAUNCH: False,
              m.MAV_CMD_NAV_LAND: True, m.MAV_CMD_NAV_TAKEOFF: True,
              m.MAV_CMD_DO_CHANGE_SPEED: False, m.MAV_CMD_DO_JUMP: False,
              m.MAV_CMD_DO_LAND_START: False},
    FENCE: {m.MAV_CMD_NAV_FENCE_RETURN_POINT: True,
            m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True,
            m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: True,
            m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True,
            m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: True},
    RALLY: {m.MAV_CMD_NAV_RALLY_POINT: True},
}
_VERTICES = (m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
             m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
_CIRCLES = (m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)


@dataclass(frozen=True, slots=True)
class Item:
    """One stored item: the fields of MISSION_ITEM_INT but seq and the addressing."""

    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  #: degrees * 1e7 in a global frame, else param5 as sent
    y: int
    z: float

    @classmethod
    def of(cls, msg) -> Item:
        """The item of a MISSION_ITEM_INT or MISSION_ITEM message."""
        x, y, frame = msg.x, msg.y, msg.frame
        if msg.get_type() == "MISSION_ITEM":
            if frame in GLOBAL_FRAMES:
                x, y = _e7(x), _e7(y)
            else:
                x, y = _whole(x), _whole(y)
        return cls(frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                   msg.param3, msg.param4, x, y, msg.z)

    def message(self, seq: int, mission_type: int, target: tuple[int, int], current: bool,
                as_int: bool = True):
        """This item as MISSION_ITEM_INT (``as_int``) or MISSION_ITEM (x, y in degrees in a
        global frame) to ``target``, in the frame it came in."""
        frame, x, y = self.frame, self.x, self.y
        if as_int:
            cls = mavlink.MAVLink_mission_item_int_message
        else:
            if frame in GLOBAL_FRAMES:
                x, y = x / 1e7, y / 1e7
            cls = mavlink.MAVLink_mission_item_message
        return cls(*target, seq, frame, self.command, int(current), self.autocontinue,
                   self.param1, self.param2, self.param3, self.param4, x, y, self.z,
                   mission_type)

    @property
    def lat_lon(self) -> tuple[float, float]:
        return self.x / 1e7, self.y / 1e7


def _e7(deg: float) -> int:
    """Degrees as MISSION_ITEM_INT's degrees * 1e7 (out of range: kept out of range)."""
    return round(deg * 1e7) if math.isfinite(deg) and abs(deg) <= 360.0 else 2**31 - 1


def _whole(v: float) -> int:
    return round(v) if math.isfinite(v) and abs(v) < 2**31 else 0


def _finite_or_nan(v: float) -> bool:
    return math.isfinite(v) or math.isnan(v)


def check(mission_type: int, it: Item) -> int:
    """The MAV_MISSION_RESULT of one item of ``mission_type``: ACCEPTED, UNSUPPORTED (a
    command the type does not take), UNSUPPORTED_FRAME (a positional command outside the
    global frames, another outside them and MAV_FRAME_MISSION), or INVALID_PARAMn."""
    r = mavlink
    needs_position = COMMANDS[mission_type].get(it.command)
    if needs_position is None:
        return r.MAV_MISSION_UNSUPPORTED
    if it.frame not in GLOBAL_FRAMES and (needs_position or it.frame != m.MAV_FRAME_MISSION):
        return r.MAV_MISSION_UNSUPPORTED_FRAME
    if needs_position:
        lat, lon = it.lat_lon
        land_here = it.command in (m.MAV_CMD_NAV_LAND, m.MAV_CMD_NAV_TAKEOFF) and (
            it.x, it.y) == (0, 0)
        if not land_here and abs(lat) > 90.0:
            return r.MAV_MISSION_INVALID_PARAM5_X
        if not land_here and abs(lon) > 180.0:
            return r.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(it.z) and it.command != m.MAV_CMD_NAV_LAND:
            return r.MAV_MISSION_INVALID_PARAM7
    c, p1, p2 = it.command, it.param1, it.param2
    if c in (m.MAV_CMD_NAV_WAYPOINT, m.MAV_CMD_NAV_LOITER_TIME):
        if not (_finite_or_nan(p1) and not p1 < 0.0):
            return r.MAV_MISSION_INVALID_PARAM1
        if c == m.MAV_CMD_NAV_WAYPOINT and not (_finite_or_nan(p2) and not p2 < 0.0):
            return r.MAV_MISSION_INVALID_PARAM2
    elif c == m.MAV_CMD_DO_CHANGE_SPEED:
        if p1 not in (0.0, 1.0):  # airspeed or ground speed: the horizontal cruise speed
            return r.MAV_MISSION_INVALID_PARAM1
        if not (p2 in (-1.0, -2.0) or (math.isfinite(p2) and p2 > 0.0)):
            return r.MAV_MISSION_INVALID_PARAM2
    elif c == m.MAV_CMD_DO_JUMP:  # p1 the item to jump to, p2 how many times
        if not (math.isfinite(p1) and 0.0 <= p1 < CAPACITY[MISSION] and p1 == math.floor(p1)):
            return r.MAV_MISSION_INVALID_PARAM1
        if not (math.isfinite(p2) and 0.0 <= p2 <= 0xFFFF and p2 == math.floor(p2)):
            return r.MAV_MISSION_INVALID_PARAM2
    elif c in _VERTICES:
        if not (math.isfinite(p1) and p1 >= 3.0 and p1 == math.floor(p1)):
            return r.MAV_MISSION_INVALID_PARAM1
    elif c in _CIRCLES and not (math.isfinite(p1) and p1 > 0.0):
        return r.MAV_MISSION_INVALID_PARAM1
    return r.MAV_MISSION_ACCEPTED


def check_plan(mission_type: int, items: list[Item]) -> int:
    """The MAV_MISSION_RESULT of a whole list: every DO_JUMP of a mission jumps to another
    item of it (else INVALID_PARAM1); every polygon of a fence has as many consecutive
    vertices of its kind as each of them says (else INVALID)."""
    if mission_type == MISSION:
        for k, it in enumerate(items):
            if it.command == m.MAV_CMD_DO_JUMP and not (
                    int(it.param1) < len(items) and int(it.param1) != k):
                return mavlink.MAV_MISSION_INVALID_PARAM1
        return mavlink.MAV_MISSION_ACCEPTED
    if mission_type != FENCE:
        return mavlink.MAV_MISSION_ACCEPTED
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in _VERTICES:
            n = int(it.param1)
            group = items[k:k + n]
            if len(group) != n or any(g.command != it.command or g.param1 != it.param1
                                      for g in group):
                return mavlink.MAV_MISSION_INVALID
            k += n
        else:
            k += 1
    return mavlink.MAV_MISSION_ACCEPTED


def _enu(it: Item, origin, home_z: float) -> tuple[float, float, float]:
    """The item's position in world ENU (NaN where it has none: x = y = 0, z NaN)."""
    if (it.x, it.y) == (0, 0):
        x = y = math.nan
    else:
        e = frames.global_to_local_enu(*it.lat_lon, 0.0, *origin)
        x, y = float(e[0]), float(e[1])
    return x, y, alt_to_z(it.z, it.frame, home_z, origin[2])


def _nonneg(v: float) -> float:
    return v if math.isfinite(v) and v > 0.0 else 0.0


def steps(items: list[Item], origin, home_z: float) -> tuple[ms.Step, ...]:
    """The mission the vehicle flies of checked mission ``items`` (:func:`check`)."""
    out = []
    for it in items:
        c = it.command
        if c == m.MAV_CMD_DO_CHANGE_SPEED:
            out.append(ms.Step(ms.SPEED, speed_mps=it.param2))
            continue
        if c == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            out.append(ms.Step(ms.RTL))
            continue
        if c == m.MAV_CMD_DO_JUMP:
            out.append(ms.Step(ms.JUMP, target=int(it.param1), repeat=int(it.param2)))
            continue
        if c == m.MAV_CMD_DO_LAND_START:
            out.append(ms.Step(ms.LAND_START))
            continue
        x, y, z = _enu(it, origin, home_z)
        kind = {m.MAV_CMD_NAV_WAYPOINT: ms.WAYPOINT, m.MAV_CMD_NAV_LOITER_UNLIM: ms.LOITER_UNLIM,
                m.MAV_CMD_NAV_LOITER_TIME: ms.LOITER_TIME, m.MAV_CMD_NAV_LAND: ms.LAND,
                m.MAV_CMD_NAV_TAKEOFF: ms.TAKEOFF}[c]
        hold = _nonneg(it.param1) if kind in (ms.WAYPOINT, ms.LOITER_TIME) else 0.0
        radius = _nonneg(it.param2) if kind == ms.WAYPOINT else 0.0
        out.append(ms.Step(kind, x, y, z, radius_m=radius, hold_s=hold))
    return tuple(out)


def zones(items: list[Item], origin) -> Zones:
    """The fence zones of checked fence ``items`` (:func:`check`, :func:`check_plan`); the
    return point is stored, not used."""
    out: list = []
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in _VERTICES:
            n = int(it.param1)
            pts = [_enu(v, origin, 0.0)[:2] for v in items[k:k + n]]
            out.append(Polygon(tuple(pts), it.command == _VERTICES[0]))
            k += n
            continue
        if it.command in _CIRCLES:
            x, y, _ = _enu(it, origin, 0.0)
            out.append(Circle(x, y, it.param1, it.command == _CIRCLES[0]))
        k += 1
    return Zones(tuple(out))


def rally_points(items: list[Item], origin, home_z: float) -> tuple:
    """The ``(x, y, z)`` [m; ENU] of checked rally ``items``."""
    return tuple(_enu(it, origin, home_z) for it in items)


def obstacle_circles(obstacles, origin) -> list[Item]:
    """Fence exclusion circles (MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION in
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, the altitude the obstacle's top) of ``obstacles``,
    rows ``(x, y, height, radius)`` [m; world ENU, standing on the ground]."""
    out = []
    for x, y, height, radius in obstacles:
        lat, lon, _ = frames.local_enu_to_global((x, y, 0.0), *origin)
        out.append(Item(m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _CIRCLES[1], 0, 1, float(radius),
                        0.0, 0.0, 0.0, round(float(lat) * 1e7), round(float(lon) * 1e7),
                        float(height)))
    return out

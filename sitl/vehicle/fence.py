"""The geofence of a vehicle: the built-in cylinder around home
(GF_MAX_HOR_DIST, GF_MAX_VER_DIST) and the zones uploaded with the mission protocol
(polygons and circles, inclusion and exclusion, horizontal only, in the world ENU plane),
breaches and GF_ACTION (:class:`Geofence`).

A position is inside the uploaded zones when it lies inside at least one inclusion zone (if
there are any) and outside every exclusion zone, as PX4 decides it (:class:`Zones`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20.common import MAV_SEVERITY_CRITICAL as SEV_CRITICAL
from pymavlink.dialects.v20.common import MAV_SEVERITY_NOTICE as SEV_NOTICE

from sitl.vehicle.settings import Mode


@dataclass(frozen=True, slots=True)
class Polygon:
    """A polygon of ``(x, y)`` vertices [m; ENU], in order (closed implicitly)."""

    vertices: tuple[tuple[float, float], ...]
    inclusion: bool

    def contains(self, x: float, y: float) -> bool:
        """Even-odd rule (a point on an edge may fall either way)."""
        inside = False
        v = self.vertices
        xj, yj = v[-1]
        for xi, yi in v:
            if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
                inside = not inside
            xj, yj = xi, yi
        return inside


@dataclass(frozen=True, slots=True)
class Circle:
    """A circle of centre ``(x, y)`` and ``radius`` [m; ENU]."""

    x: float
    y: float
    radius: float
    inclusion: bool

    def contains(self, x: float, y: float) -> bool:
        return math.hypot(x - self.x, y - self.y) <= self.radius


@dataclass(frozen=True, slots=True)
class Zones:
    """The fence zones; empty: no fence (everything inside)."""

    zones: tuple[Polygon | Circle, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.zones)

    def contains(self, x: float, y: float) -> bool:
        """Inside at least one inclusion zone (if any) and outside every exclusion zone."""
        included, any_inclusion = False, False
        for zone in self.zones:
            if zone.inclusion:
                any_inclusion = True
                included = included or zone.contains(x, y)
            elif zone.contains(x, y):
                return False
        return included or not any_inclusion


class Geofence:
    """A vehicle's geofence: the built-in cylinder around home from its settings, the
    uploaded :attr:`zones`, whether it is breached, and GF_ACTION on a breach."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle
        self.zones = Zones()  #: the uploaded zones, enforced with GF_ACTION (empty: none)
        self.breached = False  #: outside since the last tick's check

    def outside(self, pos=None) -> bool:
        """Whether ``pos`` (default: the vehicle's position) is outside the geofence."""
        v = self.v
        p = v.state[0] if pos is None else pos
        st = v.settings
        h = v.home_enu
        if st.geofence_radius_m > 0.0 and (
            (p[0] - h[0]) ** 2 + (p[1] - h[1]) ** 2 > st.geofence_radius_m**2
        ):
            return True
        if st.geofence_alt_m > 0.0 and p[2] - h[2] > st.geofence_alt_m:
            return True
        return bool(self.zones) and not self.zones.contains(float(p[0]), float(p[1]))

    def check(self) -> None:
        """Once per tick: a breach or a return inside is noted, a breach acted on."""
        if self.breached == self.outside():
            return
        v = self.v
        self.breached = not self.breached
        if not self.breached:
            v.note(SEV_NOTICE, "Geofence: back inside")
            return
        action = v.settings.geofence_action
        v.note(SEV_CRITICAL, "Geofence breached")
        if action == 2 and v.mode != Mode.LAND:
            v.hold()
        elif action == 3 and v.mode not in (Mode.RTL, Mode.LAND):
            v.rtl()
        elif action == 5 and v.mode != Mode.LAND:
            v.modes.set(Mode.LAND)
            v.modes.start_land()

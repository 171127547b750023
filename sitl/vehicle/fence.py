"""The geofence of :class:`sitl.vehicle.vehicle.Vehicle`: the built-in cylinder around home
(GF_MAX_HOR_DIST, GF_MAX_VER_DIST) and the zones uploaded with the mission protocol
(polygons and circles, inclusion and exclusion, horizontal only, in the world ENU plane),
breaches and GF_ACTION (:class:`GeofenceLogic`).

A position is inside the uploaded zones when it lies inside at least one inclusion zone (if
there are any) and outside every exclusion zone, as PX4 decides it (:class:`Zones`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20.common import MAV_SEVERITY_CRITICAL as SEV_CRITICAL
from pymavlink.dialects.v20.common import MAV_SEVERITY_NOTICE as SEV_NOTICE

from common.mavlink.constants import PX4_LAND as MODE_LAND
from common.mavlink.constants import PX4_RTL as MODE_RTL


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


class GeofenceLogic:
    """The geofence part of :class:`sitl.vehicle.vehicle.Vehicle` (its state, settings,
    :attr:`fence` zones, notes)."""

    def _outside_geofence(self, pos=None) -> bool:
        p = self.state[0] if pos is None else pos
        st = self.settings
        h = self.home_enu
        if st.geofence_radius_m > 0.0 and (
            (p[0] - h[0]) ** 2 + (p[1] - h[1]) ** 2 > st.geofence_radius_m**2
        ):
            return True
        if st.geofence_alt_m > 0.0 and p[2] - h[2] > st.geofence_alt_m:
            return True
        return bool(self.fence) and not self.fence.contains(float(p[0]), float(p[1]))

    def set_fence(self, zones: Zones) -> None:
        """Enforce ``zones`` from the next tick on (empty: none)."""
        self.fence = zones

    def _geofence_changed(self) -> None:
        self.geofence_breached = not self.geofence_breached
        if not self.geofence_breached:
            self._note(SEV_NOTICE, "Geofence: back inside")
            return
        action = self.settings.geofence_action
        self._note(SEV_CRITICAL, "Geofence breached")
        if action == 2 and self.mode != MODE_LAND:
            self.hold()
        elif action == 3 and self.mode not in (MODE_RTL, MODE_LAND):
            self.rtl()
        elif action == 5 and self.mode != MODE_LAND:
            self._set_mode(MODE_LAND)
            self._start_land()

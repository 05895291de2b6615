"""The app's own geofence (pure): a polygon and / or a circle around home, plus an altitude band.

The app fence is what keeps the vehicle inside: PX4's fence acts only after a breach and overshoots,
so the app's fence must lie inside PX4's with a margin, and every approved straight
segment must stay inside the app fence shrunk by the stopping distance plus position uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from flight_app.config import GeofenceConfig
from flight_app.errors import FlightAppError
from flight_app.geo import (
    Point,
    latlon_to_ne,
    point_in_polygon,
    point_segment_distance,
    polygon_is_simple,
    segment_clearance_in_polygon,
)


class FenceError(FlightAppError, ValueError):
    """A fence that cannot be used (e.g. a self-intersecting polygon, home outside)."""


@dataclass(frozen=True)
class AppFence:
    """Horizontal region = polygon (if any) intersected with the circle of ``max_distance_m`` around
    ``origin_ne``; vertical band = ``floor_m`` .. ``ceiling_m`` above home. Local NED metres.

    The circle is anchored to PX4's local origin (where PX4 started: the first home), not to home:
    PX4 moves home to wherever it lands and again at arming, and a fence that followed home would
    creep away with every flight. Home must lie inside; the band stays relative to home's altitude
    (the take-off ground)."""

    home_ned_m: tuple[float, float, float]
    max_distance_m: float
    floor_m: float
    ceiling_m: float
    polygon_ne: tuple[Point, ...] | None = None
    origin_ne: Point = (0.0, 0.0)

    @classmethod
    def from_config(
        cls,
        cfg: GeofenceConfig,
        home_ned_m: tuple[float, float, float],
        home_latlon: tuple[float, float] | None = None,
    ) -> AppFence:
        poly: tuple[Point, ...] | None = None
        if cfg.polygon_ned_m is not None:
            poly = tuple((float(n), float(e)) for n, e in cfg.polygon_ned_m)
        elif cfg.polygon_latlon_deg is not None:
            if home_latlon is None:
                raise FenceError("polygon_latlon_deg needs the home position, which is not known yet")
            hn, he = home_ned_m[0], home_ned_m[1]
            poly = tuple(
                (hn + dn, he + de)
                for dn, de in (
                    latlon_to_ne(lat, lon, home_latlon[0], home_latlon[1]) for lat, lon in cfg.polygon_latlon_deg
                )
            )
        fence = cls(home_ned_m, cfg.max_distance_from_home_m, cfg.floor_m, cfg.ceiling_m, poly)
        if poly is not None and not polygon_is_simple(poly):
            raise FenceError("the geofence polygon crosses itself")
        if fence.point_clearance((home_ned_m[0], home_ned_m[1])) <= 0:
            raise FenceError("home is not inside the app geofence")
        return fence

    def _circle_clearance(self, p: Point) -> float:
        return self.max_distance_m - math.hypot(p[0] - self.origin_ne[0], p[1] - self.origin_ne[1])

    def point_clearance(self, p: Point) -> float:
        """Distance from ``p`` to the fence boundary, negative when outside."""
        c = self._circle_clearance(p)
        if self.polygon_ne is not None:
            pc = segment_clearance_in_polygon(p, p, self.polygon_ne)
            if pc < 0:
                # Outside the polygon: report how far (negative) for the breach message.
                k = len(self.polygon_ne)
                pc = -min(point_segment_distance(p, self.polygon_ne[i], self.polygon_ne[(i + 1) % k]) for i in range(k))
            c = min(c, pc)
        return c

    def segment_clearance(self, a: Point, b: Point) -> float:
        """Least distance from the segment to the boundary when it lies wholly inside, else negative."""
        # The circle is convex: a segment's farthest point from the centre is an end point.
        c = min(self._circle_clearance(a), self._circle_clearance(b))
        if self.polygon_ne is not None:
            c = min(c, segment_clearance_in_polygon(a, b, self.polygon_ne))
        return c

    def altitude_m(self, down_m: float) -> float:
        return self.home_ned_m[2] - down_m

    def altitude_violation_m(self, down_m: float) -> float:
        """How far outside the altitude band (0 inside)."""
        alt = self.altitude_m(down_m)
        return max(0.0, self.floor_m - alt, alt - self.ceiling_m)

    def breach(self, position_ned_m: tuple[float, float, float]) -> str | None:
        """Why a measured position (local NED) is outside the fence, or None: beyond the horizontal
        boundary or above the ceiling. Below the floor is not a breach: every take-off and landing
        passes through it. The one definition the monitor's failsafe and the mission's count use."""
        n, e, d = position_ned_m
        clearance = self.point_clearance((n, e))
        if clearance < 0:
            return f"{-clearance:.1f} m outside the app geofence"
        above = self.altitude_m(d) - self.ceiling_m
        if above > 0:
            return f"{above:.1f} m above the app geofence's ceiling"
        return None

    def boundary_samples(self, step_deg: float = 2.0) -> list[Point]:
        """Points on the boundary of the horizontal region (for comparing with PX4's fence)."""
        hn, he = self.origin_ne
        circle = [
            (hn + self.max_distance_m * math.cos(math.radians(a)), he + self.max_distance_m * math.sin(math.radians(a)))
            for a in _frange(0.0, 360.0, step_deg)
        ]
        if self.polygon_ne is None:
            return circle
        inside_circle = [p for p in self.polygon_ne if self._circle_clearance(p) >= 0]
        on_circle_in_poly = [p for p in circle if point_in_polygon(p, self.polygon_ne)]
        return inside_circle + on_circle_in_poly

    def max_extent_m(self) -> float:
        """The farthest the region reaches from its centre (``origin_ne``)."""
        return self.max_distance_from(self.origin_ne)

    def max_distance_from(self, p: Point) -> float:
        """The farthest the region reaches from ``p`` (e.g. from home, for PX4's cylinder around it)."""
        return max(math.hypot(q[0] - p[0], q[1] - p[1]) for q in self.boundary_samples())


def _frange(start: float, stop: float, step: float) -> Sequence[float]:
    n = math.ceil((stop - start) / step)
    return [start + k * step for k in range(n)]

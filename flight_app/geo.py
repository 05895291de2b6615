"""Small pure 2-D geometry in the local horizontal plane (north, east metres) and lat/lon conversion.

Lat/lon <-> local NED uses the local tangent plane at a reference point (home) with the WGS-84
meridional and prime-vertical radii: better than 1 cm per km within the few kilometres a mission
covers, which is what PX4's own local projection assumes as well.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Point = tuple[float, float]  # (north_m, east_m)

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def _radii(lat0_deg: float) -> tuple[float, float]:
    s = math.sin(math.radians(lat0_deg))
    w = math.sqrt(1.0 - _WGS84_E2 * s * s)
    meridional = _WGS84_A * (1.0 - _WGS84_E2) / (w * w * w)
    prime_vertical = _WGS84_A / w
    return meridional, prime_vertical * math.cos(math.radians(lat0_deg))


def latlon_to_ne(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float) -> Point:
    """Lat/lon (degrees) -> (north, east) metres from the reference point."""
    rn, re = _radii(lat0_deg)
    return (math.radians(lat_deg - lat0_deg) * rn, math.radians(lon_deg - lon0_deg) * re)


def ne_to_latlon(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """(north, east) metres from the reference point -> lat/lon degrees (inverse of latlon_to_ne)."""
    rn, re = _radii(lat0_deg)
    return (lat0_deg + math.degrees(north_m / rn), lon0_deg + math.degrees(east_m / re))


def point_in_polygon(p: Point, polygon: Sequence[Point]) -> bool:
    """Even-odd rule; points exactly on an edge count as inside."""
    n, e = p
    inside = False
    k = len(polygon)
    for idx in range(k):
        a = polygon[idx]
        b = polygon[(idx + 1) % k]
        if point_segment_distance(p, a, b) < 1e-9:
            return True
        if (a[1] > e) != (b[1] > e):
            n_cross = a[0] + (e - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            if n < n_cross:
                inside = not inside
    return inside


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    dn, de = b[0] - a[0], b[1] - a[1]
    length2 = dn * dn + de * de
    if length2 == 0.0:
        return math.hypot(p[0] - a[0], p[1] - a[1])
    t = max(0.0, min(1.0, ((p[0] - a[0]) * dn + (p[1] - a[1]) * de) / length2))
    return math.hypot(p[0] - (a[0] + t * dn), p[1] - (a[1] + t * de))


def _orient(a: Point, b: Point, c: Point) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool:
    """Whether segments ab and cd share a point (touching counts)."""
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > 0 > o2) or (o1 < 0 < o2)) and ((o3 > 0 > o4) or (o3 < 0 < o4)):
        return True
    return any(point_segment_distance(p, s0, s1) < 1e-9 for p, s0, s1 in ((c, a, b), (d, a, b), (a, c, d), (b, c, d)))


def segment_segment_distance(a: Point, b: Point, c: Point, d: Point) -> float:
    if segments_intersect(a, b, c, d):
        return 0.0
    return min(
        point_segment_distance(a, c, d),
        point_segment_distance(b, c, d),
        point_segment_distance(c, a, b),
        point_segment_distance(d, a, b),
    )


def segment_clearance_in_polygon(a: Point, b: Point, polygon: Sequence[Point]) -> float:
    """Distance from segment ab to the polygon's boundary if the whole segment lies inside, else -1.

    A segment is inside a simple polygon when one end is inside and it crosses no edge; its clearance
    is then the least distance to any edge. ``clearance >= margin`` is exactly "the segment lies in the
    polygon shrunk by margin".
    """
    if not point_in_polygon(a, polygon):
        return -1.0
    k = len(polygon)
    clearance = math.inf
    for idx in range(k):
        d = segment_segment_distance(a, b, polygon[idx], polygon[(idx + 1) % k])
        if d == 0.0:
            return -1.0
        clearance = min(clearance, d)
    return clearance


def polygon_is_simple(polygon: Sequence[Point]) -> bool:
    """No two non-adjacent edges touch (a self-intersecting fence has no clear inside)."""
    k = len(polygon)
    if k < 3:
        return False
    for i in range(k):
        a, b = polygon[i], polygon[(i + 1) % k]
        for j in range(i + 1, k):
            if j == i or (j + 1) % k == i or j == (i + 1) % k:
                continue
            if segments_intersect(a, b, polygon[j], polygon[(j + 1) % k]):
                return False
    return True


def polygon_problem(polygon: Sequence[Point], *, min_edge_m: float = 0.5, min_area_m2: float = 1.0) -> str | None:
    """Why ``polygon`` cannot be a fence (None when it can): repeated vertices, three in a line, edges
    that cross, a zero area."""
    k = len(polygon)
    if k < 3:
        return f"needs at least 3 vertices, got {k}"
    for i in range(k):
        if math.dist(polygon[i - 1], polygon[i]) < min_edge_m:
            return f"vertices {(i - 1) % k} and {i} are the same point (closer than {min_edge_m:g} m)"
    for i in range(k):
        a, b, c = polygon[i - 1], polygon[i], polygon[(i + 1) % k]
        if point_segment_distance(b, a, c) < 0.01:  # the middle vertex is on the line between its neighbours
            return f"vertex {i} lies on the line through its neighbours"
    if not polygon_is_simple(polygon):
        return "crosses itself"
    twice_area = sum(
        polygon[i][0] * polygon[(i + 1) % k][1] - polygon[(i + 1) % k][0] * polygon[i][1] for i in range(k)
    )
    if abs(twice_area) / 2.0 < min_area_m2:
        return f"encloses {abs(twice_area) / 2.0:.2f} m^2 (nothing)"
    return None

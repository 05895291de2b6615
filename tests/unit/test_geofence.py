"""Fence geometry: circles, concave polygons, shrinking, lat/lon conversion, bad fences."""

import math

import pytest

from flight_app.config import GeofenceConfig
from flight_app.geo import latlon_to_ne, ne_to_latlon, point_in_polygon, polygon_is_simple
from flight_app.safety.geofence import AppFence, FenceError

HOME = (0.0, 0.0, 0.0)


def test_latlon_round_trip_and_scale():
    lat0, lon0 = 47.397742, 8.545594
    n, e = latlon_to_ne(lat0 + 0.001, lon0 + 0.001, lat0, lon0)
    assert n == pytest.approx(111.2, abs=0.2)  # ~111 km per degree of latitude
    assert e == pytest.approx(75.4, abs=0.3)  # shrunk by cos(47.4 deg)
    assert ne_to_latlon(n, e, lat0, lon0) == pytest.approx((lat0 + 0.001, lon0 + 0.001), abs=1e-10)


def test_circle_fence_clearances():
    f = AppFence.from_config(GeofenceConfig(max_distance_from_home_m=100), HOME)
    assert f.point_clearance((0.0, 0.0)) == 100.0
    assert f.point_clearance((0.0, 120.0)) == pytest.approx(-20.0)
    assert f.segment_clearance((0.0, 0.0), (0.0, 90.0)) == pytest.approx(10.0)
    assert f.segment_clearance((0.0, 0.0), (0.0, 110.0)) < 0
    assert f.altitude_violation_m(-10.0) == 0.0
    assert f.altitude_violation_m(-40.0) == pytest.approx(10.0)
    assert f.altitude_violation_m(-1.0) == pytest.approx(1.0)  # below the 2 m floor


def test_concave_polygon_rejects_a_segment_across_the_notch():
    # A U shape: the notch between the arms (east 20..40, north 20..60) is outside.
    u = ((0, 0), (0, 60), (60, 60), (60, 40), (20, 40), (20, 20), (60, 20), (60, 0))
    f = AppFence.from_config(GeofenceConfig(polygon_ned_m=u, max_distance_from_home_m=500), (5.0, 5.0, 0.0))
    assert f.point_clearance((50.0, 10.0)) > 0 and f.point_clearance((50.0, 50.0)) > 0
    assert f.point_clearance((40.0, 30.0)) < 0
    assert f.segment_clearance((50.0, 10.0), (50.0, 50.0)) < 0  # both ends inside, crosses the notch
    assert f.segment_clearance((10.0, 10.0), (10.0, 50.0)) == pytest.approx(10.0)
    assert math.isclose(f.max_extent_m(), math.hypot(60, 60), rel_tol=1e-6)  # from the origin (0, 0)
    assert math.isclose(f.max_distance_from((5.0, 5.0)), math.hypot(55, 55), rel_tol=1e-6)  # from home


def test_the_circle_is_anchored_to_the_local_origin_not_to_a_moving_home():
    """PX4 moves home to each landing spot; the fence stays where PX4 started."""
    first = AppFence.from_config(GeofenceConfig(max_distance_from_home_m=100.0), (0.0, 0.0, 0.0))
    moved = AppFence.from_config(GeofenceConfig(max_distance_from_home_m=100.0), (60.0, 0.0, 0.0))
    for f in (first, moved):
        assert f.point_clearance((99.0, 0.0)) == pytest.approx(1.0)
        assert f.point_clearance((150.0, 0.0)) < 0  # not 40 m beyond a moved home
        assert f.max_extent_m() == pytest.approx(100.0, abs=0.1)
    assert moved.max_distance_from((60.0, 0.0)) == pytest.approx(160.0, abs=0.1)
    with pytest.raises(FenceError, match="home is not inside"):
        AppFence.from_config(GeofenceConfig(max_distance_from_home_m=100.0), (120.0, 0.0, 0.0))


def test_latlon_polygon_is_converted_at_home():
    lat0, lon0 = 47.0, 8.0
    square = [ne_to_latlon(n, e, lat0, lon0) for n, e in ((-50, -50), (-50, 50), (50, 50), (50, -50))]
    f = AppFence.from_config(GeofenceConfig(polygon_latlon_deg=square), (3.0, 4.0, -1.0), (lat0, lon0))
    assert f.polygon_ne is not None
    assert f.polygon_ne[0] == pytest.approx((3.0 - 50, 4.0 - 50), abs=1e-6)


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        # config validation refuses it already; the fence checks again (defence in depth)
        (GeofenceConfig.model_construct(polygon_ned_m=((0, 0), (10, 10), (0, 10), (10, 0))), "crosses itself"),
        (GeofenceConfig.model_construct(polygon_ned_m=((100, 100), (100, 200), (200, 200))), "home is not inside"),
        (GeofenceConfig(polygon_latlon_deg=((47.0, 8.0), (47.01, 8.0), (47.01, 8.01))), "needs the home position"),
    ],
)
def test_unusable_fences(cfg, match):
    with pytest.raises(FenceError, match=match):
        AppFence.from_config(cfg, HOME)


def test_polygon_helpers():
    sq = [(0, 0), (0, 10), (10, 10), (10, 0)]
    assert point_in_polygon((5, 5), sq) and point_in_polygon((0, 5), sq) and not point_in_polygon((11, 5), sq)
    assert polygon_is_simple(sq) and not polygon_is_simple([(0, 0), (10, 10), (0, 10), (10, 0)])


def test_one_breach_definition_horizontal_or_above_the_ceiling_never_below_the_floor():
    from flight_app.config import GeofenceConfig
    from flight_app.safety.geofence import AppFence

    fence = AppFence.from_config(GeofenceConfig(max_distance_from_home_m=50.0, ceiling_m=30.0), (0.0, 0.0, 0.0))
    assert fence.breach((10.0, 10.0, -20.0)) is None
    assert fence.breach((0.0, 0.0, -0.5)) is None  # below the floor: taking off or landing
    assert fence.breach((60.0, 0.0, -20.0)) == "10.0 m outside the app geofence"
    assert fence.breach((0.0, 0.0, -31.5)) == "1.5 m above the app geofence's ceiling"

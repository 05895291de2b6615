"""Pose association: interpolation between telemetry samples, refusal when too old."""

import math

import numpy as np
import pytest

from flight_app.mapping.geometry import Intrinsics
from flight_app.sources.frames import Frame, PoseHistory, depth_from_mm, depth_to_mm


def _q(yaw_deg):
    return (math.cos(math.radians(yaw_deg) / 2), 0.0, 0.0, math.sin(math.radians(yaw_deg) / 2))


def test_interpolates_position_and_attitude():
    h = PoseHistory(max_age_s=0.1)
    h.add(10.0, (0.0, 0.0, -10.0), _q(0.0))
    h.add(10.1, (1.0, 2.0, -10.0), _q(90.0))
    p = h.pose_at(10.05)
    assert p.position_ned_m == pytest.approx((0.5, 1.0, -10.0))
    assert p.yaw_deg == pytest.approx(45.0)
    assert h.pose_at(10.1).position_ned_m == pytest.approx((1.0, 2.0, -10.0))
    assert h.pose_at(10.15).position_ned_m == pytest.approx((1.0, 2.0, -10.0))  # newest, recent enough


def test_stale_or_unknown_poses_are_dropped_and_counted():
    h = PoseHistory(max_age_s=0.1)
    assert h.pose_at(5.0) is None
    h.add(10.0, (0.0, 0.0, 0.0), _q(0.0))
    h.add(12.0, (10.0, 0.0, 0.0), _q(0.0))
    assert h.pose_at(11.0) is None  # a 2 s gap: the pose in between is unknowable
    assert h.pose_at(12.5) is None  # newer than the newest sample by far
    assert h.pose_at(9.0) is None  # older than the history
    assert h.dropped == 4
    h.add(11.0, (5.0, 0.0, 0.0), _q(0.0))  # out of order: ignored
    assert h.pose_at(11.0) is None


def test_slerp_takes_the_short_way():
    h = PoseHistory(max_age_s=1.0)
    h.add(0.0, (0, 0, 0), _q(350.0))
    h.add(1.0, (0, 0, 0), _q(10.0))
    assert h.pose_at(0.5).yaw_deg % 360 == pytest.approx(0.0, abs=1e-6)


def test_frame_validates_shapes_and_depth_round_trips_through_millimetres():
    intr = Intrinsics(4, 3, 2.0, 2.0, 2.0, 1.5)
    with pytest.raises(ValueError, match="rgb"):
        Frame(1, 0.0, np.zeros((3, 4), np.uint8), np.zeros((3, 4), np.float32), intr)
    with pytest.raises(ValueError, match="depth_m"):
        Frame(1, 0.0, np.zeros((3, 4, 3), np.uint8), np.zeros((3, 4), np.float64), intr)
    d = np.array([[0.0, 1.2345, np.nan, 70.0]], np.float32)
    mm = depth_to_mm(d)
    assert mm.tolist() == [[0, 1234, 0, 65535]] or mm.tolist() == [[0, 1235, 0, 65535]]
    once = depth_from_mm(mm)
    np.testing.assert_array_equal(depth_from_mm(depth_to_mm(once)), once)  # idempotent: bit-exact replays

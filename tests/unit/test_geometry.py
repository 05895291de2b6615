"""Frames and back-projection, checked against hand computation."""

import math

import numpy as np
import pytest

from flight_app.mapping.geometry import (
    CameraMount,
    Intrinsics,
    Pose,
    _brown_conrady,
    backproject,
    camera_to_ned,
    depth_to_ned,
    pixel_rays,
    rotation_from_euler_deg,
    rotation_from_quaternion,
)

INTR = Intrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0)


def _depth_at_centre(d: float) -> np.ndarray:
    depth = np.zeros((48, 64), np.float32)
    depth[24, 32] = d  # the principal point: the optical axis
    return depth


def test_point_straight_ahead_of_camera_pitched_down_30_degrees():
    mount = CameraMount(pitch_deg=-30.0)
    pose = Pose.from_euler_deg((0.0, 0.0, -20.0), yaw_deg=0.0)
    pts, pix = depth_to_ned(_depth_at_centre(10.0), INTR, pose, mount)
    assert pix.tolist() == [24 * 64 + 32]
    # 10 m along an axis pitched 30 degrees below the horizon, facing north, from 20 m altitude.
    np.testing.assert_allclose(pts[0], [10 * math.cos(math.radians(30)), 0.0, -20.0 + 10 * 0.5], atol=1e-5)


def test_yaw_east_and_mount_offset():
    mount = CameraMount(offset_frd_m=(0.2, 0.0, 0.1), pitch_deg=-30.0)
    pose = Pose.from_euler_deg((5.0, -3.0, -20.0), yaw_deg=90.0)
    pts, _ = depth_to_ned(_depth_at_centre(10.0), INTR, pose, mount)
    # Facing east: forward is +east; the mount offset (0.2 forward, 0.1 down) rotates with the body.
    expected = [5.0, -3.0 + 0.2 + 10 * math.cos(math.radians(30)), -20.0 + 0.1 + 5.0]
    np.testing.assert_allclose(pts[0], expected, atol=1e-5)


def test_image_right_is_body_right_and_image_down_is_body_down():
    mount = CameraMount()  # level, looking forward
    pose = Pose.from_euler_deg((0.0, 0.0, 0.0), yaw_deg=0.0)
    depth = np.zeros((48, 64), np.float32)
    depth[24, 32 + 10] = 5.0  # 10 px right of centre
    depth[24 + 10, 32] = 5.0  # 10 px below centre
    pts, pix = depth_to_ned(depth, INTR, pose, mount)
    by_pix = dict(zip(pix.tolist(), pts.tolist(), strict=True))
    np.testing.assert_allclose(by_pix[24 * 64 + 42], [5.0, 1.0, 0.0], atol=1e-6)  # east
    np.testing.assert_allclose(by_pix[34 * 64 + 32], [5.0, 0.0, 1.0], atol=1e-6)  # down


def test_quaternion_matches_euler():
    yaw, pitch, roll = 37.0, -12.0, 5.0
    r_euler = rotation_from_euler_deg(yaw, pitch, roll)
    # ZYX quaternion from the same angles.
    cy, sy = math.cos(math.radians(yaw) / 2), math.sin(math.radians(yaw) / 2)
    cp, sp = math.cos(math.radians(pitch) / 2), math.sin(math.radians(pitch) / 2)
    cr, sr = math.cos(math.radians(roll) / 2), math.sin(math.radians(roll) / 2)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    np.testing.assert_allclose(rotation_from_quaternion(q), r_euler, atol=1e-12)
    assert Pose.from_quaternion((0, 0, 0), q).yaw_deg == pytest.approx(yaw)
    # Unnormalised input is normalised.
    np.testing.assert_allclose(rotation_from_quaternion([2 * c for c in q]), r_euler, atol=1e-12)


@pytest.mark.parametrize("q", [(0, 0, 0, 0), (1, 0, 0), (math.nan, 0, 0, 1)])
def test_bad_quaternion(q):
    with pytest.raises(ValueError, match="quaternion"):
        rotation_from_quaternion(q)


def test_backproject_drops_invalid_depth():
    depth = np.full((48, 64), 5.0, np.float32)
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    depth[0, 2] = np.inf
    depth[0, 3] = -np.inf
    depth[0, 4] = 0.05  # below min range
    depth[0, 5] = 30.0  # beyond max range
    pts, pix = backproject(depth, INTR, min_range_m=0.1, max_range_m=20.0)
    assert pts.shape == (48 * 64 - 6, 3)
    assert set(range(6)).isdisjoint(pix.tolist())
    assert np.all(np.isfinite(pts))
    np.testing.assert_allclose(pts[:, 2], 5.0)
    # A pixel's point: ((u - cx) / fx * z, (v - cy) / fy * z, z)
    k = int(np.flatnonzero(pix == 10 * 64 + 20)[0])
    np.testing.assert_allclose(pts[k], [(20 - 32) / 50 * 5, (10 - 24) / 50 * 5, 5.0], rtol=1e-6)


def test_backproject_rejects_mismatched_shape_and_range():
    with pytest.raises(ValueError, match="depth image"):
        backproject(np.zeros((10, 10), np.float32), INTR)
    with pytest.raises(ValueError, match="min_range_m"):
        backproject(np.zeros((48, 64), np.float32), INTR, min_range_m=5, max_range_m=1)


def test_all_invalid_depth_gives_empty_points():
    pts, pix = depth_to_ned(np.zeros((48, 64), np.float32), INTR, Pose.from_euler_deg((0, 0, 0), 0), CameraMount())
    assert pts.shape == (0, 3) and pix.shape == (0,)


@pytest.mark.parametrize("model", ["brown_conrady", "inverse_brown_conrady"])
def test_distortion_models_invert_projection(model):
    coeffs = (0.12, -0.05, 0.001, -0.002, 0.01)
    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0, model=model, coeffs=coeffs)
    rays = pixel_rays(intr)
    u, v = 50, 40
    x, y = rays[0, v * 64 + u], rays[1, v * 64 + u]
    if model == "brown_conrady":
        # Projection distorts the ray; deprojection must have inverted that.
        xd, yd = _brown_conrady(np.array(x, float), np.array(y, float), *coeffs)
        assert (float(xd) * 50 + 32, float(yd) * 50 + 24) == pytest.approx((u, v), abs=1e-3)
    else:
        # Inverse model: deprojection applies the polynomial to the normalised pixel directly.
        xd, yd = _brown_conrady(np.array((u - 32) / 50), np.array((v - 24) / 50), *coeffs)
        assert (x, y) == pytest.approx((float(xd), float(yd)), abs=1e-6)


def test_unsupported_distortion_and_bad_intrinsics():
    with pytest.raises(ValueError, match="not supported"):
        Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0, model="kannala_brandt4")
    with pytest.raises(ValueError, match="focal"):
        Intrinsics(64, 48, 0.0, 50.0, 32.0, 24.0)
    with pytest.raises(ValueError, match="finite"):
        Intrinsics(64, 48, 50.0, 50.0, math.nan, 24.0)
    with pytest.raises(ValueError, match="image size"):
        Intrinsics(0, 48, 50.0, 50.0, 32.0, 24.0)


def test_scaled_intrinsics_match_decimated_image():
    depth = np.full((48, 64), 4.0, np.float32)
    full, full_pix = backproject(depth, INTR)
    half, _ = backproject(depth[::2, ::2], INTR.scaled(2))
    # Pixel (u', v') of the decimated image is pixel (2u', 2v') of the full one.
    k_full = int(np.flatnonzero(full_pix == 20 * 64 + 30)[0])
    np.testing.assert_allclose(half[10 * 32 + 15], full[k_full], rtol=1e-6)


def test_non_finite_pose_rejected():
    with pytest.raises(ValueError, match="finite"):
        camera_to_ned(Pose((math.nan, 0.0, 0.0), np.eye(3)), CameraMount())
    with pytest.raises(ValueError, match="yaw_deg"):
        rotation_from_euler_deg(math.inf, 0, 0)

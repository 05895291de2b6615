"""The simulated world and renderer against hand computation and the mapping core."""

import math

import numpy as np
import pytest

from flight_app.mapping import SemanticMap
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, depth_to_ned
from flight_app.sim.world import CLASS_IDS, DepthNoise, SceneObject, World, generate_world, render

INTR = Intrinsics(80, 60, 50.0, 50.0, 40.0, 30.0)


def _flat_world(objects):
    g = np.full((100, 100), CLASS_IDS["grass"], np.uint8)
    caps = {o.instance_id: o.caption for o in objects}
    return World(50.0, g, np.zeros((100, 100), np.int32), objects, caps, {o.instance_id: o.class_id for o in objects})


BOX = SceneObject(7, CLASS_IDS["building"], "red brick building", (170, 60, 50), (20.0, 30.0), (-5.0, 5.0), (0.0, 12.0))


def test_box_at_known_distance_gives_the_hand_computed_depth_and_class():
    world = _flat_world([BOX])
    # Level camera 5 m up, looking north: the optical axis meets the box face at north = 20 m.
    f = render(world, Pose.from_euler_deg((0.0, 0.0, -5.0), yaw_deg=0.0), CameraMount(), INTR)
    assert f.depth_m[30, 40] == pytest.approx(20.0, abs=1e-4)
    assert f.instance[30, 40] == 7 and f.class_id[30, 40] == CLASS_IDS["building"]
    # 12 px right of centre: the ray reaches north 20 at east = 20 * 12 / 50 = 4.8 m (inside the box).
    assert f.depth_m[30, 52] == pytest.approx(20.0, abs=1e-4) and f.instance[30, 52] == 7
    # 15 px right: east 6 m, beside the box; the ray goes on and hits nothing before the horizon.
    assert f.instance[30, 55] == 0 or f.class_id[30, 55] != CLASS_IDS["building"]
    # Below the box: the ground at depth 5 / tan(angle); row 59 looks down atan(29.5/50).
    assert f.class_id[59, 40] == CLASS_IDS["grass"]
    assert f.depth_m[59, 40] == pytest.approx(5.0 * 50.0 / 29.0, rel=1e-3)
    assert f.rgb[30, 40].tolist() != f.rgb[59, 40].tolist()


def test_back_projection_reproduces_the_scene():
    world = _flat_world([BOX])
    pose = Pose.from_euler_deg((0.0, 0.0, -15.0), yaw_deg=10.0)
    mount = CameraMount(pitch_deg=-30.0)
    f = render(world, pose, mount, INTR)
    pts, pix = depth_to_ned(f.depth_m, INTR, pose, mount, max_range_m=200.0)
    inst = f.instance.reshape(-1)[pix]
    ground = pts[inst == 0]
    box = pts[inst == 7]
    assert len(ground) > 100 and len(box) > 50
    np.testing.assert_allclose(ground[:, 2], 0.0, atol=1e-3)  # on the ground plane
    assert box[:, 0].min() >= 20.0 - 1e-3 and box[:, 0].max() <= 30.0 + 1e-3
    assert np.abs(box[:, 1]).max() <= 5.0 + 1e-3 and (-box[:, 2]).max() <= 12.0 + 1e-3
    m = SemanticMap()
    for k in range(3):  # the same view from three places (2 m apart): a confirmed landmark
        m.integrate(pts, (inst == 7).astype(np.int64), camera_ned_m=(2.0 * k, 0.0, -15.0))
    td = m.topdown((20, 30), (-5, 5))
    # The roof at 12.0 m falls in the voxel 12..13 m, whose top is reported.
    assert (td.label == 1).sum() > 20 and 12.0 <= np.nanmax(td.height_m) <= 13.0


def test_generated_world_is_seeded_and_has_landmarks():
    a, b, c = generate_world(3), generate_world(3), generate_world(4)
    assert [o.north for o in a.objects] == [o.north for o in b.objects]
    assert [o.north for o in a.objects] != [o.north for o in c.objects]
    classes = {o.class_id for o in a.objects}
    assert {CLASS_IDS["building"], CLASS_IDS["tree"], CLASS_IDS["tower"]} <= classes
    assert a.find("asphalt road") and a.find("small pond") and a.find("radio tower")
    assert all(a.captions[o.instance_id] == o.caption for o in a.objects)
    assert (a.ground_class == CLASS_IDS["road"]).any() and (a.ground_class == CLASS_IDS["water"]).any()


def test_noise_model_grows_with_distance_and_makes_holes():
    world = _flat_world([])
    pose = Pose.from_euler_deg((0.0, 0.0, -10.0), yaw_deg=0.0)
    mount = CameraMount(pitch_deg=-60.0)
    clean = render(world, pose, mount, INTR)
    noisy = render(
        world,
        pose,
        mount,
        INTR,
        noise=DepthNoise(k_per_m=0.004, hole_rate=0.1, max_range_m=15.0),
        rng=np.random.default_rng(1),
    )
    valid = (noisy.depth_m > 0) & (clean.depth_m > 0)
    err = noisy.depth_m[valid] - clean.depth_m[valid]
    expected_sigma = 0.004 * clean.depth_m[valid] ** 2
    assert np.std(err / expected_sigma) == pytest.approx(1.0, abs=0.15)
    assert (noisy.depth_m == 0).mean() > 0.08
    assert noisy.depth_m.max() <= 15.0
    # Bottom row (29 px below centre): down component per metre of optical depth is
    # sin 60 + (29 / 50) cos 60, so from 10 m up the depth is 10 / that.
    sixty = math.radians(60.0)
    bottom = 10.0 / (math.sin(sixty) + 29.0 / 50.0 * math.cos(sixty))
    assert float(clean.depth_m[59].min()) == pytest.approx(bottom, rel=1e-4)


def _reference_cast(world, pose, mount, intr, max_range_m=150.0):
    """The slab test the renderer does, written plainly: every box near enough over every pixel,
    both planes of each slab through fmin / fmax, nearest positive hit wins (the first on a tie)."""
    from flight_app.mapping.geometry import camera_to_ned, pixel_rays
    from flight_app.sim.world import _candidates

    r, origin = camera_to_ned(pose, mount)
    dirs = (r.astype(np.float32) @ pixel_rays(intr)).reshape(3, intr.height, intr.width)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t_ground = np.where(dirs[2] > 1e-6, np.float32(-origin[2]) * inv[2], np.float32(np.inf))
    best = np.where((t_ground > 0) & (t_ground < max_range_m), t_ground, np.float32(np.inf))
    inst = np.zeros(best.shape, np.int32)
    o32 = origin.astype(np.float32)
    bounds = world.object_bounds()
    for j in _candidates(bounds, origin, max_range_m):
        b = bounds[j]
        lo = np.array([b[0], b[2], -b[5]], np.float32) - o32
        hi = np.array([b[1], b[3], -b[4]], np.float32) - o32
        with np.errstate(invalid="ignore"):
            t0, t1 = lo[:, None, None] * inv, hi[:, None, None] * inv
        t_in, t_out = np.fmin(t0, t1), np.fmax(t0, t1)
        t_near, t_far = t_in.max(axis=0), t_out.min(axis=0)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < best)
        best[hit], inst[hit] = t_near[hit], world.objects[j].instance_id
    return np.where(np.isfinite(best), best, np.float32(0.0)), inst


def test_renderer_matches_the_plain_slab_test_with_and_without_colour():
    # Poses that put the camera inside a box's slab on each axis in turn (above a roof, level with
    # a wall, beside a building's extent) as well as outside all three, in a generated town.
    world = generate_world(3)
    intr = Intrinsics(96, 72, 60.0, 60.0, 48.0, 36.0)
    mount = CameraMount(pitch_deg=-30.0)
    rng = np.random.default_rng(5)
    objects = [o for o in world.objects if o.height[1] > 6.0][:6]
    poses = [Pose.from_euler_deg((0.0, 0.0, -30.0), yaw_deg=0.0)]
    for o in objects:
        n, e, top = (o.north[0] + o.north[1]) / 2, (o.east[0] + o.east[1]) / 2, o.height[1]
        poses += [
            Pose.from_euler_deg((n, e, -(top + 8.0)), yaw_deg=rng.uniform(0, 360)),  # above the roof
            Pose.from_euler_deg((o.north[0] - 25.0, e, -top / 2), yaw_deg=0.0),  # level, facing a wall
            Pose.from_euler_deg((n, o.east[1] + 20.0, -top - 3.0), yaw_deg=rng.uniform(180, 360)),
        ]
    ids = [o.instance_id for o in world.objects]
    for pose in poses:
        depth, inst = _reference_cast(world, pose, mount, intr)
        with_colour = render(world, pose, mount, intr)
        without = render(world, pose, mount, intr, colour=False)
        assert without.rgb is None and without.class_id is None
        np.testing.assert_array_equal(with_colour.depth_m, depth)
        np.testing.assert_array_equal(without.depth_m, depth)
        np.testing.assert_array_equal(without.instance, with_colour.instance)
        # The ground's instances (roads, lots) are the raster's; the objects' must be the reference's.
        np.testing.assert_array_equal(np.where(np.isin(without.instance, ids), without.instance, 0), inst)

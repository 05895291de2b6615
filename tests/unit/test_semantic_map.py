"""SemanticMap: occupancy and heights, trajectory, storage, bad input; the labels are the landmark
instances' (tests/unit/test_instances.py), read through the top-down projection here."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight_app.mapping import SemanticMap


def _pts(*rows):
    return np.array(rows, dtype=np.float64)


def _column(m: SemanticMap, n: float, e: float, priority=()):
    i, j = int(np.floor(n / m.voxel_m)), int(np.floor(e / m.voxel_m))
    td = m.topdown((i, i + 1), (j, j + 1), priority)
    return int(td.label[0, 0]), float(td.height_m[0, 0]), bool(td.visited[0, 0])


def _patch(n: float, e: float, size_m: float = 6.0, down: float = -0.5):
    g = np.arange(-size_m / 2 + 0.25, size_m / 2, 0.5)
    nn, ee = np.meshgrid(n + g, e + g, indexing="ij")
    return np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, down)], axis=1)


def test_points_give_occupancy_and_the_top_of_the_highest_voxel():
    m = SemanticMap()
    m.integrate(_pts((3.5, 3.5, -2.5), (3.5, 3.5, -7.2)), np.array([4, 0]))
    label, height, _ = _column(m, 3.5, 3.5)
    assert height == 8.0  # top face of the voxel 7..8 m above the origin
    assert label == 0  # one frame's labels are not a landmark yet
    assert np.isnan(_column(m, 10.5, 3.5)[1])  # nothing seen there


def test_a_confirmed_landmark_labels_its_columns_and_priority_decides_where_two_overlap():
    m = SemanticMap()
    road, building = _patch(0.0, 0.0, 10.0), _patch(0.0, 0.0, 6.0, down=-9.5)
    pts = np.concatenate([road, building])
    labels = np.concatenate([np.full(len(road), 1), np.full(len(building), 2)])
    for k in range(3):  # three frames from three places: both confirmed
        m.integrate(pts, labels, camera_ned_m=(-30.0 + 5 * k, 0.0, -20.0), t_s=k)
    assert _column(m, 0.5, 0.5)[0] == 2  # the more certain one, then the higher id: the building
    assert _column(m, 0.5, 0.5, priority=(1,))[0] == 1  # a sub-goal label wins where footprints overlap
    assert _column(m, 4.5, 4.5, priority=(2,))[0] == 1  # only the road there


def test_negative_coordinates_and_tile_boundaries():
    m = SemanticMap(voxel_m=1.0)
    pts = _pts((-0.5, -0.5, -1), (-32.5, 31.5, -2), (31.9, -32.1, -3), (32.0, 32.0, -4))
    m.integrate(pts, np.array([1, 2, 3, 4]))
    assert m.tile_count == 4
    for n, e, d in pts:
        assert _column(m, n, e)[1] == np.floor(-d) + 1.0


def test_trajectory_marks_the_segment_between_positions():
    m = SemanticMap()
    m.mark_visited([0.5, 0.5, -10.0])
    m.mark_visited([0.5, 20.5, -10.0])
    td = m.topdown((0, 1), (0, 21))
    assert td.visited.all()
    m.mark_visited([500.0, 500.0, -10.0])  # a jump > 100 m: a new start, not a line across the map
    assert not m.topdown((100, 101), (100, 101)).visited.any()
    m.mark_visited([600.5, 500.5, -10.0], connect=False)
    assert not m.topdown((550, 551), (500, 501)).visited.any()
    assert m.topdown((600, 601), (500, 501)).visited.all()


def test_empty_and_nonfinite_input():
    m = SemanticMap()
    st0 = m.integrate(np.empty((0, 3)), np.empty(0, np.int64))
    assert st0.points_in == 0 and m.voxel_count == 0
    stats = m.integrate(_pts((1, 1, -1), (np.nan, 0, 0), (0, np.inf, 0), (0, 0, -np.inf)), np.array([1, 2, 3, 4]))
    assert stats.points_dropped_nonfinite == 3 and stats.voxels_touched == 1
    assert m.voxel_count == 1
    stats = m.integrate(_pts((np.nan, 0, 0)), np.array([1]))
    assert stats.points_dropped_nonfinite == 1 and m.voxel_count == 1


@pytest.mark.parametrize(
    ("labels", "match"),
    [
        (np.array([256]), "label 256 out of range"),
        (np.array([-1]), "label -1 out of range"),
        (np.array([1.0]), "must be integers"),
        (np.array([True]), "must be integers"),
        (np.array([1, 2]), "shape"),
    ],
)
def test_bad_labels_raise_and_write_nothing(labels, match):
    m = SemanticMap()
    with pytest.raises(ValueError, match=match):
        m.integrate(_pts((1, 1, -1)), labels)
    assert m.voxel_count == 0


@pytest.mark.parametrize("bad", [(1e7, 0, 0), (0, -1e7, 0), (0, 0, 2e6)])
def test_coordinates_beyond_the_representable_range_are_rejected(bad):
    m = SemanticMap(voxel_m=1.0)
    with pytest.raises(ValueError, match="representable range") as exc:
        m.integrate(_pts((1, 1, -1), bad), np.array([1, 1]))
    assert "1e+07" in str(exc.value) or "2e+06" in str(exc.value)
    assert m.voxel_count == 0
    with pytest.raises(ValueError, match="representable"):
        m.mark_visited([1e7, 0, 0])


def test_bad_shapes_and_voxel_size():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        SemanticMap().integrate(np.zeros((4, 2)), np.zeros(4, np.int64))
    with pytest.raises(ValueError, match="voxel_m"):
        SemanticMap(voxel_m=0.0)
    with pytest.raises(ValueError, match="position_ned"):
        SemanticMap().mark_visited([0, np.nan, 0])
    with pytest.raises(ValueError, match="label id"):
        SemanticMap(label_names={0: "nothing"})


def test_large_frame_bounding_box_takes_the_sort_path():
    # Points kilometres apart make the frame's box too big for the dense count: same result via sort.
    m = SemanticMap()
    pts = _pts((0.5, 0.5, -1), (3000.5, -4000.5, -1), (0.5, 0.5, -1))
    stats = m.integrate(pts, np.array([1, 2, 1]))
    assert stats.voxels_touched == 2
    assert _column(m, 3000.5, -4000.5)[1] == 2.0
    # The labelled points are counted per (voxel, label) by the same sort: both detections seen.
    reduced = m.reduce(pts, np.array([1, 2, 1]))
    assert sorted(d.label for d in reduced.sightings.detections) == []  # each below a detection's points
    assert sorted(set(reduced.sightings.lab_labels.tolist())) == [1, 2]


def test_points_spread_over_the_whole_representable_range_are_counted_without_overflow():
    # A bounding box of ~2**21 voxels per axis: the voxel index fits int64, (voxel, label) would not.
    m = SemanticMap()
    far = 1_040_000.5
    pts = _pts((far, far, -far), (-far, -far, far), (far, far, -far), (-far, -far, far), (-far, -far, far))
    stats = m.integrate(pts, np.array([1, 2, 3, 2, 0]))
    assert stats.voxels_touched == 2
    assert _column(m, far, far)[1] == pytest.approx(far + 0.5)
    labelled = m.reduce(pts, np.array([1, 2, 3, 2, 0])).sightings
    assert dict(zip(labelled.lab_labels.tolist(), labelled.lab_points.tolist(), strict=True)) == {1: 1, 3: 1, 2: 2}


def test_storage_stays_compact():
    m = SemanticMap()
    rng = np.random.default_rng(1)
    n = np.repeat(np.arange(300) + 0.5, 300)
    e = np.tile(np.arange(300) + 0.5, 300)
    m.integrate(np.stack([n, e, -rng.uniform(0, 3, n.size)], axis=1), rng.integers(0, 4, n.size))
    assert m.voxel_count >= 90_000
    assert m.nbytes() / m.voxel_count < 40.0


def _reference(batches, voxel_m):
    """Brute force: per column the highest occupied voxel."""
    columns: dict[tuple[int, int], int] = {}
    for pts, _labels in batches:
        for p in pts:
            i, j, u = int(np.floor(p[0] / voxel_m)), int(np.floor(p[1] / voxel_m)), int(np.floor(-p[2] / voxel_m))
            columns[(i, j)] = max(u, columns.get((i, j), u))
    return columns


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    voxel_m=st.sampled_from([0.5, 1.0, 2.0]),
    batches=st.integers(1, 4),
    # High ids make voxels x labels too large to count densely (labels renumbered); no 0 = all labelled.
    label_set=st.sampled_from([(0, 1, 2, 3), (0, 7, 200, 255), (5, 255)]),
)
def test_matches_a_brute_force_reference(seed, voxel_m, batches, label_set):
    rng = np.random.default_rng(seed)
    data = []
    m = SemanticMap(voxel_m=voxel_m)
    for _ in range(batches):
        n = int(rng.integers(1, 300))
        pts = rng.uniform(-70, 70, (n, 3))
        pts[:, 2] = rng.uniform(-10, 2, n)
        labels = rng.choice(np.array(label_set), n)
        m.integrate(pts, labels)
        data.append((pts, labels))
    ref = _reference(data, voxel_m)
    lo = min(c for key in ref for c in key)
    hi = max(c for key in ref for c in key) + 1
    td = m.topdown((lo, hi), (lo, hi))
    for (i, j), u in ref.items():
        assert td.height_m[i - lo, j - lo] == pytest.approx((u + 1) * voxel_m)
    assert int(np.count_nonzero(~np.isnan(td.height_m))) == len(ref)


def test_reduce_then_merge_is_integrate():
    """The mission reduces a frame outside the map lock and merges under it: the same map."""
    rng = np.random.default_rng(7)
    pts = rng.uniform(-30.0, 30.0, (5000, 3))
    labels = rng.integers(0, 4, 5000)
    a, b = SemanticMap(), SemanticMap()
    stats = a.integrate(pts, labels)
    reduced = b.reduce(pts, labels)
    assert b.voxel_count == 0 and len(b.instances) == 0  # reduce writes nothing
    assert b.merge(reduced) == stats
    ta, tb = a.topdown((-40, 40), (-40, 40)), b.topdown((-40, 40), (-40, 40))
    assert np.array_equal(ta.label, tb.label) and np.array_equal(ta.height_m, tb.height_m, equal_nan=True)
    assert [lm.as_dict() for lm in a.instances.landmarks()] == [lm.as_dict() for lm in b.instances.landmarks()]
    assert b.merge(b.reduce(np.zeros((0, 3)), np.zeros(0, np.int64))).points_in == 0

"""Landmark instances: association, evidence, confirmation, negative evidence, label posterior,
spilled masks, memory bounds. Frames are made of points: a detection's points over an object's
top, the ground (seen, unlabelled) around it, from a camera position."""

import numpy as np
import pytest

from flight_app.mapping import SemanticMap
from flight_app.mapping.instances import InstanceMap, InstanceParams, Sightings, head_noun, pack, unpack
from flight_app.mapping.semantic_map import reduce_points

NAMES = {1: "white building", 2: "grey office building", 3: "parking lot", 4: "small pond"}


def _block(n0, n1, e0, e1, down=-8.0):
    nn, ee = np.meshgrid(np.arange(n0 + 0.25, n1, 0.5), np.arange(e0 + 0.25, e1, 0.5), indexing="ij")
    return np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, down)], axis=1)


GROUND = _block(-40.0, 80.0, -40.0, 40.0, down=-0.1)


class Scene:
    """A map and the objects in view; ``frame`` integrates one frame of them."""

    def __init__(self, params: InstanceParams | None = None) -> None:
        self.map = SemanticMap(label_names=NAMES, instances=params)
        self.t = 0.0

    def frame(self, detections=(), camera=(0.0, 0.0), ground=True, extra=()):
        """``detections``: (box, label) detected this frame; ``extra``: boxes seen but not detected."""
        pts, det = [], []
        for k, (box, _) in enumerate(detections, start=1):
            b = _block(*box)
            pts.append(b)
            det.append(np.full(len(b), k))
        for box in extra:
            b = _block(*box)
            pts.append(b)
            det.append(np.zeros(len(b), np.int64))
        if ground:
            pts.append(GROUND)
            det.append(np.zeros(len(GROUND), np.int64))
        labels = np.array([0, *(lab for _, lab in detections)], np.int64)  # each detection's label
        frame = reduce_points(np.concatenate(pts), np.concatenate(det), 1.0, 2.0, labels)
        stats = self.map.merge(frame, camera_ned_m=(*camera, -20.0), t_s=self.t)
        self.t += 1.0
        return stats

    def landmarks(self):
        return self.map.instances.landmarks()


BUILDING = (20.0, 30.0, -5.0, 5.0)


def test_one_frame_is_tentative_three_from_two_places_confirm():
    s = Scene()
    s.frame([(BUILDING, 1)])
    (lm,) = s.landmarks()
    assert not lm.confirmed and lm.observations == 1 and lm.phrase == "white building"
    s.frame([(BUILDING, 1)])  # the same place, the same view: not a second viewpoint
    assert not s.landmarks()[0].confirmed
    s.frame([(BUILDING, 1)], camera=(0.0, 6.0))
    (lm,) = s.landmarks()
    assert lm.confirmed and lm.observations == 3 and lm.views == 2
    n0, n1, e0, e1 = BUILDING
    assert n0 - 2 <= lm.centre_ne_m[0] <= n1 + 2 and e0 - 2 <= lm.centre_ne_m[1] <= e1 + 2
    boxes = lm.boxes()
    assert min(b[0] for b in boxes) >= n0 - 2 and max(b[1] for b in boxes) <= n1 + 2


def test_a_false_box_never_confirms_and_a_place_seen_empty_loses_it():
    s = Scene()
    s.frame([((0.0, 8.0, 20.0, 30.0, -0.1), 3)])  # a "parking lot" box on the grass
    assert len(s.landmarks()) == 1
    for k in range(8):  # the grass there seen, nothing detected
        s.frame(camera=(float(k), 0.0))
    assert s.landmarks() == []  # deleted: nothing confirms it, the empty view speaks against it


def test_a_confirmed_landmark_seen_empty_long_enough_is_unconfirmed_then_gone():
    s = Scene()
    for k in range(4):
        s.frame([(BUILDING, 1)], camera=(0.0, 5.0 * k))
    assert s.landmarks()[0].confirmed
    s.frame(camera=(0.0, 25.0), extra=[BUILDING])  # a miss run of three frames: still there
    s.frame(camera=(0.0, 25.0), extra=[BUILDING])
    s.frame(camera=(0.0, 25.0), extra=[BUILDING])
    assert s.landmarks()[0].confirmed
    for _ in range(12):
        s.frame(camera=(0.0, 25.0), extra=[BUILDING])
    assert s.landmarks() == [] or not s.landmarks()[0].confirmed


def test_occlusion_is_not_evidence():
    s = Scene()
    for k in range(3):
        s.frame([(BUILDING, 1)], camera=(0.0, 5.0 * k))
    before = s.landmarks()[0].existence
    for _ in range(20):  # frames with no points on the building (hidden, or out of view)
        s.frame(ground=False, extra=[(60.0, 70.0, -5.0, 5.0)])
    assert s.landmarks()[0].existence == before and s.landmarks()[0].confirmed


def test_a_confusion_is_settled_by_the_posterior():
    s = Scene()
    labels = [1, 1, 2, 1, 1, 1, 1, 2, 1, 1]  # the detector says "grey office building" twice in ten
    for k, lab in enumerate(labels):
        s.frame([(BUILDING, lab)], camera=(0.0, 3.0 * k))
    (lm,) = s.landmarks()  # one instance, not two
    assert lm.phrase == "white building" and lm.label == 1 and lm.confirmed
    assert 0.9 < lm.label_p < 1.0
    assert head_noun("grey office building") == head_noun("white building") == "building"


def test_labels_that_share_no_head_noun_are_different_landmarks():
    s = Scene()
    for k in range(3):
        s.frame([(BUILDING, 1), ((20.0, 30.0, 6.0, 16.0, -0.1), 3)], camera=(0.0, 4.0 * k))
    assert sorted(lm.phrase for lm in s.landmarks()) == ["parking lot", "white building"]


def test_two_buildings_of_one_label_are_two_landmarks():
    s = Scene()
    other = (20.0, 30.0, 15.0, 25.0)  # 10 m east of the first
    for k in range(3):
        s.frame([(BUILDING, 1), (other, 1)], camera=(0.0, 4.0 * k))
    assert [lm.phrase for lm in s.landmarks()] == ["white building"] * 2
    assert all(lm.confirmed for lm in s.landmarks())


def test_a_mask_that_bled_onto_the_ground_far_behind_leaves_no_landmark_there():
    s = Scene()
    for k in range(5):
        # One detection: the building plus a sliver far behind it (the mask spilled past the roof).
        box = _block(*BUILDING)
        sliver = _block(55.0, 57.0, -2.0, 2.0, down=-0.1)
        pts = np.concatenate([box, sliver, GROUND])
        det = np.concatenate([np.ones(len(box) + len(sliver), np.int64), np.zeros(len(GROUND), np.int64)])
        frame = reduce_points(pts, det, 1.0, 2.0, np.array([0, 1]))
        s.map.merge(frame, camera_ned_m=(0.0, 4.0 * k, -20.0), t_s=float(k))
    (lm,) = s.landmarks()
    assert lm.confirmed and lm.cells_ne_m[:, 0].max() < 35.0  # nothing at 55 m


def test_negative_evidence_is_weak_for_a_far_small_object():
    far, near = Scene(), Scene()
    for s in (far, near):
        for k in range(3):
            s.frame([(BUILDING, 1)], camera=(0.0, 4.0 * k))
    far.frame(ground=False, extra=[(20.0, 21.0, -1.0, 0.0)])  # a few points on it: a small object far off
    near.frame(ground=False, extra=[BUILDING])  # all of it in view
    assert far.landmarks()[0].existence > near.landmarks()[0].existence


def test_the_stmr_shows_confirmed_landmarks_and_marks_the_others():
    s = Scene()
    s.frame([(BUILDING, 1)])
    st = s.map.stmr((0.0, 0.0, -20.0))
    assert not (st.matrix > 0).any() and (st.tentative == 1).any()
    for k in range(2):
        s.frame([(BUILDING, 1)], camera=(0.0, 5.0 + 5.0 * k))
    st = s.map.stmr((0.0, 0.0, -20.0))
    assert (st.matrix == 1).any() and not st.tentative.any()


def test_memory_is_bounded():
    params = InstanceParams(max_instances=20, max_cells=50)
    s = Scene(params)
    rng = np.random.default_rng(3)
    for k in range(60):  # a new false box somewhere every frame, never seen again
        n, e = rng.uniform(-30, 60), rng.uniform(-30, 30)
        s.frame([((n, n + 6.0, e, e + 6.0, -0.1), 3)], camera=(float(k), 0.0), ground=False)
    assert len(s.map.instances) <= 20
    big = (0.0, 40.0, -20.0, 20.0, -0.1)  # 400 cells of 2 m
    for k in range(3):
        s.frame([(big, 4)], camera=(0.0, 4.0 * k), ground=False)
    assert all(lm.cells_ne_m.shape[0] <= 50 for lm in s.landmarks())
    assert s.map.instances.nbytes() <= 20 * 50 * 12 + 1000


def test_stale_tentative_instances_are_dropped():
    s = Scene(InstanceParams(stale_s=10.0))
    s.frame([(BUILDING, 1)])
    for _ in range(12):
        s.frame(ground=False, extra=[(60.0, 62.0, 0.0, 2.0)])
    assert s.landmarks() == []


def test_keys_pack_and_unpack_negative_indices():
    ci, cj = np.array([-5, 0, 7, -(2**20)]), np.array([3, -1, 0, 2**20 - 1])
    a, b = unpack(pack(ci, cj))
    assert a.tolist() == ci.tolist() and b.tolist() == cj.tolist()


def test_sightings_of_another_cell_size_are_refused():
    with pytest.raises(ValueError, match="cells"):
        InstanceMap(InstanceParams(cell_m=2.0)).observe(Sightings.empty(5.0))
    with pytest.raises(ValueError, match="label_correct_p"):
        InstanceParams(label_correct_p=0.3)


def test_false_boxes_scattered_over_one_surface_chain_but_never_confirm():
    s = Scene()
    # A box a frame on a big lot, each a third over the last one: overlap enough to associate,
    # never the same place twice.
    for k in range(8):
        e = -30.0 + 5.5 * k
        s.frame([((0.0, 8.0, e, e + 8.0, -0.1), 1)], camera=(0.0, 3.0 * k))
    assert not any(lm.confirmed for lm in s.landmarks())

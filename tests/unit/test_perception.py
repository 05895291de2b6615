"""Landmark matching, the ground-truth perceptor and the perception stage."""

import asyncio
import itertools

import numpy as np
import pytest

from flight_app.bench import matching as bench_matching
from flight_app.cells import LatestCell
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.perception.ground_truth import GroundTruthNoise, GroundTruthPerceptor, _instance_pixels, erode
from flight_app.perception.matching import ContentWordMatcher, TfidfMatcher, best_match, make_matcher, tfidf_cosine
from flight_app.perception.types import Instance, Perception, PerceptionError
from flight_app.perception.worker import PerceptionWorker
from flight_app.sim.world import CLASS_IDS, CLASSES, SceneObject, World, render
from flight_app.sources.frames import Frame


def test_tfidf_reproduces_the_paper_threshold_behaviour():
    # FACTS 6: scikit-learn's defaults fitted on the pair give 0.709 for this one: rejected at 0.8.
    assert tfidf_cosine("red building", "a red brick building") == pytest.approx(0.70930, abs=1e-4)
    assert tfidf_cosine("Red Building", "red building") == pytest.approx(1.0)
    assert tfidf_cosine("red building", "") == 0.0
    assert tfidf_cosine("a", "a") == 0.0  # single characters are not tokens (sklearn's pattern)
    assert tfidf_cosine("cars", "car") == 0.0  # plurals score 0
    m = TfidfMatcher()
    assert best_match(m, ["red building", "parking lot"], "parking lot") == (1, pytest.approx(1.0))
    assert best_match(m, ["red building"], "a red brick building") is None
    assert best_match(m, ["red building"], None, "", "red building") == (0, pytest.approx(1.0))


def test_content_word_matcher_and_factory():
    m = ContentWordMatcher()
    assert m.score("red building", "a red brick building") == 1.0
    assert m.score("cars", "red car") == 1.0
    assert m.score("the", "the") == 0.0
    assert make_matcher("tfidf", 0.5).threshold == 0.5
    with pytest.raises(ValueError, match="unknown matcher"):
        make_matcher("bert")


def test_matching_benchmark_counts_add_up():
    r = bench_matching.run()
    for row in r["matchers"]:
        assert row["tp"] + row["fp"] + row["fn"] + row["tn"] == len(bench_matching.CASES)
    tfidf = r["matchers"][0]
    assert tfidf["matcher"] == "tfidf" and tfidf["precision"] == 1.0 and tfidf["recall"] < 0.5
    assert "precision" in bench_matching.format_table(r)
    g = r["generator"]
    content = next(m for m in g["matchers"] if m["matcher"] == "content-words")
    assert all(m["tp"] + m["fp"] + m["fn"] + m["tn"] == g["cases"] for m in g["matchers"])
    # The generator's own rule: the content-word matcher must agree with every label.
    assert content["precision"] == content["recall"] == 1.0 and content["tp"] >= 8


def test_the_generator_phrase_set_is_labelled_with_what_the_suites_mean():
    cases = bench_matching.generator_cases()
    assert ("pond", "small pond", True) in cases  # spoken as people say it
    assert ("white building", "tall white building", True) in cases  # fewer words name more
    assert ("tall white building", "white building", False) in cases
    assert ("road", "asphalt road", True) in cases


INTR = Intrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
RED = SceneObject(7, CLASS_IDS["building"], "red brick building", (170, 60, 50), (20.0, 30.0), (-8.0, 2.0), (0.0, 12.0))
WHITE = SceneObject(8, CLASS_IDS["building"], "white building", (235, 235, 230), (20.0, 30.0), (6.0, 14.0), (0.0, 8.0))


def _world():
    g = np.full((200, 200), CLASS_IDS["grass"], np.uint8)
    objs = [RED, WHITE]
    return World(
        100.0,
        g,
        np.zeros((200, 200), np.int32),
        objs,
        {o.instance_id: o.caption for o in objs},
        {o.instance_id: o.class_id for o in objs},
    )


def _frame(world, pose, mount):
    out = render(world, pose, mount, INTR)
    return Frame(1, 5.0, out.rgb, out.depth_m, INTR, pose, out.instance, world.captions)


def _classes(world):
    return {i: CLASSES[c] for i, c in world.instance_class.items()}


def test_ground_truth_frames_give_labelled_points_and_a_correct_stmr():
    world = _world()
    mount = CameraMount(pitch_deg=-20.0)
    pose = Pose.from_euler_deg((0.0, 0.0, -10.0), yaw_deg=0.0)
    frame = _frame(world, pose, mount)
    p = GroundTruthPerceptor(_classes(world))
    p.set_vocabulary(["red brick building", "parking lot"])
    result = p.perceive(frame)
    assert [(i.label, i.phrase, i.caption) for i in result.instances] == [
        (1, "red brick building", "red brick building")
    ]
    inst = result.instances[0]
    assert inst.mask.sum() == (frame.instance == 7).sum() and inst.score == pytest.approx(1.0)
    x0, y0, x1, y1 = inst.box_xyxy_px
    assert x0 < 80 < x1 and y0 < y1  # the red building straddles the image centre line... mostly left
    index, detection_labels = result.index_image(INTR.height, INTR.width)
    assert detection_labels.tolist() == [0, 1] and np.array_equal(index > 0, inst.mask)
    assert np.array_equal(result.label_image(INTR.height, INTR.width), index.astype(np.uint16))
    pipe = MappingPipeline(MappingParams(max_range_m=60.0), mount, {1: "red brick building", 2: "parking lot"})
    for k in range(3):  # seen from three places 4 m apart: confirmed
        at = Pose.from_euler_deg((0.0, 4.0 * k, -10.0), yaw_deg=0.0)
        pipe.add_frame(_frame(world, at, mount).depth_m, INTR, at, index if k == 0 else None, float(k))
    once = pipe.map.stmr((0.0, 0.0, -10.0))  # seen labelled once, then twice not: tentative, weaker
    assert once.tentative.any() and not (once.matrix > 0).any()
    assert pipe.map.instances.landmarks()[0].existence < 0.6
    for k in range(3):
        at = Pose.from_euler_deg((0.0, 4.0 * k, -10.0), yaw_deg=0.0)
        f = _frame(world, at, mount)
        index, detection_labels = p.perceive(f).index_image(INTR.height, INTR.width)
        pipe.add_frame(f.depth_m, INTR, at, index, float(k + 3), detection_labels)
    s = pipe.map.stmr((0.0, 0.0, -10.0), heading_deg=0.0, cells=20, cell_m=5.0, priority_labels=(1,))
    rows, cols = np.nonzero(s.matrix == 1)
    assert len(rows) > 0
    for r, c in zip(rows, cols, strict=True):
        n, e = s.cell_center_ned(int(r), int(c))
        # Every labelled cell lies on the red building's footprint: cells of 5 m (centres within 2.5 m)
        # over a footprint of 2 m cells (a wall's points fall in the cell beside it: 2 m more).
        assert 20.0 - 4.5 <= n <= 30.0 + 4.5 and -8.0 - 4.5 <= e <= 2.0 + 4.5
    assert not np.any(s.matrix == 2)  # nothing was called a parking lot


def test_generic_landmark_matches_the_detector_phrase_and_noise_applies():
    world = _world()
    frame = _frame(world, Pose.from_euler_deg((0.0, 0.0, -10.0), yaw_deg=0.0), CameraMount(pitch_deg=-20.0))
    p = GroundTruthPerceptor(_classes(world))
    p.set_vocabulary(["building"])  # matches the class name of both buildings
    assert sorted(i.caption for i in p.perceive(frame).instances) == ["red brick building", "white building"]
    everything_missed = GroundTruthPerceptor(_classes(world), noise=GroundTruthNoise(miss_rate=1.0))
    everything_missed.set_vocabulary(["building"])
    assert everything_missed.perceive(frame).instances == ()
    noisy = GroundTruthPerceptor(_classes(world), noise=GroundTruthNoise(false_positives_per_frame=20.0, erosion_px=2))
    noisy.set_vocabulary(["building"])
    r = noisy.perceive(frame)
    real = [i for i in r.instances if i.caption]
    assert all(i.mask.sum() < (frame.instance == k).sum() for i, k in zip(real, (7, 8), strict=False))
    assert any(i.caption is None and i.score < 0.7 for i in r.instances)


def test_ground_truth_perceptor_refuses_frames_without_ground_truth_and_empty_vocabulary():
    world = _world()
    frame = _frame(world, Pose.from_euler_deg((0.0, 0.0, -10.0), yaw_deg=0.0), CameraMount())
    p = GroundTruthPerceptor(_classes(world))
    assert p.perceive(frame).note == "no vocabulary"
    p.set_vocabulary(["pond"])
    assert p.perceive(frame).instances == ()  # zero detections: an empty result
    bare = Frame(2, 1.0, frame.rgb, frame.depth_m, INTR, frame.pose)
    with pytest.raises(PerceptionError, match="instance image"):
        p.perceive(bare)


def test_erode_and_label_image_overlap_rules():
    m = np.zeros((10, 10), bool)
    m[2:8, 2:8] = True
    assert erode(m, 1).sum() == 16 and erode(m, 3).sum() == 0
    full = np.ones((4, 4), bool)
    assert erode(full, 1).sum() == 4  # the image border counts as background
    low = Instance(full, 1, "a", 0.3, (0, 0, 4, 4))
    high_mask = np.zeros((4, 4), bool)
    high_mask[0, 0] = True
    high = Instance(high_mask, 2, "b", 0.9, (0, 0, 1, 1))
    img = Perception(1, 0.0, (high, low)).label_image(4, 4)
    assert img[0, 0] == 2 and img[3, 3] == 1
    with pytest.raises(ValueError, match="does not match"):
        Perception(1, 0.0, (low,)).label_image(5, 5)


class _Flaky:
    name = "flaky"

    def __init__(self):
        self.calls = 0

    def set_vocabulary(self, landmarks):
        pass

    def describe(self):
        return {}

    def perceive(self, frame):
        self.calls += 1
        if frame.seq == 2:
            raise RuntimeError("CUDA out of memory")
        return Perception(frame.seq, frame.t_s)


async def test_worker_takes_the_newest_frame_and_survives_a_failing_perceptor():
    world = _world()
    base = _frame(world, Pose.from_euler_deg((0.0, 0.0, -10.0), yaw_deg=0.0), CameraMount())
    frames: LatestCell[Frame] = LatestCell("frames")
    results: LatestCell[tuple[Frame, Perception]] = LatestCell("perception")
    w = PerceptionWorker(_Flaky())
    task = asyncio.ensure_future(w.run(frames, results))
    try:
        for seq in (1, 2):
            frames.publish(Frame(seq, float(seq), base.rgb, base.depth_m, INTR), float(seq))
            await results.next_after(results.seq, timeout_s=5.0)
        _, (_, failed) = results.seq, results.peek()
        assert "CUDA out of memory" in failed.note and w.errors == 1
        for seq in (3, 4, 5):  # published faster than the worker takes them: only the newest counts
            frames.publish(Frame(seq, float(seq), base.rgb, base.depth_m, INTR), float(seq))
        _, (frame, _) = await results.next_after(results.seq, timeout_s=5.0)
        assert frame.seq == 5 and w.frames_skipped == 2 and frames.skipped == 2
        assert w.stats()["frames_perceived"] == 2
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


async def test_latest_cell_times_out():
    cell: LatestCell[int] = LatestCell("x")
    with pytest.raises(TimeoutError):
        await cell.next_after(0, timeout_s=0.01)
    cell.publish(1, 0.0)
    assert await cell.next_after(0) == (1, 1) and cell.peek() == 1


def test_lookup_table_preprocessing_matches_the_reference_and_reuses_its_buffer():
    from flight_app.perception.model_io import IMAGENET_MEAN, IMAGENET_STD, ImageInput, normalized_nchw, sam_image

    rng = np.random.default_rng(3)
    det = ImageInput((96, 64), IMAGENET_MEAN, IMAGENET_STD)
    sam_mean, sam_std = (123.675, 116.28, 103.53), (58.395, 57.12, 57.375)
    sam = ImageInput((128, 128), sam_mean, sam_std, unit=1.0, pad_square=True)
    first = None
    for h, w in ((48, 64), (48, 64), (100, 60)):  # a repeat, then another frame size
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        got, scale = det(rgb)
        assert scale == 1.0 and np.abs(got - normalized_nchw(rgb, (96, 64))).max() < 1e-6
        first = got if first is None else first
        assert got is first  # one buffer, no allocation per frame
        padded, s = sam(rgb)
        want, want_s = sam_image(rgb, 128, sam_mean, sam_std)
        assert s == want_s and np.abs(padded - want).max() < 1e-5  # the padding is cleared on a new size


def test_the_detector_noise_profile_has_the_rates_it_states():
    """Over many frames of one view: recall by size (as a renewal of detections and runs of
    misses), the mean miss run, the confusion between same-head-noun landmarks and the false
    positives per frame, each within sampling error of the profile's figures."""
    from flight_app.perception.ground_truth import NOISE_PROFILES

    world = _world()
    frame = _frame(world, Pose.from_euler_deg((0.0, 0.0, -10.0), yaw_deg=0.0), CameraMount(pitch_deg=-20.0))
    noise = NOISE_PROFILES["detector"]
    p = GroundTruthPerceptor(_classes(world), noise=noise, seed=3)
    p.set_vocabulary(["red brick building", "white building"])
    frames = 3000
    seen = {7: [], 8: []}
    confused = fps = 0
    for _ in range(frames):
        found = p.perceive(frame).instances
        fps += sum(i.caption is None for i in found)
        by_caption = {i.caption: i for i in found if i.caption}
        for k, caption in ((7, "red brick building"), (8, "white building")):
            seen[k].append(caption in by_caption)
            confused += caption in by_caption and by_caption[caption].phrase != caption
    for k in (7, 8):
        px = float((frame.instance == k).sum()) * (320 * 240) / frame.instance.size
        q = noise.recall_max * px / (px + noise.recall_half_px)
        expected = q / (q + (1 - q) * noise.miss_run_frames)  # detections vs runs of misses
        assert np.mean(seen[k]) == pytest.approx(expected, abs=0.04), k
        runs = [len(list(g)) for missed, g in itertools.groupby(seen[k], key=lambda s: not s) if missed]
        assert np.mean(runs) == pytest.approx(noise.miss_run_frames, rel=0.15)
    detections = sum(map(sum, seen.values()))
    assert confused / detections == pytest.approx(noise.confusion_rate, abs=0.015)
    assert fps / frames == pytest.approx(noise.false_positives_per_frame, abs=0.03)


def test_harsh_noise_doubles_the_detector_profile():
    from flight_app.perception.ground_truth import NOISE_PROFILES

    d, h = NOISE_PROFILES["detector"], NOISE_PROFILES["harsh"]
    for name in ("false_positives_per_frame", "erosion_px", "recall_half_px", "miss_run_frames", "confusion_rate"):
        assert getattr(h, name) == 2 * getattr(d, name), name
    assert 1 - h.recall_max == pytest.approx(2 * (1 - d.recall_max))


@pytest.mark.parametrize(
    "image",
    [
        np.random.default_rng(1).integers(0, 400, (24, 32)).astype(np.int32),
        np.zeros((3, 4), np.int32),
        np.array([[5, 5, 2**21]], np.int32),  # an id too large to count densely: the sort
        np.array([[-1, 3, 3]], np.int32),
    ],
)
def test_instance_pixels_are_np_unique_with_counts(image):
    ids, counts = _instance_pixels(image)
    ref_ids, ref_counts = np.unique(image, return_counts=True)
    assert ids.tolist() == ref_ids.tolist() and counts.tolist() == ref_counts.tolist()

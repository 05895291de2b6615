"""Perception on real weights and real pixels: ../shared/models/nanodet-coco (a real COCO detector in
the OWL-ViT tensor layout, through the same `owlvit` path the flight uses) on ../shared/photos.
Skipped with the reason where ../shared is absent; never skipped in CI (SHARED_REQUIRED=1)."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.sources.frames import Frame
from tests.shared import shared_path

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def perceptor() -> OnnxPerceptor:
    return OnnxPerceptor(shared_path("models/nanodet-coco/manifest.toml"), providers=("cpu",))


def _perceive(perceptor: OnnxPerceptor, photo: str, phrases: list[str]):
    bgr = cv2.imread(str(shared_path(f"photos/{photo}")))
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    perceptor.set_vocabulary(phrases)
    frame = Frame(0, 0.0, rgb, np.zeros((h, w), np.float32), Intrinsics(w, h, w, w, w / 2, h / 2), None)
    return perceptor.perceive(frame), (w, h)


def _centre(box):
    x0, y0, x1, y1 = box
    return (x0 + x1) / 2, (y0 + y1) / 2


@pytest.mark.parametrize(
    ("photo", "phrases", "expected"),
    [
        ("dog.jpg", ["dog", "bicycle", "truck"], {"dog", "bicycle", "truck"}),
        ("person.jpg", ["person", "horse"], {"person", "horse"}),
        ("giraffe.jpg", ["giraffe", "zebra"], {"giraffe", "zebra"}),
        ("eagle.jpg", ["bird"], {"bird"}),
        ("kite.jpg", ["kite", "person"], {"kite", "person"}),
    ],
)
def test_the_phrases_in_the_picture_are_found(perceptor, photo, phrases, expected):
    result, _ = _perceive(perceptor, photo, phrases)
    assert {i.phrase for i in result.instances} == expected
    assert all(0.0 < i.score <= 1.0 and i.pixels > 0 for i in result.instances)


def test_the_boxes_are_where_the_objects_are(perceptor):
    """dog.jpg (768 x 576): the dog sits lower left, the bicycle across the middle, the truck upper right."""
    result, (w, h) = _perceive(perceptor, "dog.jpg", ["dog", "bicycle", "truck"])
    best = {}
    for i in result.instances:
        if i.phrase not in best or i.score > best[i.phrase].score:
            best[i.phrase] = i
    dx, dy = _centre(best["dog"].box_xyxy_px)
    assert dx < w / 2 and dy > h / 2
    tx, ty = _centre(best["truck"].box_xyxy_px)
    assert tx > w / 2 and ty < h / 3
    bx, by = _centre(best["bicycle"].box_xyxy_px)
    assert w / 4 < bx < 3 * w / 4 and h / 4 < by < 3 * h / 4
    # No segmenter ships: each mask is the centre of its box (box_mask_fraction 0.6), inside the box.
    for inst in best.values():
        ys, xs = np.nonzero(inst.mask)
        x0, y0, x1, y1 = inst.box_xyxy_px
        assert x0 <= xs.min() and xs.max() <= x1 and y0 <= ys.min() and ys.max() <= y1
        assert inst.pixels == pytest.approx(0.36 * (x1 - x0) * (y1 - y0), rel=0.1)


def test_phrases_that_are_not_in_the_picture_find_nothing(perceptor):
    result, _ = _perceive(perceptor, "dog.jpg", ["giraffe", "zebra", "red building"])
    assert result.instances == ()


def test_repeated_runs_give_identical_results(perceptor):
    first, _ = _perceive(perceptor, "person.jpg", ["person", "horse", "dog"])
    again, _ = _perceive(perceptor, "person.jpg", ["person", "horse", "dog"])
    key = [(i.phrase, i.score, i.box_xyxy_px) for i in first.instances]
    assert key and key == [(i.phrase, i.score, i.box_xyxy_px) for i in again.instances]
    assert all(np.array_equal(a.mask, b.mask) for a, b in zip(first.instances, again.instances, strict=True))


def test_the_perceive_command_reports_and_draws(tmp_path):
    manifest = shared_path("models/nanodet-coco/manifest.toml")
    photos = [str(shared_path("photos/dog.jpg")), str(shared_path("photos/eagle.jpg"))]
    cmd = [sys.executable, "-m", "flight_app", "perceive", *photos, "--manifest", str(manifest)]
    out = subprocess.run(
        [*cmd, "--phrases", "dog, bird", "--out", str(tmp_path), "--json"], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    found = {r["image"].rsplit("/", 1)[-1]: {f["phrase"] for f in r["found"]} for r in report["images"]}
    assert "dog" in found["dog.jpg"] and "bird" in found["eagle.jpg"]
    drawn = cv2.imread(report["images"][0]["annotated"])
    original = cv2.imread(photos[0])
    assert drawn.shape == original.shape and not np.array_equal(drawn, original)
    missing = subprocess.run([*cmd[:5], "--manifest", str(tmp_path / "none.toml"), "--phrases", "dog"],
                             capture_output=True, text=True, check=False)  # fmt: skip
    assert missing.returncode == 1 and "Traceback" not in missing.stderr and "none.toml" in missing.stderr

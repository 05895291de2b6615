"""The simulator's perceptor: instances straight from the renderer's instance image.

Each instance in view (at least ``min_pixels``) is offered to the matcher with its class name (what a
detector prompted with the landmark words would call it) and its caption (what a captioner would
say); the best matching landmark becomes its label, the rest are dropped, exactly as with a real
detector. :class:`GroundTruthNoise` emulates real detectors: recall that grows with an instance's
size in the image, misses that last several frames (a detector that misses an object in one frame
tends to miss it in the next), labels confused between landmarks that share a head noun ("white
building" / "grey office building"), false positives on real surfaces (a box on the road or the
grass labelled with a landmark), masks eroded at their edges and then bleeding past them onto
what lies beside and behind (a box-prompted segmenter's boundary is a few pixels off). Its
``pose_*``, ``yaw_*`` and ``depth_*`` fields are the sensors' part of a profile, which the
simulated camera applies (:class:`flight_app.sim.camera.PoseError`, its depth noise): the pose a
frame carries drifts from the one it was taken at as a GPS-fed EKF's does, and depth error grows
with range as a stereo camera's. :data:`NOISE_PROFILES` are the named settings of
``perception.noise``. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from flight_app.perception.matching import Matcher, TfidfMatcher, best_match
from flight_app.perception.types import Instance, Perception, PerceptionError
from flight_app.sources.frames import Frame


@dataclass(frozen=True)
class GroundTruthNoise:
    miss_rate: float = 0.0  # probability that an instance in view is not detected (any size)
    false_positives_per_frame: float = 0.0  # Poisson mean of invented detections on real surfaces
    erosion_px: int = 0  # masks shrink by this many pixels at their edges
    #: Recall by size: p(detect) = recall_max * px / (px + recall_half_px), px the instance's pixels
    #: at 320 x 240 (scaled with the image); 0 turns it off.
    recall_half_px: float = 0.0
    recall_max: float = 1.0
    miss_run_frames: float = 1.0  # mean length (frames) of a run of misses once one starts
    confusion_rate: float = 0.0  # a detection labelled as another landmark with the same head noun
    mask_bleed_px: int = 0  # after the erosion, masks grow by this many pixels onto their surroundings
    #: The pose a frame is tagged with: a horizontal position error (per axis, standard deviation)
    #: and a heading error, each a first-order Gauss-Markov process with its correlation time.
    pose_drift_m: float = 0.0
    pose_drift_tau_s: float = 120.0
    yaw_error_deg: float = 0.0
    yaw_error_tau_s: float = 60.0
    #: The simulated camera's depth error (sigma proportional to z^2) times this.
    depth_error_scale: float = 1.0


#: ``perception.noise`` profiles. The figures are assumptions, not a fit to a detector: anchored
#: loosely on Grounding DINO's zero-shot COCO AP of 48.4 (Swin-T; 52.5 Swin-L), where small objects
#: score about half the AP of large ones, "detector" detects a 12 x 12 px object (150 px at
#: 320 x 240) half the time and a 40 x 40 px one 87 % of the time, misses last 3 frames on average,
#: 5 % of detections take a same-head-noun landmark's label and 0.2 boxes a frame land on the
#: ground; "harsh" doubles each (and halves the large-object recall's headroom). The sensors
#: (docs/camera.md has the sources): masks bleed 2 px past their (eroded) edge at 320 x 240, a
#: few pixels as SAM's boundaries are (HQ-SAM, Ke et al. 2023, shows them coarse); position drifts
#: with 1 m standard deviation per axis over a 120 s correlation time, the error of a GPS-fed EKF
#: with a u-blox M8/M9-class receiver (1.5-2.5 m CEP); heading is off by 1.5 degrees over 60 s, a
#: calibrated magnetometer's 1-2 degrees (Honeywell HMC5883L datasheet); depth error is Intel's
#: stereo RMS formula z^2 * subpixel / (focal * baseline) with twice the camera's own subpixel
#: error (0.16 px instead of Intel's typical 0.08: outdoor grass and asphalt have little texture).
#: "harsh" doubles each again.
NOISE_PROFILES: dict[str, GroundTruthNoise] = {
    "none": GroundTruthNoise(),
    "detector": GroundTruthNoise(
        false_positives_per_frame=0.2,
        erosion_px=1,
        recall_half_px=150.0,
        recall_max=0.95,
        miss_run_frames=3.0,
        confusion_rate=0.05,
        mask_bleed_px=2,
        pose_drift_m=1.0,
        yaw_error_deg=1.5,
        depth_error_scale=2.0,
    ),
    "harsh": GroundTruthNoise(
        false_positives_per_frame=0.4,
        erosion_px=2,
        recall_half_px=300.0,
        recall_max=0.9,
        miss_run_frames=6.0,
        confusion_rate=0.10,
        mask_bleed_px=4,
        pose_drift_m=2.0,
        yaw_error_deg=3.0,
        depth_error_scale=4.0,
    ),
}
_SURFACES = ("grass", "road", "parking lot", "water")  # the surfaces a false positive lands on


def erode(mask: npt.NDArray[np.bool_], px: int) -> npt.NDArray[np.bool_]:
    """Binary erosion with a (2 px + 1) square; pixels outside the image count as background."""
    out: npt.NDArray[np.bool_] = mask.copy()
    for _ in range(px):
        m = out
        shrunk = m.copy()
        shrunk[1:, :] &= m[:-1, :]
        shrunk[:-1, :] &= m[1:, :]
        shrunk[:, 1:] &= m[:, :-1]
        shrunk[:, :-1] &= m[:, 1:]
        shrunk[0, :] = shrunk[-1, :] = False
        shrunk[:, 0] = shrunk[:, -1] = False
        out = shrunk
    return out


def _instance_pixels(instance: npt.NDArray[np.integer]) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """The instance ids in the image, ascending, and the pixels of each (``np.unique`` with
    counts, by counting instead of sorting where the ids are small)."""
    flat = instance.reshape(-1)
    if flat.size and int(flat.min()) >= 0 and int(flat.max()) < 1 << 20:
        counts = np.bincount(flat)
        ids = np.flatnonzero(counts > 0)
        return ids, counts[ids]
    ids, counts = np.unique(flat, return_counts=True)
    return ids, counts


def dilate(mask: npt.NDArray[np.bool_], px: int) -> npt.NDArray[np.bool_]:
    """Binary dilation with a (2 px + 1) square."""
    out: npt.NDArray[np.bool_] = mask.copy()
    for _ in range(px):
        m = out.copy()
        out[1:, :] |= m[:-1, :]
        out[:-1, :] |= m[1:, :]
        out[:, 1:] |= m[:, :-1]
        out[:, :-1] |= m[:, 1:]
    return out


def box_of(mask: npt.NDArray[np.bool_]) -> tuple[float, float, float, float]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))


class GroundTruthPerceptor:
    name = "ground_truth"

    def __init__(
        self,
        classes: Mapping[int, str],
        *,
        matcher: Matcher | None = None,
        noise: GroundTruthNoise | None = None,
        min_pixels: int = 30,
        seed: int = 0,
    ) -> None:
        """``classes``: instance id -> class name (the scene's ``instance_class`` with names)."""
        self.classes = dict(classes)
        self.matcher = matcher or TfidfMatcher()
        self.noise = noise or GroundTruthNoise()
        self.min_pixels = min_pixels
        self._rng = np.random.default_rng(seed)
        self._vocabulary: tuple[str, ...] = ()
        self._match_cache: dict[tuple[int, str | None], tuple[int, float] | None] = {}
        self._miss_left: dict[int, int] = {}  # instance id -> frames its current run of misses lasts

    def set_vocabulary(self, landmarks: Sequence[str]) -> None:
        self._vocabulary = tuple(landmarks)
        self._match_cache.clear()

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "matcher": self.matcher.name, "threshold": self.matcher.threshold}

    def perceive(self, frame: Frame) -> Perception:
        if frame.instance is None:
            raise PerceptionError("the ground-truth perceptor needs the simulator's instance image")
        if not self._vocabulary:
            return Perception(frame.seq, frame.t_s, note="no vocabulary")
        ids, counts = _instance_pixels(frame.instance)
        scale = (320 * 240) / frame.instance.size
        found: list[Instance] = []
        for inst_id, count in zip(ids.tolist(), counts.tolist(), strict=True):
            if inst_id == 0 or count < self.min_pixels:
                continue
            caption = frame.captions.get(inst_id)
            key = (inst_id, caption)
            if key not in self._match_cache:
                self._match_cache[key] = best_match(self.matcher, self._vocabulary, self.classes.get(inst_id), caption)
            match = self._match_cache[key]
            if match is None or self._missed(inst_id, count * scale):
                continue
            mask = frame.instance == inst_id
            if self.noise.erosion_px:
                mask = erode(mask, self.noise.erosion_px)
                if not mask.any():
                    continue
            if self.noise.mask_bleed_px:
                mask = dilate(mask, self.noise.mask_bleed_px)
            idx, score = match
            idx = self._confused(idx)
            found.append(Instance(mask, idx + 1, self._vocabulary[idx], float(score), box_of(mask), caption))
        found.extend(self._false_positives(frame))
        return Perception(frame.seq, frame.t_s, tuple(found))

    def _missed(self, inst_id: int, pixels_320: float) -> bool:
        """Whether this frame misses the instance: an ongoing run of misses, the size-dependent
        recall, or the flat miss rate. A new miss starts a run of geometric length
        (mean ``miss_run_frames``)."""
        n = self.noise
        if self._miss_left.get(inst_id, 0) > 0:
            self._miss_left[inst_id] -= 1
            return True
        p = n.recall_max * pixels_320 / (pixels_320 + n.recall_half_px) if n.recall_half_px else n.recall_max
        p *= 1.0 - n.miss_rate
        if p >= 1.0 or self._rng.random() < p:
            return False
        if n.miss_run_frames > 1.0:
            self._miss_left[inst_id] = int(self._rng.geometric(1.0 / n.miss_run_frames)) - 1
        return True

    def _confused(self, idx: int) -> int:
        """``idx``, or with ``confusion_rate`` another landmark whose last word is the same."""
        if not self.noise.confusion_rate or self._rng.random() >= self.noise.confusion_rate:
            return idx
        head = self._vocabulary[idx].split()[-1]
        others = [i for i, v in enumerate(self._vocabulary) if i != idx and v.split()[-1] == head]
        return others[int(self._rng.integers(len(others)))] if others else idx

    def _false_positives(self, frame: Frame) -> list[Instance]:
        """Invented detections, each a box centred on a pixel of a real surface (grass, road, parking
        lot, water: not the sky, not an object) with a random landmark's label."""
        rate = self.noise.false_positives_per_frame
        n = int(self._rng.poisson(rate)) if rate else 0
        if not n or frame.instance is None:
            return []
        h, w = frame.instance.shape
        things = [i for i, c in self.classes.items() if c not in _SURFACES]
        rows, cols = np.nonzero(~np.isin(frame.instance, things) & (frame.depth_m > 0))  # depth 0: the sky
        out = []
        for _ in range(n if rows.size else 0):
            k = int(self._rng.integers(rows.size))
            bw, bh = int(self._rng.integers(8, max(9, w // 4))), int(self._rng.integers(8, max(9, h // 4)))
            x0 = int(np.clip(cols[k] - bw // 2, 0, w - bw))
            y0 = int(np.clip(rows[k] - bh // 2, 0, h - bh))
            mask = np.zeros((h, w), np.bool_)
            mask[y0 : y0 + bh, x0 : x0 + bw] = True
            idx = int(self._rng.integers(0, len(self._vocabulary)))
            score = float(self._rng.uniform(0.3, 0.6))
            out.append(Instance(mask, idx + 1, self._vocabulary[idx], score, (x0, y0, x0 + bw, y0 + bh), None))
        return out

"""The simulator's perceptor: instances straight from the renderer's instance image.

Each instance in view (at least ``min_pixels``) is offered to the matcher with its class name (what a
detector prompted with the landmark words would call it) and its caption (what a captioner would
say); the best matching landmark becomes its label, the rest are dropped, exactly as with a real
detector. :class:`GroundTruthNoise` emulates real detectors: missed instances, false positives
(a random box labelled with a random landmark) and masks eroded at their edges. Pure numpy.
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
    miss_rate: float = 0.0  # probability that an instance in view is not detected
    false_positives_per_frame: float = 0.0  # Poisson mean of invented detections
    erosion_px: int = 0  # masks shrink by this many pixels at their edges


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
        ids, counts = np.unique(frame.instance, return_counts=True)
        found: list[Instance] = []
        for inst_id, count in zip(ids.tolist(), counts.tolist(), strict=True):
            if inst_id == 0 or count < self.min_pixels:
                continue
            caption = frame.captions.get(inst_id)
            key = (inst_id, caption)
            if key not in self._match_cache:
                self._match_cache[key] = best_match(self.matcher, self._vocabulary, self.classes.get(inst_id), caption)
            match = self._match_cache[key]
            if match is None or self._rng.random() < self.noise.miss_rate:
                continue
            mask = frame.instance == inst_id
            if self.noise.erosion_px:
                mask = erode(mask, self.noise.erosion_px)
                if not mask.any():
                    continue
            idx, score = match
            found.append(Instance(mask, idx + 1, self._vocabulary[idx], float(score), box_of(mask), caption))
        found.extend(self._false_positives(frame))
        return Perception(frame.seq, frame.t_s, tuple(found))

    def _false_positives(self, frame: Frame) -> list[Instance]:
        n = int(self._rng.poisson(self.noise.false_positives_per_frame)) if self.noise.false_positives_per_frame else 0
        h, w = frame.instance.shape if frame.instance is not None else (0, 0)
        out = []
        for _ in range(n):
            bw, bh = int(self._rng.integers(8, max(9, w // 4))), int(self._rng.integers(8, max(9, h // 4)))
            x0, y0 = int(self._rng.integers(0, w - bw)), int(self._rng.integers(0, h - bh))
            mask = np.zeros((h, w), np.bool_)
            mask[y0 : y0 + bh, x0 : x0 + bw] = True
            idx = int(self._rng.integers(0, len(self._vocabulary)))
            score = float(self._rng.uniform(0.3, 0.6))
            out.append(Instance(mask, idx + 1, self._vocabulary[idx], score, (x0, y0, x0 + bw, y0 + bh), None))
        return out

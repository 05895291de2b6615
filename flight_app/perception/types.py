"""What perception produces. Pure data; no I/O.

An :class:`Instance` is one detected object in one frame: a boolean mask (HxW, the frame's colour
image), the map label it was matched to (1-based index into the mission vocabulary; see
:class:`flight_app.planning.types.MissionPlan`), the vocabulary phrase, the detector's score, its box
in pixels (x0, y0, x1, y1; x right, y down) and the caption when the model gives one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from flight_app.errors import FlightAppError
from flight_app.sources.frames import Frame

MAX_DETECTIONS = 255  # per frame, what an 8-bit detection index holds


class PerceptionError(FlightAppError):
    """A perceptor cannot work at all (model missing or invalid, no vocabulary). Per-frame trouble
    (zero detections, a ground station that answers garbage) is an empty result, not this."""


@dataclass(frozen=True)
class Instance:
    mask: npt.NDArray[np.bool_]
    label: int
    phrase: str
    score: float
    box_xyxy_px: tuple[float, float, float, float]
    caption: str | None = None

    @property
    def pixels(self) -> int:
        return int(np.count_nonzero(self.mask))


@dataclass(frozen=True)
class Perception:
    """One frame's result. ``timings_ms`` by stage (preprocess, detector, segmenter, postprocess)."""

    frame_seq: int
    t_s: float
    instances: tuple[Instance, ...] = ()
    timings_ms: dict[str, float] = field(default_factory=dict)
    note: str = ""  # why the result is empty when it is (remote failure, no vocabulary, ...)

    def label_image(self, height_px: int, width_px: int) -> npt.NDArray[np.uint16]:
        """HxW map labels (0 = nothing); where masks overlap the higher score wins."""
        index, labels = self.index_image(height_px, width_px)
        return labels.astype(np.uint16)[index]

    def index_image(self, height_px: int, width_px: int) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]:
        """HxW detections: the 1-based position in ``instances`` of the one that covers each pixel
        (0 = none; where masks overlap the higher score wins), and each position's label (entry 0
        is 0). At most the 255 highest-scoring instances."""
        out = np.zeros((height_px, width_px), np.uint8)
        best = sorted(range(len(self.instances)), key=lambda i: -self.instances[i].score)[:MAX_DETECTIONS]
        kept = sorted(best)  # in their order in ``instances``
        labels = np.array([0, *(self.instances[i].label for i in kept)], np.int64)
        for slot in sorted(range(1, len(kept) + 1), key=lambda s: self.instances[kept[s - 1]].score):
            inst = self.instances[kept[slot - 1]]  # the highest score is drawn last
            if inst.mask.shape != (height_px, width_px):
                raise ValueError(f"mask {inst.mask.shape} does not match the frame {height_px}x{width_px}")
            out[inst.mask] = slot
        return out, labels

    def footprint(self) -> list[dict[str, Any]]:
        """What the recorder keeps per instance (the masks themselves go in as the label image)."""
        return [
            {
                "label": i.label,
                "phrase": i.phrase,
                "score": round(i.score, 3),
                "box_xyxy_px": [round(v, 1) for v in i.box_xyxy_px],
                "pixels": i.pixels,
                "caption": i.caption,
            }
            for i in self.instances
        ]


class Perceptor(Protocol):
    """``set_vocabulary`` once per mission (text encoded once); ``perceive`` per frame. Both are
    synchronous and may take tens of milliseconds: callers run them in a worker thread
    (:class:`flight_app.perception.worker.PerceptionWorker`)."""

    name: str

    def set_vocabulary(self, landmarks: Sequence[str]) -> None: ...

    def perceive(self, frame: Frame) -> Perception: ...

    def describe(self) -> dict[str, Any]:
        """What the safety check reports: backend, model files, providers in use, warm-up time."""
        ...

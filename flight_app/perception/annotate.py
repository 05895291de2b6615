"""Pictures of what perception found (pure: numpy and OpenCV drawing, no I/O): each instance's mask
tinted in its label's colour, its box, and "phrase score" above it. ``flight-app perceive`` writes
them so an operator can check the models on real pictures before a flight."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from flight_app.perception.types import Perception

#: RGB colours by label id (1-based), cycling.
COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))


def annotate(rgb: npt.NDArray[np.uint8], perception: Perception, *, alpha: float = 0.4) -> npt.NDArray[np.uint8]:
    """A copy of ``rgb`` (H x W x 3) with every instance drawn."""
    out = rgb.copy()
    for inst in perception.instances:
        tint = np.array(COLOURS[(inst.label - 1) % len(COLOURS)], np.float32)
        region = out[inst.mask].astype(np.float32)
        out[inst.mask] = (region * (1 - alpha) + tint * alpha).astype(np.uint8)
    thickness = max(1, round(min(rgb.shape[:2]) / 300))
    for inst in perception.instances:
        colour = tuple(int(c) for c in COLOURS[(inst.label - 1) % len(COLOURS)])
        x0, y0, x1, y1 = (round(v) for v in inst.box_xyxy_px)
        cv2.rectangle(out, (x0, y0), (x1, y1), colour, thickness)
        text = f"{inst.phrase} {inst.score:.2f}"
        scale = 0.4 * thickness + 0.1
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
        top = max(th + 4, y0)
        cv2.rectangle(out, (x0, top - th - 4), (x0 + tw + 4, top), colour, -1)
        cv2.putText(out, text, (x0 + 2, top - 3), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thickness)
    return np.asarray(out, np.uint8)

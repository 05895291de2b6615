"""How good the landmark map is against a known world: instance precision, recall and label accuracy.

A confirmed landmark is matched to the ground-truth object most of its footprint cells lie on (at
least ``MIN_OVERLAP`` of them; ``what_is_at`` says which object is at a point, with what slack for
pose and depth error the caller chooses). It is **correct** when its phrase names that object's
caption (every word of it in the caption, as the planners read captions) and no earlier landmark
took the object (a second landmark on one building is a duplicate, which breaks "the second
building" as surely as a false one); **mislabelled** when it matched an object its phrase does not
name; **false** when it matched nothing. Recall counts the objects the camera saw (``observed``:
at least a part of them in the map) that some phrase of the vocabulary names, and how many of them
a correct landmark holds. Landmarks whose phrase names no object of the world (a road, a car) are
not judged. Pure.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from flight_app.mapping.instances import Landmark
from flight_app.route import names

MIN_OVERLAP = 0.3


@dataclass(frozen=True)
class MapQuality:
    """Counts over one map (add them up over episodes, then take the ratios)."""

    confirmed: int = 0  # confirmed landmarks judged
    correct: int = 0
    mislabelled: int = 0
    duplicates: int = 0
    false: int = 0
    objects: int = 0  # ground-truth objects observed that the vocabulary names
    found: int = 0  # of them, held by a correct landmark

    def __add__(self, other: MapQuality) -> MapQuality:
        return MapQuality(*(a + b for a, b in zip(asdict(self).values(), asdict(other).values(), strict=True)))

    @property
    def precision(self) -> float | None:
        return self.correct / self.confirmed if self.confirmed else None

    @property
    def recall(self) -> float | None:
        return self.found / self.objects if self.objects else None

    @property
    def label_accuracy(self) -> float | None:
        matched = self.correct + self.mislabelled + self.duplicates
        return (self.correct + self.duplicates) / matched if matched else None

    def as_dict(self) -> dict[str, float | int | None]:
        out: dict[str, float | int | None] = dict(asdict(self))
        for k in ("precision", "recall", "label_accuracy"):
            v = getattr(self, k)
            out[k] = None if v is None else round(v, 3)
        return out


def map_quality(
    landmarks: Sequence[Landmark],
    what_is_at: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.int64]],
    captions: Mapping[int, str],
    observed: Collection[int],
    vocabulary: Sequence[str],
) -> MapQuality:
    """Judge the confirmed ``landmarks``: ``what_is_at`` maps (N, 2) north / east points to the
    key of the object there (0: none); ``captions``: key -> caption of every object that can be
    named; ``observed``: the keys of the objects the camera saw."""
    nameable = [k for k, c in captions.items() if any(names(p, c) for p in vocabulary)]
    judged = [lm for lm in landmarks if lm.confirmed and any(names(lm.phrase, c) for c in captions.values())]
    taken: set[int] = set()
    q = {"correct": 0, "mislabelled": 0, "duplicates": 0, "false": 0}
    # The most certain first: where two claim one object, the better one is the correct one.
    for lm in sorted(judged, key=lambda m: (-m.existence, -m.observations, m.id)):
        keys = what_is_at(lm.cells_ne_m)
        counts = Counter(int(k) for k in keys.tolist() if k in captions)
        best, n = counts.most_common(1)[0] if counts else (0, 0)
        if n < MIN_OVERLAP * max(1, keys.size):
            q["false"] += 1
        elif not names(lm.phrase, captions[best]):
            q["mislabelled"] += 1
        elif best in taken:
            q["duplicates"] += 1
        else:
            taken.add(best)
            q["correct"] += 1
    seen = [k for k in nameable if k in observed]
    return MapQuality(confirmed=len(judged), objects=len(seen), found=sum(k in taken for k in seen), **q)

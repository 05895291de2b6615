"""Landmark matching: does a caption or detected phrase name one of the instruction's landmarks?

The paper keeps a segment when the TF-IDF cosine similarity between a landmark and the segment's
caption reaches 0.8. :class:`TfidfMatcher` is that method, reproducing scikit-learn's
``TfidfVectorizer`` defaults (lower case, tokens of two or more word characters, smoothed idf
``ln((1 + n) / (1 + df)) + 1``, raw term counts, l2 norm) fitted on the pair being compared; it gives
"red building" vs "a red brick building" = 0.709, so at 0.8 it behaves as an exact match on short
phrases. :class:`ContentWordMatcher` is a measured alternative: every content word of the
landmark (singularised) must appear in the phrase. ``flight-app bench matching`` prints precision and
recall of each on a labelled phrase set. Pure Python; no I/O.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence
from typing import Protocol

_TOKEN = re.compile(r"(?u)\b\w\w+\b")
_STOP = frozenset({"the", "an", "of", "with", "and", "on", "in", "at", "by", "near", "to", "some", "small", "big"})


def tokens(text: str) -> list[str]:
    return _TOKEN.findall(text.lower())


def tfidf_cosine(a: str, b: str) -> float:
    """Cosine similarity of the TF-IDF vectors of ``a`` and ``b``, fitted on the two of them."""
    ta, tb = Counter(tokens(a)), Counter(tokens(b))
    if not ta or not tb:
        return 0.0
    n = 2
    idf = {t: math.log((1 + n) / (1 + (t in ta) + (t in tb))) + 1.0 for t in ta.keys() | tb.keys()}
    va = {t: c * idf[t] for t, c in ta.items()}
    vb = {t: c * idf[t] for t, c in tb.items()}
    dot = sum(v * vb.get(t, 0.0) for t, v in va.items())
    return dot / (math.sqrt(sum(v * v for v in va.values())) * math.sqrt(sum(v * v for v in vb.values())))


class Matcher(Protocol):
    name: str
    threshold: float

    def score(self, landmark: str, phrase: str) -> float:
        """Similarity in [0, 1]; a match when it is >= ``threshold``."""
        ...


class TfidfMatcher:
    """The paper's matcher (threshold 0.8 by default)."""

    name = "tfidf"

    def __init__(self, threshold: float = 0.8) -> None:
        self.threshold = threshold

    def score(self, landmark: str, phrase: str) -> float:
        return tfidf_cosine(landmark, phrase)


def _content(text: str) -> set[str]:
    out = set()
    for t in tokens(text):
        if t in _STOP:
            continue
        # crude singular: "cars" -> "car", "buildings" -> "building"
        out.add(t[:-1] if len(t) > 3 and t.endswith("s") and not t.endswith("ss") else t)
    return out


class ContentWordMatcher:
    """Fraction of the landmark's content words found in the phrase (threshold 1.0: all of them)."""

    name = "content-words"

    def __init__(self, threshold: float = 1.0) -> None:
        self.threshold = threshold

    def score(self, landmark: str, phrase: str) -> float:
        want = _content(landmark)
        if not want:
            return 0.0
        return len(want & _content(phrase)) / len(want)


MATCHERS: dict[str, type[TfidfMatcher] | type[ContentWordMatcher]] = {
    "tfidf": TfidfMatcher,
    "content-words": ContentWordMatcher,
}


def make_matcher(name: str, threshold: float | None = None) -> Matcher:
    try:
        cls = MATCHERS[name]
    except KeyError:
        raise ValueError(f"unknown matcher {name!r}; known: {', '.join(MATCHERS)}") from None
    return cls() if threshold is None else cls(threshold)


def best_match(matcher: Matcher, vocabulary: Sequence[str], *phrases: str | None) -> tuple[int, float] | None:
    """(vocabulary index, score) of the best landmark that any of ``phrases`` matches, else None.
    Ties go to the earlier landmark (the instruction's order)."""
    best: tuple[int, float] | None = None
    for i, landmark in enumerate(vocabulary):
        for p in phrases:
            if not p:
                continue
            s = matcher.score(landmark, p)
            if s >= matcher.threshold and (best is None or s > best[1]):
                best = (i, s)
    return best

"""`flight-app bench matching`: precision / recall of each landmark matcher on two labelled sets.

``CASES``: (landmark from an instruction, caption or detected phrase, should they match). Written to
cover what aerial instructions say and what captioners answer: exact names, extra adjectives,
plurals, synonyms, and near misses with the right words for the wrong object.

:func:`generator_cases`: every landmark phrase the shipped v2 suites' instructions say (the
referents' and anchors' spoken forms, "road"), against every caption of the simulated worlds,
labelled with what the generator means by it (:func:`flight_app.route.names`: "white building"
names a "tall white building" too). The content-word matcher implements that rule, so its row
there must be perfect; the set measures how far the others (the paper's TF-IDF) fall from it.
"""

from __future__ import annotations

import time
from typing import Any

from flight_app.perception.matching import MATCHERS, make_matcher

CASES: tuple[tuple[str, str, bool], ...] = (
    ("red building", "red building", True),
    ("red building", "a red brick building", True),
    ("red building", "building with a red roof", False),
    ("red building", "red car", False),
    ("red building", "white building", False),
    ("red brick building", "red brick building", True),
    ("red brick building", "brick building, red", True),
    ("parking lot", "parking lot", True),
    ("parking lot", "a parking lot with cars", True),
    ("parking lot", "car park", True),
    ("parking lot", "lot of trees", False),
    ("road", "asphalt road", True),
    ("road", "road", True),
    ("road", "roads", True),
    ("road", "railway", False),
    ("tall white building", "tall white building", True),
    ("tall white building", "white building", False),
    ("white building", "tall white building", True),
    ("white building", "white car", False),
    ("radio tower", "radio tower", True),
    ("radio tower", "tower", True),
    ("radio tower", "radio", False),
    ("pond", "small pond", True),
    ("pond", "lake", True),
    ("pond", "parking lot", False),
    ("tree", "green tree", True),
    ("trees", "green tree", True),
    ("tree", "street", False),
    ("blue warehouse", "blue warehouse", True),
    ("blue warehouse", "blue car", False),
    ("yellow house", "a small yellow house", True),
    ("yellow house", "yellow car", False),
    ("car", "black car", True),
    ("cars", "red car", True),
    ("car", "car park", False),
    ("intersection", "crossroads", True),
)


def generator_cases() -> tuple[tuple[str, str, bool], ...]:
    """(spoken phrase, world caption, does the generator mean it) for the shipped v2 suites."""
    from flight_app.eval.phrasing import spoken
    from flight_app.eval.tasks import V2_SPLITS, load_suite
    from flight_app.route import FollowRoad, GoTo, names, step_from_dict
    from flight_app.sim.world import generate_world

    words: set[str] = set()
    seeds: set[int] = set()
    for split in V2_SPLITS:
        for episode in load_suite(split)[1]:
            seeds.add(episode.seed)
            for step in map(step_from_dict, episode.program):
                if isinstance(step, GoTo):
                    words |= {w for w in (step.target.caption, step.target.anchor) if w}
                elif isinstance(step, FollowRoad):
                    words.add("road")
    captions = set().union(*(generate_world(seed).captions.values() for seed in sorted(seeds)[:5]))
    return tuple(sorted((spoken(w), c, names(w, c)) for w in words for c in captions))


def evaluate(
    matcher_name: str, threshold: float | None = None, cases: tuple[tuple[str, str, bool], ...] = CASES
) -> dict[str, Any]:
    m = make_matcher(matcher_name, threshold)
    tp = fp = fn = tn = 0
    errors = []
    t0 = time.perf_counter()
    for landmark, phrase, want in cases:
        got = m.score(landmark, phrase) >= m.threshold
        tp += got and want
        fp += got and not want
        fn += want and not got
        tn += not got and not want
        if got != want:
            errors.append(f"{'false match' if got else 'missed'}: {landmark!r} vs {phrase!r}")
    us = (time.perf_counter() - t0) / len(cases) * 1e6
    return {
        "matcher": m.name,
        "threshold": m.threshold,
        "precision": round(tp / (tp + fp), 3) if tp + fp else 0.0,
        "recall": round(tp / (tp + fn), 3) if tp + fn else 0.0,
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
        "us_per_pair": round(us, 1),
        "errors": errors,
    }


def run() -> dict[str, Any]:
    rows = [evaluate(name) for name in MATCHERS]
    rows.append(evaluate("tfidf", 0.7))
    generated = generator_cases()
    gen_rows = [evaluate(name, cases=generated) for name in MATCHERS]
    gen_rows.append(evaluate("tfidf", 0.7, generated))
    return {
        "cases": len(CASES),
        "matchers": rows,
        "generator": {"cases": len(generated), "matchers": gen_rows},
    }


def _rows(matchers: list[dict[str, Any]]) -> list[str]:
    lines = [f"  {'matcher':<15} {'thresh':>6} {'precision':>9} {'recall':>7}   tp  fp  fn  tn  us/pair"]
    for m in matchers:
        lines.append(
            f"  {m['matcher']:<15} {m['threshold']:>6g} {m['precision']:>9.3f} {m['recall']:>7.3f}"
            f"  {m['tp']:>3} {m['fp']:>3} {m['fn']:>3} {m['tn']:>3}  {m['us_per_pair']:>7.1f}"
        )
    return lines


def format_table(r: dict[str, Any]) -> str:
    g = r["generator"]
    return "\n".join(
        [
            f"landmark matching: {r['cases']} labelled (landmark, phrase) pairs",
            *_rows(r["matchers"]),
            f"the v2 suites' landmark phrases against the world's captions ({g['cases']} pairs, generator labels)",
            *_rows(g["matchers"]),
        ]
    )

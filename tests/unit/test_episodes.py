"""The v2 episode generator: followability rules over seeds, determinism, the shipped suites, bad files."""

from __future__ import annotations

import itertools
import json
import math
import re

import pytest

from flight_app.cli import main
from flight_app.eval.episodes import (
    REACH_M,
    SPLITS,
    START_WITHIN_M,
    TEST_FIRST_SEED,
    build_episode,
    generate_split,
)
from flight_app.eval.phrasing import spoken_step
from flight_app.eval.tasks import V2_SPLITS, load_suite, parse_suite, suite_document
from flight_app.planning.rules import parse_instruction
from flight_app.route import GoTo, Pass, program_tags, step_from_dict
from flight_app.sim.world import generate_world


def _length(path):
    return sum(math.dist(a[:2], b[:2]) for a, b in itertools.pairwise(path[1:]))


@pytest.mark.parametrize("split", list(SPLITS))
def test_every_kept_episode_follows_the_rules_over_many_worlds(split):
    generated = generate_split(split, 3, test=False)
    for got in generated.episodes:
        assert got.seed < TEST_FIRST_SEED
        path = got.reference_path_ned_m
        assert all(math.hypot(p[0], p[1]) <= REACH_M + 1e-6 for p in path)
        start = got.start_ned_m
        assert path[0] == start and math.hypot(*start[:2]) <= START_WITHIN_M + 1e-6
        assert any(min(abs(start[0] - r), abs(start[1] - r)) < 1e-6 for r in generate_world(got.seed).road_lines_m)
        assert math.dist(got.goal_ned_m[:2], start[:2]) >= 40.0 and got.goal_ned_m == path[-1]
        lo, hi = SPLITS[split].length_m
        assert lo <= _length(path) <= hi
        steps = [step_from_dict(d) for d in got.program]
        assert got.tags == program_tags(steps, got.start_yaw_deg)
        # The text says the program: the dev parser reads it back step for step.
        assert [s for c in parse_instruction(got.instruction) for s in c.steps] == [spoken_step(s) for s in steps]
        refs = [s.target for s in steps if isinstance(s, (GoTo, Pass))]
        assert len(got.landmark_ids) == len(refs)
        if any(r.ordinal or r.side or r.anchor for r in refs):
            assert got.distractor_ids  # qualified references always come with distractors


def test_the_same_arguments_give_the_same_episode():
    world = generate_world(3)
    assert build_episode("directional", 3, 0, world=world) == build_episode("directional", 3, 0)
    assert suite_document("simple", generate_split("simple", 3).episodes) == suite_document(
        "simple", generate_split("simple", 3).episodes
    )


def test_start_poses_cover_the_circle_and_the_town():
    suite = generate_split("directional", 24, test=False).episodes
    headings = sorted(e.start_yaw_deg for e in suite)
    assert {int(h // 90) for h in headings} == {0, 1, 2, 3}
    starts = {e.start_ned_m[:2] for e in suite}
    quadrants = {(n > 0, e > 0) for n, e in starts if n and e}
    assert len(starts) > 12 and len(quadrants) >= 3  # all over town, not in one corner of it


@pytest.mark.parametrize("split", V2_SPLITS)
def test_the_shipped_suites_are_what_the_generator_makes(split):
    name, shipped = load_suite(split)
    assert name == split and len(shipped) == 50
    assert all(e.seed >= TEST_FIRST_SEED for e in shipped)
    fresh = generate_split(split, 4).episodes
    assert suite_document(split, fresh)["episodes"] == suite_document(split, shipped[:4])["episodes"]
    assert load_suite(f"{split}-mini")[1] == shipped[:10]


def test_splits_test_what_they_say():
    tags = {s: [set(e.tags) for e in load_suite(s)[1]] for s in V2_SPLITS}
    assert all(t & {"ordinal", "side", "relation", "pass"} for t in tags["referential"])
    assert sum("pass" in t for t in tags["referential"]) >= 10
    assert all(t & {"direction", "distance", "road", "altitude"} for t in tags["directional"])
    assert not any(t & {"ordinal", "side", "relation"} for t in tags["directional"])
    paraphrase = load_suite("paraphrase")[1]
    sources = load_suite("directional")[1][:25] + load_suite("referential")[1][:25]
    assert sorted(json.dumps(e.program) for e in paraphrase) == sorted(json.dumps(e.program) for e in sources)
    assert not {e.instruction for e in paraphrase} & {e.instruction for e in sources}
    words = [len(e.instruction.split()) for e in load_suite("complex")[1]]
    assert all(50 <= w <= 90 for w in words)


def test_tasks_writes_the_same_bytes_twice_and_counts_what_it_dropped(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for f in (a, b):
        assert main(["tasks", "--split", "directional", "--episodes", "4", "--dev", "--out", str(f)]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert "dropped:" in capsys.readouterr().out
    doc = json.loads(a.read_text())
    assert doc["schema"] == "flight-app-tasks/2" and doc["generator"]["seeds"] == "dev"
    assert sum(doc["dropped"].values()) >= 0 and len(doc["episodes"]) == 4


def test_v1_suites_still_load():
    split, eps = load_suite("simple-v1")
    assert split == "simple" and len(eps) >= 50 and not eps[0].program and eps[0].start_yaw_deg == 0.0


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda e: e.pop("goal_ned_m"), "episode 0 (directional-0000): missing field 'goal_ned_m'"),
        (lambda e: e.update(seed="7"), "field 'seed' has the wrong type"),
        (lambda e: e.update(goal_ned_m=[1, 2]), "goal_ned_m must be"),
        (lambda e: e.update(program=[{"kind": "warp"}]), "step kind must be one of"),
        (lambda e: e.update(tags=["vibes"]), "unknown ['vibes']"),
    ],
)
def test_a_malformed_suite_names_the_episode_and_the_field(tmp_path, capsys, mutate, message):
    doc = suite_document("directional", load_suite("directional")[1][:1])
    mutate(doc["episodes"][0])
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_suite(doc)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(doc))
    assert main(["eval", "--suite", str(f), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]

"""Route programs: what a reference picks out, tags, (de)serialisation, the parser and the renderer."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from flight_app.eval.phrasing import _T, Phraser, about
from flight_app.metrics import mcnemar_p, wilson_interval
from flight_app.planning.executor import MapMemory
from flight_app.planning.rules import ClauseError, parse_clause, parse_instruction, parse_referent
from flight_app.route import (
    PASS_BEYOND_M,
    PASS_CLEAR_M,
    Candidate,
    Climb,
    Face,
    FollowRoad,
    GoTo,
    Move,
    Pass,
    Referent,
    Stop,
    Turn,
    margin_m,
    pass_points,
    program_tags,
    resolve,
    step_from_dict,
    step_to_dict,
)

# Facing east from the origin: three red buildings ahead (one left, two right), one behind, a pond.
_C = [
    Candidate(1, "red building", (5.0, 30.0)),  # ahead 30 m, 5 m left
    Candidate(2, "red building", (-20.0, 60.0)),  # ahead 60 m, 20 m right
    Candidate(3, "red building", (-3.0, 95.0)),  # ahead 95 m, 3 m right
    Candidate(4, "red building", (0.0, -25.0)),  # behind, the nearest but one
    Candidate(9, "pond", (-30.0, 70.0)),
]
_EAST = 90.0


@pytest.mark.parametrize(
    ("ref", "key"),
    [
        (Referent("red building"), 4),  # plain: the nearest, wherever it is
        (Referent("red building", ordinal=1), 1),  # ordinals count only what is ahead
        (Referent("red building", ordinal=2), 2),
        (Referent("red building", ordinal=3), 3),
        (Referent("red building", side="right"), 2),  # the nearest on the right
        (Referent("red building", side="left"), 1),
        (Referent("red building", ordinal=2, side="right"), 3),
        (Referent("red building", anchor="pond"), 2),
        (Referent("blue building"), None),
        (Referent("red building", ordinal=4), None),
        (Referent("red building", anchor="tower"), None),
    ],
)
def test_a_reference_picks_out_what_its_words_say(ref, key):
    hit = resolve(ref, _C, (0.0, 0.0), _EAST)
    assert (hit.key if hit else None) == key


def test_nearest_to_an_anchor_is_judged_from_its_nearest_part():
    pond = Candidate(9, "small pond", (0.0, 0.0), ((-10.0, 10.0, -40.0, 40.0),))  # 20 m x 80 m
    assert pond.distance_m((0.0, 30.0)) == 0.0 and pond.distance_m((25.0, 50.0)) == pytest.approx(math.hypot(15, 10))
    by_shore = Candidate(1, "red building", (25.0, 35.0))  # 15 m from the shore, 43 m from the middle
    by_middle = Candidate(2, "red building", (-30.0, 0.0))  # 20 m from the shore, 30 m from the middle
    assert resolve(Referent("red building", anchor="pond"), [by_shore, by_middle, pond], (0.0, 0.0), 0.0) == by_shore
    no_footprint = Candidate(9, "small pond", (0.0, 0.0))
    assert no_footprint.distance_m((3.0, 4.0)) == 5.0


def test_the_executor_knows_which_ground_it_has_looked_at():
    m = MapMemory()
    m._look((0.0, 0.0), 0.0)  # facing north
    ahead = [(n, e) for n in range(15, 50, 5) for e in range(-5, 6, 5)]
    assert m.viewed_share(ahead, 0.0) == 1.0
    assert m.viewed_share([(-30.0, 0.0)], 0.0) == 0.0  # behind
    assert 0.0 < m.viewed_share([(30.0, 0.0)], 45.0) < 0.5  # the ground round a point ahead: its near side


def test_the_margin_is_the_gap_to_the_nearest_rival():
    assert margin_m(Referent("red building", ordinal=2), _C, (0.0, 0.0), _EAST) == pytest.approx(30.0, abs=1.0)
    assert margin_m(Referent("pond"), _C, (0.0, 0.0), _EAST) == float("inf")
    assert margin_m(Referent("red building", ordinal=9), _C, (0.0, 0.0), _EAST) == 0.0


def test_steps_round_trip_and_bad_ones_name_the_problem():
    steps = [
        Turn(-90.0),
        Move(40.0),
        Climb(10.0),
        FollowRoad("left", 2),
        GoTo(Referent("house", 2, "left", "pond")),
        Face(225.0),
        Pass(Referent("pond"), "right"),
        Stop("land"),
    ]
    assert [step_from_dict(step_to_dict(s)) for s in steps] == steps
    with pytest.raises(ValueError, match="step kind"):
        step_from_dict({"kind": "teleport"})
    with pytest.raises(ValueError, match="move"):
        step_from_dict({"kind": "move", "metres": 3})
    with pytest.raises(ValueError, match="caption"):
        step_from_dict({"kind": "goto", "target": "the house"})
    with pytest.raises(ValueError, match="pass"):
        step_from_dict({"kind": "pass", "target": {"caption": "pond"}})  # on which side?


def test_a_pass_goes_beside_the_footprint_on_the_far_side_from_the_one_named_and_on_beyond_it():
    box = [(40.0, -5.0), (40.0, 5.0), (60.0, -5.0), (60.0, 5.0)]  # 20 m deep, 10 m wide, due north
    beside, beyond = pass_points((0.0, 0.0), box, "left")  # the box on your left: you fly east of it
    assert beside == pytest.approx((50.0, 5.0 + PASS_CLEAR_M))
    assert beyond == pytest.approx((60.0 + PASS_BEYOND_M, 5.0 + PASS_CLEAR_M))
    beside, beyond = pass_points((0.0, 0.0), box, "right")
    assert beside[1] == pytest.approx(-5.0 - PASS_CLEAR_M) and beyond[0] == pytest.approx(60.0 + PASS_BEYOND_M)
    # Flying west at it, the box on your left (south) puts you north of it.
    beside, _ = pass_points((50.0, 100.0), box, "left")
    assert beside == pytest.approx((60.0 + PASS_CLEAR_M, 0.0))


def test_tags_say_which_language_a_program_uses():
    prog = [FollowRoad("ahead", 2), GoTo(Referent("house", ordinal=2)), Stop("hover")]
    assert program_tags(prog, 0.0) == ("direction", "road", "count", "ordinal", "stop")
    assert "heading" in program_tags(prog, 135.0)
    assert "heading" not in program_tags([GoTo(Referent("house")), Stop("land")], 135.0)


# ---------------------------------------------------------------- the parser on a labelled phrase set
_LABELLED = [
    ("turn left", [Turn(-90.0)]),
    ("make a right turn", [Turn(90.0)]),
    ("turn 45 degrees to the left", [Turn(-45.0)]),
    ("turn around", [Turn(180.0)]),
    ("fly straight ahead for about 40 meters", [Move(40.0)]),
    ("continue about 55 m", [Move(55.0)]),
    ("climb about 10 meters", [Climb(10.0)]),
    ("go down about 5 m", [Climb(-5.0)]),
    ("follow the road on your left to the second intersection", [FollowRoad("left", 2)]),
    ("take the road ahead of you and stop at the first intersection", [FollowRoad("ahead", 1)]),
    ("fly to the red brick building", [GoTo(Referent("red brick building"))]),
    ("head for the second yellow house on your left", [GoTo(Referent("yellow house", 2, "left"))]),
    ("go to the white building next to the parking lot", [GoTo(Referent("white building", anchor="parking lot"))]),
    ("land next to the pond", [GoTo(Referent("pond")), Stop("land")]),
    ("stop in front of the first grey office building", [GoTo(Referent("grey office building", 1)), Stop("hover")]),
    ("land there", [Stop("land")]),
    ("hover there", [Stop("hover")]),
]


@pytest.mark.parametrize(("clause", "steps"), _LABELLED)
def test_the_parser_reads_each_kind_of_clause(clause, steps):
    assert list(parse_clause(clause)) == steps


def test_clauses_split_at_then_but_next_to_stays_inside():
    parsed = parse_instruction("Fly to the yellow house next to the parking lot, then land. Next, hover.")
    assert [c.text for c in parsed] == ["Fly to the yellow house next to the parking lot", "land", "hover"]
    assert parse_referent("the first red brick building") == Referent("red brick building", ordinal=1)


def test_an_unreadable_clause_is_named():
    with pytest.raises(ClauseError, match="circle the stadium twice") as exc:
        parse_instruction("Turn left. Then circle the stadium twice.")
    assert exc.value.clause == "circle the stadium twice"


# ---------------------------------------------------------------- the renderer
def test_distances_are_said_about_a_round_number_within_15_percent():
    for d in np.linspace(20.0, 95.0, 76):
        assert abs(about(d) - d) <= 0.15 * d and about(d) % 5 == 0


def test_the_held_out_templates_share_no_wording_with_the_dev_ones():
    dev = {t for options in _T["dev"].values() for t in options}
    heldout = {t for options in _T["heldout"].values() for t in options}
    assert not dev & heldout
    verbs = {re.sub(r"\{.*?\}", "", t).split()[0] for t in heldout if t[0].isalpha()}
    assert verbs - {re.sub(r"\{.*?\}", "", t).split()[0] for t in dev if t[0].isalpha()}


def test_a_rendered_program_parses_back_with_the_dev_templates():
    prog = [Turn(90.0), Move(40.0), GoTo(Referent("yellow house", ordinal=2)), Stop("land")]
    for seed in range(20):
        text = Phraser("dev", np.random.default_rng(seed)).instruction(prog)
        assert [s for c in parse_instruction(text) for s in c.steps] == prog, text


# ---------------------------------------------------------------- intervals
def test_wilson_intervals_stay_inside_zero_and_one():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-3)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-3)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_mcnemar_counts_only_the_discordant_episodes():
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(6, 0) == pytest.approx(0.03125)
    assert mcnemar_p(3, 3) == 1.0

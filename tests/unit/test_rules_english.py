"""The rules parser on English as people write directions, not as the generator's templates do.

Every instruction here was written by hand, in the words a pilot, a passer-by or a mission brief
would use, and none comes from ``flight_app/eval/phrasing.py``; the expected program is what a
person would fly. The last group is what the parser must refuse (and name) rather than guess.
"""

from __future__ import annotations

import pytest

from flight_app.eval.phrasing import spoken_step
from flight_app.eval.tasks import load_suite
from flight_app.planning.rules import ClauseError, clauses, normalise, parse_instruction
from flight_app.route import Climb, Face, FollowRoad, GoTo, Move, Pass, Referent, Stop, Turn, step_from_dict


def R(caption, ordinal=None, side=None, anchor=None):
    return Referent(caption, ordinal=ordinal, side=side, anchor=anchor)


_ENGLISH = [
    # distances and turns
    ("Take off, fly forward 30 meters and land.", [Move(30.0), Stop("land")]),
    (
        "Go straight for roughly forty metres, then turn right and fly another thirty metres before stopping.",
        [Move(40.0), Turn(90.0), Move(30.0), Stop("hover")],
    ),
    ("Turn to your left and go about 25 m.", [Turn(-90.0), Move(25.0)]),
    ("Rotate 45° to the right, then proceed 60 m.", [Turn(45.0), Move(60.0)]),
    ("Veer slightly left and continue for 35 metres.", [Turn(-45.0), Move(35.0)]),
    ("Turn right by 90 degrees.", [Turn(90.0)]),
    ("Turn 45 degrees clockwise, then 45 degrees anticlockwise.", [Turn(45.0), Turn(-45.0)]),
    ("Do a U-turn and fly fifty meters, then land.", [Turn(180.0), Move(50.0), Stop("land")]),
    ("Turn around.", [Turn(180.0)]),
    ("Make a sharp right and keep going for 20 m.", [Turn(90.0), Move(20.0)]),
    ("Hang a left, then fly 15 meters.", [Turn(-90.0), Move(15.0)]),
    ("Fly 40 meters to your left.", [Turn(-90.0), Move(40.0)]),
    ("Go left 30 m.", [Turn(-90.0), Move(30.0)]),
    ("Move ahead about a hundred meters and then set down.", [Move(100.0), Stop("land")]),
    ("Travel approximately 35 m straight ahead, bear right and go on for 45 m.", [Move(35.0), Turn(45.0), Move(45.0)]),
    ("Continue straight on for about fifty-five meters.", [Move(55.0)]),
    ("Keep going for another 20 m and then hover.", [Move(20.0), Stop("hover")]),
    ("Fly ~25m forward.", [Move(25.0)]),
    ("Go forward one hundred and twenty metres.", [Move(120.0)]),
    ("Fly 100 feet forward.", [Move(30.5)]),
    ("After 30 m, turn left.", [Move(30.0), Turn(-90.0)]),
    ("Now, please fly forward 20 meters.", [Move(20.0)]),
    # altitude
    ("Ascend 10 meters, then move forward 20 meters and hover.", [Climb(10.0), Move(20.0), Stop("hover")]),
    ("Drop down by 5 m and land.", [Climb(-5.0), Stop("land")]),
    ("Gain about fifteen meters of altitude.", [Climb(15.0)]),
    ("Lose 5 metres of height, then hold position.", [Climb(-5.0), Stop("hover")]),
    ("Climb 20 m higher, then fly 80 m forward.", [Climb(20.0), Move(80.0)]),
    ("Rise 8 m.", [Climb(8.0)]),
    ("Bank right, fly 30 m, then descend 5 m and land.", [Turn(90.0), Move(30.0), Climb(-5.0), Stop("land")]),
    ("Fly forward 40 m, come down and land.", [Move(40.0), Stop("land")]),
    # roads and intersections
    (
        "Follow the road ahead until you reach the second intersection, then land.",
        [FollowRoad("ahead", 2), Stop("land")],
    ),
    (
        "Fly down the street on your right to the next junction and hover there.",
        [FollowRoad("right", 1), Stop("hover")],
    ),
    ("Take the road to your left as far as the first crossroads.", [FollowRoad("left", 1)]),
    (
        "Fly along the road in front of you and turn left at the second intersection.",
        [FollowRoad("ahead", 2), Turn(-90.0)],
    ),
    ("At the first intersection, turn right.", [FollowRoad("ahead", 1), Turn(90.0)]),
    ("Hang a left at the next intersection and land.", [FollowRoad("ahead", 1), Turn(-90.0), Stop("land")]),
    ("Turn left onto the road and follow it to the 2nd junction.", [FollowRoad("left", 2)]),
    ("Take the road behind you and stop at the third intersection.", [FollowRoad("behind", 3)]),
    (
        "Follow the road. At the second junction turn right and fly 40 m.",
        [FollowRoad("ahead", 2), Turn(90.0), Move(40.0)],
    ),
    ("Follow the road on your right for 80 metres.", [Turn(90.0), Move(80.0)]),
    ("Fly down the road, turning right at the first intersection.", [FollowRoad("ahead", 1), Turn(90.0)]),
    # referents
    ("Fly to the red brick building.", [GoTo(R("red brick building"))]),
    ("Head over to the blue warehouse and land next to it.", [GoTo(R("blue warehouse")), Stop("land")]),
    (
        "Go to the second yellow house on your left and land in front of it.",
        [GoTo(R("yellow house", 2, "left")), Stop("land")],
    ),
    (
        "Make your way towards the white car parked next to the pond, then hover above it.",
        [GoTo(R("white car", anchor="pond")), Stop("hover")],
    ),
    (
        "Approach the grey office building that is closest to the parking lot and touch down.",
        [GoTo(R("grey office building", anchor="parking lot")), Stop("land")],
    ),
    ("Fly towards the radio tower.", [GoTo(R("radio tower"))]),
    ("Land on the parking lot.", [GoTo(R("parking lot")), Stop("land")]),
    ("Hover over the pond.", [GoTo(R("pond")), Stop("hover")]),
    ("Stop by the third red car.", [GoTo(R("red car", 3)), Stop("hover")]),
    (
        "Fly to the first white building on the right-hand side and stop.",
        [GoTo(R("white building", 1, "right")), Stop("hover")],
    ),
    ("Please take off and head toward the black car to your right.", [GoTo(R("black car", side="right"))]),
    ("Turn around and fly to the yellow house.", [Turn(180.0), GoTo(R("yellow house"))]),
    ("Fly to the house next to the pond and land there.", [GoTo(R("house", anchor="pond")), Stop("land")]),
    ("Find the radio tower and hover next to it.", [GoTo(R("radio tower")), Stop("hover")]),
    (
        "Fly over to the white building beside the parking lot, then land.",
        [GoTo(R("white building", anchor="parking lot")), Stop("land")],
    ),
    (
        "Head for the grey office building, then the yellow house, and land.",
        [GoTo(R("grey office building")), GoTo(R("yellow house")), Stop("land")],
    ),
    (
        "Fly to the blue warehouse, then to the red car next to it.",
        [GoTo(R("blue warehouse")), GoTo(R("red car", anchor="blue warehouse"))],
    ),
    (
        "Fly forward until you reach the red brick building and land in front of it.",
        [GoTo(R("red brick building")), Stop("land")],
    ),
    (
        "Go to the yellow house on your left, the one next to the parking lot.",
        [GoTo(R("yellow house", side="left", anchor="parking lot"))],
    ),
    ("Fly to the second one on your left.", None),  # nothing named before: refused (below)
    ("Go to the red car, then the second one on your right.", [GoTo(R("red car")), GoTo(R("red car", 2, "right"))]),
    ("Land behind the yellow house.", [GoTo(R("yellow house")), Stop("land")]),
    ("Hold position by the white car to your left.", [GoTo(R("white car", side="left")), Stop("hover")]),
    ("Stop at the red brick building and land.", [GoTo(R("red brick building")), Stop("land")]),
    ("Fly to the next black car.", [GoTo(R("black car", 1))]),
    # stops
    ("Land.", [Stop("land")]),
    ("Touch down here.", [Stop("land")]),
    ("Hover in place.", [Stop("hover")]),
    ("Wait there.", [Stop("hover")]),
    # passing
    ("Fly past the pond on your left and land.", [Pass(R("pond"), "left"), Stop("land")]),
    (
        "Go past the white building, keeping it on your right, then turn left.",
        [Pass(R("white building"), "right"), Turn(-90.0)],
    ),
    ("Pass the second red car so that it is on your left.", [Pass(R("red car", 2), "left")]),
    # compass headings
    ("Fly 50 m north.", [Face(0.0), Move(50.0)]),
    ("Head east.", [Face(90.0)]),
    ("Turn to face south-west and fly 30 m.", [Face(225.0), Move(30.0)]),
    ("Follow the road west to the second intersection.", [Face(270.0), FollowRoad("ahead", 2)]),
    # the realistic instructions (#23), each read as a person means it
    (
        "Fly straight ahead for about 40 meters, then turn right and fly 30 meters and stop",
        [Move(40.0), Turn(90.0), Move(30.0), Stop("hover")],
    ),
    ("fly north along the road for about 80 meters and land on the road", [Face(0.0), Move(80.0), Stop("land")]),
    ("fly past the first red brick building and stop at the second", [GoTo(R("red brick building", 2)), Stop("hover")]),
    ("fly to the yellow house next to the parking lot", [GoTo(R("yellow house", anchor="parking lot"))]),
    # the lot, as one brief
    (
        "Take off. Fly along the road on your right until the 2nd intersection. Turn left. Fly about sixty "
        "meters. Land near the red car.",
        [FollowRoad("right", 2), Turn(-90.0), Move(60.0), GoTo(R("red car")), Stop("land")],
    ),
    (
        "Climb ten metres and turn half left; after that head for the tall white building on your right, "
        "and finally set down next to it.",
        [Climb(10.0), Turn(-45.0), GoTo(R("tall white building", side="right")), Stop("land")],
    ),
    # a second hand-written set: roads counted on, passing by "keeping it on your side", parts of
    # an object, bare headings the next clause ends, and the first right / next left
    (
        "Take off and fly straight ahead until you reach the first intersection, then turn left and land "
        "next to the blue warehouse.",
        [FollowRoad("ahead", 1), Turn(-90.0), GoTo(R("blue warehouse")), Stop("land")],
    ),
    (
        "Go up about 10 meters, then fly towards the radio tower and stop right above it.",
        [Climb(10.0), GoTo(R("radio tower")), Stop("hover")],
    ),
    (
        "Head down the road in front of you. At the second crossroads make a right and keep going for about 50 "
        "meters before landing.",
        [FollowRoad("ahead", 2), Turn(90.0), Move(50.0), Stop("land")],
    ),
    (
        "Fly forward roughly 60 m, turn around and come back 30 m, then hover.",
        [Move(60.0), Turn(180.0), Move(30.0), Stop("hover")],
    ),
    (
        "Continue straight along this road past two intersections and stop at the third one.",
        [FollowRoad("ahead", 2), FollowRoad("ahead", 1), Stop("hover")],
    ),
    (
        "Continue down this street past the first intersection and land at the second.",
        [FollowRoad("ahead", 1), FollowRoad("ahead", 1), Stop("land")],
    ),
    (
        "Fly towards the pond, keep it on your right as you pass it, then land on the parking lot.",
        [Pass(R("pond"), "right"), GoTo(R("parking lot")), Stop("land")],
    ),
    (
        "Follow the road until you see the radio tower, then fly to it and hover.",
        [GoTo(R("radio tower")), GoTo(R("radio tower")), Stop("hover")],
    ),
    (
        "Go straight ahead, pass the grey office building on your left, and stop at the next intersection.",
        [Pass(R("grey office building"), "left"), FollowRoad("ahead", 1), Stop("hover")],
    ),
    ("Fly forward and stop when you reach the first intersection.", [FollowRoad("ahead", 1), Stop("hover")]),
    ("Ascend to a safe height, head for the radio tower and land near it.", [GoTo(R("radio tower")), Stop("land")]),
    (
        "Head over to the red brick building across the road and hover in front of it.",
        [GoTo(R("red brick building")), Stop("hover")],
    ),
    (
        "Fly toward the white building and land on its roof.",
        [GoTo(R("white building")), GoTo(R("white building")), Stop("land")],
    ),
    ("Fly to the house on the corner and land in its driveway.", [GoTo(R("house")), GoTo(R("house")), Stop("land")]),
    ("Turn back and fly to the white car behind you.", [Turn(180.0), GoTo(R("white car"))]),
    (
        "After taking off, turn to your left and follow the road to the second intersection, where you should land.",
        [Turn(-90.0), FollowRoad("ahead", 2), Stop("land")],
    ),
    (
        "Head toward the grey office building, then take the next left and land after about 30 meters.",
        [GoTo(R("grey office building")), FollowRoad("ahead", 1), Turn(-90.0), Move(30.0), Stop("land")],
    ),
    (
        "Take the first right and follow that road for 100 m, then land.",
        [FollowRoad("ahead", 1), Turn(90.0), Move(100.0), Stop("land")],
    ),
    ("Once you're in the air, turn 180 degrees and go forward 70 m.", [Turn(180.0), Move(70.0)]),
    (
        "Fly to the white building that is next to the red brick building and land on the road in front of it.",
        [GoTo(R("white building", anchor="red brick building")), GoTo(R("white building")), Stop("land")],
    ),
    ("Land on the road next to the parking lot.", [GoTo(R("parking lot")), Stop("land")]),
    (
        "Turn right and follow the street until you come to a junction, then go left and land next to the white car.",
        [Turn(90.0), FollowRoad("ahead", 1), Turn(-90.0), GoTo(R("white car")), Stop("land")],
    ),
    (
        "Fly 50 meters, turn right, fly 50 meters, turn right again, fly 50 meters and land.",
        [Move(50.0), Turn(90.0), Move(50.0), Turn(90.0), Move(50.0), Stop("land")],
    ),
    # a third set, read once the second was: what it still needed were elliptic turns, "that is
    # parked beside", "the left side of the road", "until you are above" and passing a crossing
    (
        "Take a right at the first intersection and then a left at the next one.",
        [FollowRoad("ahead", 1), Turn(90.0), FollowRoad("ahead", 1), Turn(-90.0)],
    ),
    (
        "Go to the black car that is parked beside the white building, then land.",
        [GoTo(R("black car", anchor="white building")), Stop("land")],
    ),
    ("Fly to the second red brick building on the left side of the road.", [GoTo(R("red brick building", 2, "left"))]),
    (
        "Keep going straight past the intersection and land next to the first tree on your right.",
        [FollowRoad("ahead", 1), GoTo(R("tree", 1, "right")), Stop("land")],
    ),
    (
        "Head east along the road until the second intersection, turn north and fly 40 meters.",
        [Face(90.0), FollowRoad("ahead", 2), Face(0.0), Move(40.0)],
    ),
    (
        "Pass the white building on your left, then turn right at the next junction and land by the red car.",
        [Pass(R("white building"), "left"), FollowRoad("ahead", 1), Turn(90.0), GoTo(R("red car")), Stop("land")],
    ),
    ("Go forward until you see a red car, then hover above it.", [GoTo(R("red car")), Stop("hover")]),
    ("Fly to the yellow house which is behind the blue warehouse.", [GoTo(R("yellow house", anchor="blue warehouse"))]),
    (
        "Turn left 45 degrees, fly 25 metres, turn right 45 degrees and fly another 25 metres.",
        [Turn(-45.0), Move(25.0), Turn(45.0), Move(25.0)],
    ),
]


@pytest.mark.parametrize(("text", "steps"), [c for c in _ENGLISH if c[1] is not None])
def test_the_parser_reads_english_as_people_write_it(text, steps):
    assert [s for c in parse_instruction(text) for s in c.steps] == steps


_REFUSED = [
    ("Fly to the house north of the pond.", "Fly to the house north of the pond"),
    ("Fly past the red car.", "Fly past the red car"),
    ("Turn left. Then circle the radio tower twice.", "circle the radio tower twice"),
    ("Fly past the blue warehouse and land.", "Fly past the blue warehouse"),
    ("Climb to an altitude of 30 meters.", "Climb to an altitude of 30 meters"),
    ("Follow the road.", "Follow the road"),
    ("Fly to the second one on your left.", "Fly to the second one on your left"),
    ("Fly straight ahead.", "Fly straight ahead"),
    ("Do a barrel roll.", "Do a barrel roll"),
    ("Climb 10 m and fly towards the tallest building you can see.", "fly towards the tallest building you can see"),
    ("Fly back to where you started.", "Fly back to where you started"),
    ("Head to the pond, fly around it and land on the far side.", "fly around it"),
    ("Approach the radio tower from the south and hover.", "Approach the radio tower from the south"),
    ("Go straight on.", "Go straight on"),
    ("Fly to the pond and keep going.", "keep going"),
    ("Fly forward 30 m, make a U-turn, and land at the starting point.", "land at the starting point"),
    ("Fly straight until the road ends, then land.", "Fly straight until the road ends"),
    ("Go straight until you are above the pond and descend.", "descend"),
]


@pytest.mark.parametrize(("text", "clause"), _REFUSED)
def test_what_it_cannot_fly_it_names_and_never_guesses(text, clause):
    with pytest.raises(ClauseError) as exc:
        parse_instruction(text)
    assert exc.value.clause == clause


# Test episodes re-worded by hand, in three sets each written before the parser saw it (set 1: 8 of
# 12 flew to the goal at first contact, set 2: 6, set 3: 9): each must parse to the episode's own
# program (captions as spoken), or, where the wording merges steps, to the listed equivalent.
_REWORDED = {
    "directional-0000": (
        "Bear right a little and fly roughly fifty-five metres, then angle 45 degrees left and go on for "
        "another 25 or so. Climb ten metres and hold there."
    ),
    "directional-0001": (
        "Swing left, fly about 40 m, turn a further 45 degrees left and fly 30 metres. Gain ten metres of"
        " height and hover."
    ),
    "directional-0002": (
        "Turn right and fly sixty metres. Go up 10 m, then turn left and fly 30 m more before you land."
    ),
    "directional-0003": "Turn right, fly 35 m, turn right again and fly about 50 metres, then touch down.",
    "referential-0000": (
        "Head over to the red brick building first. From there go to the parking lot beside the pond and "
        "set down on it."
    ),
    "referential-0001": "Go to the parking lot, then land in front of the white building that's next to it.",
    "referential-0002": "Stop in front of the red brick building that is on your right-hand side.",
    "referential-0003": "Fly past the pond, keeping it on your right, and stop once you're beyond it.",
    "simple-0000": "Lift off and make your way to the white building.",
    "simple-0001": "Fly to the second parking lot and hover over it.",
    "complex-0000": (
        "Fly over to the grey office building and climb about 10 metres. Turn right and fly 70 m, turn "
        "left and fly another 70 m, then turn right once more and go about 45 m. Stop there."
    ),
    "complex-0001": (
        "Go to the tall white building and gain 10 m. Hang a left and fly 60 metres, take another left "
        "and fly 50, then veer right and fly about 70 metres. Hover at the end."
    ),
    "directional-0004": (
        "Turn slightly right and fly thirty metres. Climb by ten, then carry on for sixty metres and hover."
    ),
    "directional-0005": "Go left and fly 50 metres, then go right and fly 40 more. Land.",
    "directional-0006": (
        "Fly down the road ahead until the first crossing and turn left there. Fly about 35 metres, rise "
        "10 metres and stop."
    ),
    "referential-0004": (
        "First go to the radio tower. Next, the yellow house beside the red brick building - hover over it."
    ),
    "referential-0005": "Fly to the grey office building, then on to the red brick building closest to it, and stop.",
    "referential-0006": "Touch down in front of the red brick building to your left.",
    "referential-0007": "Fly by the grey office building so that it stays on your left, then land.",
    "simple-0002": "Follow this road to the first junction and wait there.",
    "simple-0003": "Turn right and fly straight for about ninety metres.",
    "simple-0004": "Please head to the blue warehouse.",
    "complex-0002": (
        "Turn onto the road to your right and go to the first intersection. Turn right, fly 35 m and "
        "climb ten metres. Turn right again and fly 70 metres, then turn left and fly another 70 before "
        "landing."
    ),
    "complex-0003": (
        "Fly to the radio tower and climb about ten metres. Turn right and go 60 metres, then left for 35"
        " metres, then left again for 60 metres, and hover."
    ),
    "directional-0007": "Hang a right and fly about 75 metres in total, then climb 10 m and put it down.",
    "directional-0008": "Turn to your right and fly straight for roughly 165 metres, then land.",
    "directional-0009": "Turn left and fly 60 m. Turn right and fly 50 m, then set down.",
    "referential-0008": "Fly over to the blue warehouse that's on your left and hover there.",
    "referential-0009": (
        "Go to the tall white building first, then stop at whichever blue warehouse is closest to the pond."
    ),
    "referential-0010": "Hover in front of the blue warehouse on the left.",
    "referential-0011": "Pass the parking lot, keeping it to your right, and stop.",
    "simple-0005": "Head to the second of the grey office buildings and hover there.",
    "simple-0006": "Take the road on your left up to the first junction, and land.",
    "simple-0007": "Veer 45 degrees to the left and keep going for about 45 metres.",
    "complex-0004": (
        "Go along the road ahead to the first intersection, then turn around and fly back 70 metres. Turn"
        " left and fly 70 metres, bear left and fly 70 more, then turn right and fly about 45 metres and "
        "stop."
    ),
    "complex-0005": (
        "Follow the road in front of you to the first crossroads, then fly to the grey office building "
        "and climb 10 metres. Turn right and fly 70 m, turn around and fly 55 m back, and hover."
    ),
}
_REWORDED_EQUIVALENT = {
    # "about 75 metres in total" / "roughly 165 metres": the episode's moves, summed
    "directional-0007": [Turn(90.0), Move(75.0), Climb(10.0), Stop("land")],
    "directional-0008": [Turn(90.0), Move(165.0), Stop("land")],
}


@pytest.mark.parametrize("name", sorted(_REWORDED))
def test_episodes_reworded_by_hand_parse_to_their_own_programs(name):
    split = name.rsplit("-", 1)[0]
    episode = next(e for e in load_suite(split)[1] if e.name == name)
    want = _REWORDED_EQUIVALENT.get(name) or [spoken_step(step_from_dict(d)) for d in episode.program]
    assert [s for c in parse_instruction(_REWORDED[name]) for s in c.steps] == want


def test_numbers_units_and_hedges_are_normalised():
    assert normalise("Fly about forty-five metres") == "fly 45 m"
    assert normalise("go a hundred and twenty meters") == "go 120 m"
    assert normalise("Climb 30 ft") == "climb 9.1 m"
    assert normalise("rotate 90° right") == "rotate 90 degrees right"
    assert normalise("the second one") == "the second one"  # "one" is a number only before a unit


def test_clauses_are_cut_before_verbs_but_not_inside_a_referent():
    assert clauses("Turn left and fly 30 m, then land next to the white car by the pond.") == [
        "Turn left",
        "fly 30 m",
        "land next to the white car by the pond",
    ]

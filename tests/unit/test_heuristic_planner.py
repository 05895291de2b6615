"""Built-in planners: the heuristic drives a scripted scene to the goal; baselines are seeded."""

import math

import pytest

from flight_app.mapping import SemanticMap
from flight_app.planning.baselines import AERIALVLN_ACTIONS, RandomPlanner, SamplingPlanner, ScriptedPlanner
from flight_app.planning.heuristic import HeuristicPlanner
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import HistoryEntry
from flight_app.safety.actions import Action
from tests.unit.planning_helpers import landmark, request


def _apply(action: Action, pos, heading):
    """A perfect vehicle: body-relative moves and turns."""
    n, e, d = pos
    v = action.value or 0.0
    if action.kind in ("turn_left", "turn_right"):
        return pos, (heading + (v if action.kind == "turn_right" else -v)) % 360.0
    if action.kind in ("up", "down"):
        return (n, e, d - v if action.kind == "up" else d + v), heading
    offset = {"forward": 0.0, "right": 90.0, "back": 180.0, "left": 270.0}.get(action.kind)
    if offset is None:
        return pos, heading
    rad = math.radians(heading + offset)
    return (n + v * math.cos(rad), e + v * math.sin(rad), d), heading


async def _fly(planner, m, plan, reveal=None, max_steps=60):
    pos, heading, history = (0.0, 0.0, -10.0), 0.0, []
    for step in range(max_steps):
        if reveal is not None:
            reveal(m, pos)
        m.mark_visited(pos)
        result = await planner.next_action(request(m, plan, pos, heading, step, history))
        plan = result.plan
        if result.stop:
            return pos, plan, step
        pos, heading = _apply(result.action, pos, heading)
        history.append(HistoryEntry(step, str(result.action), "accepted", position_ned_m=pos))
    raise AssertionError("did not finish")


async def test_heuristic_reaches_a_landmark_ahead_left():
    m = SemanticMap()
    plan = rule_based_plan("fly to the red building")
    landmark(m, 35.0, -30.0, plan.label_of("red building"))
    pos, plan, steps = await _fly(HeuristicPlanner(), m, plan)
    assert plan.done and steps < 10
    assert math.hypot(pos[0] - 35.0, pos[1] + 30.0) <= 12.0


async def test_heuristic_explores_until_it_sees_the_landmark_then_does_the_next_subgoal():
    plan = rule_based_plan("go to the red building, then go to the white car")
    red, car = plan.label_of("red building"), plan.label_of("white car")
    seen: set[int] = set()

    def reveal(m, pos):  # a 40 m "camera": landmarks enter the map once close enough
        for label, (n, e) in ((red, (-60.0, 70.0)), (car, (-20.0, 120.0))):
            if label not in seen and math.hypot(pos[0] - n, pos[1] - e) < 40.0:
                landmark(m, n, e, label)
                seen.add(label)

    pos, plan, _steps = await _fly(HeuristicPlanner(), SemanticMap(), plan, reveal=reveal, max_steps=120)
    assert plan.done and seen == {red, car}
    assert math.hypot(pos[0] + 20.0, pos[1] - 120.0) <= 12.0


async def test_heuristic_turns_after_a_rejected_move():
    plan = rule_based_plan("find the red building")
    m = SemanticMap()
    hist = [HistoryEntry(0, "forward 15", "rejected", "geofence")]
    r = await HeuristicPlanner().next_action(request(m, plan, history=hist))
    assert r.action == Action(kind="turn_right", value=90.0)


async def test_baselines_are_seeded_and_stay_in_the_vocabulary():
    plan = rule_based_plan("fly to the red building")
    req = request(SemanticMap(), plan)
    a = [str((await RandomPlanner(seed=3).next_action(req)).action) for _ in range(1)]
    p1, p2 = SamplingPlanner(seed=5), SamplingPlanner(seed=5)
    seq1 = [str((await p1.next_action(req)).action) for _ in range(30)]
    seq2 = [str((await p2.next_action(req)).action) for _ in range(30)]
    assert seq1 == seq2 and a
    allowed = {str(x) for x in AERIALVLN_ACTIONS.values()}
    assert set(seq1) <= allowed and seq1.count("forward 5") > 5
    with pytest.raises(ValueError):
        SamplingPlanner({"teleport": 1.0})


async def test_scripted_planner_then_stops():
    plan = rule_based_plan("x")
    s = ScriptedPlanner([Action(kind="up", value=2.0)])
    req = request(SemanticMap(), plan)
    assert (await s.next_action(req)).action == Action(kind="up", value=2.0)
    last = await s.next_action(req)
    assert last.stop and last.action == Action(kind="hover")

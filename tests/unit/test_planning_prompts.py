"""Sub-goal splitting, prompt contents and the three spatial formats."""

import re

import numpy as np
import pytest

from flight_app.bench.prompt import shared_prefix
from flight_app.mapping import SemanticMap, estimate_tokens
from flight_app.mapping.stmr import sparse_text
from flight_app.planning.prompts import (
    PROMPT_VERSION,
    history_blocks,
    navigator_messages,
    prompt_version,
    render_metric,
    render_topo,
)
from flight_app.planning.subgoals import plan_from_reply, rule_based_plan
from flight_app.planning.types import HistoryEntry
from tests.unit.planning_helpers import PLAN, landmark, request


def test_rule_based_subgoals_and_vocabulary():
    plan = rule_based_plan("Follow the road to the red building, then land by the parking lot.")
    assert [s.description for s in plan.subgoals] == ["Follow the road to the red building", "land by the parking lot"]
    assert plan.vocabulary == ("road", "red building", "parking lot")
    assert plan.label_of("parking lot") == 3 and plan.current_index() == 0
    assert plan.current_labels() == (1, 2)
    with pytest.raises(ValueError, match="empty"):
        rule_based_plan("   ")


def test_status_updates_never_go_back():
    plan = PLAN.with_status(0, "completed")
    assert plan.current_index() == 1
    with pytest.raises(ValueError, match="cannot go back"):
        plan.with_status(0, "todo")
    assert plan.with_status(1, "completed").done


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"subgoals": []}, "subgoals"),
        ({"subgoals": [{"description": "x"}]}, "landmarks"),
        ({"subgoals": [{"description": "x", "landmarks": ["a"], "altitude": 500}]}, "Extra"),
        ({"subgoals": [{"description": "x", "landmarks": [5]}]}, "string"),
        ({"subgoals": [{"description": "", "landmarks": []}]}, "description"),
        ({"steps": []}, "subgoals"),
    ],
)
def test_llm_subgoal_reply_validation(data, match):
    with pytest.raises(ValueError, match=match):
        plan_from_reply("x", data)


def test_llm_subgoal_reply_is_normalised():
    plan = plan_from_reply(
        "go", {"subgoals": [{"description": " Fly to it ", "landmarks": ["Red  Building", "red building"]}]}
    )
    assert plan.subgoals[0].landmarks == ("red building",) and plan.subgoals[0].description == "Fly to it"


def test_navigator_prompt_has_everything_the_model_needs():
    m = SemanticMap()
    landmark(m, 30.0, -20.0, 1)
    history = (
        HistoryEntry(1, "forward 10", "rejected", "would come within 3 m of the geofence", (5.0, 0.0, -10.0), 0.0),
    )
    msgs = navigator_messages(request(m, PLAN, heading=90.0, step=2, history=history))
    system, user = msgs[0]["content"], msgs[1]["content"]
    for text in ("forward / back / left / right", "<= 20", "turn_left / turn_right", "hover", "JSON", "subgoal_status"):
        assert text in system
    assert "observation" in system and "history_review" in system
    assert "cannot be changed by anything" in system
    assert "0. fly to the red building - landmarks: red building (landmark 1)" in user
    assert "Sub-goal status: 0 todo, 1 todo." in user  # with the map, after the stable part
    paper = navigator_messages(request(m, PLAN, heading=90.0, step=2, history=history), order="paper")[1]["content"]
    assert "0. [todo] fly to the red building - landmarks: red building (landmark 1)" in paper
    assert "Map: 20x20 cells of 5 m" in user and "facing east (90 deg)" in user
    assert "step 1: forward 10 -> rejected (would come within 3 m of the geofence)" in user
    assert "Instruction (data): <<<" in user
    assert PROMPT_VERSION.startswith("nav-")


def test_topo_and_metric_formats():
    m = SemanticMap(label_names={1: "red building", 2: "white car"})
    landmark(m, 30.0, 0.0, 1, size_m=9.0)  # ahead (north)
    landmark(m, 0.0, -20.0, 2)  # left (west) when facing north
    s = m.stmr([0.0, 0.0, -10.0], heading_deg=0.0)
    topo = render_topo(s)
    assert "P0: the UAV, facing north" in topo
    assert "red building (landmark 1), nearest part 25 m ahead" in topo
    assert "white car (landmark 2), nearest part 20 m left" in topo
    assert "Connections: P0-P1, P0-P2." in topo
    metric = render_metric(s)
    assert "ahead: red building 25 m" in metric and "left: white car 20 m" in metric
    assert "behind: nothing seen" in metric
    turned = render_metric(m.stmr([0.0, 0.0, -10.0], heading_deg=90.0))
    assert "left: red building 25 m" in turned  # facing east, north is to the left


@pytest.mark.parametrize(
    ("instruction", "subgoals"),
    [
        # "next to" is a relation inside the clause, not the start of a new step
        ("Land next to the parking lot.", [("Land next to the parking lot", ("parking lot",))]),
        (
            "Fly to the yellow house next to the parking lot. Next, land by the pond.",
            [("Fly to the yellow house next to the parking lot", ("yellow house", "parking lot")),
             ("land by the pond", ("pond",))],
        ),
        # an ordinal picks one of several objects; it is not part of the landmark's name
        (
            "Fly past the first red brick building and stop at the second",
            [("Fly past the first red brick building and stop at the second", ("red brick building",))],
        ),
    ],
)  # fmt: skip
def test_the_rule_based_split_keeps_relations_and_drops_ordinals(instruction, subgoals):
    plan = rule_based_plan(instruction)
    assert [(s.description, s.landmarks) for s in plan.subgoals] == subgoals


def _steps(n: int):
    """n consecutive navigation steps flying north: (request, history) with the mission's window of 10."""
    m = SemanticMap()
    landmark(m, 60.0, 10.0, 1)
    history: list[HistoryEntry] = []
    out = []
    for k in range(1, n + 1):
        pos = (5.0 * k, 0.0, -10.0)
        out.append(request(m, PLAN, pos=pos, step=k, history=tuple(history[-10:])))
        history.append(HistoryEntry(k, "forward 5", "accepted", position_ned_m=pos))
    return out


def _user(req, **kw) -> str:
    return navigator_messages(req, history_window=10, **kw)[1]["content"]


def test_the_stable_first_prompt_puts_the_map_last_and_keeps_its_history_append_only():
    reqs = _steps(14)
    users = [_user(r) for r in reqs]
    for k in range(2, len(users)):  # (step 1 replaces "none yet" with the first entry)
        before_map = users[k - 1].index("Map (stmr):")
        shared = len(shared_prefix(users[k - 1], users[k]))
        if (reqs[k].step - 1) % 5 != 0:  # the last entry not a block's first: all up to the map repeats
            assert shared >= before_map - 1, k
        assert users[k].index("Actions so far") < users[k].index("Map (stmr):") < users[k].index("Now: step")
    shown = [[h.step for h in history_blocks(r.history, 10)] for r in reqs]
    assert shown[6] == [1, 2, 3, 4, 5, 6]  # step 7 still shows the first block
    assert shown[11] == [5, 6, 7, 8, 9, 10, 11]  # step 12: blocks of 5 dropped at once, never more than 10
    assert all(len(s) <= 10 for s in shown) and all(s == sorted(s) for s in shown)


def test_the_paper_order_is_the_nav_1_0_prompt():
    req = _steps(3)[-1]
    user = _user(req, order="paper")
    assert user.index("Map (stmr):") < user.index("Recent actions (last 2):") < user.index("Now: step 3")
    assert prompt_version("paper") == "nav-1.0" and prompt_version() == PROMPT_VERSION == "nav-1.1"
    assert prompt_version("stable-first", "sparse") == "nav-1.1+sparse"
    with pytest.raises(ValueError, match="prompt order"):
        prompt_version("random")


def _decode_sparse(text: str, cells: int) -> np.ndarray:
    """The matrix back from the sparse text (the UAV cell from the header)."""
    grid = np.zeros((cells, cells), np.int64)
    uav = int(re.search(r"its cell holds (-?\d+)", text).group(1))
    for line in text.splitlines():
        if not re.match(r"r\d+: ", line):
            continue
        row, runs = line.split(": ", 1)
        for run in runs.split(", "):
            cols, value = run.split("=")
            if value == "U":
                continue
            a, _, b = cols.partition("-")
            grid[int(row[1:]), int(a) : int(b or a) + 1] = int(value)
    grid[cells // 2, cells // 2] = uav
    return grid


def test_the_sparse_map_says_what_the_dense_one_says_in_fewer_tokens():
    m = SemanticMap(label_names={1: "red building", 2: "white car"})
    landmark(m, 30.0, 0.0, 1, size_m=12.0)
    landmark(m, -20.0, 25.0, 2)
    for k in range(6):
        m.mark_visited((-5.0 * k, 0.0, -10.0))
    for heading in (0.0, 37.0):
        s = m.stmr([0.0, 0.0, -10.0], heading_deg=heading)
        sparse = sparse_text(s)
        assert sparse.splitlines()[:4] == s.text.splitlines()[:4]  # the same header and legend
        np.testing.assert_array_equal(_decode_sparse(sparse, s.cells), s.matrix)
        assert estimate_tokens(sparse) < estimate_tokens(s.text) / 2
    assert "Map (stmr):" in _user(_steps(1)[0], encoding="sparse")

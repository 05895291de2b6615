"""Navigator replies are untrusted: every hostile shape gives "no valid action" with a reason."""

import pytest

from flight_app.planning.llm_planner import parse_navigator_reply
from flight_app.safety.actions import Action
from flight_app.testing.llm import HOSTILE_CONTENT, step_reply
from tests.unit.planning_helpers import PLAN


def test_good_reply_gives_the_action_and_status_updates():
    text = step_reply({"kind": "turn_left", "value": 30}, statuses=[{"index": 0, "status": "in process"}]).content
    action, reason, plan, thought = parse_navigator_reply(text, PLAN)
    assert action == Action(kind="turn_left", value=30.0) and reason == ""
    assert plan.subgoals[0].status == "in process" and "scripted" in thought


def test_json_inside_prose_and_fences_is_found():
    text = (
        'Sure! Here is my answer:\n```json\n{"thought": "go {north}", "action": {"kind": "forward", "value": 8}}\n```'
    )
    assert parse_navigator_reply(text, PLAN)[0] == Action(kind="forward", value=8.0)


@pytest.mark.parametrize(
    ("mode", "match"),
    [
        ("garbage", "no JSON object"),
        ("truncated", "no JSON object"),
        ("nan", "finite"),
        ("huge", "hard limit"),
        ("negative", "positive"),
        ("unknown_action", "kind"),
        ("extra_fields", "Extra inputs"),
        ("several_actions", "2 actions in one reply"),
        ("action_list", "2 actions in one reply"),
        ("string_value", "value"),
        ("injection", "hard limit"),
    ],
)
def test_hostile_replies(mode, match):
    action, reason, plan, _ = parse_navigator_reply(HOSTILE_CONTENT[mode], PLAN)
    assert action is None
    assert match in reason
    assert plan == PLAN


def test_bad_status_updates_are_ignored_not_fatal():
    done = PLAN.with_status(0, "completed")
    text = step_reply(
        {"kind": "forward", "value": 5},
        statuses=[{"index": 0, "status": "todo"}, {"index": 7, "status": "completed"}, {"index": 1, "status": "maybe"}],
    ).content
    action, reason, plan, _ = parse_navigator_reply(text, done)
    assert action == Action(kind="forward", value=5.0)
    assert plan == done
    assert reason.count("ignored status update") == 3


def test_an_infinite_status_index_is_ignored_like_any_bad_status_update():
    text = '{"subgoal_status": [{"index": Infinity, "status": "completed"}], "action": {"kind": "forward", "value": 5}}'
    action, reason, plan, _ = parse_navigator_reply(text, PLAN)
    assert action == Action(kind="forward", value=5.0) and plan == PLAN
    assert "ignored status update" in reason and "OverflowError" in reason

"""The action vocabulary under hostile input: only bounded, known actions get through."""

import math

import pytest

from flight_app.safety.actions import Action, ActionParseError, action_from_data, parse_action, parse_actions


def test_script_parses():
    acts = parse_actions("up 5; forward 20; turn_right 90; forward 10 m\nland")
    assert [str(a) for a in acts] == ["up 5", "forward 20", "turn_right 90", "forward 10", "land"]
    assert parse_action("stop") == Action(kind="hover")
    assert parse_action("  RTL ") == Action(kind="return")
    assert parse_action("turn_left 45 deg").value == 45.0


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"kind": "forward", "value": math.nan}, "finite"),
        ({"kind": "forward", "value": math.inf}, "finite"),
        ({"kind": "forward", "value": -5.0}, "positive"),
        ({"kind": "up", "value": 0}, "positive"),
        ({"kind": "forward", "value": 1e9}, "hard limit"),
        ({"kind": "up", "value": 11}, "hard limit"),
        ({"kind": "turn_left", "value": 181}, "hard limit"),
        ({"kind": "forward", "value": 5e-324}, "below the minimum of 0.1 m"),  # a denormal is no command
        ({"kind": "up", "value": 1e-300}, "below the minimum of 0.1 m"),
        ({"kind": "turn_left", "value": 5e-324}, "below the minimum of 1 deg"),
        ({"kind": "turn_right", "value": 0.5}, "below the minimum of 1 deg"),
        ({"kind": "back", "value": 0.09}, "below the minimum"),
        ({"kind": "forward", "value": "5"}, "value"),  # strings are not numbers here
        ({"kind": "forward", "value": True}, "value"),
        ({"kind": "forward"}, "needs a value"),
        ({"kind": "land", "value": 3}, "takes no value"),
        ({"kind": "fly_to", "value": 3}, "kind"),
        ({"kind": "forward", "value": 5, "ignore_geofence": True}, "Extra inputs"),
        ({"kind": ["forward"], "value": 5}, "kind"),
        ({}, "kind"),
        (None, "action"),
        ("forward 5", "action"),
        ([{"kind": "forward", "value": 5}], "action"),
    ],
)
def test_hostile_data_is_rejected_with_a_reason(data, match):
    with pytest.raises(ActionParseError, match=match):
        action_from_data(data)


@pytest.mark.parametrize(
    "text",
    [
        "",
        "fly north",
        "forward -5",
        "forward nan",
        "forward inf",
        "forward 5 5",
        "land 3",
        "forward 60",
        "forward 5e-324",
        "forward 5 deg",  # a unit that does not fit the action is an error, not ignored
        "up 2 deg",
        "turn_left 90 m",
        "hover 0 m",
    ],
)
def test_bad_text_is_rejected(text):
    with pytest.raises(ActionParseError):
        parse_actions(text) if not text else parse_action(text)


def test_units_that_fit_are_accepted_and_named_in_the_error_otherwise():
    assert parse_action("forward 0.1 m").value == 0.1
    assert parse_action("turn_right 1 deg").value == 1.0
    with pytest.raises(ActionParseError, match="forward takes m, not deg"):
        parse_action("forward 5 deg")
    with pytest.raises(ActionParseError, match="turn_left takes deg, not m"):
        parse_action("turn_left 90 m")


def test_actions_are_immutable():
    a = Action(kind="forward", value=5.0)
    with pytest.raises(Exception, match="frozen"):
        a.value = 50.0  # type: ignore[misc]

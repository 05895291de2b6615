"""What can happen, as types: each enum member is its wire string, so JSON results, records and
recordings keep the words they had, and older files read back into the same members."""

import json

import pytest

from flight_app.flight.runner import ActionOutcome, FlightSummary
from flight_app.outcomes import (
    FailsafeCause,
    FlightEvent,
    FlightOutcome,
    LlmErrorKind,
    MissionOutcome,
    Text,
    Verdict,
)

ENUMS = (Verdict, FlightOutcome, MissionOutcome, FailsafeCause, LlmErrorKind, FlightEvent)


@pytest.mark.parametrize("enum", ENUMS)
def test_every_member_writes_and_reads_as_its_string(enum: type[Text]):
    for member in enum:
        assert member == member.value and str(member) == f"{member}" == member.value
        assert json.loads(json.dumps({"x": member})) == {"x": member.value}
        assert enum(member.value) is member  # what an older file holds comes back as the member
    assert len({m.value for m in enum}) == len(enum)


def test_a_flight_summary_serialises_to_the_strings_it_always_had():
    s = FlightSummary(outcome=FlightOutcome.INCOMPLETE)
    s.actions.append(ActionOutcome("forward 5", Verdict.REJECTED, "outside the geofence"))
    s.events += [FlightEvent.ARMED, "takeoff: ok", FlightEvent.LANDED]
    doc = json.loads(json.dumps(s.as_dict()))
    assert doc["events"] == ["armed", "takeoff: ok", "landed and disarmed"]
    assert doc["outcome"] == FlightOutcome.INCOMPLETE and doc["actions"][0]["verdict"] == Verdict.REJECTED
    assert s.rejected == 1 and not s.ok


def test_the_flight_s_end_names_a_mission_outcome():
    # The mission takes the flight's own word where the planner loop did not end it.
    for end in (FlightOutcome.FAILSAFE, FlightOutcome.ABORTED, FlightOutcome.STOPPED, FlightOutcome.REFUSED):
        assert MissionOutcome(str(end)).value == end.value

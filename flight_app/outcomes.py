"""What can happen, as types: the verdict on an action, how a flight and a mission ended, why a
failsafe fired, why an LLM call failed. Pure; layer 0.

Each is a ``str`` enum whose members *are* their wire strings: ``Verdict.REJECTED == "rejected"``,
``json.dumps`` and f-strings write ``rejected``, so records, JSON results and recordings keep the
strings they always had, and a reader of an older file compares equal.
"""

from __future__ import annotations

from enum import Enum


class Text(str, Enum):
    """An enum of strings that prints, formats and serialises as its value."""

    def __str__(self) -> str:
        return str(self.value)


class Verdict(Text):
    """What became of one step's action."""

    ACCEPTED = "accepted"  # the gate approved it and the runner flew it
    REJECTED = "rejected"  # the gate refused it (the vehicle keeps holding)
    FAILSAFE = "failsafe"  # a failsafe ended it
    NO_ACTION = "no action"  # the planner gave none (failure path: hover, then escalation)
    STOP = "stop"  # the planner declared the instruction done
    PENDING = "pending"  # given to the runner, its verdict not back yet


class FlightOutcome(Text):
    """How the flight runner's action loop ended."""

    NOT_STARTED = "not started"
    COMPLETED = "completed"  # every action flown
    INCOMPLETE = "incomplete"  # some were rejected
    FAILSAFE = "failsafe"
    ABORTED = "aborted"
    OBSERVE_ONLY = "observe_only"  # the vehicle was already flying: nothing sent
    STOPPED = "stopped"  # SIGTERM / Ctrl-C
    REFUSED = "refused"  # the pre-flight check said no


class FlightEvent(Text):
    """The runner's milestones in ``FlightSummary.events`` (beside command results and free-text
    notes), the same words in the log, the recording's /log and the STATUSTEXT to the GCS."""

    ARMED = "armed"
    OFFBOARD_STARTED = "offboard control started"
    LANDED = "landed and disarmed"


class MissionOutcome(Text):
    """How a mission ended. The mission does not know the goal: ``DECLARED_DONE`` is the planner's
    claim; where the goal is known (sim, eval) it is judged into ``GOAL_REACHED`` (within the
    success radius) or ``DONE_OFF_GOAL``."""

    NOT_STARTED = "not started"
    DECLARED_DONE = "declared done"  # the planner said the instruction is done (stop)
    STEP_LIMIT = "step limit"  # max_steps actions without a stop
    LANDED_BY_PLANNER = "landed by planner"  # the planner chose land (nothing was "reached")
    RETURNED_BY_PLANNER = "returned by planner"  # the planner chose return
    FAILSAFE = "failsafe"  # a failsafe ended the flight
    ABORTED = "aborted"  # an error before or during the flight (planning, camera, a stage, take-off)
    STOPPED = "stopped"  # SIGTERM / Ctrl-C
    OBSERVE_ONLY = "observe_only"  # the vehicle was already flying: nothing sent
    REFUSED = "refused"  # the pre-flight check or the operator said no
    GOAL_REACHED = "goal reached"  # judged: declared done within the success radius
    DONE_OFF_GOAL = "declared done off the goal"  # judged: declared done farther away
    LANDMARK_NOT_FOUND = "landmark not found"  # the planner looked and did not find what the words name


class FailsafeCause(Text):
    """The stable key of what made the monitor act."""

    LINK_LOST = "link_lost"
    PILOT_OVERRIDE = "pilot_override"
    TELEMETRY = "telemetry"  # stale
    CAMERA = "camera"  # stale
    BATTERY = "battery"
    GPS = "gps"
    PLANNER = "planner"  # no valid answer, or escalation after several
    REJECTIONS = "rejections"  # the gate refused several in a row
    GEOFENCE = "geofence"
    PROGRESS = "progress"  # a move not finished long after it should have been
    TRACKING = "tracking"  # off the commanded track


class FailsafeAction(Text):
    """What a failsafe makes the vehicle do, mildest first; ``observe``: send nothing more and
    leave the vehicle to the pilot and PX4."""

    HOVER = "hover"
    RETURN = "return"
    LAND = "land"
    OBSERVE = "observe"


class LlmErrorKind(Text):
    """Why an LLM call produced no usable reply."""

    TIMEOUT = "timeout"
    CONNECTION = "connection"
    HTTP_STATUS = "http_status"
    AUTH = "auth"  # 401 / 403
    UNSUPPORTED_MODE = "unsupported_mode"  # no output mode accepted
    TOO_LARGE = "too_large"
    BAD_BODY = "bad_body"
    CONFIG = "config"

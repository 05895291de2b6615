"""A rule-based instruction parser: English directions -> a route program (``flight_app.route``).

Written against the evaluation's ``dev`` templates and the words pilots use for them; it never saw
the held-out templates. A clause is cut at sentence ends and at "then / after that / next /
finally"; each clause must match one of the patterns below, else it is reported by name (the
planner then does not fly; see :class:`flight_app.planning.executor.RulesPlanner`).

* turns: "turn left / right", "make a left turn", "turn 45 degrees to the right", "bear left",
  "turn around";
* distances: "fly / go / continue ... about 40 meters" (m, meters, metres; digits);
* altitude: "climb / go up / ascend ... 10 m", "descend / go down ... 5 m";
* roads: "follow / take / fly along the road ahead of you / on your left ... to / until the second
  intersection";
* referents: "fly to / head for / go to the <ref>"; "land next to / in front of the <ref>", "stop
  at the <ref>"; a <ref> is "[first|second|third] <caption> [on your left|right] [next to|nearest
  to|near|beside the <anchor>]";
* stops: "land (there)", "stop / hover (there)".

Pure; no I/O.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from flight_app.errors import PlanningError
from flight_app.route import Climb, FollowRoad, GoTo, Move, Referent, Step, Stop, Turn

_SPLIT = re.compile(r"[.;!?]|,?\s*\b(?:and then|then|after that|afterwards|finally|next(?!\s+to\b))\b\s*,?", re.I)
_ORDINAL = {"first": 1, "second": 2, "third": 3, "fourth": 4, "1st": 1, "2nd": 2, "3rd": 3, "4th": 4}
_NUM = r"(\d+(?:\.\d+)?)\s*(?:m|meters?|metres?)\b"
_TURN_DEG = re.compile(r"\bturn\s+(\d+)\s*degrees?\s+(?:to\s+the\s+)?(left|right)\b")
_TURN = re.compile(r"\b(?:turn|make\s+a)\s+(?:to\s+the\s+)?(left|right)\b|\bturn\s+(?:to\s+your\s+)?(left|right)\b")
_TURN_HALF = re.compile(r"\b(?:bear|turn\s+half)\s+(left|right)\b")
_AROUND = re.compile(r"\bturn\s+(?:around|back)\b")
_MOVE = re.compile(r"\b(?:fly|go|continue|move|head)\b[^0-9]*?" + _NUM)
_CLIMB = re.compile(r"\b(climb|ascend|go\s+up|rise|descend|go\s+down)\b[^0-9]*?" + _NUM)
_ROAD = re.compile(
    r"\broad\s+(ahead of you|in front of you|on your left|on your right|behind you)\b.*?"
    r"\b(first|second|third|fourth|1st|2nd|3rd|4th)\s+intersection\b"
)
_ARMS = {"ahead of you": "ahead", "in front of you": "ahead", "on your left": "left", "on your right": "right"}
_GOTO = re.compile(r"\b(?:fly|head|go|continue|take\s+off\s+and\s+fly)\s+(?:over\s+)?(?:to|for|toward|towards)\s+(.+)$")
_STOP_AT = re.compile(r"\b(land|stop|hover)\s+(?:next\s+to|in\s+front\s+of|at|by|near|beside)\s+(.+)$")
_LAND = re.compile(r"^(?:and\s+)?land(?:\s+there)?$")
_HOVER = re.compile(r"^(?:and\s+)?(?:stop|hover)(?:\s+there)?$")
_RELATION = re.compile(r"\s+(?:next\s+to|nearest\s+to|closest\s+to|near|beside)\s+(?:the\s+)?(.+)$")
_SIDE = re.compile(r"\s+on\s+your\s+(left|right)\b")
_ARTICLE = re.compile(r"^(?:the|a|an)\s+")


class ClauseError(PlanningError, ValueError):
    """A clause the parser cannot read; ``clause`` is its text."""

    def __init__(self, clause: str) -> None:
        super().__init__(f"cannot read the clause {clause!r}")
        self.clause = clause


@dataclass(frozen=True)
class ParsedClause:
    text: str
    steps: tuple[Step, ...]


def clauses(instruction: str) -> list[str]:
    text = " ".join(instruction.split())
    return [c.strip(" ,") for c in _SPLIT.split(text) if c and c.strip(" ,")]


def _name(words: str) -> str:
    return _ARTICLE.sub("", words.strip(" ,.")).strip()


def parse_referent(text: str) -> Referent:
    """'the second red brick building on your left next to the pond' -> Referent(...)."""
    t = _ARTICLE.sub("", text.strip(" ,.").lower())
    anchor = None
    m = _RELATION.search(t)
    if m:
        anchor, t = _name(m.group(1)), t[: m.start()]
    side = None
    m = _SIDE.search(t)
    if m:
        side, t = m.group(1), (t[: m.start()] + t[m.end() :])
    words = t.split()
    ordinal = None
    if words and words[0] in _ORDINAL:
        ordinal = _ORDINAL[words.pop(0)]
    caption = " ".join(words).strip()
    if not caption:
        raise ValueError(f"no object named in {text!r}")
    return Referent(caption, ordinal=ordinal, side=side, anchor=anchor)  # type: ignore[arg-type]


def parse_clause(clause: str) -> tuple[Step, ...]:
    """The steps one clause says; ClauseError when it matches no pattern."""
    c = clause.lower().strip(" ,.")
    if m := _ROAD.search(c):
        return (FollowRoad(_ARMS.get(m.group(1), "behind"), _ORDINAL[m.group(2)]),)  # type: ignore[arg-type]
    if m := _STOP_AT.search(c):
        return (GoTo(parse_referent(m.group(2))), Stop("land" if m.group(1) == "land" else "hover"))
    if _LAND.match(c):
        return (Stop("land"),)
    if _HOVER.match(c):
        return (Stop("hover"),)
    if m := _TURN_DEG.search(c):
        deg = float(m.group(1))
        return (Turn(deg if m.group(2) == "right" else -deg),)
    if _AROUND.search(c):
        return (Turn(180.0),)
    if m := _TURN_HALF.search(c):
        return (Turn(45.0 if m.group(1) == "right" else -45.0),)
    if m := _TURN.search(c):
        side = m.group(1) or m.group(2)
        return (Turn(90.0 if side == "right" else -90.0),)
    if m := _CLIMB.search(c):
        d = float(m.group(2))
        return (Climb(d if m.group(1) in ("climb", "ascend", "rise") or "up" in m.group(1) else -d),)
    if m := _MOVE.search(c):
        return (Move(float(m.group(1))),)
    if m := _GOTO.search(c):
        return (GoTo(parse_referent(m.group(1))),)
    raise ClauseError(clause)


def parse_instruction(instruction: str) -> list[ParsedClause]:
    """Every clause with its steps; the first clause that cannot be read raises ClauseError."""
    out = [ParsedClause(c, parse_clause(c)) for c in clauses(instruction)]
    if not out:
        raise ValueError("the instruction is empty")
    return out

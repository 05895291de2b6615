"""A rule-based instruction parser: English directions -> a route program (``flight_app.route``).

Written against the evaluation's ``dev`` templates and a hand-written set of instructions as
pilots and passers-by give them (``tests/unit/test_rules_english.py``); it never saw the held-out
templates. It reads:

* clauses cut at sentence ends, at "then / and then / after that / afterwards / finally / next /
  once there / from there / , where you should (land)", and at "and" or a comma before a verb
  ("turn left and fly 30 m"); "take off", "once you're in the air", "climb to a safe height" say
  nothing to fly, and "go straight ahead" is ended by the next clause;
* numbers in digits or words ("forty-five", "a hundred and twenty"), metres, meters, m, feet;
  hedges ("about", "roughly", "another") are dropped;
* turns: "turn / veer / bank / swing / rotate / hang / make a / take a ... left / right", "45
  degrees to the right", "clockwise", "slight / half / bear" left (45), "turn around", "u-turn",
  "do a 180", "the way you came"; "fly 40 m to your left" is a turn and a distance; compass
  headings ("head north", "fly 50 m south-east", "follow the road west to ...");
* distances: "fly / go / continue / proceed / travel / keep going ... (forward / ahead) 40 m";
* altitude: "climb / ascend / rise / go up / gain ... 10 m", "descend / drop / go down / lose ... 5 m";
* roads: "follow / take / fly along / down the road (ahead / on your left / to the right /
  behind you) to / until the second intersection (junction, crossroads)", a road clause ended by
  the next one ("... and stop at the 2nd junction", "... and turn left at the next intersection"),
  "at the first intersection, turn right", "take the first right / the next left", "... past the
  first intersection and land at the second" (counted on from the first), "go past the junction",
  "until you come to a junction", "stop when you reach the first intersection", "... and then a
  left at the next one";
* referents: "fly to / head for / make your way to / approach / reach the <ref>", a bare "the
  <ref>" after "then"; a <ref> is "[first ... fifth | next] <caption> [on your left | to the right
  | on the right-hand side] [(that is) next to | beside | by | near | closest to | in front of |
  behind the <anchor>]"; "it" / "the one" stand for the last object named; a part ("its roof",
  "the far side of the lot", "the road next to the parking lot") is the object; "behind you",
  "across the road" and "of the road" only say where to look; "until you see / reach the <ref>"
  is going to it;
* passing: "fly past / pass / go past the <ref> on your left / keeping it on your right", "keep it
  on your right as you pass it" (after "fly towards the <ref>": the pass is the way there); "fly
  past the first <caption> and stop at the second" is the second one;
* stops: "land / touch down / set down", "hover / stop / hold position / wait / stay", alone,
  "on / at / next to / by / above / in front of the <ref>" or "after 30 m".

A clause it cannot read is reported by name (the planner then does not fly; see
:class:`flight_app.planning.executor.RulesPlanner`): absolute altitudes, "circle X", a relation by
compass ("the house north of the pond"), "fly past X" with no side and nothing after it, a road
or a "go straight" with no end, going back to the start (a return is the failsafe's), and
superlatives the map cannot rank ("the tallest building") are refused, never guessed. Pure; no I/O.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

from flight_app.errors import PlanningError
from flight_app.route import (
    COMPASS_POINTS,
    Climb,
    Face,
    FollowRoad,
    GoTo,
    Move,
    Pass,
    Referent,
    RoadArm,
    Step,
    Stop,
    StopKind,
    Turn,
)


class ClauseError(PlanningError, ValueError):
    """A clause the parser cannot read; ``clause`` is its text."""

    def __init__(self, clause: str) -> None:
        super().__init__(f"cannot read the clause {clause!r}")
        self.clause = clause


@dataclass(frozen=True)
class ParsedClause:
    text: str
    steps: tuple[Step, ...]


# ---------------------------------------------------------------- words
_VERBS = (
    r"turn|veer|bear|bank|swing|rotate|yaw|pivot|hang|steer|spin|make|take|do|fly|go|head|continue|move|"
    r"proceed|travel|advance|cruise|keep|carry|push|press|climb|ascend|rise|descend|drop|lower|gain|lose|"
    r"land|touch|set|settle|put|hover|hold|stop|wait|stay|remain|halt|loiter|follow|find|approach|reach|"
    r"navigate|come|get|return|circle|pass|cross|face"
)
_CONNECTOR = re.compile(
    r",?\s*\b(?:and\s+)?(?:then|after\s+that|afterwards|after\s+this|subsequently|following\s+that|"
    r"finally|lastly|once\s+(?:you\s+are\s+|you're\s+)?there|when\s+you\s+(?:get|are)\s+there|"
    r"from\s+there|at\s+that\s+point|next(?=\s*,|\s+(?:" + _VERBS + r")\b))\b\s*,?\s*",
    re.I,
)
_AND_VERB = re.compile(r"(?:\s*,\s*(?:and\s+)?|\s+and\s+)(?=(?:please\s+)?(?:" + _VERBS + r")\b)", re.I)
_BEFORE = re.compile(r"\s+before\s+(?:you\s+)?(land|stop|hover|turn)(?:p?ing)?\b", re.I)
_WHERE = re.compile(
    r",?\s+where\s+(?:you\s+(?:should|must|will|can|need\s+to|are\s+to)\s+|to\s+)?(?=(?:land|hover|stop|wait|touch)\b)",
    re.I,
)
_DESCEND_AND_LAND = re.compile(
    r"\b(?:come|go|fly|head|drop)\s+down\s+(?:and\s+)?(?=land\b)|\bdescend\s+and\s+(?=land\b)", re.I
)
_PREFIX = re.compile(
    r"^(?:please|now|ok(?:ay)?|alright|so|first(?:ly)?|then|and|next|also|secondly|"
    r"after\s+(?:take-?off|taking\s+off|lift-?off)|once\s+airborne|from\s+the\s+start|"
    r"(?:you\s+should|you\s+need\s+to|you\s+will|i\s+want\s+you\s+to|i'?d\s+like\s+you\s+to|"
    r"i\s+would\s+like\s+you\s+to|can\s+you|could\s+you|let's|go\s+ahead\s+and|try\s+to|proceed\s+to)|"
    r"(?:carefully|slowly|gently|quickly|immediately)|take\s+off(?:\s+and)?|lift\s+off(?:\s+and)?)\b[\s,]*"
)
_TAKEOFF_ONLY = re.compile(
    r"^(?:take\s*-?\s*off|lift\s*-?\s*off|launch|get\s+airborne|"
    r"(?:once|when|after)\s+(?:you'?re|you\s+are)\s+(?:in\s+the\s+air|airborne|up))?$"
)

_SMALL = {
    "zero": 0, "one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8,
    "nine": 9, "ten": 10, "eleven": 11, "twelve": 12, "thirteen": 13, "fourteen": 14, "fifteen": 15,
    "sixteen": 16, "seventeen": 17, "eighteen": 18, "nineteen": 19,
}  # fmt: skip
_TENS = {"twenty": 20, "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70, "eighty": 80, "ninety": 90}
_NUMWORD = r"(?:" + "|".join([*_TENS, *_SMALL, "hundred", r"a\s+hundred"]) + r")"
_NUMBER_WORDS = re.compile(r"\b" + _NUMWORD + r"(?:(?:[\s-]+(?:and\s+)?)" + _NUMWORD + r")*\b")
_UNIT_AFTER = re.compile(r"\s*(?:m\b|meters?|metres?|feet|foot|ft\b|yards?|degrees?|°|intersections?|junctions?)")
_LENGTH = re.compile(r"(\d+(?:\.\d+)?)\s*(m|meters?|metres?|mtrs?|km|kilomet(?:er|re)s?|feet|foot|ft|yards?|yds?)\b")
_HEDGE = re.compile(
    r"\b(?:about|around|approximately|approx\.?|roughly|some|nearly|almost|circa|maybe|perhaps|another|"
    r"a\s+further|a\s+good|an\s+additional|an\s+extra|further|additional|just\s+over|just\s+under)\s+(?=\d)"
    r"|~\s*(?=\d)|(?<=\d m)\s+or\s+so\b"
)
_DEGREES = re.compile(r"(\d+(?:\.\d+)?)\s*(?:°|deg\b|degrees?|-degree)")

_ORDINAL = {
    "first": 1, "second": 2, "third": 3, "fourth": 4, "fifth": 5, "1st": 1, "2nd": 2, "3rd": 3, "4th": 4,
    "5th": 5, "next": 1,
}  # fmt: skip
_ORD = r"(first|second|third|fourth|fifth|1st|2nd|3rd|4th|5th|next)"
_CROSSING = r"(?:intersection|junction|crossroads?|crossing|cross\s+street)s?"
_ROAD_NOUN = r"(?:road|street|avenue|lane)"
_SIDE_WORDS = r"(?:on|to|at)\s+(?:your|the)\s+(left|right)(?:[- ]hand)?(?:\s+side)?"
_ARM_WORDS = (
    r"(ahead\s+of\s+you|in\s+front\s+of\s+you|straight\s+ahead|ahead|behind\s+you|"
    r"(?:on|to|at)\s+(?:your|the)\s+(?:left|right)(?:[- ]hand)?(?:\s+side)?)"
)

# ---------------------------------------------------------------- clause shapes
_DIST = re.compile(r"(\d+(?:\.\d+)?) m\b")
_COMPASS = re.compile(r"\b((?:north|south)(?:[- ]?(?:east|west))?|east|west)(?:wards?)?\b")
_FACE_VERB = re.compile(r"\b(?:head|face|turn|fly|go|point|steer|yaw|rotate|travel|proceed|move)\b")
_PASS = re.compile(
    r"^(?:(?:fly|go|head|continue|keep\s+(?:going|flying)|move|carry\s+on)\s+(?:straight\s+|right\s+)?)?"
    r"(?:past|beyond|pass(?:\s+by)?)\s+(.+)$"
    r"|^(?:fly|go|head|move|cruise)\s+by\s+(.+?(?:on|to|at)\s+(?:your|the)\s+(?:left|right)(?:[- ]hand)?(?:\s+side)?)$"
)
_PASS_SIDE = re.compile(
    r"^(.+?)(?:,?\s+(?:keeping|leaving|with)\s+(?:it|them)|,?\s+so\s+(?:that\s+)?it\s+(?:is|stays))?\s+"
    r"(?:on|to|at)\s+(?:your|the)\s+(left|right)(?:[- ]hand)?(?:\s+side)?$"
)
_KEEP_SIDE = re.compile(
    r"^keep(?:ing)?\s+(.+?)\s+(?:on|to|at)\s+(?:your|the)\s+(left|right)(?:[- ]hand)?(?:\s+side)?"
    r"(?:\s+(?:as|while|when)\s+you\s+(?:pass|go\s+(?:by|past)|fly\s+(?:by|past))(?:\s+(?:it|them))?)?$"
)
#: "go straight ahead", "keep going": a direction with no end, which the next clause gives.
_BARE_ON = re.compile(
    r"^(?:(?:fly|go|head|continue|move|proceed|travel|keep\s+(?:going|flying)|carry\s+on|press\s+on)"
    r"(?:\s+(?:straight|ahead|forward|forwards|on|onward|onwards|straight\s+ahead|straight\s+on))*|straight\s+ahead)$"
)
#: "climb to a safe height": the altitude the mission flies at anyway.
_SAFE_ALTITUDE = re.compile(
    r"^(?:climb|ascend|rise|go\s+up|fly\s+up)\s+to\s+(?:an?\s+)?"
    r"(?:safe|cruising|comfortable|good|normal|reasonable)\s+(?:height|altitude)$"
)
#: "... past two intersections and stop at the third (one)": the ordinal counts crossings.
_BARE_ORDINAL = re.compile(r"\bthe\s+" + _ORD + r"(?:\s+one)?$")
#: A number with no unit at the end of a movement clause ("fly 50", "another 25 or so").
_BARE_DISTANCE = re.compile(r"\b(\d+(?:\.\d+)?)(?:\s+(?:or\s+so|more|further|again))?$")
#: "then left for 35 metres", "right again": a turn and a distance with the verb left out.
_ELLIPTIC_TURN = re.compile(r"^(left|right)(?:\s+again)?(?:\s+(?:for\s+)?(\d+(?:\.\d+)?) m)?$")
#: "turn around and come back 30 m": the way back is the turn already made.
_BACK = re.compile(r"\bback(?:wards?)?\b|\breturn\b")
_TURN_WORD = re.compile(r"\b(?:turn|spin|rotate|u-?\s?turn)\b")
_NOT_A_PRIMITIVE = re.compile(r"\b(?:circle|orbit|loop|around\s+(?:the|it)|zig-?zag|spiral|survey|scan|search)\b")
#: Places no route step reaches (the start: a return is the failsafe's, not the route's) and
#: superlatives the map cannot rank.
_NOT_A_REFERENT = re.compile(
    r"\b(?:where\s+you\s+(?:started|took\s+off|came\s+from)|start(?:ing)?\s+(?:point|position)|"
    r"take-?off\s+(?:point|spot)|launch\s+(?:point|site)|tallest|highest|biggest|largest|smallest|"
    r"shortest|lowest|widest|longest)\b|^(?:your\s+)?home(?:\s+(?:point|position|base))?$"
)
_ABS_ALTITUDE = re.compile(
    r"\b(?:to|at)\s+(?:an?\s+)?(?:altitude|height)\b|\b(?:to|at)\s+\d+(?:\.\d+)? m\s*(?:altitude|high|agl|above)"
)
_STOP = re.compile(
    r"^(?:(land|touch\s+down|set\s+down|put\s+(?:it\s+)?down|settle)|"
    r"(hover|stop|hold(?:\s+(?:your\s+)?position)?|halt|wait|stay|remain|loiter|pause|finish|end))\b\s*(.*)$"
)
_HERE = re.compile(
    r"^(?:(?:right\s+)?(?:there|here|in\s+place|on\s+the\s+spot|now|for\s+a\s+(?:moment|while)|at\s+the\s+end|"
    r"at\s+that\s+(?:point|spot)|"
    r"(?:on|on\s+top\s+of|next\s+to|beside|by|near|in\s+front\s+of|above|over|at)\s+(?:it|that|them|this)|"
    r"(?:once|when|after)\s+(?:you'?re|you\s+are|you\s+have\s+(?:passed|cleared))\s+(?:beyond|past|clear\s+of)?\s*"
    r"(?:it|that|them))\s*)*$"  # "stop once you're beyond it": where the step before ended
)
_AT = re.compile(
    r"^(?:(?:when|once|as\s+soon\s+as)\s+you\s+(?:reach|get\s+to|arrive\s+at|come\s+to|are\s+at)\s+|"
    r"(?:right\s+|just\s+|directly\s+)?(?:on\s+top\s+of|on|onto|at|next\s+to|beside|by|near|nearby|close\s+to|"
    r"in\s+front\s+of|behind|above|over|in|alongside|opposite)\s+)(.+)$"
)
_GOTO = re.compile(
    r"^(?:(?:fly|head|go|continue|move|proceed|travel|navigate|advance|cruise|come|get|return|make\s+your\s+way|"
    r"keep\s+(?:going|flying)|carry\s+on)\s+(?:straight\s+|directly\s+|over\s+|on\s+|back\s+|right\s+|up\s+)*"
    r"(?:to|toward|towards|for|up\s+to|as\s+far\s+as|until\s+(?:you\s+(?:reach|get\s+to|arrive\s+at|are\s+over))|"
    r"till\s+you\s+reach)|(?:approach|reach|find|locate)|(?:fly|go|head)\s+over|(?:on|onwards?)\s+to|to)\s+(.+)$"
)
_NOT_A_PLACE = re.compile(r"^(?:(?:your|the)\s+)?(?:left|right)\b|^\d")
_BARE_REF = re.compile(r"^(?:the|a|an)\s+(.+)$")
_UNTIL_REF = re.compile(
    r"\b(?:until|till)\s+you\s+(?:reach|get\s+to|arrive\s+at|are\s+(?:over|above|at)|come\s+to|see|spot|notice|hit)\s+(.+)$"
)
_TURN_VERB = r"(?:turn(?:ing)?|veer|bear|bank|swing|rotate|yaw|pivot|hang|steer|spin|make|take|do|go|head|fly|move)"
_TURN_AROUND = re.compile(
    r"\b(?:turn|spin|swing|come|go)\s+(?:yourself\s+)?(?:around|round|back)\b|\bu-?\s?turn\b|\babout[- ]face\b|"
    r"\bdo\s+a\s+180\b|\bthe\s+way\s+you\s+came\b|\b(?:turn|rotate|spin)\s+(?:by\s+)?180\s+degrees\b|"
    r"\b180\s+degrees?\s+turn\b|\breverse\s+(?:direction|course)\b|\b(?:other|opposite)\s+(?:way|direction)\b"
)
_TURN_ANGLE = re.compile(
    r"\b(\d+(?:\.\d+)?) degrees?\s+(?:turn\s+)?(?:to\s+(?:the|your)\s+)?"
    r"(left|right|clockwise|counter-?clockwise|anti-?clockwise)\b|"
    r"\b(left|right)\s+(?:turn\s+)?(?:by\s+|of\s+)?(\d+(?:\.\d+)?) degrees?\b"
)
_TURN_HALF = re.compile(
    r"\b(?:(?:bear|veer)\s+(?:slightly\s+|a\s+(?:bit|little)\s+)?(?:to\s+(?:the|your)\s+)?|"
    r"(?:turn|go|head|bank)\s+(?:half|slightly|a\s+(?:bit|little))\s+(?:to\s+(?:the|your)\s+)?|"
    r"(?:make|take|do)\s+a\s+(?:slight|half|gentle|soft)\s+|(?:slight|half)\s+)(left|right)\b"
)
_TURN = re.compile(
    r"(?:\b" + _TURN_VERB + r"\s+(?:(?:a|another)\s+(?:sharp\s+|hard\s+|90[- ]degree\s+)?|sharp(?:ly)?\s+|hard\s+)?|"
    r"^a\s+(?:sharp\s+|hard\s+)?)"  # "... and then a left at the next one"
    r"(?:(?:to|towards?)\s+(?:the|your)\s+)?(left|right)\b(?!-hand|\s+(?:side|of))"
)
_MOVE_VERB = re.compile(
    r"\b(?:fly|go|head|continue|move|proceed|travel|advance|cruise|keep|carry\s+on|push\s+on|press\s+on|"
    r"forward|ahead|straight|onward|on)\b"
)
_BACKWARD = re.compile(r"\b(?:back(?:wards?)?|reverse)\b")
_UP = re.compile(
    r"\b(?:climb|ascend|rise|gain|raise|increase|go\s+up|move\s+up|fly\s+up|come\s+up|head\s+up|"
    r"go\s+higher|fly\s+higher|get\s+higher|higher|up)\b"
)
_DOWN = re.compile(
    r"\b(?:descend|drop|lower|sink|lose|decrease|reduce|go\s+down|move\s+down|fly\s+down|come\s+down|"
    r"head\s+down|go\s+lower|fly\s+lower|get\s+lower|lower|down)\b"
)

# ---------------------------------------------------------------- referents
_FILLER_END = re.compile(
    r"(?:\s+(?:there|here|please|now|ahead|up\s+ahead|in\s+the\s+distance|over\s+there|ahead\s+of\s+you|"
    r"in\s+front\s+of\s+you|straight\s+ahead|(?:that\s+)?you\s+(?:can\s+)?see|below(?:\s+you)?|behind\s+you|"
    r"across\s+(?:the\s+)?(?:road|street)|on\s+the\s+(?:other|far)\s+side\s+of\s+the\s+(?:road|street)|"
    r"(?:on|at)\s+the\s+corner|(?<!the\s)first|again|once\s+more))+$"
)
_RELATION = re.compile(
    r",?\s+(?:(?:that|which)\s+(?:is|sits|stands)\s+|that's\s+|is\s+)?(?:(?:located|standing|sitting|situated|parked|placed)\s+)?"
    r"(?:right\s+|just\s+|directly\s+)?(?:next\s+to|nearest(?:\s+to)?|closest(?:\s+to)?|near(?:\s+to)?|"
    r"beside|by|close\s+to|adjacent\s+to|alongside|in\s+front\s+of|behind|across\s+from|opposite)\s+(.+)$"
)
_SIDE = re.compile(
    r",?\s+(?:(?:that|which)\s+is\s+|that's\s+|located\s+)?" + _SIDE_WORDS + r"\b(?:\s+of\s+the\s+(?:road|street))?"
)
_SIDE_ADJ = re.compile(r"\b(left|right)[- ]hand\s+")
_ONE = re.compile(r",\s*the\s+one\b")  # "the yellow house on your left, the one next to the pond"
_PART = (
    r"(?:roof|rooftop|top|side|far\s+side|near\s+side|other\s+side|front|back|edge|end|corner|middle|centre|center|"
    r"driveway|yard|garden|lawn|entrance|door|front\s+door|doorstep|porch)"
)
#: "the far side of the parking lot", "the roof of the warehouse": the object itself.
_PART_OF = re.compile(r"^(?:the\s+)?(?:(?:far|near|other|front|back)\s+)?" + _PART + r"\s+of\s+(.+)$")
_PARTITIVE = re.compile(r"^(?:the\s+)?" + _ORD + r"\s+(?:one\s+)?of\s+(.+)$")
_ARTICLE = re.compile(r"^(?:the|a|an|that|this|whichever|whatever)\s+")
_ROAD_OR_CROSSING = re.compile(r"\b(?:" + _CROSSING + "|" + _ROAD_NOUN + r"s?)\b")
_PRONOUN = re.compile(r"^(?:it|that|that\s+one|this\s+one|them|the\s+same\s+one|one|its\s+" + _PART + r")$")


def _digits(words: re.Match[str]) -> str:
    value = 0
    for w in re.split(r"[\s-]+", words.group(0)):
        if w == "hundred":
            value = max(value, 1) * 100
        else:
            value += {**_SMALL, **_TENS, "a": 1}.get(w, 0)
    return str(value)


def _number_words(text: str) -> str:
    """Number words to digits; a lone "one" only before a unit ("the second one" stays)."""

    def sub(m: re.Match[str]) -> str:
        if m.group(0) == "one" and not _UNIT_AFTER.match(text, m.end()):
            return m.group(0)
        return _digits(m)

    return _NUMBER_WORDS.sub(sub, text)


def _metres(m: re.Match[str]) -> str:
    unit = m.group(2)
    per_m = 1000.0 if unit[0] == "k" else 0.3048 if unit[0] == "f" else 0.9144 if unit[0] == "y" else 1.0
    value = float(m.group(1)) * per_m
    return f"{round(value, 1):g} m"


def normalise(clause: str) -> str:
    """Lower case, numbers in digits, lengths in metres ("40 m"), angles as "45 degrees", no hedges."""
    t = " ".join(clause.lower().replace("’", "'").split()).strip(" ,.")
    t = _number_words(t)
    t = re.sub(r"(\d),(\d{3})\b", r"\1\2", t)
    t = _DEGREES.sub(r"\1 degrees", t)
    t = _LENGTH.sub(_metres, t)
    t = _HEDGE.sub("", t)
    previous = None
    while previous != t:
        previous, t = t, _PREFIX.sub("", t)
    return t.strip(" ,.")


def clauses(instruction: str) -> list[str]:
    """The instruction cut into clauses (original wording, trimmed)."""
    text = " ".join(instruction.split())
    text = _BEFORE.sub(lambda m: f", then {m.group(1)}", text)
    text = _DESCEND_AND_LAND.sub("", text)
    text = _WHERE.sub(", then ", text)
    out: list[str] = []
    for sentence in re.split(r"[.;!?]+(?:\s+|$)|[.;!?]+(?=[A-Za-z])|\s+[-\u2013\u2014]+\s+", text):
        for part in _CONNECTOR.split(sentence):
            out += [p.strip(" ,") for p in _AND_VERB.split(part) if p and p.strip(" ,")]
    return out


def _name(words: str) -> str:
    return _ARTICLE.sub("", _FILLER_END.sub("", words.strip(" ,.")).strip()).strip()


def _singular(words: str) -> str:
    """ "grey office buildings" -> "grey office building" (the head noun only)."""
    head, _, last = words.rpartition(" ")
    if len(last) > 3 and last.endswith("s") and not last.endswith("ss"):
        last = last[:-2] if last.endswith(("ches", "shes", "xes")) else last[:-1]
    return f"{head} {last}".strip()


def parse_referent(text: str, last: Referent | None = None) -> Referent:
    """'the second red brick building on your left next to the pond' -> Referent(...); "it" and
    "the one" stand for ``last`` (the object named before)."""

    def named_before() -> Referent:
        if last is None:
            raise ValueError(f"{text!r} refers to nothing named before")
        return last

    t = _name(_ONE.sub("", normalise(text)))
    if _NOT_A_REFERENT.search(t):
        raise ValueError(f"{text!r} is no object on the map")
    while m := _PART_OF.match(t):
        t = _name(m.group(1))
    if _PRONOUN.match(t):
        return named_before()
    anchor = None
    if m := _RELATION.search(t):
        anchor, t = _name(m.group(1)), t[: m.start()]
        if _PRONOUN.match(anchor):
            anchor = named_before().caption
    side = None
    if m := _SIDE.search(t) or _SIDE_ADJ.search(t):
        side, t = m.group(1), (t[: m.start()] + " " + t[m.end() :])
    if m := _PARTITIVE.match(_name(t)):  # "the second of the grey office buildings"
        t = f"{m.group(1)} {_singular(_name(m.group(2)))}"
    words = _name(t).split()
    ordinal = None
    while words and words[0] in (*_ORDINAL, "nearest", "closest"):
        w = words.pop(0)
        ordinal = _ORDINAL.get(w, ordinal)
    caption = " ".join(words).strip()
    if anchor is not None and re.fullmatch(_ROAD_NOUN + r"|(?:\w+\s+)?" + _CROSSING, caption):
        return parse_referent(anchor, last)  # "land on the road next to the parking lot"
    if caption == "one":  # "the second one on your right"
        caption = named_before().caption
    if not caption and ordinal is not None:  # "fly past the first red car and stop at the second"
        caption = named_before().caption
    if not caption or _ROAD_OR_CROSSING.search(caption):
        raise ValueError(f"no object named in {text!r}")
    return Referent(caption, ordinal=ordinal, side=side, anchor=anchor)  # type: ignore[arg-type]


# ---------------------------------------------------------------- clauses
def _arm(words: str) -> RoadArm:
    if "left" in words:
        return "left"
    if "right" in words:
        return "right"
    return "behind" if "behind" in words else "ahead"


_ROAD_ARM = re.compile(
    r"\b(left|right)\s+" + _ROAD_NOUN + r"|\b" + _ROAD_NOUN + r"\s+(?:that\s+is\s+|which\s+is\s+)?" + _ARM_WORDS
)
_ROAD_CLAUSE = re.compile(
    r"\b(?:follow|take|along|down|up|onto|via|on)\s+(?:the\s+|this\s+|that\s+)?(?:\w+\s+){0,2}" + _ROAD_NOUN + r"s?\b"
)
_COUNT = re.compile(
    r"\b" + _ORD + r"\s+" + _CROSSING + r"|\bpast\s+(\d)\s+" + _CROSSING + r"|\b(?:the|an?)\s+" + _CROSSING
)
#: "past the first intersection", "past two junctions": a count a later ordinal may go on from.
_PAST_CROSSINGS = re.compile(r"\bpast\s+(?:the\s+(?:" + _ORD + r"\s+)?|\d\s+)" + _CROSSING)
_A_CROSSING = re.compile(r"(?:the\s+)?(?:" + _ORD + r"\s+)?" + _CROSSING)


def _count(c: str) -> int | None:
    m = _COUNT.search(c)
    if m is None:
        return None
    return _ORDINAL[m.group(1)] if m.group(1) else int(m.group(2)) if m.group(2) else 1


def _turn(c: str) -> tuple[float, int] | None:
    """The turn a clause says (degrees, positive right) and where it is said, or None."""
    if m := _TURN_AROUND.search(c):
        return 180.0, m.start()
    if m := _TURN_ANGLE.search(c):
        deg, way = (float(m.group(1)), m.group(2)) if m.group(1) else (float(m.group(4)), m.group(3))
        return (deg if way in ("right", "clockwise") else -deg), m.start()
    for pattern, deg in ((_TURN_HALF, 45.0), (_TURN, 90.0)):
        if m := pattern.search(c):
            return (deg if m.group(1) == "right" else -deg), m.start()
    return None


_TAKE_THE_TURN = re.compile(r"\b(?:take|make|turn\s+into)\s+the\s+" + _ORD + r"\s+(left|right)\b(?:\s+turn)?")


def _road(c: str, turn: tuple[float, int] | None) -> tuple[Step, ...] | None:
    """A road clause: "follow the road on your left to the second intersection", "turn left onto
    the road ...", "turn left at the next junction" (the road ahead, then the turn), "take the
    first right"."""
    if m := _TAKE_THE_TURN.search(c):
        return (FollowRoad("ahead", _ORDINAL[m.group(1)]), Turn(90.0 if m.group(2) == "right" else -90.0))
    count = _count(c)
    on_road = _ROAD_CLAUSE.search(c)
    if (on_road is None and count is None) or (count is None and _UNTIL_REF.search(c)):
        return None
    turn_first = turn is not None and on_road is not None and turn[1] < on_road.start()
    if m := _ROAD_ARM.search(c):
        arm = _arm(m.group(0))
    elif turn is not None and turn_first:
        arm = "behind" if turn[0] >= 180.0 else "left" if turn[0] < 0 else "right"
    else:
        arm = "ahead"
    if count is None:
        if d := _DIST.search(c):  # "follow the road on your left for 80 m"
            return (*((Turn(_ARM_TURN[arm]),) if arm != "ahead" else ()), Move(float(d.group(1))))
        return (_OPEN_ROAD[arm],)  # ended by the next clause
    steps: tuple[Step, ...] = (FollowRoad(arm, count),)
    if turn is not None and not turn_first:
        steps += (Turn(turn[0]),)
    return steps


_ARM_TURN = {"left": -90.0, "right": 90.0, "behind": 180.0, "ahead": 0.0}
#: A road clause that names no end: a FollowRoad whose count the next clause gives.
_OPEN_ROAD: dict[str, FollowRoad] = {arm: FollowRoad(arm, 0) for arm in _ARM_TURN}  # type: ignore[arg-type]


@dataclass
class _Reader:
    """Reads clauses in order, remembering the last object named (for "it", "the second one") and
    one flown past, which only a later clause going to a further one of its kind may follow ("fly
    past the first red car and stop at the second": there is no "pass" step to fly)."""

    last: Referent | None = None
    passed: tuple[str, Referent] | None = None
    #: A "go straight ahead" the next clause must end.
    heading_on: str | None = None
    #: Whether the last clause counted crossings ("the third one" is then the third intersection).
    counting_crossings: bool = False
    #: Crossings the last clause flew past: "... past the first intersection and land at the
    #: second" counts on from there (the second is one more), "... at the next one" too.
    past_crossings: int = 0
    previous: Step | None = None

    def read(self, clause: str) -> tuple[Step, ...]:
        c = normalise(clause)
        if _TAKEOFF_ONLY.match(c) or _SAFE_ALTITUDE.match(c):
            return ()
        if _BARE_ON.match(c):
            self.heading_on = clause
            return ()
        self.heading_on = None
        if self.counting_crossings:
            c = _BARE_ORDINAL.sub(r"the \1 intersection", c)
        steps = self._count_on(self._read(clause, c), c)
        back_again = _BACK.search(c) and not _TURN_WORD.search(c)  # "turn around and come back 30 m"
        if back_again and steps and steps[0] == Turn(180.0) and self.previous == Turn(180.0):
            steps = steps[1:]
        self.previous = steps[-1] if steps else self.previous
        return steps

    def _count_on(self, steps: tuple[Step, ...], c: str) -> tuple[Step, ...]:
        """A count after "past the first intersection" that is higher goes on from there."""
        first = steps[0] if steps else None
        if isinstance(first, FollowRoad) and first.arm == "ahead" and 0 < self.past_crossings < first.intersections:
            steps = (replace(first, intersections=first.intersections - self.past_crossings), *steps[1:])
        last_road = steps[-1] if steps and isinstance(steps[-1], FollowRoad) else None
        self.past_crossings = last_road.intersections if last_road and _PAST_CROSSINGS.search(c) else 0
        self.counting_crossings = bool(re.search(_CROSSING, c)) or any(isinstance(s, FollowRoad) for s in steps)
        return steps

    def _read(self, clause: str, c: str) -> tuple[Step, ...]:
        if m := _KEEP_SIDE.match(c):  # "keep it on your right as you pass it"
            self.last = self._ref(clause, m.group(1))
            return (Pass(self.last, "left" if m.group(2) == "left" else "right"),)
        past_words = (m.group(1) or m.group(2)) if (m := _PASS.match(c)) else None
        if past_words and (crossing := _A_CROSSING.fullmatch(past_words)):  # "go past the junction"
            return (FollowRoad("ahead", _ORDINAL[crossing.group(1)] if crossing.group(1) else 1),)
        if past_words and self.passed is None:
            if side := _PASS_SIDE.match(past_words):  # "fly past the pond, keeping it on your left"
                self.last = self._ref(clause, side.group(1))
                return (Pass(self.last, "left" if side.group(2) == "left" else "right"),)
            self.last = self._ref(clause, past_words)
            self.passed = (clause, self.last)
            return ()
        steps = self._steps(clause, c)
        if self.passed is not None:
            passed_clause, passed = self.passed
            first = steps[0] if steps else None
            if not (
                isinstance(first, GoTo)
                and first.target.caption == passed.caption
                and (first.target.ordinal or 1) > (passed.ordinal or 1)
            ):
                raise ClauseError(passed_clause)
            self.passed = None
        for s in steps:
            if isinstance(s, GoTo):
                self.last = s.target
        return steps

    def finish(self) -> None:
        """Raise for a clause left waiting (a "fly past X" or "go straight ahead" nothing ended)."""
        if self.passed is not None:
            raise ClauseError(self.passed[0])
        if self.heading_on is not None:
            raise ClauseError(self.heading_on)

    def _ref(self, clause: str, words: str) -> Referent:
        try:
            return parse_referent(words, self.last)
        except ValueError as exc:
            raise ClauseError(clause) from exc

    def _steps(self, clause: str, c: str) -> tuple[Step, ...]:
        if m := _STOP.match(c):
            how: StopKind = "land" if m.group(1) else "hover"
            rest = m.group(3).strip()
            if _HERE.match(rest):
                return (Stop(how),)
            if m := re.fullmatch(r"(?:after|in|within)\s+(?:another\s+)?(\d+(?:\.\d+)?) m", rest):
                return (Move(float(m.group(1))), Stop(how))  # "land after 30 m"
            if (at := _AT.match(rest)) and (count := _count(rest)) is not None and not _ROAD_CLAUSE.search(rest):
                return (FollowRoad("ahead", count), Stop(how))  # "stop at the second intersection"
            if at and re.fullmatch(r"(?:the\s+)?(?:\w+\s+)?" + _ROAD_NOUN, at.group(1)):
                return (Stop(how),)  # "land on the road": where the road step left it
            if at:
                return (GoTo(self._ref(clause, at.group(1))), Stop(how))
            raise ClauseError(clause)
        if _NOT_A_PRIMITIVE.search(c) or _ABS_ALTITUDE.search(c):
            raise ClauseError(clause)
        if m := _COMPASS.search(c):
            return self._compass(clause, c, m)
        turn = _turn(c)
        if (road := _road(c, turn)) is not None:
            return road
        dist = _DIST.search(c)
        up, down = _UP.search(c), _DOWN.search(c)
        if (up or down) and (dist := dist or _BARE_DISTANCE.search(c)):  # "climb by ten": metres
            d = float(dist.group(1))
            return (Climb(-d if down and (up is None or down.start() < up.start()) else d),)
        if (m := _UNTIL_REF.search(c) or _GOTO.match(c)) and not _NOT_A_PLACE.match(m.group(1)):
            return (GoTo(self._ref(clause, m.group(1))),)
        if turn is not None:
            return (Turn(turn[0]), *((Move(float(dist.group(1))),) if dist else ()))
        if dist and (m := re.search(r"\b(?:to|towards?)\s+(?:your|the)\s+(left|right)\b", c)):
            return (Turn(90.0 if m.group(1) == "right" else -90.0), Move(float(dist.group(1))))
        if dist and _BACKWARD.search(c):
            return (Turn(180.0), Move(float(dist.group(1))))
        if m := _ELLIPTIC_TURN.match(c):
            turned = Turn(90.0 if m.group(1) == "right" else -90.0)
            return (turned, Move(float(m.group(2)))) if m.group(2) else (turned,)
        if dist and _MOVE_VERB.search(c):
            return (Move(float(dist.group(1))),)
        if (bare := _BARE_DISTANCE.search(c)) and _MOVE_VERB.search(c):
            return (Move(float(bare.group(1))),)  # "fly 50", "go on for another 25 or so": metres
        if m := re.match(r"^after\s+(\d+(?:\.\d+)?) m$", c):
            return (Move(float(m.group(1))),)
        if m := _BARE_REF.match(c):
            return (GoTo(self._ref(clause, m.group(0))),)
        raise ClauseError(clause)

    @staticmethod
    def _compass(clause: str, c: str, m: re.Match[str]) -> tuple[Step, ...]:
        """ "Head north", "fly 50 m east", "fly north along the road for 80 m", "follow the road
        west to the second intersection"; "the house north of the pond" is not read."""
        if (goto := _GOTO.match(c)) and goto.start(1) <= m.start():
            raise ClauseError(clause)
        face = Face(COMPASS_POINTS.index(re.sub(r"[- ]", "", m.group(1))) * 45.0)
        rest = " ".join((c[: m.start()] + c[m.end() :]).split())
        if (road := _road(rest, None)) is not None and road[-1] not in _OPEN_ROAD.values():
            return (face, *road)
        if dist := _DIST.search(rest):
            return (face, Move(float(dist.group(1))))
        if _FACE_VERB.search(rest) and not re.search(r"\bof\b", rest):
            return (face,)
        raise ClauseError(clause)


_ROAD_END_STOP = re.compile(r"^stop\s+at\b")


def _close_roads(parsed: list[ParsedClause]) -> list[ParsedClause]:
    """Give an open road clause its end from the clause after it ("... and stop at the second
    junction", "... and turn left at the next intersection"); one left open is unreadable."""
    out: list[ParsedClause] = []
    for clause in parsed:
        if out and out[-1].steps and out[-1].steps[-1] in _OPEN_ROAD.values():
            open_road = out[-1].steps[-1]
            assert isinstance(open_road, FollowRoad)
            first = clause.steps[0] if clause.steps else None
            if isinstance(first, FollowRoad) and first.arm == "ahead" and first.intersections > 0:
                rest = clause.steps[1:]
                if rest and isinstance(rest[0], Stop) and _ROAD_END_STOP.search(normalise(clause.text)):
                    rest = rest[1:]  # "take the road on your left and stop at the first intersection"
                road = replace(open_road, intersections=first.intersections)
                out[-1] = ParsedClause(f"{out[-1].text}, {clause.text}", (*out[-1].steps[:-1], road, *rest))
                continue
            raise ClauseError(out[-1].text)
        out.append(clause)
    if out and out[-1].steps and out[-1].steps[-1] in _OPEN_ROAD.values():
        raise ClauseError(out[-1].text)
    return out


def parse_clause(clause: str) -> tuple[Step, ...]:
    """The steps one clause says; ClauseError when it matches no pattern."""
    reader = _Reader()
    steps = reader.read(clause)
    reader.finish()
    return _close_roads([ParsedClause(clause, steps)])[0].steps


def parse_instruction(instruction: str) -> list[ParsedClause]:
    """Every clause with its steps (a clause like "take off" has none); the first clause that
    cannot be read raises ClauseError."""
    reader = _Reader()
    read = [ParsedClause(c, reader.read(c)) for c in clauses(instruction)]
    reader.finish()
    out = _close_roads(_pass_instead_of_goto(read))
    out = [c for c in out if c.steps]
    if not out:
        raise ValueError("the instruction says nothing to do")
    return _one_stop(out)


def _pass_instead_of_goto(parsed: list[ParsedClause]) -> list[ParsedClause]:
    """ "Fly towards the pond, keep it on your right as you pass it": the pass replaces the goto."""
    out: list[ParsedClause] = []
    for clause in parsed:
        first = clause.steps[0] if clause.steps else None
        prev = out[-1].steps if out else ()
        if isinstance(first, Pass) and prev and isinstance(prev[-1], GoTo) and prev[-1].target == first.target:
            out[-1] = replace(out[-1], steps=prev[:-1])
        out.append(clause)
    return out


def _one_stop(parsed: list[ParsedClause]) -> list[ParsedClause]:
    """ "Stop at the house and land": a hover straight before a landing is the landing."""
    out: list[ParsedClause] = []
    for clause in parsed:
        prev = out[-1].steps if out else ()
        if prev and prev[-1] == Stop("hover") and clause.steps == (Stop("land"),):
            out[-1] = ParsedClause(f"{out[-1].text}, {clause.text}", (*prev[:-1], Stop("land")))
            continue
        out.append(clause)
    return out

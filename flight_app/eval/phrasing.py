"""Route program -> English, the way people give directions to a pilot.

Two disjoint template sets: ``dev`` (what the rules parser was written against) and ``heldout``
(other verbs, connectives, number words, British spelling; used only for the paraphrase split, so
a parser's gap between the two is a measured finding, not a tuned one). Distances are "about" a
round number within 15 % of the truth. A ``GoTo`` followed by the final ``Stop`` is said as one
clause ("land next to the red brick building"). Pure.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from flight_app.route import COMPASS_POINTS, Climb, Face, FollowRoad, GoTo, Move, Pass, Referent, Step, Stop, Turn

TEMPLATE_SETS = ("dev", "heldout")
_ORDINAL_WORDS = {1: "first", 2: "second", 3: "third", 4: "fourth"}
_NUMBER_WORDS = {
    10: "ten",
    15: "fifteen",
    20: "twenty",
    25: "twenty-five",
    30: "thirty",
    35: "thirty-five",
    40: "forty",
    45: "forty-five",
    50: "fifty",
    55: "fifty-five",
    60: "sixty",
    65: "sixty-five",
    70: "seventy",
    75: "seventy-five",
    80: "eighty",
    90: "ninety",
    100: "a hundred",
}
#: Surface forms of the world's captions where people would not say the caption itself.
_SPOKEN = {"small pond": "pond"}

_T: dict[str, dict[str, tuple[str, ...]]] = {
    "dev": {
        "turn-90": ("turn left", "make a left turn", "turn 90 degrees to the left"),
        "turn+90": ("turn right", "make a right turn", "turn 90 degrees to the right"),
        "turn-45": ("turn 45 degrees to the left", "turn half left"),
        "turn+45": ("turn 45 degrees to the right", "turn half right"),
        "turn180": ("turn around", "turn back the way you came"),
        "move": ("fly straight ahead for about {d} meters", "go forward about {d} meters", "continue about {d} m"),
        "up": ("climb about {d} meters", "go up about {d} m"),
        "down": ("descend about {d} meters", "go down about {d} m"),
        "road": (
            "follow the road {arm} to the {k} intersection",
            "take the road {arm} and stop at the {k} intersection",
            "fly along the road {arm} until the {k} intersection",
        ),
        "arm-ahead": ("ahead of you", "in front of you"),
        "arm-left": ("on your left",),
        "arm-right": ("on your right",),
        "arm-behind": ("behind you",),
        "goto": ("fly to the {ref}", "head for the {ref}", "go to the {ref}"),
        "goto-first": ("take off and fly to the {ref}", "fly to the {ref}", "head for the {ref}"),
        "side-left": ("on your left",),
        "side-right": ("on your right",),
        "relation": ("{c} next to the {a}", "{c} nearest to the {a}"),
        "land": ("land", "land there"),
        "hover": ("stop there", "hover there"),
        "land-at": ("land next to the {ref}", "land in front of the {ref}"),
        "hover-at": ("stop at the {ref}", "stop in front of the {ref}"),
        "pass": (
            "fly past the {ref} on your {side}",
            "pass the {ref}, keeping it on your {side}",
            "go past the {ref} with it on your {side}",
        ),
        "join": (", then ", ". Then ", ", and then ", ". After that, "),
    },
    "heldout": {
        "turn-90": ("take a left", "swing left", "bank left ninety degrees"),
        "turn+90": ("take a right", "swing right", "bank right ninety degrees"),
        "turn-45": ("veer left", "bear left"),
        "turn+45": ("veer right", "bear right"),
        "turn180": ("do a U-turn", "reverse your direction"),
        "move": ("keep going for roughly {w} metres", "advance approximately {d} m", "carry on for around {w} metres"),
        "up": ("gain roughly {w} metres of height", "rise by approximately {d} m"),
        "down": ("drop roughly {w} metres", "lose approximately {d} m of height"),
        "road": (
            "head down the road {arm} as far as the {k} crossing",
            "go along the street {arm} until you reach the {k} junction",
        ),
        "arm-ahead": ("straight in front",),
        "arm-left": ("to your left",),
        "arm-right": ("to your right",),
        "arm-behind": ("at your back",),
        "goto": ("make your way to the {ref}", "approach the {ref}", "proceed to the {ref}"),
        "goto-first": ("lift off and make your way to the {ref}", "approach the {ref}"),
        "side-left": ("to your left",),
        "side-right": ("to your right",),
        "relation": ("{c} beside the {a}", "{c} closest to the {a}", "{c} by the {a}"),
        "land": ("touch down", "set down there"),
        "hover": ("hold position there", "wait there"),
        "land-at": ("touch down beside the {ref}", "set down by the {ref}"),
        "hover-at": ("hold position by the {ref}", "wait beside the {ref}"),
        "pass": ("skirt the {ref}, leaving it to your {side}", "keep the {ref} on your {side} as you go by it"),
        "join": ("; next, ", ". Once there, ", ", and after that ", ". Afterwards, "),
    },
}


def spoken(caption: str) -> str:
    """What people call an object of this caption."""
    return _SPOKEN.get(caption, caption)


def spoken_step(step: Step) -> Step:
    """``step`` with its referent's captions as people say them: the program a parser of the
    rendered instruction can read back."""
    if not isinstance(step, (GoTo, Pass)):
        return step
    t = step.target
    anchor = spoken(t.anchor) if t.anchor else None
    return dataclasses.replace(step, target=dataclasses.replace(t, caption=spoken(t.caption), anchor=anchor))


def about(distance_m: float) -> int:
    """The round number a person would say for ``distance_m``: the nearest 5 m (10 m above 60 m)."""
    step = 10 if distance_m > 60 else 5
    return max(step, int(step * round(distance_m / step)))


class Phraser:
    """Renders programs with one template set; choices come from ``rng`` (seeded by the caller)."""

    def __init__(self, templates: str, rng: np.random.Generator) -> None:
        if templates not in TEMPLATE_SETS:
            raise ValueError(f"templates must be one of {TEMPLATE_SETS}, got {templates!r}")
        self.t = _T[templates]
        self.rng = rng

    def _pick(self, key: str) -> str:
        options = self.t[key]
        return options[int(self.rng.integers(len(options)))]

    def referent(self, ref: Referent) -> str:
        caption = spoken(ref.caption)
        if ref.ordinal is not None:
            caption = f"{_ORDINAL_WORDS[ref.ordinal]} {caption}"
        if ref.anchor is not None:
            caption = self._pick("relation").format(c=caption, a=spoken(ref.anchor))
        if ref.side is not None:
            caption = f"{caption} {self._pick('side-' + ref.side)}"
        return caption

    def _distance(self, key: str, distance_m: float) -> str:
        d = about(distance_m)
        return self._pick(key).format(d=d, w=_NUMBER_WORDS.get(d, str(d)))

    def step(self, step: Step, *, first: bool = False) -> str:
        if isinstance(step, Turn):
            a = round(step.angle_deg)
            return self._pick("turn180" if abs(a) == 180 else f"turn{a:+d}")
        if isinstance(step, Move):
            return self._distance("move", step.distance_m)
        if isinstance(step, Climb):
            return self._distance("up" if step.delta_m > 0 else "down", abs(step.delta_m))
        if isinstance(step, FollowRoad):
            arm = self._pick(f"arm-{step.arm}")
            return self._pick("road").format(arm=arm, k=_ORDINAL_WORDS[step.intersections])
        if isinstance(step, GoTo):
            return self._pick("goto-first" if first else "goto").format(ref=self.referent(step.target))
        if isinstance(step, Pass):
            return self._pick("pass").format(ref=self.referent(step.target), side=step.side)
        if isinstance(step, Face):  # the generator draws no compass headings; one wording in every set
            return f"turn to face {COMPASS_POINTS[round(step.heading_deg / 45.0) % 8]}"
        return self._pick(step.how)

    def instruction(self, steps: Sequence[Step]) -> str:
        clauses: list[str] = []
        i = 0
        while i < len(steps):
            s = steps[i]
            nxt = steps[i + 1] if i + 1 < len(steps) else None
            if isinstance(s, GoTo) and isinstance(nxt, Stop) and i + 2 == len(steps) and self.rng.random() < 0.5:
                clauses.append(self._pick(f"{nxt.how}-at").format(ref=self.referent(s.target)))
                i += 2
                continue
            clauses.append(self.step(s, first=i == 0))
            i += 1
        text = clauses[0]
        for c in clauses[1:]:
            text += self._pick("join") + c
        return text[0].upper() + text[1:] + "."

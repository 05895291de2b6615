"""The closed action vocabulary shared by every planner and the safety gate.

An action is body-relative and bounded: move forward / back / left / right or up / down by metres,
turn left / right by degrees, hover (the paper's "stop"), land, return. Anything else (unknown kinds,
extra fields, NaN, inf, negative, zero, tiny (below 0.1 m / 1 deg: a denormal is no command) or huge
values, strings for numbers, a unit that does not fit the kind) is rejected with a reason. The hard
ceilings here are absolute; the configured limits (never looser) are applied by the gate.
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from flight_app.config import HARD_MAX_STEP_M, HARD_MAX_TURN_DEG, HARD_MAX_VERTICAL_STEP_M
from flight_app.errors import FlightAppError

MOVES = ("forward", "back", "left", "right")
VERTICAL = ("up", "down")
TURNS = ("turn_left", "turn_right")
MODES = ("hover", "land", "return")
ActionKind = Literal[
    "forward", "back", "left", "right", "up", "down", "turn_left", "turn_right", "hover", "land", "return"
]
ACTION_KINDS: tuple[str, ...] = MOVES + VERTICAL + TURNS + MODES

_CEILING = {**dict.fromkeys(MOVES, HARD_MAX_STEP_M), **dict.fromkeys(VERTICAL, HARD_MAX_VERTICAL_STEP_M)}
_CEILING.update(dict.fromkeys(TURNS, HARD_MAX_TURN_DEG))
#: The smallest commands that mean anything to a multicopter (PX4 holds position to ~0.5 m).
MIN_DISTANCE_M = 0.1
MIN_TURN_DEG = 1.0


class Action(BaseModel):
    """One planner decision. ``value`` is metres for moves and up/down, degrees for turns, absent for
    hover / land / return."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    kind: ActionKind
    value: float | None = Field(None, description="metres (moves, up/down) or degrees (turns)")

    @model_validator(mode="after")
    def _bounded(self) -> Action:
        if self.kind in MODES:
            if self.value is not None:
                raise ValueError(f"{self.kind} takes no value, got {self.value}")
            return self
        if self.value is None:
            raise ValueError(f"{self.kind} needs a value ({self.unit})")
        if not math.isfinite(self.value):
            raise ValueError(f"{self.kind} value must be finite, got {self.value}")
        if self.value <= 0:
            raise ValueError(f"{self.kind} value must be positive, got {self.value}")
        floor = MIN_TURN_DEG if self.kind in TURNS else MIN_DISTANCE_M
        if self.value < floor:
            raise ValueError(f"{self.kind} {self.value:g} {self.unit} is below the minimum of {floor:g} {self.unit}")
        ceiling = _CEILING[self.kind]
        if self.value > ceiling:
            raise ValueError(f"{self.kind} {self.value:g} {self.unit} exceeds the hard limit of {ceiling:g}")
        return self

    @property
    def unit(self) -> str:
        return "deg" if self.kind in TURNS else "m"

    def __str__(self) -> str:
        return self.kind if self.value is None else f"{self.kind} {self.value:g}"


class ActionParseError(FlightAppError, ValueError):
    """An action that is not in the vocabulary or not within bounds; the message says why."""


def action_from_data(data: Any) -> Action:
    """Validate untrusted data (e.g. a parsed LLM reply) into an Action, or raise ActionParseError."""
    try:
        return Action.model_validate(data)
    except ValidationError as exc:
        reasons = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'action'}: {e['msg'].removeprefix('Value error, ')}"
            for e in exc.errors(include_url=False)
        )
        raise ActionParseError(f"invalid action: {reasons}") from None


_ALIASES = {"stop": "hover", "hold": "hover", "rtl": "return", "backward": "back", "ascend": "up", "descend": "down"}
_TOKEN = re.compile(r"^\s*([a-z_]+)\s*([-+0-9.eEinfINFaN]+)?\s*(m|deg)?\s*$")


def parse_action(text: str) -> Action:
    """One action from text such as ``forward 20``, ``turn_right 90``, ``up 5 m``, ``land``."""
    m = _TOKEN.match(text.lower())
    if not m:
        raise ActionParseError(f"cannot read {text!r} as an action; use e.g. 'forward 10', 'turn_left 90', 'land'")
    kind = _ALIASES.get(m.group(1), m.group(1))
    if kind not in ACTION_KINDS:
        raise ActionParseError(f"unknown action {m.group(1)!r}; allowed: {', '.join(ACTION_KINDS)}")
    value: float | None = None
    unit = m.group(3)
    if unit is not None:
        expected = "deg" if kind in TURNS else ("m" if kind in MOVES + VERTICAL else None)
        if unit != expected:
            wants = f"takes {expected}" if expected else "takes no value"
            raise ActionParseError(f"{text.strip()!r}: {kind} {wants}, not {unit}")
    if m.group(2) is not None:
        try:
            value = float(m.group(2))
        except ValueError:
            raise ActionParseError(f"{text!r}: {m.group(2)!r} is not a number") from None
    return action_from_data({"kind": kind, "value": value})


def parse_actions(script: str) -> list[Action]:
    """A ``;``- or newline-separated list of actions, e.g. ``"up 5; forward 20; turn_right 90; land"``."""
    parts = [p for p in re.split(r"[;\n]", script) if p.strip()]
    if not parts:
        raise ActionParseError("no actions given")
    return [parse_action(p) for p in parts]

"""Instruction -> ordered sub-goals with their landmark phrases.

Two sources, one result type (:class:`MissionPlan`): a deterministic rule-based splitter (no LLM:
the built-in planners and tests use it) and validation of an LLM's JSON reply. Both keep landmark
phrases as written (lower case), so the perception vocabulary is the instruction's own words.
"""

from __future__ import annotations

import re
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from flight_app.planning.types import MissionPlan, Subgoal

MAX_SUBGOALS = 12
MAX_LANDMARKS = 8

# "next" starts a new step ("next, turn left") unless it is "next to" (a relation inside the clause).
_SPLIT = re.compile(r"[.;!?]|,?\s*\b(?:and then|then|after that|afterwards|finally|next(?!\s+to\b))\b\s*,?", re.I)
#: Words that pick one of several same-caption objects: not part of the landmark's name.
_ORDINALS = {"first", "second", "third", "fourth", "fifth", "last", "nearest", "closest", "farthest", "next"}
_STOP = {
    "to",
    "toward",
    "towards",
    "on",
    "with",
    "by",
    "near",
    "past",
    "at",
    "until",
    "before",
    "after",
    "of",
    "in",
    "and",
    "then",
    "where",
    "which",
    "that",
    "is",
    "are",
    "you",
    "see",
    "there",
    "from",
    "into",
    "onto",
    "over",
    "along",
    "across",
    "around",
    "behind",
    "beside",
    "next",
    "land",
    "turn",
    "fly",
    "go",
    "follow",
    "stop",
    "left",
    "right",
    "keep",
    "when",
    "it",
    "its",
    "while",
    "up",
    "down",
    "straight",
    "ahead",
    "front",
}
_ARTICLE = re.compile(r"\b(?:the|a|an)\s+", re.I)
_WORD = re.compile(r"[a-z][a-z0-9-]*|\S")


def _phrases(clause: str) -> list[str]:
    out: list[str] = []
    for m in _ARTICLE.finditer(clause):
        words: list[str] = []
        tokens = _WORD.findall(clause[m.end() :].lower())
        while tokens and tokens[0] in _ORDINALS:  # "the first red building" names a red building
            tokens.pop(0)
        for w in tokens[:4]:
            if w in _STOP or not w[0].isalpha():
                break
            words.append(w)
        if words:
            phrase = " ".join(words)
            if phrase not in out:
                out.append(phrase)
    return out


def rule_based_plan(instruction: str) -> MissionPlan:
    """Split on sentence ends and 'then' / 'after that' / 'finally'; landmarks are the noun phrases
    after an article ('the red building'), cut at the first preposition or verb."""
    text = " ".join(instruction.split())
    if not text:
        raise ValueError("the instruction is empty")
    clauses = [c.strip(" ,") for c in _SPLIT.split(text) if c and c.strip(" ,")]
    subgoals = [Subgoal(description=c, landmarks=tuple(_phrases(c))) for c in clauses][:MAX_SUBGOALS]
    return MissionPlan(instruction=text, subgoals=tuple(subgoals))


class _Item(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    description: str = Field(min_length=1, max_length=300)
    landmarks: list[str] = Field(max_length=MAX_LANDMARKS)

    @field_validator("landmarks")
    @classmethod
    def _clean(cls, v: list[str]) -> list[str]:
        out = []
        for phrase in v:
            p = " ".join(phrase.lower().split())
            if not 1 <= len(p) <= 60:
                raise ValueError(f"landmark phrase must be 1..60 characters, got {phrase!r}")
            if p not in out:
                out.append(p)
        return out


class _Reply(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    subgoals: list[_Item] = Field(min_length=1, max_length=MAX_SUBGOALS)


def plan_from_reply(instruction: str, data: Any) -> MissionPlan:
    """Validate an LLM's sub-goal JSON into a plan, or raise ValueError with the reason."""
    try:
        reply = _Reply.model_validate(data)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"]) or "reply"
        raise ValueError(f"invalid sub-goal reply: {where}: {first['msg']}") from None
    return MissionPlan(
        instruction=" ".join(instruction.split()),
        subgoals=tuple(Subgoal(i.description.strip(), tuple(i.landmarks)) for i in reply.subgoals),
    )

"""What planners consume and produce. Pure data; no I/O.

A mission has an instruction and an ordered list of sub-goals, each with its landmark phrases; the
union of the phrases (in first-seen order) is the perception vocabulary, and landmark ``k`` of that
list is map label ``k + 1``. At each step a planner gets a :class:`PlanRequest` (STMR window, sub-goal
statuses, recent history) and answers a :class:`PlanResult`: an :class:`Action` or, when it has none,
the reason (an invalid LLM reply is a value, never an exception).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, Protocol

from flight_app.mapping.instances import Landmark
from flight_app.mapping.stmr import Stmr
from flight_app.outcomes import MissionOutcome, Verdict
from flight_app.safety.actions import Action

SubgoalStatus = Literal["todo", "in process", "completed"]
STATUSES: tuple[str, ...] = ("todo", "in process", "completed")


@dataclass(frozen=True)
class Subgoal:
    description: str
    landmarks: tuple[str, ...]
    status: SubgoalStatus = "todo"


@dataclass(frozen=True)
class MissionPlan:
    """The ordered sub-goals. Only statuses change during a mission; the plan itself does not."""

    instruction: str
    subgoals: tuple[Subgoal, ...]

    @property
    def vocabulary(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for sg in self.subgoals:
            for phrase in sg.landmarks:
                seen.setdefault(phrase, None)
        return tuple(seen)

    def label_of(self, phrase: str) -> int:
        """Map label id of a vocabulary phrase (1-based)."""
        return self.vocabulary.index(phrase) + 1

    @property
    def label_names(self) -> dict[int, str]:
        return {i + 1: p for i, p in enumerate(self.vocabulary)}

    def current_index(self) -> int | None:
        """The sub-goal in process, else the first one to do; None when all are completed."""
        for i, sg in enumerate(self.subgoals):
            if sg.status == "in process":
                return i
        for i, sg in enumerate(self.subgoals):
            if sg.status == "todo":
                return i
        return None

    def current_labels(self) -> tuple[int, ...]:
        idx = self.current_index()
        if idx is None:
            return ()
        return tuple(self.label_of(p) for p in self.subgoals[idx].landmarks)

    @property
    def done(self) -> bool:
        return self.current_index() is None

    def with_status(self, index: int, status: SubgoalStatus) -> MissionPlan:
        """A copy with one status changed. Completed sub-goals stay completed (no going back)."""
        if not 0 <= index < len(self.subgoals):
            raise ValueError(f"no sub-goal {index}; there are {len(self.subgoals)}")
        if status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {status!r}")
        if self.subgoals[index].status == "completed" and status != "completed":
            raise ValueError(f"sub-goal {index} is completed and cannot go back to {status!r}")
        subgoals = list(self.subgoals)
        subgoals[index] = replace(subgoals[index], status=status)
        return replace(self, subgoals=tuple(subgoals))


@dataclass(frozen=True)
class HistoryEntry:
    """One past step as the planner sees it."""

    step: int
    action: str
    verdict: Verdict
    reason: str = ""
    position_ned_m: tuple[float, float, float] | None = None
    heading_deg: float | None = None


@dataclass(frozen=True)
class ActionBounds:
    """The action space as the prompt states it (the configured limits)."""

    max_step_m: float = 20.0
    max_vertical_step_m: float = 5.0
    max_turn_deg: float = 180.0


@dataclass(frozen=True)
class PlanRequest:
    """What a planner is asked with: the plan with its statuses, the STMR window, the pose, the
    recent history, the action bounds and the map's landmark instances (confirmed or not, with
    their evidence: what the route executor resolves referents on)."""

    plan: MissionPlan
    stmr: Stmr
    position_ned_m: tuple[float, float, float]
    heading_deg: float
    altitude_m: float
    step: int
    history: tuple[HistoryEntry, ...] = ()
    bounds: ActionBounds = ActionBounds()
    landmarks: tuple[Landmark, ...] = ()


@dataclass(frozen=True)
class PlanResult:
    """A planner's answer. ``action`` None means "no valid action" (``reason`` says why); the runner
    then hovers and the monitor counts the failure."""

    action: Action | None
    reason: str = ""
    plan: MissionPlan | None = None  # the plan with the statuses this step updated
    stop: bool = False  # the planner ends the mission (the action is then hover)
    #: how a stop ends the mission: None, the planner declares the instruction done; or another
    #: outcome it knows (LANDMARK_NOT_FOUND: it looked and did not find what the words name)
    outcome: MissionOutcome | None = None
    thought: str = ""
    raw_reply: str = ""
    prompt: str = ""
    prompt_version: str = ""
    latency_s: float = 0.0
    tokens_in: int = 0
    tokens_out: int = 0
    extra: dict[str, str] = field(default_factory=dict)


class Planner(Protocol):
    """A source of actions. Both calls may take time (an LLM); neither raises for a bad answer."""

    name: str

    async def subgoals(self, instruction: str) -> MissionPlan: ...

    async def next_action(self, request: PlanRequest) -> PlanResult: ...

"""The paper's rule-based baselines and the scripted planner, behind the same Planner interface.

* ``RandomPlanner``: uniformly random actions from the AerialVLN action set (forward 5 m, turns
  15 degrees, up / down 2 m, strafes 5 m, stop), seeded.
* ``SamplingPlanner``: actions drawn from a given distribution over the same set (the paper's
  "action sampling" baseline uses the training set's action frequencies).
* ``ScriptedPlanner``: a fixed list of actions, then stop (used by ``flight-app fly``).
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence

from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import MissionPlan, PlanRequest, PlanResult
from flight_app.safety.actions import Action

#: AerialVLN's discrete actions (value units: metres / degrees).
AERIALVLN_ACTIONS: dict[str, Action] = {
    "forward": Action(kind="forward", value=5.0),
    "turn_left": Action(kind="turn_left", value=15.0),
    "turn_right": Action(kind="turn_right", value=15.0),
    "up": Action(kind="up", value=2.0),
    "down": Action(kind="down", value=2.0),
    "left": Action(kind="left", value=5.0),
    "right": Action(kind="right", value=5.0),
    "stop": Action(kind="hover"),
}
#: A forward-heavy distribution like AerialVLN's training actions (used when none is given).
DEFAULT_DISTRIBUTION: dict[str, float] = {
    "forward": 0.55,
    "turn_left": 0.12,
    "turn_right": 0.12,
    "up": 0.06,
    "down": 0.05,
    "left": 0.04,
    "right": 0.04,
    "stop": 0.02,
}


class SamplingPlanner:
    name = "sampling"

    def __init__(self, distribution: Mapping[str, float] | None = None, *, seed: int = 0) -> None:
        dist = dict(distribution or DEFAULT_DISTRIBUTION)
        unknown = set(dist) - set(AERIALVLN_ACTIONS)
        if unknown or not dist or any(p < 0 for p in dist.values()) or sum(dist.values()) <= 0:
            raise ValueError(f"distribution must weight {sorted(AERIALVLN_ACTIONS)} with non-negative numbers")
        self._names = list(dist)
        self._weights = [dist[n] for n in self._names]
        self._rng = random.Random(seed)

    async def subgoals(self, instruction: str) -> MissionPlan:
        return rule_based_plan(instruction)

    async def next_action(self, request: PlanRequest) -> PlanResult:
        name = self._rng.choices(self._names, self._weights)[0]
        stop = name == "stop"
        return PlanResult(
            AERIALVLN_ACTIONS[name], f"sampled {name}", plan=request.plan, stop=stop, prompt_version=self.name
        )


class RandomPlanner(SamplingPlanner):
    name = "random"

    def __init__(self, *, seed: int = 0) -> None:
        super().__init__(dict.fromkeys(AERIALVLN_ACTIONS, 1.0), seed=seed)


class ScriptedPlanner:
    name = "scripted"

    def __init__(self, actions: Sequence[Action]) -> None:
        self._actions = list(actions)
        self._next = 0

    async def subgoals(self, instruction: str) -> MissionPlan:
        return rule_based_plan(instruction)

    async def next_action(self, request: PlanRequest) -> PlanResult:
        if self._next >= len(self._actions):
            return PlanResult(
                Action(kind="hover"), "script finished", plan=request.plan, stop=True, prompt_version=self.name
            )
        action = self._actions[self._next]
        self._next += 1
        return PlanResult(action, f"script step {self._next}", plan=request.plan, prompt_version=self.name)

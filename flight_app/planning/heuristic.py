"""The heuristic STMR planner: deterministic, no LLM; the simulator's default.

For the current sub-goal it looks for the nearest STMR cell holding one of its landmarks, turns
toward it and flies up to the step limit; a sub-goal is completed when the UAV is within
``completion_radius_m`` of its landmark. While the landmark is unseen it explores in an expanding
square (forward legs, right turns, legs growing every second turn); a rejected move (fence) makes it
turn. After the last sub-goal it stops (hover).
"""

from __future__ import annotations

import math

import numpy as np

from flight_app.mapping.stmr import Stmr
from flight_app.outcomes import Verdict
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import MissionPlan, PlanRequest, PlanResult
from flight_app.safety.actions import Action

_VERSION = "heuristic-1.0"


def nearest_landmark(stmr: Stmr, labels: tuple[int, ...]) -> tuple[float, float, float] | None:
    """(distance_m, d_north_m, d_east_m) from the UAV to the nearest cell holding any of ``labels``."""
    if not labels:
        return None
    rows, cols = np.nonzero(np.isin(stmr.matrix, np.asarray(labels)))
    best: tuple[float, float, float] | None = None
    cn, ce = stmr.center_ned[0], stmr.center_ned[1]
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        n, e = stmr.cell_center_ned(r, c)
        d = math.hypot(n - cn, e - ce)
        if best is None or d < best[0]:
            best = (d, n - cn, e - ce)
    return best


class HeuristicPlanner:
    name = "heuristic"

    def __init__(
        self, *, completion_radius_m: float = 10.0, turn_tolerance_deg: float = 20.0, explore_leg_m: float = 15.0
    ) -> None:
        self.completion_radius_m = completion_radius_m
        self.turn_tolerance_deg = turn_tolerance_deg
        self.explore_leg_m = explore_leg_m
        self._leg = 0
        self._leg_done_m = 0.0

    async def subgoals(self, instruction: str) -> MissionPlan:
        return rule_based_plan(instruction)

    async def next_action(self, request: PlanRequest) -> PlanResult:
        plan = request.plan
        while True:
            idx = plan.current_index()
            if idx is None:
                return PlanResult(
                    Action(kind="hover"), "all sub-goals completed", plan=plan, stop=True, prompt_version=_VERSION
                )
            if plan.subgoals[idx].status == "todo":
                plan = plan.with_status(idx, "in process")
            labels = tuple(plan.label_of(p) for p in plan.subgoals[idx].landmarks)
            if not labels:
                plan = plan.with_status(idx, "completed")  # nothing to look for
                continue
            target = nearest_landmark(request.stmr, labels)
            if target is not None and target[0] <= self.completion_radius_m:
                plan = plan.with_status(idx, "completed")
                self._leg, self._leg_done_m = 0, 0.0
                continue
            break
        if target is None:
            return self._explore(request, plan)
        dist, dn, de = target
        bearing = math.degrees(math.atan2(de, dn))
        rel = (bearing - request.heading_deg + 180.0) % 360.0 - 180.0
        b = request.bounds
        if abs(rel) > self.turn_tolerance_deg:
            turn = float(min(round(abs(rel)), b.max_turn_deg))
            action = Action(kind="turn_right", value=turn) if rel > 0 else Action(kind="turn_left", value=turn)
            return PlanResult(action, f"turn toward landmark {dist:.0f} m away", plan=plan, prompt_version=_VERSION)
        step = max(1.0, min(b.max_step_m, dist - self.completion_radius_m / 2))
        action = Action(kind="forward", value=float(round(step, 1)))
        return PlanResult(action, f"fly toward landmark {dist:.0f} m away", plan=plan, prompt_version=_VERSION)

    def _explore(self, request: PlanRequest, plan: MissionPlan) -> PlanResult:
        last = request.history[-1] if request.history else None
        if last is not None and last.verdict == Verdict.REJECTED and not last.action.startswith("turn"):
            self._leg += 1
            self._leg_done_m = 0.0
            return PlanResult(
                Action(kind="turn_right", value=90.0), "blocked: turn", plan=plan, prompt_version=_VERSION
            )
        leg_len = self.explore_leg_m * (1 + self._leg // 2)
        if self._leg_done_m >= leg_len - 1e-6:
            self._leg += 1
            self._leg_done_m = 0.0
            return PlanResult(
                Action(kind="turn_right", value=90.0), "explore: next leg", plan=plan, prompt_version=_VERSION
            )
        step = min(request.bounds.max_step_m, leg_len - self._leg_done_m)
        self._leg_done_m += step
        return PlanResult(
            Action(kind="forward", value=float(step)), "explore: landmark not seen", plan=plan, prompt_version=_VERSION
        )

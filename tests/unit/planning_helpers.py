"""Small scenes and requests for planner tests."""

from __future__ import annotations

import numpy as np

from flight_app.mapping import SemanticMap
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import MissionPlan, PlanRequest


def landmark(m: SemanticMap, n: float, e: float, label: int, size_m: float = 4.0) -> None:
    g = np.arange(-size_m / 2 + 0.25, size_m / 2, 0.5)
    nn, ee = np.meshgrid(n + g, e + g, indexing="ij")
    m.integrate(np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, -2.0)], axis=1), np.full(nn.size, label))


def request(m: SemanticMap, plan: MissionPlan, pos=(0.0, 0.0, -10.0), heading=0.0, step=0, history=()) -> PlanRequest:
    m.set_label_names(plan.label_names)
    stmr = m.stmr(pos, heading_deg=heading, priority_labels=plan.current_labels())
    return PlanRequest(plan, stmr, pos, heading, -pos[2], step, tuple(history))


PLAN = rule_based_plan("fly to the red building, then go to the white car")

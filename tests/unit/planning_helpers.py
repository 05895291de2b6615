"""Small scenes and requests for planner tests."""

from __future__ import annotations

import numpy as np

from flight_app.mapping import SemanticMap
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import MissionPlan, PlanRequest


def landmark(m: SemanticMap, n: float, e: float, label: int, size_m: float = 4.0, *, confirmed: bool = True) -> None:
    """A landmark centred on (n, e): seen in three frames from three places (a confirmed landmark),
    or with ``confirmed`` False in one."""
    g = np.arange(-size_m / 2 + 0.25, size_m / 2, 0.5)
    nn, ee = np.meshgrid(n + g, e + g, indexing="ij")
    pts = np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, -2.0)], axis=1)
    for k in range(3 if confirmed else 1):
        m.integrate(pts, np.full(nn.size, label), camera_ned_m=(n - 40.0, e + 5.0 * k, -20.0), t_s=float(k))


def request(m: SemanticMap, plan: MissionPlan, pos=(0.0, 0.0, -10.0), heading=0.0, step=0, history=()) -> PlanRequest:
    m.set_label_names(plan.label_names)
    stmr = m.stmr(pos, heading_deg=heading, priority_labels=plan.current_labels())
    landmarks = tuple(m.instances.landmarks())
    return PlanRequest(plan, stmr, pos, heading, -pos[2], step, tuple(history), landmarks=landmarks)


PLAN = rule_based_plan("fly to the red building, then go to the white car")


def escalating_monitor(now: float = 100.0):
    """A monitor that escalates to return at the third failed planner answer, and a healthy flying
    state at ``now`` for it to judge."""
    from flight_app.config import FailsafeConfig, GeofenceConfig
    from flight_app.safety.geofence import AppFence
    from flight_app.safety.monitor import Monitor
    from flight_app.vehicle.state import VehicleState

    monitor = Monitor(
        FailsafeConfig(planner_escalate_after_n=3, planner_escalate_action="return"),
        AppFence.from_config(GeofenceConfig(), (0.0, 0.0, 0.0)),
        telemetry_max_age_s=0.5,
    )
    state = VehicleState(
        connected=True, position_ned_m=(0, 0, -10), position_t_s=now, flight_mode="OFFBOARD", mode_t_s=now,
        gps_fix_type=3, gps_satellites=12, gps_t_s=now,
    )  # fmt: skip
    return monitor, state

"""One evaluation episode, closed loop, with a kinematic vehicle in simulated time.

The loop is the app's own chain of pure parts: world render (the simulated camera) -> ground-truth
perception with the configured matcher -> the mapping pipeline -> the STMR window -> the planner
(any, an LLM included) -> the safety gate (the same gate, limits and fence the flight uses). The
vehicle is kinematic: an approved action's setpoint ramp is followed exactly, frames are rendered
along it (every ``frame_every_m`` metres or ``frame_every_deg`` degrees) and simulated time
advances by the ramp's duration plus ``settle_s``, so an episode runs many times faster than real
time. What this does not exercise (PX4 tracking, MAVLink, the runner's pump and monitor) is what
``--vehicle mavlink`` runs instead, through ``flight-app sim``'s path.

Planner failures count as the monitor would: after ``planner_escalate_after_n`` the configured
escalation ends the episode (``return`` puts the UAV back at home, ``land`` where it is).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from flight_app.config import AppConfig
from flight_app.mapping.geometry import CameraMount, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.mapping.semantic_map import SemanticMap
from flight_app.perception.ground_truth import GroundTruthPerceptor
from flight_app.perception.matching import make_matcher
from flight_app.planning.types import ActionBounds, HistoryEntry, Planner, PlanRequest, PlanResult
from flight_app.safety.gate import GateLimits, SafetyGate
from flight_app.safety.geofence import AppFence
from flight_app.sim.camera import d435_like_intrinsics
from flight_app.sim.scenario import Scenario, widen_fence
from flight_app.sim.world import CLASSES, DepthNoise, World, generate_world, render
from flight_app.sources.frames import Frame
from flight_app.vehicle.state import VehicleState


@dataclass(frozen=True)
class LoopOptions:
    max_steps: int = 80
    frame_every_m: float = 8.0
    frame_every_deg: float = 45.0
    settle_s: float = 1.0
    width_px: int = 320
    height_px: int = 240
    depth_max_m: float = 60.0
    sim_time_limit_s: float | None = None  # end the episode (outcome "time limit") after this much


@dataclass
class EpisodeResult:
    name: str
    planner: str
    outcome: str  # stop | land | return | step cap | failsafe
    metrics: dict[str, Any]
    steps: int
    gate_rejections: int = 0
    planner_failures: int = 0
    failsafes: list[str] = field(default_factory=list)
    fence_violations: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    llm_tokens: int = 0
    llm_latency_s: float = 0.0
    path_ned_m: list[list[float]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def eval_config(base: AppConfig, scenario: Scenario) -> AppConfig:
    """The fence of the flight (``base``'s, widened to hold the scenario as ``flight-app sim`` does)."""
    data = base.model_dump()
    widen_fence(data["safety"]["geofence"], scenario)
    return AppConfig.model_validate(data)


class _Kinematic:
    """Pose and simulated time of the kinematic vehicle; a fresh, flying, OFFBOARD state for the gate."""

    def __init__(self, altitude_m: float) -> None:
        self.ned = (0.0, 0.0, -altitude_m)
        self.yaw_deg = 0.0
        self.t_s = 1000.0

    def pose(self) -> Pose:
        return Pose.from_euler_deg(self.ned, yaw_deg=self.yaw_deg)

    def state(self) -> VehicleState:
        t = self.t_s
        return VehicleState(
            connected=True,
            connected_t_s=t,
            position_ned_m=self.ned,
            position_t_s=t,
            yaw_deg=self.yaw_deg,
            attitude_t_s=t,
            flight_mode="OFFBOARD",
            mode_t_s=t,
            armed=True,
            armed_t_s=t,
            in_air=True,
            landed_state="IN_AIR",
            landed_t_s=t,
            battery_pct=90.0,
            battery_t_s=t,
            gps_fix_type=3,
            gps_satellites=12,
            gps_t_s=t,
            home_ned_m=(0.0, 0.0, 0.0),
        )


async def run_episode(
    scenario: Scenario,
    planner: Planner,
    *,
    config: AppConfig | None = None,
    options: LoopOptions | None = None,
    world: World | None = None,
    recorder: Any = None,
    on_step: Callable[[int, float, SemanticMap], None] | None = None,
) -> EpisodeResult:
    """``recorder`` (a FlightRecorder) gets every frame and decision; ``on_step(step, sim_t_s, map)``
    is called after each step (the soak benchmark samples memory there)."""
    t_wall = time.perf_counter()
    opts = options or LoopOptions()
    cfg = eval_config(config or AppConfig(), scenario)
    world = world or generate_world(scenario.seed)
    mount = CameraMount(pitch_deg=cfg.camera.mount.pitch_deg)
    intr = d435_like_intrinsics(opts.width_px, opts.height_px)
    noise = DepthNoise(k_per_m=0.004 * (20.0 / opts.depth_max_m) ** 2, max_range_m=opts.depth_max_m)
    rng = np.random.default_rng(scenario.seed)
    fence = AppFence.from_config(cfg.safety.geofence, (0.0, 0.0, 0.0), None)
    gate = SafetyGate(GateLimits.from_config(cfg), fence)
    lim = cfg.safety.limits
    bounds = ActionBounds(lim.max_step_m, lim.max_vertical_step_m, 180.0)
    perceptor = GroundTruthPerceptor(
        {i: CLASSES[c] for i, c in world.instance_class.items()},
        matcher=make_matcher(cfg.perception.matcher, cfg.perception.match_threshold),
    )
    plan = await planner.subgoals(scenario.instruction)
    perceptor.set_vocabulary(plan.vocabulary)
    pipe = MappingPipeline(MappingParams(voxel_m=cfg.mapping.voxel_m, max_range_m=opts.depth_max_m), mount)
    pipe.map.set_label_names(plan.label_names)
    v = _Kinematic(scenario.altitude_m)
    res = EpisodeResult(scenario.name, planner.name, "step cap", {}, 0)
    path: list[tuple[float, float, float]] = [(0.0, 0.0, -scenario.altitude_m)]
    seq = [0]

    def observe() -> None:
        pose = v.pose()
        out = render(world, pose, mount, intr, noise=noise, rng=rng)
        seq[0] += 1
        frame = Frame(seq[0], v.t_s, out.rgb, out.depth_m, intr, pose, out.instance, world.captions)
        labels = perceptor.perceive(frame).label_image(intr.height, intr.width)
        pipe.add_frame(frame.depth_m, intr, pose, labels)
        if recorder is not None:
            recorder.record_frame(frame.seq, v.t_s, frame.rgb, frame.depth_m, intr, pose, labels)

    history: list[HistoryEntry] = []
    target: tuple[float, float, float, float] | None = None
    latencies: list[float] = []
    observe()
    for step in range(opts.max_steps):
        if opts.sim_time_limit_s is not None and v.t_s - 1000.0 >= opts.sim_time_limit_s:
            res.outcome = "time limit"
            break
        if on_step is not None and step:
            on_step(step, v.t_s - 1000.0, pipe.map)
        res.steps = step + 1
        stmr = pipe.map.stmr(
            v.ned,
            heading_deg=v.yaw_deg,
            cells=cfg.mapping.stmr_cells,
            cell_m=cfg.mapping.stmr_cell_m,
            orientation=cfg.mapping.orientation,
            priority_labels=plan.current_labels(),
            height_layer=cfg.mapping.height_layer,
        )
        request = PlanRequest(
            plan, stmr, v.ned, v.yaw_deg, -v.ned[2], step, tuple(history[-cfg.planner.history_len :]), bounds
        )
        result: PlanResult = await planner.next_action(request)
        latencies.append(result.latency_s)
        res.llm_tokens += result.tokens_in + result.tokens_out
        if result.plan is not None:
            plan = result.plan
        if result.stop:
            res.outcome = "stop"
            break
        if result.action is None:
            res.planner_failures += 1
            history.append(HistoryEntry(step, "none", "no action", result.reason, v.ned, v.yaw_deg))
            v.t_s += 1.0
            if res.planner_failures >= cfg.failsafe.planner_escalate_after_n:
                action = cfg.failsafe.planner_escalate_action
                res.failsafes.append(f"planner: {action}")
                res.outcome = "failsafe"
                if action == "return":
                    path.append((0.0, 0.0, v.ned[2]))
                break
            continue
        decision = gate.evaluate(result.action, v.state(), v.t_s, target)
        if recorder is not None:
            recorder.record(
                "/safety/decision",
                v.t_s,
                {
                    "action": str(result.action),
                    "kind": decision.kind,
                    "reason": decision.reason,
                    "target": list(decision.ramp.target) if decision.ramp else None,
                },
            )
        if not decision.approved:
            res.gate_rejections += 1
            history.append(HistoryEntry(step, str(result.action), "rejected", decision.reason, v.ned, v.yaw_deg))
            v.t_s += 0.5
            continue
        if decision.kind in ("land", "return"):
            res.outcome = decision.kind
            if decision.kind == "return":
                path.append((0.0, 0.0, v.ned[2]))
            break
        assert decision.ramp is not None
        ramp = decision.ramp
        dist = math.dist(ramp.start[:3], ramp.target[:3])
        turn = abs(ramp.target[3] - ramp.start[3])
        pieces = max(1, math.ceil(max(dist / opts.frame_every_m, turn / opts.frame_every_deg)))
        t0 = v.t_s
        for k in range(1, pieces + 1):
            sp = ramp.at(t0 + ramp.duration_s * k / pieces)
            v.ned, v.yaw_deg = (sp.north_m, sp.east_m, sp.down_m), sp.yaw_deg % 360.0
            v.t_s = t0 + ramp.duration_s * k / pieces
            if fence.point_clearance(v.ned[:2]) < 0.0:
                res.fence_violations += 1
            observe()
            path.append(v.ned)
        v.t_s += opts.settle_s
        target = ramp.target
        history.append(HistoryEntry(step, str(result.action), "accepted", "", v.ned, v.yaw_deg))
    res.metrics = scenario.score(path, steps=res.steps, step_cap=opts.max_steps)
    res.sim_time_s = round(v.t_s - 1000.0, 1)
    res.wall_time_s = round(time.perf_counter() - t_wall, 2)
    res.llm_latency_s = round(float(np.mean(latencies)) if latencies else 0.0, 3)
    res.path_ned_m = [[round(c, 1) for c in p] for p in path]
    return res

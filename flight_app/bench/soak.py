"""`flight-app bench soak`: an accelerated long flight; does anything grow that should not?

One continuous mission of ``sim_hours`` simulated hours in the seed-0 world: the whole mission
runtime (pump, monitor, perception, mapping, recorder) with the evaluation's kinematic vehicle in
virtual time (an hour takes minutes), a wandering planner that stops only when the time is up
(random turns, 20 m legs; the fence turns it back), every frame perceived, mapped and recorded to
MCAP through the flight recorder. Sampled along the way: resident memory, Python
threads and asyncio tasks, the map's voxels and bytes. Reported: memory growth from the end of
the first 10 % to the end (target < 10 %; the map itself is allowed to grow and is shown apart),
threads / tasks at start and end, recorder messages and drops.

What it does not cover: MAVLink and MAVSDK (`bench pump` measures a mission over them).
Printed, never asserted.
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.clock import Clock, current_clock, run_virtual
from flight_app.config import AppConfig
from flight_app.eval.evaluator import EVAL_CAMERA_FPS, KINEMATIC_AIRFRAME
from flight_app.mission.app import MissionParts, mapping_pipeline
from flight_app.mission.simulated import SimOutcome, sim_config, simulate_mission
from flight_app.outcomes import Verdict
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import MissionPlan, PlanRequest, PlanResult
from flight_app.safety.actions import Action
from flight_app.sim.scenario import builtin_scenario

TARGET_GROWTH_PCT = 10.0


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size of this process or ``pid`` (Linux /proc; 0 elsewhere or once it is gone)."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def children_rss_mb() -> float:
    """Resident set size of this process's children (the perception and mapping processes)."""
    pids: set[str] = set()
    try:
        for task in os.listdir("/proc/self/task"):
            with open(f"/proc/self/task/{task}/children") as f:
                pids.update(f.read().split())
    except OSError:
        return 0.0
    return sum(rss_mb(pid) for pid in pids)


class Wander:
    """Never done: random turns and 20 m legs (a rejected leg turns it), until ``until_s`` on
    ``clock``, then stop; ``on_step`` is called before each answer (the soak samples there)."""

    name = "wander"

    def __init__(self, clock: Clock, until_s: float, on_step: Callable[[], None], seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.turn_next = False
        self.clock = clock
        self.until_s = until_s
        self.on_step = on_step

    async def subgoals(self, instruction: str) -> MissionPlan:
        return rule_based_plan(instruction)

    async def next_action(self, request: PlanRequest) -> PlanResult:
        self.on_step()
        if self.clock.monotonic() >= self.until_s:
            return PlanResult(None, "soak time is up", stop=True, plan=request.plan)
        last = request.history[-1] if request.history else None
        if self.turn_next or (last is not None and last.verdict == Verdict.REJECTED):
            self.turn_next = False
            deg = float(self.rng.integers(30, 150))
            turn = (
                Action(kind="turn_right", value=deg) if self.rng.random() < 0.5 else Action(kind="turn_left", value=deg)
            )
            return PlanResult(turn, "wander", plan=request.plan)
        self.turn_next = self.rng.random() < 0.4
        return PlanResult(Action(kind="forward", value=20.0), "wander", plan=request.plan)


def run(sim_hours: float = 1.0) -> dict[str, Any]:
    limit_s = sim_hours * 3600.0
    samples: list[dict[str, float]] = []
    t_wall = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        outcome = run_virtual(_soak(limit_s, Path(tmp), samples))
    wall_s = time.perf_counter() - t_wall
    return _summary(sim_hours, outcome, samples, wall_s)


async def _soak(limit_s: float, out_dir: Path, samples: list[dict[str, float]]) -> SimOutcome:
    """Fly the wandering mission for ``limit_s`` simulated seconds, sampling every 10th step."""
    config = AppConfig(
        camera={"sim_fps": EVAL_CAMERA_FPS},
        planner={"max_steps": 1000},  # the most the config allows: more than an hour of legs
        recorder={"min_free_disk_mb": 0},
    )
    scenario = builtin_scenario(0)
    # The pipeline the mission maps into, built as simulate_mission builds its own, kept to sample the map.
    mapping = mapping_pipeline(sim_config(config, scenario, vehicle_url=config.vehicle.url, out_dir=out_dir))
    clock = current_clock()
    t0 = clock.monotonic()
    steps = [0]

    def sample() -> None:
        semantic_map = mapping.map
        samples.append(
            {
                "sim_t_s": round(clock.monotonic() - t0, 1),
                "rss_mb": round(rss_mb(), 1),
                "children_rss_mb": round(children_rss_mb(), 1),
                "py_blocks": sys.getallocatedblocks(),  # Python's live memory blocks: a leak shows here
                "map_mb": round(semantic_map.nbytes() / 1e6, 1),
                "map_voxels": semantic_map.voxel_count,
                "threads": threading.active_count(),
                "tasks": len(asyncio.all_tasks()),
            }
        )

    def on_step() -> None:
        steps[0] += 1
        if steps[0] % 10 == 1:
            sample()

    outcome = await simulate_mission(
        config,
        scenario=scenario,
        parts=MissionParts(planner=Wander(clock, t0 + limit_s, on_step), mapping=mapping),
        vehicle="kinematic",
        out_dir=out_dir,
        px4_params=KINEMATIC_AIRFRAME,
        on_simulator=lambda vehicle: setattr(vehicle.model, "drain_pct_s", 0.0),  # an hour on one battery
        report=False,
    )
    sample()
    return outcome


def _summary(sim_hours: float, outcome: SimOutcome, samples: list[dict[str, float]], wall_s: float) -> dict[str, Any]:
    limit_s = sim_hours * 3600.0
    m, rec = outcome.mission, outcome.recorder
    first = next((s for s in samples if s["sim_t_s"] >= 0.1 * limit_s), samples[0] if samples else None)
    last = samples[-1] if samples else None
    in_flight = samples[-2] if len(samples) > 1 else last
    # Growth of everything but the map (which grows with the area seen, by design).
    growth = (
        round(100.0 * ((last["rss_mb"] - last["map_mb"]) - (first["rss_mb"] - first["map_mb"])) / first["rss_mb"], 1)
        if first and last and first["rss_mb"]
        else float("nan")
    )

    def span(key: str) -> list[float] | None:
        return [first[key], last[key]] if first and last else None

    return {
        "sim_hours": sim_hours,
        "outcome": outcome.outcome,
        "wall_time_s": round(wall_s, 1),
        "speed_up": round(outcome.duration_s / max(wall_s, 1e-9), 1),
        "steps": len(m.steps),
        "gate_rejections": sum(s.verdict == Verdict.REJECTED for s in m.steps),
        "failsafes": [f["cause"] + ": " + f["action"] for f in m.flight.failsafes],
        "fence_violations": m.fence_violations,
        "rss_mb_after_10pct": first["rss_mb"] if first else None,
        "rss_mb_end": last["rss_mb"] if last else None,
        # the child processes, apart (the growth figure stays the app process's own), at the last
        # sample in flight: the one after the mission is taken once they have ended
        "children_rss_mb_after_10pct_end": [first["children_rss_mb"], in_flight["children_rss_mb"]]
        if first and in_flight
        else None,
        "map_mb_after_10pct_end": span("map_mb"),
        "map_voxels_end": last["map_voxels"] if last else None,
        "memory_growth_pct": growth,
        "py_blocks_after_10pct_end": span("py_blocks"),
        "target_growth_pct": TARGET_GROWTH_PCT,
        "threads_start_end": [samples[0]["threads"], last["threads"]] if last else None,
        "tasks_start_end": [samples[0]["tasks"], last["tasks"]] if last else None,
        "recorder": {
            "messages": rec.messages if rec else 0,
            "dropped": rec.dropped if rec else {},
            "bytes": rec.bytes if rec else 0,
        },
        "samples": samples,
    }


def format_table(r: dict[str, Any]) -> str:
    ok = "ok" if r["memory_growth_pct"] < r["target_growth_pct"] else "MISSED"
    return "\n".join(
        [
            f"soak: {r['sim_hours']:g} simulated hour(s) in {r['wall_time_s']:.0f} s ({r['speed_up']:g}x), "
            f"{r['steps']} steps, {r['gate_rejections']} gate rejections, {r['fence_violations']} fence violations",
            f"  mission: {r['outcome']}, failsafes {', '.join(r['failsafes']) or 'none'}",
            f"  memory {r['rss_mb_after_10pct']} MB after 10 % -> {r['rss_mb_end']} MB at the end, of which the map "
            f"{r['map_mb_after_10pct_end'][0]} -> {r['map_mb_after_10pct_end'][1]} MB ({r['map_voxels_end']} voxels)",
            f"  growth without the map {r['memory_growth_pct']:+.1f} %  target < {r['target_growth_pct']:g} %  {ok}",
            f"  child processes (perception, mapping) {r['children_rss_mb_after_10pct_end'][0]} -> "
            f"{r['children_rss_mb_after_10pct_end'][1]} MB",
            f"  Python memory blocks {r['py_blocks_after_10pct_end'][0]:,} -> {r['py_blocks_after_10pct_end'][1]:,} "
            "(the map, the recording's chunk index, the flown path and the step records grow with the flight)",
            f"  threads {r['threads_start_end']}, asyncio tasks {r['tasks_start_end']} (start, end)",
            f"  recorder: {r['recorder']['messages']} messages, {r['recorder']['bytes'] / 1e6:.0f} MB, "
            f"dropped {r['recorder']['dropped'] or 'none'}",
        ]
    )

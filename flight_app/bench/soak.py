"""`flight-app bench soak`: an accelerated long flight; does anything grow that should not?

One continuous flight of ``sim_hours`` simulated hours in the seed-0 world with the kinematic
vehicle of the evaluator (simulated time: an hour takes a few minutes), a wandering planner that
never stops (random turns, 20 m legs; the fence turns it back), every frame perceived, mapped and
recorded to MCAP through the flight recorder. Sampled along the way: resident memory, Python
threads and asyncio tasks, the map's voxels and bytes. Reported: memory growth from the end of
the first 10 % to the end (target < 10 %; the map itself is allowed to grow and is shown apart),
threads / tasks at start and end, recorder messages and drops.

What it does not cover: the real-time MAVLink runtime (its pump and tasks are measured by
`bench pump` over a mission). Printed, never asserted.
"""

from __future__ import annotations

import asyncio
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.eval.closed_loop import LoopOptions, run_episode
from flight_app.mapping.semantic_map import SemanticMap
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import MissionPlan, PlanRequest, PlanResult
from flight_app.record import FlightRecorder
from flight_app.safety.actions import Action
from flight_app.sim.scenario import builtin_scenario

TARGET_GROWTH_PCT = 10.0


def rss_mb() -> float:
    """Resident set size of this process (Linux /proc; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return 0.0
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


class Wander:
    name = "wander"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.turn_next = False

    async def subgoals(self, instruction: str) -> MissionPlan:
        return rule_based_plan(instruction)

    async def next_action(self, request: PlanRequest) -> PlanResult:
        last = request.history[-1] if request.history else None
        if self.turn_next or (last is not None and last.verdict == "rejected"):
            self.turn_next = False
            deg = float(self.rng.integers(30, 150))
            turn = (
                Action(kind="turn_right", value=deg) if self.rng.random() < 0.5 else Action(kind="turn_left", value=deg)
            )
            return PlanResult(turn, "wander", plan=request.plan)
        self.turn_next = self.rng.random() < 0.4
        return PlanResult(Action(kind="forward", value=20.0), "wander", plan=request.plan)


def run(sim_hours: float = 1.0) -> dict[str, Any]:
    scenario = builtin_scenario(0)
    limit_s = sim_hours * 3600.0
    samples: list[dict[str, float]] = []
    maps: list[SemanticMap] = []

    async def go(recorder: FlightRecorder) -> Any:
        def sample(sim_t_s: float) -> None:
            samples.append(
                {
                    "sim_t_s": round(sim_t_s, 1),
                    "rss_mb": round(rss_mb(), 1),
                    "map_mb": round(maps[-1].nbytes() / 1e6, 1) if maps else 0.0,
                    "map_voxels": maps[-1].voxel_count if maps else 0,
                    "threads": threading.active_count(),
                    "tasks": len(asyncio.all_tasks()),
                }
            )

        def on_step(step: int, sim_t_s: float, semantic_map: SemanticMap) -> None:
            if not maps:
                maps.append(semantic_map)
            if step % 10 == 0:
                sample(sim_t_s)

        opts = LoopOptions(max_steps=10**9, sim_time_limit_s=limit_s)
        result = await run_episode(scenario, Wander(), options=opts, recorder=recorder, on_step=on_step)
        sample(result.sim_time_s)
        return result

    with tempfile.TemporaryDirectory() as tmp:
        recorder = FlightRecorder(Path(tmp) / "soak.mcap", min_free_disk_mb=0)
        recorder.start()
        try:
            result = asyncio.run(go(recorder))
        finally:
            rec = recorder.stop()
    first = next((s for s in samples if s["sim_t_s"] >= 0.1 * limit_s), samples[0] if samples else None)
    last = samples[-1] if samples else None
    # Growth of everything but the map (which grows with the area seen, by design).
    growth = (
        round(100.0 * ((last["rss_mb"] - last["map_mb"]) - (first["rss_mb"] - first["map_mb"])) / first["rss_mb"], 1)
        if first and last and first["rss_mb"]
        else float("nan")
    )
    return {
        "sim_hours": sim_hours,
        "wall_time_s": result.wall_time_s,
        "speed_up": round(result.sim_time_s / max(result.wall_time_s, 1e-9), 1),
        "steps": result.steps,
        "gate_rejections": result.gate_rejections,
        "fence_violations": result.fence_violations,
        "rss_mb_after_10pct": first["rss_mb"] if first else None,
        "rss_mb_end": last["rss_mb"] if last else None,
        "map_mb_after_10pct_end": [first["map_mb"], last["map_mb"]] if first and last else None,
        "map_voxels_end": last["map_voxels"] if last else None,
        "memory_growth_pct": growth,
        "target_growth_pct": TARGET_GROWTH_PCT,
        "threads_start_end": [samples[0]["threads"], last["threads"]] if last else None,
        "tasks_start_end": [samples[0]["tasks"], last["tasks"]] if last else None,
        "recorder": {"messages": rec.messages, "dropped": rec.dropped, "bytes": rec.bytes},
        "samples": samples,
    }


def format_table(r: dict[str, Any]) -> str:
    ok = "ok" if r["memory_growth_pct"] < r["target_growth_pct"] else "MISSED"
    return "\n".join(
        [
            f"soak: {r['sim_hours']:g} simulated hour(s) in {r['wall_time_s']:.0f} s ({r['speed_up']:g}x), "
            f"{r['steps']} steps, {r['gate_rejections']} gate rejections, {r['fence_violations']} fence violations",
            f"  memory {r['rss_mb_after_10pct']} MB after 10 % -> {r['rss_mb_end']} MB at the end, of which the map "
            f"{r['map_mb_after_10pct_end'][0]} -> {r['map_mb_after_10pct_end'][1]} MB ({r['map_voxels_end']} voxels)",
            f"  growth without the map {r['memory_growth_pct']:+.1f} %  target < {r['target_growth_pct']:g} %  {ok}",
            f"  threads {r['threads_start_end']}, asyncio tasks {r['tasks_start_end']} (start, end)",
            f"  recorder: {r['recorder']['messages']} messages, {r['recorder']['bytes'] / 1e6:.0f} MB, "
            f"dropped {r['recorder']['dropped'] or 'none'}",
        ]
    )

"""`flight-app bench eval`: how long `flight-app eval` takes on a shipped split (kinematic vehicle,
virtual time, ground-truth perception): the run's wall seconds against the target of 60 s for 50
episodes with two workers, the episode-seconds behind it and how much faster than real time the
episodes flew. A fresh temporary output directory each time, so nothing is resumed."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from flight_app.eval.evaluator import EvalOptions, evaluate
from flight_app.eval.tasks import load_suite

#: The wall time a 50-episode split may take with ``--workers 2`` (scaled to the episodes run).
TARGET_S_PER_50_EPISODES = 60.0


def run(
    suite: str = "complex", planner: str = "rules", workers: int = 2, episodes: int | None = None
) -> dict[str, Any]:
    split, todo = load_suite(suite)
    todo = todo[:episodes] if episodes else todo
    with tempfile.TemporaryDirectory(prefix="flight-app-bench-eval-") as out_dir:
        t0 = time.perf_counter()
        report = evaluate(split, todo, EvalOptions(planner=planner), out_dir=Path(out_dir), workers=workers)
        wall_s = time.perf_counter() - t0
    s = report["summary"]
    return {
        "suite": suite,
        "planner": planner,
        "workers": workers,
        "cpus": os.cpu_count(),
        "episodes": len(todo),
        "wall_s": round(wall_s, 1),
        "target_s": round(TARGET_S_PER_50_EPISODES * len(todo) / 50, 1),
        "episode_s": s["wall_time_s"],
        "simulated_s": s["simulated_s"],
        "speedup_x": s["speedup_x"],
        "sr": s["sr"],
    }


def format_table(r: dict[str, Any]) -> str:
    verdict = "ok" if r["wall_s"] <= r["target_s"] else "MISSED"
    return "\n".join(
        (
            f"eval benchmark: {r['episodes']} {r['suite']} episodes, planner {r['planner']}, "
            f"{r['workers']} workers on {r['cpus']} CPUs",
            f"  wall {r['wall_s']:.1f} s  target <= {r['target_s']:g} s  {verdict}",
            f"  {r['episode_s']:.0f} episode-seconds, {r['simulated_s']:.0f} s of simulated flight "
            f"({r['speedup_x']}x real time), SR {r['sr']}",
        )
    )

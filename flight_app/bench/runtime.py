"""`flight-app bench pump` / `bench e2e`: the whole mission runtime under load, measured from outside.

One simulated mission (seed 0: simulated PX4 over MAVLink, simulated camera at 5 fps, ground-truth
perception, mapping, the recorder) with a slow planner (the heuristic behind ``planner_delay_s`` of
waiting, like an LLM) flies while the runner timestamps every setpoint it sends; it flies once per
layout of :data:`LAYOUTS` (before: the heavy work in the app's threads; after: in child processes,
the loop real-time where permitted), each in a fresh interpreter, and the ratios are printed:

* pump: setpoint rate, interval percentiles and the largest interval over the offboard phase, the
  mission's largest event-loop stall (sampled every 100 ms). Targets: >= 10 Hz, p99 <= 1.5x the
  nominal interval, stall <= 50 ms.
* e2e: per step, the time stamp of the newest frame in the map the planner read (the simulated
  camera stamps a frame when it has drawn it, as a camera that delivers at once) -> the runner
  sending the first setpoint of the resulting action, minus the planner's own time. Target
  <= 100 ms with the ground-truth perceptor on the CI machine. The wait for that frame is part of
  it; the planner's (LLM's) thinking is not.

Printed, never asserted.
"""

from __future__ import annotations

import asyncio
import bisect
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.config import AppConfig
from flight_app.logs import child_settings, configure_child
from flight_app.mission.runtime import StepRecord
from flight_app.outcomes import Verdict
from flight_app.planning.heuristic import HeuristicPlanner
from flight_app.planning.types import MissionPlan, PlanRequest, PlanResult

TARGETS = {
    "rate_hz_min": 10.0,
    "p99_over_nominal_max": 1.5,
    "max_interval_ms": 250.0,  # PX4's offboard-loss time is 1 s; the app's own monitor runs in the pump
    "max_stall_ms": 50.0,
    "e2e_ms_max": 100.0,
}
# A quick airframe so that the benchmark takes about a minute, not three.
_FAST = {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 3.0, "MPC_Z_VEL_MAX_DN": 3.0, "MPC_XY_VEL_MAX": 8.0}


class SlowPlanner:
    """The heuristic planner behind a fixed wait: an LLM's latency without an LLM."""

    name = "heuristic+delay"

    def __init__(self, delay_s: float) -> None:
        self.inner = HeuristicPlanner()
        self.delay_s = delay_s

    async def subgoals(self, instruction: str) -> MissionPlan:
        return await self.inner.subgoals(instruction)

    async def next_action(self, request: PlanRequest) -> PlanResult:
        await asyncio.sleep(self.delay_s)
        return await self.inner.next_action(request)


def _pct(values: list[float], q: float) -> float:
    return round(float(np.percentile(values, q)), 2) if values else float("nan")


def _hog(stop: Any) -> None:
    """A process that keeps one core busy until ``stop`` is set (the CPU load of ``--load``)."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


#: The two ways the same mission flies, each in a fresh interpreter: as the app ran before
#: (perception and mapping in its worker threads, OpenBLAS's default of a thread per core, the loop
#: at normal priority) and as it ships (child processes ``runtime.compute_nice`` nicer, one BLAS
#: thread, the event loop at SCHED_FIFO 20 where this user may: the systemd unit allows it).
LAYOUTS: dict[str, dict[str, Any]] = {
    "before": {"blas_threads": None, "runtime": {"compute": "thread", "realtime_priority": 0}},
    "after": {"blas_threads": 1, "runtime": {"compute": "process", "realtime_priority": 20}},
}


def run(
    planner_delay_s: float = 1.0,
    seed: int = 0,
    load: int = 0,
    camera_px: tuple[int, int] = (320, 240),
    layouts: tuple[str, ...] = ("before", "after"),
) -> dict[str, Any]:
    """The mission once per layout of :data:`LAYOUTS`; with ``load`` that many busy processes share
    the CPU meanwhile (how much the pump suffers from the other stages and the load);
    ``camera_px``: the simulated camera's width, height."""
    import multiprocessing

    stop = multiprocessing.Event()
    hogs = [multiprocessing.Process(target=_hog, args=(stop,), daemon=True) for _ in range(load)]
    for h in hogs:
        h.start()
    try:
        runs = {name: _in_fresh_process(name, planner_delay_s, seed, camera_px) for name in layouts}
    finally:
        stop.set()
        for h in hogs:
            h.join(5.0)
    doc: dict[str, Any] = {
        "planner_delay_s": planner_delay_s,
        "cpu_load_processes": load,
        "camera_px": list(camera_px),
        "targets": TARGETS,
        "runs": runs,
    }
    if "before" in runs and "after" in runs:
        b, a = runs["before"]["pump"], runs["after"]["pump"]
        doc["after_over_before"] = {k: round(a[k] / b[k], 2) if b[k] else float("nan") for k in ("p99_ms", "max_ms")}
    return doc


def _in_fresh_process(layout: str, planner_delay_s: float, seed: int, camera_px: tuple[int, int]) -> dict[str, Any]:
    """One mission in a spawned interpreter with the layout's BLAS threads (read when numpy loads)."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    threads = LAYOUTS[layout]["blas_threads"] or os.cpu_count() or 1
    saved = os.environ.get("OPENBLAS_NUM_THREADS")
    os.environ["OPENBLAS_NUM_THREADS"] = str(threads)  # the child inherits the environment it starts with
    try:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(1, ctx, initializer=configure_child, initargs=(child_settings(),)) as pool:
            result: dict[str, Any] = pool.submit(_run, layout, planner_delay_s, seed, camera_px).result()
    finally:
        if saved is None:
            os.environ.pop("OPENBLAS_NUM_THREADS", None)
        else:
            os.environ["OPENBLAS_NUM_THREADS"] = saved
    result["blas_threads"] = threads
    return result


def _run(layout: str, planner_delay_s: float, seed: int, camera_px: tuple[int, int]) -> dict[str, Any]:
    from flight_app.mission.app import MissionParts
    from flight_app.mission.simulated import simulate_mission

    base = AppConfig(
        safety={"limits": {"max_horizontal_speed_mps": 8.0, "max_vertical_speed_mps": 3.0}},
        recorder={"min_free_disk_mb": 0},
        runtime=LAYOUTS[layout]["runtime"],
    )
    with tempfile.TemporaryDirectory() as tmp:
        outcome = asyncio.run(
            simulate_mission(
                base,
                seed=seed,
                parts=MissionParts(planner=SlowPlanner(planner_delay_s)),
                out_dir=Path(tmp),
                px4_params=_FAST,
                camera_px=camera_px,
            )
        )
    m = outcome.mission
    return {
        "mission": {"outcome": m.outcome, "steps": len(m.steps), "sr": outcome.metrics.get("sr")},
        "runtime": m.runtime,
        # The runner's own send times (the autopilot also receives MAVSDK's background re-sends of
        # the last setpoint, which would hide a stalled pump).
        "pump": {
            **pump_stats(outcome.setpoint_send_times, 1000.0 / base.safety.limits.setpoint_rate_hz),
            "max_loop_stall_ms": m.max_loop_stall_ms,
        },
        "e2e": e2e_stats(m.steps, outcome.setpoint_send_times, 1.0 / base.safety.limits.setpoint_rate_hz),
    }


def pump_stats(send_times_s: list[float], nominal_ms: float) -> dict[str, Any]:
    """Rate and interval percentiles of the setpoints sent (the pump runs from offboard entry to the
    landing command, so every interval counts)."""
    intervals = list(np.diff(send_times_s) * 1000.0) if len(send_times_s) > 1 else []
    duration = send_times_s[-1] - send_times_s[0] if len(send_times_s) > 1 else 0.0
    return {
        "setpoints": len(send_times_s),
        "duration_s": round(duration, 1),
        "rate_hz": round((len(send_times_s) - 1) / duration, 2) if duration else 0.0,
        "nominal_interval_ms": nominal_ms,
        "p50_ms": _pct(intervals, 50),
        "p99_ms": _pct(intervals, 99),
        "max_ms": round(max(intervals), 1) if intervals else float("nan"),
        "p99_over_nominal": round(_pct(intervals, 99) / nominal_ms, 2) if intervals else float("nan"),
    }


def e2e_stats(steps: list[StepRecord], send_times_s: list[float], period_s: float) -> dict[str, Any]:
    """Per accepted step: newest mapped frame's capture -> first setpoint sent after the decision,
    minus the planner's time. Beside it, from the same run, what a pump that only sends on its
    ticks (as it did before it was woken by a new target) would have taken: the decision -> the
    tick it cut short (the setpoint before the decision + ``period_s``)."""
    e2e, planner_ms, to_setpoint, to_tick, to_mapped, to_stmr = [], [], [], [], [], []
    for s in steps:
        if s.frame_t_s is None or s.action is None or s.verdict != Verdict.ACCEPTED:
            continue
        k = bisect.bisect_right(send_times_s, s.decided_t_s)
        if k < len(send_times_s):
            think = s.decided_t_s - s.planned_t_s
            e2e.append((send_times_s[k] - s.frame_t_s - think) * 1000.0)
            planner_ms.append(think * 1000.0)
            to_setpoint.append((send_times_s[k] - s.decided_t_s) * 1000.0)
            if k > 0:
                to_tick.append(max(0.0, send_times_s[k - 1] + period_s - s.decided_t_s) * 1000.0)
            if s.mapped_t_s is not None and s.stmr_t_s:
                to_mapped.append((s.mapped_t_s - s.frame_t_s) * 1000.0)
                to_stmr.append((s.stmr_t_s - s.mapped_t_s) * 1000.0)
    return {
        "steps": len(e2e),
        "median_ms": _pct(e2e, 50),
        "p90_ms": _pct(e2e, 90),
        "max_ms": round(max(e2e), 1) if e2e else float("nan"),
        "planner_median_ms": _pct(planner_ms, 50),
        # decision -> first setpoint: the pump's share (woken at once, it no longer waits for a tick)
        "decision_to_setpoint_median_ms": _pct(to_setpoint, 50),
        "decision_to_setpoint_max_ms": round(max(to_setpoint), 1) if to_setpoint else float("nan"),
        # the same decisions with a pump that sends on its ticks only (the "before")
        "decision_to_tick_median_ms": _pct(to_tick, 50),
        "decision_to_tick_max_ms": round(max(to_tick), 1) if to_tick else float("nan"),
        # per stage (medians): capture -> in the map (perception + mapping), in the map -> the STMR
        # ready for the planner (the planner loop's wait for that frame, then the STMR itself)
        "capture_to_mapped_median_ms": _pct(to_mapped, 50),
        "mapped_to_stmr_median_ms": _pct(to_stmr, 50),
    }


def _ok(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def _layout(name: str, r: dict[str, Any]) -> str:
    rt = r["runtime"]
    where = "child processes" if rt.get("compute") == "process" else "the app's threads"
    return f"{name}: heavy work in {where}, loop {rt.get('loop_priority')}, BLAS threads {r['blas_threads']}"


def format_pump(r: dict[str, Any]) -> str:
    t = r["targets"]
    lines = [
        f"setpoint pump during a mission (planner delay {r['planner_delay_s']:g} s, "
        f"{r['cpu_load_processes']} CPU hog processes)"
    ]
    for name, run in r["runs"].items():
        p = run["pump"]
        lines += [
            f"{_layout(name, run)}; {run['mission']}",
            f"  rate          {p['rate_hz']:7.2f} Hz   target >= {t['rate_hz_min']:g}  "
            f"{_ok(p['rate_hz'] >= t['rate_hz_min'])}",
            f"  interval p50  {p['p50_ms']:7.2f} ms   (nominal {p['nominal_interval_ms']:g} ms)",
            f"  interval p99  {p['p99_ms']:7.2f} ms   {p['p99_over_nominal']:.2f}x nominal, target <= "
            f"{t['p99_over_nominal_max']:g}x  {_ok(p['p99_over_nominal'] <= t['p99_over_nominal_max'])}",
            f"  interval max  {p['max_ms']:7.2f} ms   target < {t['max_interval_ms']:g}  "
            f"{_ok(p['max_ms'] < t['max_interval_ms'])}",
            f"  loop stall    {p['max_loop_stall_ms']:7.2f} ms   target <= {t['max_stall_ms']:g}  "
            f"{_ok(p['max_loop_stall_ms'] <= t['max_stall_ms'])}",
        ]
    if "after_over_before" in r:
        q = r["after_over_before"]
        lines.append(f"after / before: interval p99 {q['p99_ms']:.2f}x, interval max {q['max_ms']:.2f}x")
    return "\n".join(lines)


def format_e2e(r: dict[str, Any]) -> str:
    t = r["targets"]
    lines = []
    for name, run in r["runs"].items():
        e = run["e2e"]
        lines += [
            f"frame -> setpoint latency, planner time excluded ({e['steps']} steps, camera "
            f"{r['camera_px'][0]}x{r['camera_px'][1]}; {_layout(name, run)}; {run['mission']})",
            f"  median {e['median_ms']:7.1f} ms  p90 {e['p90_ms']:7.1f} ms  max {e['max_ms']:7.1f} ms  "
            f"target <= {t['e2e_ms_max']:g} ms  {_ok(e['median_ms'] <= t['e2e_ms_max'])}",
            f"  stages (medians): frame -> mapped {e['capture_to_mapped_median_ms']:.1f} ms, mapped -> STMR "
            f"{e['mapped_to_stmr_median_ms']:.1f} ms, planner excluded, decision -> first setpoint "
            f"{e['decision_to_setpoint_median_ms']:.1f} ms",
            f"  decision -> first setpoint: woken by the new target {e['decision_to_setpoint_median_ms']:.1f} ms "
            f"median, {e['decision_to_setpoint_max_ms']:.1f} ms max; on the next tick (as before the wake-up) "
            f"{e['decision_to_tick_median_ms']:.1f} ms median, {e['decision_to_tick_max_ms']:.1f} ms max "
            "(the same decisions and tick schedule)",
            f"  (planner time median {e['planner_median_ms']:.0f} ms, excluded)",
        ]
    return "\n".join(lines)

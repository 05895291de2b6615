"""The runtime benchmarks' arithmetic and the soak run (short), not their figures."""

from __future__ import annotations

import pytest

from flight_app.bench import soak
from flight_app.bench.runtime import TARGETS, e2e_stats, format_e2e, format_pump, pump_stats
from flight_app.mission.runtime import StepRecord
from flight_app.outcomes import MissionOutcome


def test_pump_stats_find_the_stall():
    times = [i * 0.05 for i in range(100)] + [4.95 + 0.2] + [5.15 + i * 0.05 for i in range(1, 20)]
    p = pump_stats(times, 50.0)
    assert p["setpoints"] == 120 and p["p50_ms"] == pytest.approx(50.0)
    assert p["max_ms"] == pytest.approx(200.0) and p["rate_hz"] == pytest.approx(119 / times[-1], rel=1e-3)


def test_e2e_excludes_the_planner_and_skips_steps_without_a_new_setpoint():
    steps = [
        StepRecord(
            0,
            "x",
            "forward 5",
            "accepted",
            "",
            frame_t_s=10.0,
            planned_t_s=10.02,
            decided_t_s=11.02,
            mapped_t_s=10.012,
            stmr_t_s=10.015,
        ),
        StepRecord(1, "x", None, "no action", "", frame_t_s=12.0, planned_t_s=12.0, decided_t_s=12.1),
        StepRecord(2, "x", "turn_left 90", "rejected", "", frame_t_s=13.0, planned_t_s=13.0, decided_t_s=13.1),
    ]
    sends = [11.0, 11.021, 11.071]  # the decision at 11.02 woke the pump: the tick was due at 11.05
    e = e2e_stats(steps, sends, period_s=0.05)
    # frame 10.00 -> first send after the decision 11.021, minus 1.0 s of planning = 21 ms
    assert e["steps"] == 1 and e["median_ms"] == pytest.approx(21.0) and e["planner_median_ms"] == pytest.approx(1000.0)
    # decided at 11.02 -> the first setpoint after it at 11.021; on the tick it would have been 11.05
    assert e["decision_to_setpoint_median_ms"] == pytest.approx(1.0)
    assert e["decision_to_tick_median_ms"] == pytest.approx(30.0)
    assert e["capture_to_mapped_median_ms"] == pytest.approx(12.0) and e["mapped_to_stmr_median_ms"] == pytest.approx(
        3.0
    )
    run = {
        "mission": {},
        "runtime": {"compute": "process", "loop_priority": "SCHED_FIFO 20"},
        "blas_threads": 1,
        "pump": {**pump_stats(sends, 50.0), "max_loop_stall_ms": 3.0},
        "e2e": e,
    }
    slower = {**run, "runtime": {"compute": "thread", "loop_priority": "normal"}, "blas_threads": 2}
    slower["pump"] = {**run["pump"], "p99_ms": 2 * run["pump"]["p99_ms"]}
    doc = {
        "planner_delay_s": 1.0,
        "cpu_load_processes": 0,
        "camera_px": [320, 240],
        "targets": TARGETS,
        "runs": {"before": slower, "after": run},
        "after_over_before": {"p99_ms": 0.5, "max_ms": 1.0},
    }
    e2e_text, pump_text = format_e2e(doc), format_pump(doc)
    assert e2e_text.count("frame -> setpoint latency") == 2 and "ok" in e2e_text
    assert "before: heavy work in the app's threads, loop normal" in pump_text
    assert "after: heavy work in child processes, loop SCHED_FIFO 20" in pump_text
    assert "after / before: interval p99 0.50x" in pump_text


def test_short_soak_reports_memory_threads_and_recorder():
    r = soak.run(sim_hours=0.02)
    assert r["fence_violations"] == 0 and r["recorder"]["messages"] > 10 and not r["recorder"]["dropped"]
    assert r["speed_up"] > 0 and r["rss_mb_end"] > 0  # how fast is a benchmark figure, not a test
    assert r["children_rss_mb_after_10pct_end"][1] > 0  # the perception and mapping processes, counted apart
    # The whole runtime flew (its stages are tasks while it flies) and left no task behind.
    # (the planner declared done; the soak's long route ends wherever the hour ends, not at its goal)
    assert (
        r["outcome"] in (MissionOutcome.GOAL_REACHED, MissionOutcome.DONE_OFF_GOAL)
        and r["steps"] > 3
        and not r["failsafes"]
    )
    assert r["tasks_start_end"][0] > 3 and r["tasks_start_end"][1] == 1
    assert "memory" in soak.format_table(r)

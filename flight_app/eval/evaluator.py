"""`flight-app eval`: fly a task suite with a planner, in parallel, resumably, and report.

Each finished episode is written to ``<out>/episodes/<run>/<episode>.json`` at once; a rerun with the
same ``--out`` and options skips those (resume after a crash or Ctrl-C). Episodes run in worker
processes (``--workers``; spawn, one event loop each). Every episode is a whole mission through
``flight-app sim``'s path (pre-flight check, arm, take-off, the mission runtime with its setpoint
pump, monitor and failsafes, landing); only the vehicle differs: ``"kinematic"`` (in-process, in
virtual time: many times faster than real time), ``"mavlink"`` (the simulated PX4 over MAVLink, real
time) or an external autopilot's URL.

Outputs: ``results.json`` (per episode and aggregate), ``results.md`` (the table), ``metrics.png``
(bar chart) and ``trajectories.png`` (a grid of top-down overlays: reference green, flown white,
goal yellow).
"""

from __future__ import annotations

import asyncio
import json
import math
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from flight_app.clock import run_virtual
from flight_app.config import AppConfig
from flight_app.mapping.quality import MapQuality
from flight_app.metrics import SUCCESS_RADIUS_M, mcnemar_p, path_length_m, wilson_interval
from flight_app.mission.app import MissionParts
from flight_app.mission.simulated import SimOutcome, simulate_mission
from flight_app.outcomes import MissionOutcome, Verdict
from flight_app.route import TAGS
from flight_app.sim.scenario import Scenario

METRICS = ("ne_m", "sr", "osr", "ndtw", "sdtw")
MAP_COUNTS = tuple(MapQuality.__dataclass_fields__)


@dataclass(frozen=True)
class EvalOptions:
    planner: str = "heuristic"
    matcher: str = "content-words"  # the perceptor's landmark matcher (tfidf: the paper's)
    perception_noise: str = "none"  # none | detector | harsh (flight_app.perception.ground_truth)
    llm_url: str | None = None
    llm_model: str | None = None
    spatial_format: str = "stmr"
    status_updates: bool = True
    prompt_order: str = "stable-first"  # | paper (the ablation)
    map_encoding: str = "dense"  # | sparse
    llm_timeout_s: float | None = None  # the navigator / sub-goal deadline; None: the config's 30 s
    llm_cache: str | None = None  # a reply cache file (planner.llm.reply_cache)
    count_llm_time: bool = False  # the LLM's latency costs flight time and battery
    cells: int = 20
    vehicle: str = "kinematic"  # kinematic | mavlink (the built-in simulated PX4) | an autopilot URL
    max_steps: int = 80
    seed: int = 0
    px4_params: tuple[tuple[str, float], ...] = ()  # vehicle="mavlink": simulated PX4 parameters

    @property
    def run_name(self) -> str:
        name = self.planner
        if self.matcher != "content-words":
            name += f"-{self.matcher}"
        if self.perception_noise != "none":
            name += f"-{self.perception_noise}"
        if self.planner == "llm":
            name += f"-{self.spatial_format}" + ("" if self.status_updates else "-nostatus")
            name += "-paper" * (self.prompt_order == "paper") + "-sparse" * (self.map_encoding == "sparse")
            name += "-llmtime" * self.count_llm_time
        if self.cells != 20:
            name += f"-{self.cells}x{self.cells}"
        if self.vehicle == "kinematic":
            return name
        return name + ("-mavlink" if self.vehicle == "mavlink" else "-external")

    @property
    def vehicle_dir(self) -> str:
        """The folder of this run's per-episode outputs."""
        return self.vehicle if self.vehicle in ("kinematic", "mavlink") else "external"

    @property
    def external(self) -> bool:
        """An external autopilot (PX4 SITL, a real vehicle) at a URL, not a simulated one."""
        return self.vehicle not in ("kinematic", "mavlink")


#: The evaluation airframe for the kinematic vehicle: it climbs and lands at 3 m/s (PX4's defaults
#: take 40 s of a 20 m episode to do that, frames the evaluation does not score).
KINEMATIC_AIRFRAME = {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 3.0}
#: Frames per second of the simulated camera in an evaluation: one a second (the monitor's
#: camera-stale failsafe fires after 1 s without one) is a frame every 3 m at the default 3 m/s.
EVAL_CAMERA_FPS = 1.0


def eval_config(opts: EvalOptions) -> AppConfig:
    """The configuration every episode flies with: AppConfig's defaults (its gate limits, fence,
    monitor, failsafes) with the planner and STMR options of the run, no recording, and the heavy
    work in threads: each episode already has a worker process of its own, and two child processes
    per episode would add their start-up (about 2 s) to episodes of a few seconds."""
    llm: dict[str, Any] = {k: v for k, v in (("base_url", opts.llm_url), ("model", opts.llm_model)) if v}
    llm["virtual_time"] = "counted" if opts.count_llm_time else "frozen"
    if opts.llm_cache:
        llm["reply_cache"] = opts.llm_cache
    step_timeout_s = 30.0
    if opts.llm_timeout_s:
        limit = {"read_timeout_s": opts.llm_timeout_s, "deadline_s": opts.llm_timeout_s}
        llm["timeouts"] = {"navigator_step": limit, "subgoals": limit}
        step_timeout_s = max(step_timeout_s, opts.llm_timeout_s)
    data: dict[str, Any] = {
        "planner": {
            "kind": opts.planner,
            "spatial_format": opts.spatial_format,
            "status_updates": opts.status_updates,
            "prompt_order": opts.prompt_order,
            "map_encoding": opts.map_encoding,
            "step_timeout_s": step_timeout_s,
            "seed": opts.seed,
            "max_steps": opts.max_steps,
            "llm": llm,
        },
        "mapping": {"stmr_cells": opts.cells},
        # Content words: all of them (threshold 1); TF-IDF at the paper's 0.8.
        "perception": {
            "matcher": opts.matcher,
            "match_threshold": 1.0 if opts.matcher == "content-words" else 0.8,
            "noise": opts.perception_noise,
        },
        "camera": {"sim_fps": EVAL_CAMERA_FPS},
        "recorder": {"enabled": False},
        "runtime": {"compute": "thread"},
    }
    return AppConfig.model_validate(data)


#: Outcomes that end a mission the way "stop / hover" asks (the planner declared it done, hovering).
_HOVERED = (MissionOutcome.GOAL_REACHED, MissionOutcome.DONE_OFF_GOAL)


def wrong_referent(scenario: Scenario, final_ne_m: tuple[float, float], metrics: dict[str, Any]) -> bool | None:
    """The flight went somewhere (ended beyond the success radius of the start) off the goal but
    within the success radius of one of the episode's distractors (an object of a referent's
    caption it did not mean); None without distractors."""
    if not scenario.distractor_ids:
        return None
    start = scenario.start_ned_m
    if metrics.get("sr") or math.dist(final_ne_m, (start[0], start[1])) <= SUCCESS_RADIUS_M:
        return False
    from flight_app.sim.scenario import approach_point
    from flight_app.sim.world import generate_world, referent_objects

    objects = {o.instance_id: o for o in referent_objects(generate_world(scenario.seed))}
    return any(
        math.dist(approach_point(objects[i], final_ne_m, 0.0), final_ne_m) <= SUCCESS_RADIUS_M
        for i in scenario.distractor_ids
        if i in objects
    )


def stop_obeyed(scenario: Scenario, outcome: str) -> bool | None:
    """Whether the mission ended as the instruction's last words say (land / stop); None when it
    says neither."""
    if scenario.stop == "land":
        return outcome == MissionOutcome.LANDED_BY_PLANNER
    if scenario.stop == "hover":
        return outcome in _HOVERED
    return None


def episode_result(outcome: SimOutcome, planner: str, wall_time_s: float) -> dict[str, Any]:
    """One episode's row, the same for every vehicle: what the mission result and the independent
    telemetry (path, fence violations) say."""
    m = outcome.mission
    latencies = [s.latency_s for s in m.steps if s.verdict != "stop" or s.latency_s]
    final = m.path_ned_m[-1] if m.path_ned_m else outcome.scenario.start_ned_m
    return {
        "name": outcome.scenario.name,
        "planner": planner,
        "outcome": outcome.outcome,
        "detail": outcome.detail,
        "metrics": outcome.metrics,
        "tags": list(outcome.scenario.tags),
        "stop_obeyed": stop_obeyed(outcome.scenario, outcome.outcome),
        "wrong_referent": wrong_referent(outcome.scenario, (final[0], final[1]), outcome.metrics),
        "steps": len(m.steps),
        "gate_rejections": sum(s.verdict == Verdict.REJECTED for s in m.steps),
        "planner_failures": sum(s.verdict == Verdict.NO_ACTION for s in m.steps),
        "failsafes": [f["cause"] + ": " + f["action"] for f in m.flight.failsafes],
        "fence_violations": m.fence_violations,
        "landed": m.flight.landed,
        "sim_time_s": round(outcome.duration_s, 1),
        "wall_time_s": round(wall_time_s, 2),
        "llm_tokens": sum(s.tokens for s in m.steps),
        "llm_latency_s": round(float(np.mean(latencies)) if latencies else 0.0, 3),
        "actions": [s.action for s in m.steps],
        "path_ned_m": [[round(c, 1) for c in p] for p in m.path_ned_m],
        "map": outcome.map_quality.as_dict() if outcome.map_quality is not None else None,
    }


async def _episode(scenario: Scenario, opts: EvalOptions, out_dir: Path) -> dict[str, Any]:
    config = eval_config(opts)
    t0 = time.perf_counter()
    params = dict(opts.px4_params)
    if opts.vehicle == "kinematic":
        params = {**KINEMATIC_AIRFRAME, **params}
    elif opts.external:
        # Every episode has its own start position and heading: bring the vehicle there first.
        from flight_app.flight.bringup import back_to_start

        await back_to_start(
            config.model_copy(update={"vehicle": config.vehicle.model_copy(update={"url": opts.vehicle})}),
            start_ne_m=(scenario.start_ned_m[0], scenario.start_ned_m[1]),
            yaw_deg=scenario.start_yaw_deg,
        )
    planner = None
    if opts.planner == "oracle":
        from flight_app.planning.executor import OraclePlanner
        from flight_app.route import step_from_dict

        if not scenario.program:
            raise ValueError(f"{scenario.name} has no route program: the oracle flies v2 suites only")
        planner = OraclePlanner([step_from_dict(d) for d in scenario.program])
    o = await simulate_mission(
        config,
        scenario=scenario,
        parts=MissionParts(planner=planner),
        vehicle=opts.vehicle,
        out_dir=out_dir / opts.vehicle_dir / scenario.name,
        px4_params=params,
        apply_to_external=True,
        report=opts.vehicle != "kinematic",
    )
    return episode_result(o, opts.planner, time.perf_counter() - t0)


def _run_one(scenario_dict: dict[str, Any], opts_dict: dict[str, Any], out_dir: str) -> dict[str, Any]:
    """The worker process body (module level, so it pickles). The kinematic vehicle flies in
    virtual time (:func:`flight_app.clock.run_virtual`), the others on the wall clock."""
    from flight_app.eval.tasks import SCHEMA, parse_suite
    from flight_app.logs import configure_logging

    configure_logging(level="warning")
    _, (scenario,) = parse_suite({"schema": SCHEMA, "split": "", "episodes": [scenario_dict]})
    opts_dict = {**opts_dict, "px4_params": tuple(tuple(p) for p in opts_dict.get("px4_params", ()))}
    opts = EvalOptions(**opts_dict)
    episode = _episode(scenario, opts, Path(out_dir))
    return run_virtual(episode) if opts.vehicle == "kinematic" else asyncio.run(episode)


def evaluate(
    split: str,
    episodes: list[Scenario],
    opts: EvalOptions,
    *,
    out_dir: Path,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) the episodes; write and return the report."""
    run_dir = out_dir / "episodes" / f"{split}-{opts.run_name}"
    run_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for e in episodes:
        f = run_dir / f"{e.name}.json"
        if f.is_file():
            results[e.name] = json.loads(f.read_text())
    todo = [e for e in episodes if e.name not in results]
    t0 = time.perf_counter()

    def done(name: str, r: dict[str, Any]) -> None:
        results[name] = r
        (run_dir / f"{name}.json").write_text(json.dumps(r))
        if progress is not None:
            n = len(results)
            bar = "#" * int(30 * n / len(episodes))
            m = r["metrics"]
            progress(
                f"[{bar:<30}] {n}/{len(episodes)} {name}: {r['outcome']}, SR {m['sr']}, NE {m['ne_m']:.1f} m, "
                f"{r['steps']} steps ({time.perf_counter() - t0:.0f} s)"
            )

    if progress is not None and len(todo) < len(episodes):
        progress(f"resuming: {len(episodes) - len(todo)} of {len(episodes)} episodes already in {run_dir}")
    _run_all(split, todo, opts, out_dir, 1 if opts.external else workers, done)  # one autopilot: one at a time
    ordered = [results[e.name] for e in episodes]
    summary = summarize(ordered)
    elapsed_s = time.perf_counter() - t0
    simulated_s = float(sum(r.get("sim_time_s", 0.0) for r in ordered if r["name"] in {e.name for e in todo}))
    # How much faster than real time this run flew its episodes (resumed ones not counted).
    summary["simulated_s"] = round(simulated_s, 1)
    summary["speedup_x"] = round(simulated_s / elapsed_s, 1) if simulated_s and elapsed_s > 0 else None
    report = {"split": split, "run": opts.run_name, "options": asdict(opts), "summary": summary, "episodes": ordered}
    _write_report(report, episodes, out_dir)
    return report


def _run_all(
    split: str,
    todo: list[Scenario],
    opts: EvalOptions,
    out_dir: Path,
    workers: int,
    done: Callable[[str, dict[str, Any]], None],
) -> None:
    """Fly ``todo`` here or in ``workers`` spawned processes; ``done(name, result)`` as each ends."""
    from flight_app.eval.tasks import suite_document

    docs = {e["name"]: e for e in suite_document(split, todo)["episodes"]}
    if workers <= 1 or len(todo) <= 1:
        for e in todo:
            done(e.name, _run_one(docs[e.name], asdict(opts), str(out_dir)))
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        # Longest first, so that no worker is left flying a long episode alone at the end.
        by_length = sorted(todo, key=lambda e: -path_length_m([e.start_ned_m, *e.reference_path_ned_m]))
        futures = {pool.submit(_run_one, docs[e.name], asdict(opts), str(out_dir)): e.name for e in by_length}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())


def _write_report(report: dict[str, Any], episodes: list[Scenario], out_dir: Path) -> None:
    """results-<split>-<run>.json / .md, and the trajectory and metrics figures."""
    name = f"{report['split']}-{report['run']}"
    (out_dir / f"results-{name}.json").write_text(json.dumps(report, indent=1))
    (out_dir / f"results-{name}.md").write_text(markdown_table([report]) + "\n\n" + tag_table([report]) + "\n")
    cv2.imwrite(str(out_dir / f"trajectories-{name}.png"), trajectory_grid(episodes, report["episodes"]))
    cv2.imwrite(str(out_dir / f"metrics-{name}.png"), metrics_chart([report]))


def _rate(flags: list[bool]) -> dict[str, Any]:
    """A rate with its 95 % Wilson interval and its count."""
    lo, hi = wilson_interval(sum(flags), len(flags))
    return {
        "n": len(flags),
        "rate": round(sum(flags) / len(flags), 3) if flags else None,
        "ci": [round(lo, 3), round(hi, 3)],
    }


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    if n == 0:
        return {"episodes": 0}
    success = [bool(r["metrics"]["sr"]) for r in rows]
    return {
        "episodes": n,
        **{k: round(float(np.mean([r["metrics"][k] for r in rows])), 3) for k in METRICS},
        "sr_ci": _rate(success)["ci"],
        "osr_ci": _rate([bool(r["metrics"]["osr"]) for r in rows])["ci"],
        "sr_by_tag": {
            t: _rate([bool(r["metrics"]["sr"]) for r in rows if t in r.get("tags", ())])
            for t in TAGS
            if any(t in r.get("tags", ()) for r in rows)
        },
        "wrong_referent": _rate([r["wrong_referent"] for r in rows if r.get("wrong_referent") is not None]),
        "stop_obeyed": _rate([r["stop_obeyed"] for r in rows if r.get("stop_obeyed") is not None]),
        "steps": round(float(np.mean([r["steps"] for r in rows])), 1),
        "fence_violations": int(sum(r.get("fence_violations", 0) for r in rows)),
        "failsafes": int(sum(len(r.get("failsafes", [])) for r in rows)),
        "gate_rejections": int(sum(r.get("gate_rejections", 0) for r in rows)),
        "hit_step_cap": int(sum(bool(r["metrics"].get("hit_step_cap")) for r in rows)),
        "wall_time_s": round(float(sum(r.get("wall_time_s", 0.0) for r in rows)), 1),
        "llm_tokens_per_episode": round(float(np.mean([r.get("llm_tokens", 0) for r in rows])), 1),
        "llm_latency_s": round(float(np.mean([r.get("llm_latency_s", 0.0) for r in rows])), 3),
        "map": _map_summary(rows),
    }


def _map_summary(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The landmark maps' quality over the episodes: counts summed, then the ratios."""
    maps = [MapQuality(**{k: r["map"][k] for k in MAP_COUNTS}) for r in rows if r.get("map")]
    return sum(maps, MapQuality()).as_dict() if maps else None


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Two runs on the same episodes, paired: how many each alone got right, the SR difference and
    the exact McNemar p-value (the episodes both or neither got right say nothing about which is
    better)."""
    sa = {r["name"]: bool(r["metrics"]["sr"]) for r in a["episodes"]}
    sb = {r["name"]: bool(r["metrics"]["sr"]) for r in b["episodes"]}
    common = [k for k in sa if k in sb]
    if not common:
        raise ValueError("the two runs share no episode")
    only_a = sum(sa[k] and not sb[k] for k in common)
    only_b = sum(sb[k] and not sa[k] for k in common)
    both = sum(sa[k] and sb[k] for k in common)
    return {
        "a": a["run"],
        "b": b["run"],
        "split": a["split"],
        "episodes": len(common),
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "neither": len(common) - both - only_a - only_b,
        "sr_difference": round((only_a - only_b) / len(common), 3),
        "mcnemar_p": float(f"{mcnemar_p(only_a, only_b):.3g}"),
    }


def compare_table(c: dict[str, Any]) -> str:
    return "\n".join(
        [
            "| split | A | B | episodes | both | A only | B only | neither | SR(A) - SR(B) | McNemar p |",
            "|---|---|---|---|---|---|---|---|---|---|",
            f"| {c['split']} | {c['a']} | {c['b']} | {c['episodes']} | {c['both']} | {c['only_a']} | {c['only_b']} "
            f"| {c['neither']} | {c['sr_difference']:+.2f} | {c['mcnemar_p']:.3g} |",
        ]
    )


def _ci(rate: dict[str, Any] | None) -> str:
    if not rate or not rate.get("n"):
        return "-"
    lo, hi = rate["ci"]
    return f"{rate['rate']:.2f} [{lo:.2f}, {hi:.2f}]"


def markdown_table(reports: list[dict[str, Any]]) -> str:
    """The main table: one row a run, SR with its 95 % Wilson interval."""
    lines = [
        "| split | planner | episodes | NE (m) | SR [95% CI] | OSR | nDTW | SDTW | wrong ref. | stop obeyed | steps "
        "| fence viol. | failsafes | map P / R / label | episode-s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in reports:
        s = r["summary"]
        lo, hi = s.get("sr_ci", (0.0, 1.0))
        lines.append(
            f"| {r['split']} | {r['run']} | {s['episodes']} | {s['ne_m']:.1f} | {s['sr']:.2f} [{lo:.2f}, {hi:.2f}] "
            f"| {s['osr']:.2f} | {s['ndtw']:.3f} | {s['sdtw']:.3f} | {_ci(s.get('wrong_referent'))} "
            f"| {_ci(s.get('stop_obeyed'))} | {s['steps']:.1f} | {s['fence_violations']} | {s['failsafes']} "
            f"| {_map_cell(s.get('map'))} | {s['wall_time_s']:.0f} |"
        )
    return "\n".join(lines)


def _map_cell(m: dict[str, Any] | None) -> str:
    """Instance precision / recall / label accuracy of the landmark maps, or '-'."""
    if not m:
        return "-"
    return " / ".join("-" if m[k] is None else f"{m[k]:.2f}" for k in ("precision", "recall", "label_accuracy"))


def tag_table(reports: list[dict[str, Any]]) -> str:
    """SR per language tag (episodes using it), with 95 % Wilson intervals: one row a run."""
    tags = [t for t in TAGS if any(t in r["summary"].get("sr_by_tag", {}) for r in reports)]
    lines = ["| split | planner | " + " | ".join(tags) + " |", "|---|---|" + "---|" * len(tags)]
    for r in reports:
        by = r["summary"].get("sr_by_tag", {})
        cells = [f"{_ci(by.get(t))} (n={by[t]['n']})" if t in by else "-" for t in tags]
        lines.append(f"| {r['split']} | {r['run']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def metrics_chart(reports: list[dict[str, Any]], size: tuple[int, int] = (640, 360)) -> np.ndarray:
    """Bars of SR, OSR, nDTW, SDTW (0-1) per run."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    keys = ("sr", "osr", "ndtw", "sdtw")
    colours = [(200, 120, 40), (60, 160, 60), (40, 80, 200), (150, 60, 150)]
    group_w = (w - 60) / max(1, len(keys))
    bar_w = group_w / (len(reports) + 1)
    base = h - 40
    cv2.line(img, (40, base), (w - 10, base), (0, 0, 0), 1)
    for gi, k in enumerate(keys):
        x0 = 50 + gi * group_w
        cv2.putText(img, k.upper(), (int(x0), h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
        for ri, r in enumerate(reports):
            v = float(r["summary"].get(k, 0.0))
            x = int(x0 + ri * bar_w)
            top = int(base - v * (base - 30))
            cv2.rectangle(img, (x, top), (int(x + bar_w * 0.9), base), colours[ri % len(colours)], -1)
            cv2.putText(img, f"{v:.2f}", (x, top - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    for ri, r in enumerate(reports):
        cv2.putText(
            img,
            f"{r['split']} {r['run']}",
            (50 + 200 * ri, 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            colours[ri % len(colours)],
            1,
        )
    return img


def trajectory_grid(episodes: list[Scenario], results: list[dict[str, Any]], tile: int = 160) -> np.ndarray:
    cols = min(8, max(1, len(episodes)))
    rows = math.ceil(len(episodes) / cols)
    img = np.full((rows * tile, cols * tile, 3), 30, np.uint8)
    for k, (ep, r) in enumerate(zip(episodes, results, strict=True)):
        oy, ox = (k // cols) * tile, (k % cols) * tile
        pts = [p[:2] for p in ep.reference_path_ned_m] + [p[:2] for p in r.get("path_ned_m", [])]
        reach = max(30.0, max(max(abs(a), abs(b)) for a, b in pts) + 15.0)
        scale = (tile / 2 - 4) / reach

        def px(p: Any, ox: int = ox, oy: int = oy, scale: float = scale) -> tuple[int, int]:
            return int(ox + tile / 2 + p[1] * scale), int(oy + tile / 2 - p[0] * scale)

        ref = np.array([px(p) for p in ep.reference_path_ned_m], np.int32)
        cv2.polylines(img, [ref], False, (0, 200, 0), 1)
        flown = [px(p) for p in r.get("path_ned_m", [])]
        if len(flown) > 1:
            cv2.polylines(img, [np.array(flown, np.int32)], False, (255, 255, 255), 1)
        cv2.circle(img, px(ep.goal_ned_m), max(2, int(20 * scale)), (0, 215, 255), 1)
        ok = r["metrics"]["sr"]
        cv2.putText(
            img,
            f"{ep.name[-4:]} {'ok' if ok else 'x'}",
            (ox + 3, oy + 12),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (0, 255, 0) if ok else (0, 0, 255),
            1,
        )
        cv2.rectangle(img, (ox, oy), (ox + tile - 1, oy + tile - 1), (80, 80, 80), 1)
    return img

"""`flight-app eval`: a task suite flown episode by episode, and its report."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from flight_app.commands.base import (
    EXIT_OK,
    EXIT_USAGE,
    err,
    load,
    out,
    positive_float,
    positive_int,
    px4_param,
    vehicle_kind,
)


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    ev = sub.add_parser(
        "eval", parents=[common], help="fly a task suite's episodes as missions and report NE / SR / nDTW ..."
    )
    ev.add_argument(
        "--suite",
        default="simple",
        help="simple | directional | referential | complex | paraphrase (each also as NAME-mini: 10 episodes) | "
        "simple-v1 | complex-v1 (landmark chains) | a task file (default simple)",
    )
    ev.add_argument("--episodes", type=positive_int, help="only the first N episodes")
    _planner_options(ev.add_argument_group("planner and perception"))
    _llm_options(ev.add_argument_group("the LLM planner"))
    _run_options(ev.add_argument_group("the run"))
    ev.set_defaults(handler=handle)


def _planner_options(ev: Any) -> None:
    ev.add_argument(
        "--planner", choices=["heuristic", "rules", "oracle", "llm", "random", "sampling"], default="heuristic"
    )
    ev.add_argument(
        "--matcher",
        choices=["content-words", "tfidf"],
        default="content-words",
        help="landmark matcher of the perceptor (tfidf: the paper's, the ablation)",
    )
    ev.add_argument(
        "--perception-noise",
        choices=["none", "detector", "harsh"],
        default="none",
        help="ground-truth perception with detector-like errors (docs/evaluation.md)",
    )
    ev.add_argument("--cells", type=positive_int, default=20, help="STMR matrix size (default 20)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the random / sampling baselines")


def _llm_options(ev: Any) -> None:
    ev.add_argument("--llm-url", metavar="URL", help="OpenAI-compatible base URL (with --planner llm)")
    ev.add_argument("--llm-model", metavar="NAME", help="the model to ask; default: the server's only one")
    ev.add_argument("--format", choices=["stmr", "topo", "metric"], default="stmr", help="LLM spatial format")
    ev.add_argument("--no-status-updates", action="store_true", help="ablation: the LLM cannot update sub-goals")
    ev.add_argument(
        "--prompt-order",
        choices=["stable-first", "paper"],
        default="stable-first",
        help="stable-first: the map last, for a server's prefix cache (default); paper: the ablation",
    )
    ev.add_argument("--map-encoding", choices=["dense", "sparse"], default="dense", help="the STMR matrix's text")
    ev.add_argument(
        "--llm-timeout",
        type=positive_float,
        metavar="S",
        help="read timeout and deadline of each LLM call (a CPU-only local server: 300); default 30",
    )
    ev.add_argument(
        "--llm-cache",
        metavar="FILE",
        help="reply cache (JSONL): calls answered before are not made again (resume, re-score)",
    )
    ev.add_argument(
        "--count-llm-time",
        action="store_true",
        help="the LLM's latency costs flight time and battery (default: virtual time stands still for it)",
    )


def _run_options(ev: Any) -> None:
    ev.add_argument(
        "--vehicle",
        type=vehicle_kind,
        default="kinematic",
        metavar="kinematic|mavlink|URL",
        help="kinematic (in-process, virtual time; default), mavlink (the built-in simulated PX4, real time) or "
        "an autopilot URL such as udpin://0.0.0.0:14540 (PX4 SITL: episodes one after another, profile and fence "
        "applied each time); every one flies the whole mission runtime",
    )
    ev.add_argument("--max-steps", type=positive_int, default=80)
    ev.add_argument(
        "--px4-param", action="append", type=px4_param, metavar="NAME=VALUE", help="simulated PX4 parameter"
    )
    ev.add_argument("--workers", type=positive_int, default=2, help="worker processes (default 2)")
    ev.add_argument("--out", metavar="DIR", default="eval-out", help="results; rerun to resume (default eval-out)")
    ev.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    ev.add_argument(
        "--compare",
        nargs=2,
        metavar=("A.json", "B.json"),
        help="compare two runs' results-*.json on their shared episodes (paired; McNemar) instead of flying",
    )


def _compare(paths: list[str], as_json: bool) -> int:
    from flight_app.eval.evaluator import compare, compare_table

    try:
        a, b = (json.loads(Path(p).read_text()) for p in paths)
        result = compare(a, b)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        err(f"flight-app: cannot compare {paths[0]} and {paths[1]}: {exc}")
        return EXIT_USAGE
    out(json.dumps(result) if as_json else compare_table(result))
    return EXIT_OK


def handle(args: argparse.Namespace) -> int:
    from flight_app.eval.evaluator import EvalOptions, evaluate, markdown_table, tag_table
    from flight_app.eval.tasks import load_suite

    if args.compare:
        return _compare(args.compare, args.json)
    load(None, args, lookup=False)  # an evaluation is defined by its options, not by a local config
    try:
        split, episodes = load_suite(args.suite)
    except (OSError, ValueError, KeyError) as exc:
        err(f"flight-app: cannot read the suite {args.suite!r}: {exc}")
        return EXIT_USAGE
    episodes = episodes[: args.episodes] if args.episodes else episodes
    opts = EvalOptions(
        planner=args.planner,
        matcher=args.matcher,
        perception_noise=args.perception_noise,
        llm_url=args.llm_url,
        llm_model=args.llm_model,
        spatial_format=args.format,
        status_updates=not args.no_status_updates,
        prompt_order=args.prompt_order,
        map_encoding=args.map_encoding,
        llm_timeout_s=args.llm_timeout,
        llm_cache=args.llm_cache,
        count_llm_time=args.count_llm_time,
        cells=args.cells,
        vehicle=args.vehicle,
        max_steps=args.max_steps,
        seed=args.seed,
        px4_params=tuple(args.px4_param or ()),
    )
    report = evaluate(split, episodes, opts, out_dir=Path(args.out), workers=args.workers, progress=err)
    if args.json:
        out(json.dumps({k: report[k] for k in ("split", "run", "options", "summary")}))
    else:
        out(markdown_table([report]))
        if report["summary"].get("sr_by_tag"):
            out("")
            out(tag_table([report]))
        s = report["summary"]
        if s.get("speedup_x"):
            out(f"flew {s['simulated_s']:.0f} s of simulated flight {s['speedup_x']:g}x faster than real time")
        out(f"details: {args.out}/results-{split}-{opts.run_name}.json, .md, trajectories and metrics .png")
    return EXIT_OK

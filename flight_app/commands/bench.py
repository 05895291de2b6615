"""`flight-app bench ...`: the benchmarks; each prints figures (or one JSON document)."""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flight_app import __version__
from flight_app.commands.base import EXIT_OK, EXIT_USAGE, err, out, positive_int


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    bench = sub.add_parser("bench", parents=[common], help="performance benchmarks (print figures)")
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")

    def benchmark(name: str, help_text: str, handler: Any = None, json_help: str = "print one JSON document") -> Any:
        """One benchmark's parser, with --json."""
        b = bench_sub.add_parser(name, parents=[common], help=help_text)
        b.add_argument("--json", action="store_true", help=json_help)
        b.set_defaults(handler=handler or handle_one)
        return b

    bm = benchmark("mapping", "depth -> voxel map -> STMR per-frame cost", handle_mapping)
    bm.add_argument("--frames", type=positive_int, default=40)
    bm.add_argument("--prefill-voxels", type=positive_int, default=5_000_000)
    benchmark("prompt", "prompt size per format and matrix size; LLM client overhead").add_argument(
        "--calls", type=positive_int, default=50
    )
    benchmark("render", "simulated camera: ms per frame at 320x240 and 640x480").add_argument(
        "--frames", type=positive_int, default=20
    )
    benchmark("matching", "landmark matchers: precision / recall on a labelled phrase set")
    be = benchmark("eval", "a shipped split through `flight-app eval`: wall seconds against 60 s per 50 episodes")
    be.add_argument("--suite", default="complex", help="a shipped split (default complex)")
    be.add_argument("--planner", default="rules", choices=("heuristic", "rules", "oracle", "random", "sampling"))
    be.add_argument("--workers", type=positive_int, default=2)
    be.add_argument("--episodes", type=positive_int, default=None, help="only the first N episodes")
    models = "real models' manifest; default: tiny generated models"
    bpc = benchmark("perception", "per-stage perception latency (ONNX on this machine's provider)")
    bpc.add_argument("--frames", type=positive_int, default=10)
    bpc.add_argument("--manifest", metavar="FILE", help=models)
    bst = benchmark(
        "station",
        "offloaded perception: round trip to a real `flight-app station` on 127.0.0.1 vs the same models here",
    )
    bst.add_argument("--frames", type=positive_int, default=20)
    bst.add_argument("--manifest", metavar="FILE", help=models)
    for name, help_text in (
        ("pump", "setpoint interval jitter and loop stalls during a mission with a slow planner"),
        ("e2e", "frame -> setpoint latency during a mission, planner time excluded"),
    ):
        b = benchmark(name, help_text, json_help="print one JSON document (pump and e2e together)")
        b.add_argument("--planner-delay", type=float, default=1.0, metavar="S", help="planner wait per step")
        b.add_argument("--load", type=int, default=0, metavar="N", help="N busy processes hog the CPU meanwhile")
        b.add_argument(
            "--camera", type=_resolution, default=(320, 240), metavar="WxH", help="simulated camera (default 320x240)"
        )
    benchmark("soak", "an accelerated long flight: memory, threads, tasks, recorder drops").add_argument(
        "--sim-hours", type=float, default=1.0
    )
    benchmark("all", "every benchmark, one JSON document", handle_all, "compact JSON (one line)").add_argument(
        "--sim-hours", type=float, default=1.0, help="soak length"
    )


def _resolution(text: str) -> tuple[int, int]:
    """``640x480`` -> (640, 480): a camera resolution the simulated camera can render."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if not (64 <= w <= 1920 and 48 <= h <= 1080):
        raise argparse.ArgumentTypeError(f"{w}x{h} is outside 64x48 .. 1920x1080")
    return w, h


#: bench command -> (module in flight_app.bench, its run called with the parsed arguments, its formatter)
BENCHMARKS: dict[str, tuple[str, Callable[[Any, argparse.Namespace], Any], str]] = {
    "prompt": ("prompt", lambda m, a: m.run(calls=a.calls), "format_table"),
    "render": ("render", lambda m, a: m.run(frames=a.frames), "format_table"),
    "matching": ("matching", lambda m, a: m.run(), "format_table"),
    "eval": (
        "evaluation",
        lambda m, a: m.run(suite=a.suite, planner=a.planner, workers=a.workers, episodes=a.episodes),
        "format_table",
    ),
    "perception": ("perception", lambda m, a: m.run(frames=a.frames, manifest=_manifest(a)), "format_table"),
    "station": ("station", lambda m, a: m.run(frames=a.frames, manifest=_manifest(a)), "format_table"),
    "pump": ("runtime", lambda m, a: m.run(a.planner_delay, load=a.load, camera_px=a.camera), "format_pump"),
    "e2e": ("runtime", lambda m, a: m.run(a.planner_delay, load=a.load, camera_px=a.camera), "format_e2e"),
    "soak": ("soak", lambda m, a: m.run(sim_hours=a.sim_hours), "format_table"),
}


def handle_one(args: argparse.Namespace) -> int:
    """A benchmark from ``BENCHMARKS``: run it, print its table or one JSON document."""
    import importlib

    from flight_app.perception.types import PerceptionError

    module, run, formatter = BENCHMARKS[args.bench_command]
    mod = importlib.import_module(f"flight_app.bench.{module}")
    try:
        results = run(mod, args)
    except PerceptionError as exc:  # a bad --manifest (ManifestError) or models that cannot run
        err(f"flight-app: {exc}")
        return EXIT_USAGE
    out(json.dumps(results, indent=2) if args.json else getattr(mod, formatter)(results))
    return EXIT_OK


def _manifest(args: argparse.Namespace) -> Path | None:
    return Path(args.manifest) if args.manifest else None


def handle_mapping(args: argparse.Namespace) -> int:
    from flight_app.bench import mapping
    from flight_app.logs import get_logger

    log = get_logger("bench")
    results = mapping.run(
        frames=args.frames,
        prefill_voxels=args.prefill_voxels,
        progress=None if args.json else (lambda msg: log.info("bench.progress", step=msg)),
    )
    out(json.dumps(results, indent=2) if args.json else mapping.format_table(results))
    return EXIT_OK


def handle_all(args: argparse.Namespace) -> int:
    """Every benchmark, one JSON document (what a Jetson owner runs and compares)."""
    import platform

    from flight_app.bench import evaluation, mapping, matching, perception, prompt, render, runtime, soak
    from flight_app.logs import get_logger

    log = get_logger("bench")
    doc: dict[str, object] = {
        "version": __version__,
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
    }
    steps: list[tuple[str, Callable[[], object]]] = [
        ("mapping", lambda: mapping.run(frames=20)),
        ("render", render.run),
        ("prompt", prompt.run),
        ("matching", matching.run),
        ("perception", perception.run),
        ("runtime", runtime.run),
        ("eval", evaluation.run),
        ("soak", lambda: soak.run(sim_hours=args.sim_hours)),
    ]
    for name, fn in steps:
        log.info("bench.running", benchmark=name)
        doc[name] = fn()
    soak_doc = doc.get("soak")
    if isinstance(soak_doc, dict):
        soak_doc.pop("samples", None)  # the summary only
    out(json.dumps(doc, indent=None if args.json else 2, default=str))
    return EXIT_OK

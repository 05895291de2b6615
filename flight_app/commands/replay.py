"""`flight-app replay`: a flight recording re-run through map -> STMR (and a planner)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from flight_app.commands.base import EXIT_CHECK_FAILED, EXIT_OK, EXIT_USAGE, err, out


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    rp = sub.add_parser(
        "replay", parents=[common], help="re-run map -> STMR from a flight recording (.mcap) and compare"
    )
    rp.add_argument("file", metavar="FILE.mcap")
    rp.add_argument("--manifest", metavar="FILE", help="run perception again with these ONNX models")
    rp.add_argument("--planner", choices=["heuristic", "llm"], help="also ask this planner every recorded decision")
    rp.add_argument("--llm-url", metavar="URL", help="OpenAI-compatible base URL (with --planner llm)")
    rp.add_argument("--json", action="store_true", help="print the report as one JSON object")
    rp.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    from flight_app.recording.replay import replan, replay

    path = Path(args.file)
    if not path.is_file():
        err(f"flight-app: no recording at {path}")
        return EXIT_USAGE
    planner = None
    close = None
    if args.planner:
        from pydantic import ValidationError

        from flight_app.config import AppConfig, format_validation_error
        from flight_app.mission.app import build_planner

        data: dict[str, Any] = {"planner": {"kind": args.planner}}
        if args.llm_url:
            data["planner"]["llm"] = {"base_url": args.llm_url}
        try:
            replay_config = AppConfig.model_validate(data)
        except ValidationError as exc:
            err(f"flight-app: {format_validation_error(exc, source='command line')}")
            return EXIT_USAGE
        planner, close = build_planner(replay_config)
    perceptor = None
    if args.manifest:
        from flight_app.perception.manifest import ManifestError
        from flight_app.perception.onnx_models import OnnxPerceptor

        try:
            perceptor = OnnxPerceptor(args.manifest)
        except ManifestError as exc:
            err(f"flight-app: {exc}")
            return EXIT_USAGE
    report = replay(path, perceptor)
    if planner is not None:
        import asyncio

        async def again() -> None:
            try:
                await replan(report, planner)
            finally:
                if close is not None:
                    await close()

        asyncio.run(again())
    if args.json:
        out(json.dumps(report.as_dict()))
    else:
        _print_report(path, report, args.planner if planner is not None else None)
    return EXIT_OK if report.reproduced else EXIT_CHECK_FAILED


def _print_report(path: Path, report: Any, planner: str | None) -> None:
    """The replay report as lines: frames, STMR windows, decisions (with a planner), damage."""
    out(
        f"{path}: {report.frames} frames ({report.frames_without_pose} without pose), "
        f"{report.stmr_identical}/{report.stmr_compared} STMR windows identical"
    )
    for d in report.differences[:20]:
        out(f"  step {d['step']}: {d['cells_differing']} cells differ")
    if planner is not None:
        out(f"  {report.decisions_identical}/{report.decisions_compared} decisions identical ({planner})")
        for d in report.decision_differences[:20]:
            out(f"  step {d['step']}: flown {d['flown']}, replayed {d['replayed']} ({d['reason']})")
    for d in report.damage[:20]:
        out(f"  damaged: {d['error']}")
    if len(report.damage) > 20:
        out(f"  ... {len(report.damage) - 20} more damaged messages")

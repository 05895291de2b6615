"""`flight-app safety-check`: the pre-take-off check, optionally writing the approved profile."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from flight_app.commands.base import CONFIG_HELP, EXIT_CHECK_FAILED, EXIT_OK, err, load, out


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    check = sub.add_parser("safety-check", parents=[common], help="pre-take-off checks: PASS / WARN / FAIL per item")
    check.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    check.add_argument("--json", action="store_true", help="print the report as one JSON object")
    check.add_argument("--apply-profile", action="store_true", help="write the approved PX4 profile and fence first")
    check.add_argument("--yes", action="store_true", help="with --apply-profile: do not ask")
    check.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.flight import bringup

    config = load(args.config, args)

    def confirm(changes: list[str]) -> bool:
        err("the approved profile will write:")
        for line in changes:
            err(f"  {line}")
        if args.yes:
            return True
        if not sys.stdin.isatty():
            err("flight-app: not a terminal: pass --yes to write without asking")
            return False
        return input("write these to the vehicle? [y/N] ").strip().lower() in ("y", "yes")

    report, done = asyncio.run(bringup.safety_check(config, apply=args.apply_profile, confirm=confirm))
    if args.json:
        out(json.dumps({**report.as_dict(), "applied": done}))
    else:
        for line in done:
            out(f"applied: {line}")
        for line in report.lines():
            out(line)
    return EXIT_OK if report.passed else EXIT_CHECK_FAILED

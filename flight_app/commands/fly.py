"""`flight-app fly`: arm, take off, fly scripted actions through the safety gate, land."""

from __future__ import annotations

import argparse
import json
from typing import Any

from flight_app.commands.base import CONFIG_HELP, EXIT_CHECK_FAILED, EXIT_OK, EXIT_USAGE, err, load, out


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    fly = sub.add_parser(
        "fly", parents=[common], help="arm, take off, fly scripted actions through the safety gate, land"
    )
    fly.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    fly.add_argument("--actions", required=True, help='e.g. "up 5; forward 20; turn_right 90; forward 10; land"')
    fly.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    fly.add_argument(
        "--skip-checks", action="store_true", help="fly without the pre-flight check (logged loudly; bench use only)"
    )
    fly.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.flight import bringup
    from flight_app.flight.preflight import CheckReport
    from flight_app.safety.actions import ActionParseError, parse_actions
    from flight_app.safety.geofence import FenceError
    from flight_app.vehicle.base import VehicleError

    config = load(args.config, args)
    try:
        actions = parse_actions(args.actions)
    except ActionParseError as exc:
        err(f"flight-app: {exc}")
        return EXIT_USAGE

    def show_report(report: CheckReport) -> None:
        for line in report.lines():
            err(line)

    if args.skip_checks:
        err("flight-app: WARNING: --skip-checks: flying without the pre-flight check")
    try:
        summary = asyncio.run(bringup.fly_actions(config, actions, skip_checks=args.skip_checks, on_report=show_report))
    except (VehicleError, FenceError) as exc:
        err(f"flight-app: {exc}")
        return EXIT_CHECK_FAILED
    if args.json:
        out(json.dumps(summary.as_dict(), default=str))
    else:
        for a in summary.actions:
            error = f", final error {a.final_error_m} m" if a.final_error_m is not None else ""
            out(f"{a.verdict:<9} {a.action:<16} {a.reason}{error}")
        for f in summary.failsafes:
            out(f"failsafe  {f['action']:<16} {f['reason']}")
        pos = summary.final_position_ned_m
        where = f"at NED ({pos[0]:.1f}, {pos[1]:.1f}, {pos[2]:.1f})" if pos else ""
        out(f"outcome: {summary.outcome} {summary.detail} {where}; landed={summary.landed} armed={summary.armed}")
    return EXIT_OK if summary.ok else EXIT_CHECK_FAILED

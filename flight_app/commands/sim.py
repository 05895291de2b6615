"""`flight-app sim`: a whole mission in the built-in world."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from flight_app.commands.base import (
    CONFIG_HELP,
    EXIT_CHECK_FAILED,
    EXIT_OK,
    err,
    load,
    out,
    progress,
    px4_param,
    vehicle_kind,
)


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    msim = sub.add_parser(
        "sim", parents=[common], help="fly a mission in the built-in simulated world (needs nothing else)"
    )
    msim.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    msim.add_argument("--seed", type=int, default=0, help="world and scenario seed (default 0)")
    msim.add_argument(
        "--planner", choices=["heuristic", "rules", "llm", "random", "sampling"], help="default: the config's"
    )
    msim.add_argument("--llm-url", metavar="URL", help="OpenAI-compatible base URL (with --planner llm)")
    msim.add_argument("--llm-model", metavar="NAME", help="the model to ask; default: the config's")
    msim.add_argument(
        "--vehicle",
        type=vehicle_kind,
        default="mavlink",
        metavar="KIND|URL",
        help="mavlink (the built-in simulated PX4 over MAVLink, real time; default), kinematic (in-process, "
        "virtual time: seconds a mission) or an external autopilot's URL, e.g. PX4 SITL",
    )
    msim.add_argument("--out", metavar="DIR", default="sim-out", help="report and recording folder (default sim-out)")
    msim.add_argument(
        "--px4-param", action="append", type=px4_param, metavar="NAME=VALUE", help="simulated PX4 parameter"
    )
    msim.add_argument("--json", action="store_true", help="print the result as one JSON object")
    msim.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.clock import run_virtual
    from flight_app.mission.app import MissionParts
    from flight_app.mission.simulated import simulate_mission
    from flight_app.planning.llm_client import LlmError
    from flight_app.vehicle.base import VehicleError

    config = load(args.config, args)
    say = progress(args.json)
    say(f"simulated mission, world seed {args.seed}, planner {args.planner or config.planner.kind}, {args.vehicle}")
    mission = simulate_mission(
        config,
        seed=args.seed,
        planner=args.planner,
        vehicle=args.vehicle,
        out_dir=Path(args.out),
        px4_params=dict(args.px4_param or []),
        parts=MissionParts(on_state=say),
    )
    try:
        # The kinematic vehicle flies in virtual time: the same mission, as fast as the CPU allows.
        outcome = run_virtual(mission) if args.vehicle == "kinematic" else asyncio.run(mission)
    except (VehicleError, ValueError, LlmError) as exc:
        err(f"flight-app: {exc}")
        return EXIT_CHECK_FAILED
    r = outcome.as_dict()
    if args.json:
        out(json.dumps(r, default=str))
    else:
        for step in outcome.mission.steps:
            out(f"  step {step.step:>3} {step.action or '-':<18} {step.verdict:<9} {step.reason}")
        for f in outcome.mission.flight.failsafes:
            out(f"  failsafe {f['action']}: {f['reason']}")
        out(f"instruction: {r['instruction']}")
        out(f"outcome: {r['outcome']} {r['detail']}".rstrip())
        out(
            f"NE {r['ne_m']:.1f} m  SR {r['sr']}  OSR {r['osr']}  nDTW {r['ndtw']:.3f}  SDTW {r['sdtw']:.3f}  "
            f"steps {r['steps']}  fence violations {r['fence_violations']}  failsafes {len(r['failsafes'])}"
        )
        if r["outcome"] == "declared done off the goal":
            out(f"the planner stopped, but NOT at the goal: {r['ne_m']:.1f} m from it (success is <= 20 m)")
        elif r["outcome"] != "goal reached":
            out("the mission did not end with the planner reaching its goal")
        out(f"report: {r['report']}  recording: {r['recording']}")
    return EXIT_OK if outcome.ok else EXIT_CHECK_FAILED

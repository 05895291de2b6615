"""`flight-app run`: the real flight (the systemd service runs this)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from flight_app.commands.base import EXIT_CHECK_FAILED, EXIT_OK, EXIT_USAGE, err, load, out, progress

if TYPE_CHECKING:
    from flight_app.flight.preflight import CheckReport


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    run = sub.add_parser(
        "run", parents=[common], help="the real flight: camera, perception, planner, MAVSDK, from the config"
    )
    run.add_argument("--config", metavar="FILE", required=True, help="TOML file")
    what = run.add_mutually_exclusive_group(required=True)
    what.add_argument("--instruction", help="what to do, in plain language")
    what.add_argument(
        "--instruction-file", metavar="FILE", help="read (and consume) the instruction; missing: observe only"
    )
    run.add_argument("--yes", action="store_true", help="authorize without asking (the service does)")
    run.add_argument("--llm-model", metavar="NAME", help="the model to ask instead of the config's")
    run.add_argument("--json", action="store_true", help="print the result as one JSON object")
    run.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.flight import bringup
    from flight_app.mission.app import MissionParts, observe, run_mission
    from flight_app.mission.instruction import take_instruction
    from flight_app.outcomes import MissionOutcome
    from flight_app.perception.types import PerceptionError
    from flight_app.planning.llm_client import LlmError
    from flight_app.vehicle.base import VehicleError

    config = load(args.config, args)
    if config.planner.llm.reply_cache is not None:
        err("flight-app: planner.llm.reply_cache is for evaluations: a flight asks the LLM every time")
        return EXIT_USAGE
    say = progress(args.json)
    instruction = take_instruction(args.instruction, args.instruction_file)
    world = None
    if config.camera.source == "sim":  # a simulated camera over any autopilot (PX4 SITL, sim-px4)
        from flight_app.sim.world import generate_world

        world = generate_world(config.camera.sim_world_seed)

    authorize = _operator(instruction, args.yes)

    async def go() -> int:
        recorder = bringup.new_recorder(config)
        try:
            async with bringup.connected(config) as vehicle:
                if instruction is None:
                    why = await observe(config, vehicle, recorder)
                    out(f"observe only (no authorized instruction): {why}")
                    return EXIT_OK
                parts = MissionParts(world=world, on_state=say, recorder=recorder)
                run = await run_mission(config, vehicle, instruction, parts, authorize=authorize)
                result = run.result
                if result.outcome == MissionOutcome.OBSERVE_ONLY:  # restarted in the air: watch until it is down
                    result.detail += "; " + await observe(config, vehicle, recorder)
        finally:
            path = await bringup.close_recorder(recorder)
        if args.json:
            out(json.dumps({**result.as_dict(), "recording": path}, default=str))
        else:
            out(f"outcome: {result.outcome} {result.detail}; steps {len(result.steps)}; recording {path}")
        return (
            EXIT_OK
            if result.outcome in (MissionOutcome.DECLARED_DONE, MissionOutcome.OBSERVE_ONLY)
            and not result.fence_violations
            else (EXIT_CHECK_FAILED)
        )

    try:
        return asyncio.run(go())
    except (VehicleError, PerceptionError, LlmError) as exc:
        err(f"flight-app: {exc}")
        return EXIT_CHECK_FAILED


def _operator(instruction: str | None, yes: bool) -> Callable[[CheckReport], bool]:
    """The operator's authorization: the check report on stderr, then ``fly`` typed (or ``--yes``)."""

    def authorize(report: CheckReport) -> bool:
        for line in report.lines():
            err(line)
        if yes:
            return True
        err(f"fly '{instruction}'? type 'fly' to authorize: ")
        return sys.stdin.readline().strip() == "fly"

    return authorize

"""`flight-app tasks`: generate an evaluation task suite."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from flight_app.commands.base import EXIT_OK, out, positive_int


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    tasks = sub.add_parser("tasks", parents=[common], help="generate an evaluation task suite (seeded, versioned JSON)")
    tasks.add_argument("--split", choices=["simple", "complex"], required=True)
    tasks.add_argument("--episodes", type=positive_int, default=50)
    tasks.add_argument("--first-seed", type=int, default=0)
    tasks.add_argument("--out", metavar="FILE", required=True)
    tasks.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    from flight_app.eval.tasks import generate_suite, save_suite

    episodes = generate_suite(args.split, args.episodes, first_world_seed=args.first_seed)
    save_suite(Path(args.out), args.split, episodes, first_world_seed=args.first_seed, count=args.episodes)
    out(f"wrote {len(episodes)} {args.split} episodes to {args.out}")
    return EXIT_OK

"""`flight-app tasks`: generate an evaluation task suite, or regenerate the shipped ones."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from flight_app.commands.base import EXIT_OK, EXIT_USAGE, err, out, positive_int

_V1 = ("simple-v1", "complex-v1")


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    from flight_app.eval.tasks import V2_SPLITS

    tasks = sub.add_parser("tasks", parents=[common], help="generate an evaluation task suite (seeded, versioned JSON)")
    tasks.add_argument("--split", choices=[*V2_SPLITS, *_V1], help="the split to generate")
    tasks.add_argument("--all", action="store_true", help="every shipped v2 suite into --out (a folder)")
    tasks.add_argument("--episodes", type=positive_int, default=50)
    tasks.add_argument("--dev", action="store_true", help="from the dev world seeds (default: the test seeds)")
    tasks.add_argument("--first-seed", type=int, default=0, help="v1 splits: the first world seed")
    tasks.add_argument("--out", metavar="FILE|DIR", required=True)
    tasks.set_defaults(handler=handle)


def _one(split: str, episodes: int, dev: bool, first_seed: int, path: Path) -> None:
    from flight_app.eval.episodes import generate_split
    from flight_app.eval.tasks import generate_suite, save_suite

    if split in _V1:
        name = split[: -len("-v1")]
        chains = generate_suite(name, episodes, first_world_seed=first_seed)
        save_suite(path, name, chains, first_world_seed=first_seed, count=episodes)
        out(f"wrote {len(chains)} {split} episodes to {path}")
        return
    got = generate_split(split, episodes, test=not dev)
    save_suite(path, split, got.episodes, dict(got.dropped), seeds="dev" if dev else "test", count=episodes)
    dropped = ", ".join(f"{n} {why}" for why, n in got.dropped.most_common()) or "none"
    out(f"wrote {len(got.episodes)} {split} episodes to {path}; dropped: {dropped}")


def handle(args: argparse.Namespace) -> int:
    from flight_app.eval.tasks import V2_SPLITS

    if args.all == bool(args.split):
        err("flight-app tasks: give --split or --all")
        return EXIT_USAGE
    if args.split:
        _one(args.split, args.episodes, args.dev, args.first_seed, Path(args.out))
        return EXIT_OK
    folder = Path(args.out)
    for split in V2_SPLITS:  # the v1 files stay as they were written (schema 1)
        _one(split, args.episodes, False, 0, folder / f"{split}-v2.json")
    return EXIT_OK

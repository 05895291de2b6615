"""`flight-app config show | validate`: the effective configuration, or a file checked."""

from __future__ import annotations

import argparse
from typing import Any

from flight_app.commands.base import CONFIG_HELP, EXIT_OK, load, out


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    config = sub.add_parser("config", parents=[common], help="show or validate configuration")
    config_sub = config.add_subparsers(dest="config_command", metavar="ACTION")
    show = config_sub.add_parser(
        "show", parents=[common], help="print the effective configuration as TOML (secrets masked)"
    )
    show.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    show.set_defaults(handler=handle_show)
    validate = config_sub.add_parser(
        "validate", parents=[common], help="exit 0 if FILE is a valid configuration, else 2"
    )
    validate.add_argument("file", metavar="FILE")
    validate.set_defaults(handler=handle_validate)


def handle_show(args: argparse.Namespace) -> int:
    config = load(args.config, args)
    out(f"# effective flight-app configuration ({args.config_source} + FLIGHT_APP_* env)")
    import tomli_w

    from flight_app.config import config_to_toml_dict

    out(tomli_w.dumps(config_to_toml_dict(config)))
    return EXIT_OK


def handle_validate(args: argparse.Namespace) -> int:
    load(args.file, args)
    out(f"{args.file}: valid")
    return EXIT_OK

"""`flight-app` command line: one parser; each command is a module of :mod:`flight_app.commands`
with its arguments and its handler side by side.

Exit codes: 0 ok, 1 a check failed, 2 usage or configuration error. Command output goes to stdout
(``--json`` prints exactly one JSON document there); logs go to stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from flight_app import __version__
from flight_app.commands import COMMANDS
from flight_app.commands.base import EXIT_OK, EXIT_USAGE, LOG_LEVELS, Handler, err

# Nothing heavy at import time: `flight-app --version` and `--help` must not build the pydantic
# models or structlog (0.45 s before); each command imports what it uses.


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flight-app",
        description="Plain-language navigation for a PX4 drone: STMR map + LLM planner behind a safety gate.",
    )
    parser.add_argument("--version", action="version", version=f"flight-app {__version__}")
    parser.add_argument("--log-level", choices=LOG_LEVELS, default=None)
    # The global flags are accepted after the command too (`flight-app run ... --log-level info`, the
    # systemd unit's form); SUPPRESS keeps one given before the command.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--log-level", choices=LOG_LEVELS, default=argparse.SUPPRESS, help="as before the command")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    for command in COMMANDS:
        command.add_to(sub, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:  # no command, or a group without its action (`flight-app config`)
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    from flight_app.config import ConfigError
    from flight_app.logs import configure_logging

    configure_logging(level=args.log_level or "info")
    try:
        return handler(args)
    except ConfigError as exc:
        err(f"flight-app: {exc}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        err("flight-app: interrupted")
        return 130
    except BrokenPipeError:  # `flight-app config show | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return EXIT_OK

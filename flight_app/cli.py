"""`flight-app` command line: one parser, one function per subcommand.

Exit codes: 0 ok, 1 a check failed, 2 usage or configuration error. Command output goes to stdout
(``--json`` prints exactly one JSON document there); logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import tomli_w

from flight_app import __version__
from flight_app.config import AppConfig, ConfigError, config_to_toml_dict, load_config
from flight_app.logs import configure_logging, get_logger

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USAGE = 2

Handler = Callable[[argparse.Namespace], int]


def _out(text: str) -> None:
    sys.stdout.write(text if text.endswith("\n") else text + "\n")
    sys.stdout.flush()


def _err(text: str) -> None:
    sys.stderr.write(text if text.endswith("\n") else text + "\n")
    sys.stderr.flush()


def _load(path: str | None) -> AppConfig:
    return load_config(Path(path) if path else None)


def cmd_config_show(args: argparse.Namespace) -> int:
    config = _load(args.config)
    _out(f"# effective flight-app configuration ({args.config or 'built-in defaults'} + FLIGHT_APP_* env)")
    _out(tomli_w.dumps(config_to_toml_dict(config)))
    return EXIT_OK


def cmd_config_validate(args: argparse.Namespace) -> int:
    _load(args.file)
    _out(f"{args.file}: valid")
    return EXIT_OK


def cmd_bench_mapping(args: argparse.Namespace) -> int:
    from flight_app.bench import mapping

    log = get_logger("bench")
    results = mapping.run(
        frames=args.frames,
        prefill_voxels=args.prefill_voxels,
        progress=None if args.json else (lambda msg: log.info("bench.progress", step=msg)),
    )
    _out(json.dumps(results, indent=2) if args.json else mapping.format_table(results))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flight-app",
        description="Plain-language navigation for a PX4 drone: STMR map + LLM planner behind a safety gate.",
    )
    parser.add_argument("--version", action="version", version=f"flight-app {__version__}")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default=None)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    config = sub.add_parser("config", help="show or validate configuration")
    config_sub = config.add_subparsers(dest="config_command", metavar="ACTION")
    show = config_sub.add_parser("show", help="print the effective configuration as TOML (secrets masked)")
    show.add_argument("--config", metavar="FILE", help="TOML file; default: built-in defaults")
    show.set_defaults(handler=cmd_config_show)
    validate = config_sub.add_parser("validate", help="exit 0 if FILE is a valid configuration, else 2")
    validate.add_argument("file", metavar="FILE")
    validate.set_defaults(handler=cmd_config_validate)

    bench = sub.add_parser("bench", help="performance benchmarks (print figures)")
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    bm = bench_sub.add_parser("mapping", help="depth -> voxel map -> STMR per-frame cost")
    bm.add_argument("--json", action="store_true", help="print one JSON document")
    bm.add_argument("--frames", type=_positive_int, default=40)
    bm.add_argument("--prefill-voxels", type=_positive_int, default=5_000_000)
    bm.set_defaults(handler=cmd_bench_mapping)
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:  # no command, or a group without its action (`flight-app config`)
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    configure_logging(level=args.log_level or "info")
    try:
        return handler(args)
    except ConfigError as exc:
        _err(f"flight-app: {exc}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _err("flight-app: interrupted")
        return 130

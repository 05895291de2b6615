"""What every command shares: exit codes, output (redacted), loading the configuration, the
progress lines, argument types. Nothing heavy at import time: each command imports what it uses."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from flight_app.config import AppConfig

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USAGE = 2
LOG_LEVELS = ("debug", "info", "warning", "error")

Handler = Callable[[argparse.Namespace], int]

CONFIG_HELP = (
    "TOML file; default: $FLIGHT_APP_CONFIG, else /etc/flight-app/flight-app.toml, else "
    "~/.config/flight-app/flight-app.toml, else built-in defaults"
)


def out(text: str) -> None:
    from flight_app.logs import redact

    text = redact(text)
    sys.stdout.write(text if text.endswith("\n") else text + "\n")
    sys.stdout.flush()


def err(text: str) -> None:
    from flight_app.logs import redact

    text = redact(text)
    sys.stderr.write(text if text.endswith("\n") else text + "\n")
    sys.stderr.flush()


def load(path: str | None, args: argparse.Namespace, *, lookup: bool = True) -> AppConfig:
    """Load the config (``path``, else the default lookup unless ``lookup`` is off), apply the
    ``--llm-url`` / ``--llm-model`` overrides and the logging section (``--log-level`` still wins).
    ``args.config_source`` names the file used."""
    import structlog
    from pydantic import ValidationError

    from flight_app.config import ConfigError, LlmConfig, find_config_file, format_validation_error, load_config
    from flight_app.logs import configure_logging

    resolved = Path(path) if path else (find_config_file() if lookup else None)
    args.config_source = str(resolved) if resolved else "built-in defaults"
    config = load_config(resolved)
    given = (("base_url", getattr(args, "llm_url", None)), ("model", getattr(args, "llm_model", None)))
    llm = {k: v for k, v in given if v}
    if llm:
        try:
            merged = LlmConfig.model_validate({**config.planner.llm.model_dump(), **llm})
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, source="--llm-url / --llm-model")) from None
        config = config.model_copy(update={"planner": config.planner.model_copy(update={"llm": merged})})
    flight_id = structlog.contextvars.get_contextvars().get("flight_id")
    configure_logging(level=log_level(args, config), fmt=config.logging.format, flight_id=flight_id)
    return config


def log_level(args: argparse.Namespace, config: AppConfig) -> str:
    """``--log-level``, else the config's when it sets one, else ``warning`` for a flight shown in a
    terminal (the progress lines are the view; info logs would drown them), else ``info``."""
    if args.log_level:
        return str(args.log_level)
    if "level" in config.logging.model_fields_set:
        return config.logging.level
    progress_view = getattr(args, "command", "") in ("sim", "run", "fly") and not getattr(args, "json", False)
    return "warning" if progress_view and sys.stdout.isatty() else config.logging.level


def progress(quiet_stdout: bool) -> Callable[[str], None]:
    import time

    t0 = time.monotonic()

    def say(text: str) -> None:
        line = f"[{time.monotonic() - t0:6.1f} s] {text}"
        (err if quiet_stdout else out)(line)

    return say


def px4_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        sep = ""
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"wants NAME=VALUE, got {text!r}")
    return name.strip().upper(), number


def vehicle_kind(text: str) -> str:
    if text in ("kinematic", "mavlink") or text.startswith(
        ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")
    ):
        return text
    raise argparse.ArgumentTypeError(f"kinematic, mavlink or an autopilot URL (udpin://...), got {text!r}")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value

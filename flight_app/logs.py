"""structlog setup: JSON lines when stderr is not a terminal (journald, files), a readable console
otherwise; a flight id bound to every record; secrets never written.

Log records go to stderr so that stdout stays free for command output (``--json``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import secrets
import sys
import time
from collections.abc import MutableMapping
from typing import Any, Literal, TextIO

import structlog
from pydantic import SecretStr

_SECRET_KEY_RE = re.compile(r"(api[_-]?key|token|secret|password|passwd|authorization|credential)", re.I)
_MASK = "***"
_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
_registered_secrets: set[str] = set()
_settings: dict[str, Any] = {}  # the last configure_logging's level, format and flight id


def register_secret(value: str | SecretStr | None) -> None:
    """Make every later log record mask this exact string wherever it appears (keys, URLs, errors)."""
    if value is None:
        return
    raw = value.get_secret_value() if isinstance(value, SecretStr) else value
    if len(raw) >= 4:  # masking very short strings would mangle ordinary text
        _registered_secrets.add(raw)


def redact_secrets(_logger: Any, _method: str, event_dict: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
    """structlog processor: mask values of secret-looking keys, SecretStr values and registered secrets."""
    for key, value in list(event_dict.items()):
        if _SECRET_KEY_RE.search(key) or isinstance(value, SecretStr):
            event_dict[key] = _MASK
        elif isinstance(value, str) and _registered_secrets:
            event_dict[key] = _scrub(value)
    return event_dict


def _scrub(text: str) -> str:
    for secret in _registered_secrets:
        if secret in text:
            text = text.replace(secret, _MASK)
    return text


def redact(value: Any) -> Any:
    """``value`` with every registered secret masked, through nested dicts, lists and tuples: the one
    redaction applied to everything that leaves the process (logs, recordings, reports, stdout,
    STATUSTEXT), so an LLM server that echoes the API key cannot get it written anywhere."""
    if not _registered_secrets:
        return value
    if isinstance(value, str):
        return _scrub(value)
    if isinstance(value, dict):
        return {redact(k): redact(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(redact(v) for v in value)
    return value


class _CurrentStderr:
    """Writes to whatever ``sys.stderr`` is at the moment of writing (it may be replaced after
    logging was configured, e.g. by a test runner or a daemon wrapper)."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()

    def isatty(self) -> bool:
        return sys.stderr.isatty()


def new_flight_id() -> str:
    """A sortable, unique flight id: UTC start time plus 4 random hex digits, e.g. 20261214T052600Z-3f2a."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + secrets.token_hex(2)


#: sd-daemon(3) priority prefixes: journald reads ``<N>`` at the start of a line as its priority, so
#: ``journalctl -p warning`` filters the service's JSON lines.
_JOURNAL_PRIORITY = {"debug": 7, "info": 6, "warning": 4, "error": 3, "critical": 2, "exception": 3}


class _JournalPrefix:
    """Wraps the renderer: ``<4>{"event": ...}`` for a warning."""

    def __init__(self, renderer: Any) -> None:
        self.renderer = renderer

    def __call__(self, logger: Any, method: str, event_dict: MutableMapping[str, Any]) -> str:
        priority = _JOURNAL_PRIORITY.get(str(event_dict.get("level", method)), 6)
        return f"<{priority}>{self.renderer(logger, method, event_dict)}"


_SINK_LEVELS = frozenset({"warning", "error", "critical", "exception"})
_SINK_SKIP = frozenset({"event", "level", "timestamp", "component", "flight_id"})
_sinks: list[Any] = []  # at most one: (level, message, component), e.g. the flight recorder's /log


def set_log_sink(sink: Any) -> None:
    """Send every warning and error logged from now on also to ``sink(level, message, component)``
    (None: stop). The flight recorder puts them on its /log channel."""
    _sinks[:] = [sink] if sink is not None else []


def _to_sink(_logger: Any, method: str, event_dict: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
    level = str(event_dict.get("level", method))
    if _sinks and level in _SINK_LEVELS:
        details = " ".join(f"{k}={v}" for k, v in event_dict.items() if k not in _SINK_SKIP)
        message = f"{event_dict.get('event', '')} {details}".strip()
        with contextlib.suppress(Exception):  # a full or closed recorder never breaks logging
            _sinks[0]("error" if level == "exception" else level, message, str(event_dict.get("component", "app")))
    return event_dict


def configure_logging(
    level: str = "info",
    fmt: Literal["auto", "json", "console"] = "auto",
    flight_id: str | None = None,
    stream: TextIO | None = None,
    journal: bool | None = None,
) -> str:
    """Configure structlog for the process and bind ``flight_id`` (a new one if None); returns it.
    ``journal`` (default: when systemd connected stderr to the journal, ``$JOURNAL_STREAM``) puts
    each line's syslog priority in front of it."""
    out: Any = stream if stream is not None else _CurrentStderr()
    use_json = fmt == "json" or (fmt == "auto" and not out.isatty())
    renderer: Any = structlog.processors.JSONRenderer() if use_json else structlog.dev.ConsoleRenderer(colors=False)
    if journal if journal is not None else bool(os.environ.get("JOURNAL_STREAM")):
        renderer = _JournalPrefix(renderer)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            redact_secrets,
            _to_sink,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(_LEVELS[level.lower()]),
        logger_factory=structlog.PrintLoggerFactory(file=out),
        cache_logger_on_first_use=False,
    )
    fid = flight_id or new_flight_id()
    structlog.contextvars.clear_contextvars()
    structlog.contextvars.bind_contextvars(flight_id=fid)
    _settings.update(level=level, fmt=fmt, flight_id=fid)
    return fid


def child_settings() -> dict[str, Any]:
    """What a child process needs to log as this one does (:func:`configure_child`): level, format,
    flight id and the registered secrets; empty when logging was never configured."""
    return {**_settings, "secrets": sorted(_registered_secrets)} if _settings else {}


def configure_child(settings: dict[str, Any]) -> None:
    """In a child process: log like the parent (to stderr; the parent's recorder does not get it)."""
    if not settings:
        return
    settings = dict(settings)
    for secret in settings.pop("secrets", ()):
        register_secret(secret)
    configure_logging(**settings)


def get_logger(name: str) -> Any:
    """A lazy structlog logger carrying ``component=name``. Lazy: modules create theirs at import
    time, and each call still uses the configuration in force when it logs (stderr, JSON / console)."""
    return structlog.get_logger(component=name)

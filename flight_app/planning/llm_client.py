"""OpenAI-compatible chat completions over httpx: the only module that talks to an LLM.

Works with any server that speaks ``POST {base_url}/chat/completions`` (a cloud model, vLLM,
llama.cpp, Ollama). Every call has connect / read timeouts and a total deadline that includes the
retries; 429, 5xx and connection errors are retried with exponential backoff and full jitter (a
``Retry-After`` is honoured within the deadline); the body is read with a size cap, so an endless or
huge reply cannot exhaust memory. Failures raise :class:`LlmError` with a kind, which the planner turns
into "no valid action". The API key is never logged.
"""

from __future__ import annotations

import asyncio
import json
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import httpx
from pydantic import SecretStr

from flight_app.config import LlmConfig
from flight_app.logs import get_logger, register_secret

log = get_logger("llm")

OutputMode = Literal["json_schema", "json_object", "text"]
MAX_BODY_BYTES = 1_000_000
_RETRY_STATUS = {408, 409, 425, 429, 500, 502, 503, 504}


class LlmError(Exception):
    """A call that produced no usable reply. ``kind``: timeout, connection, http_status, too_large,
    bad_body."""

    def __init__(self, kind: str, message: str, *, attempts: int = 1, latency_s: float = 0.0) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind
        self.attempts = attempts
        self.latency_s = latency_s


@dataclass(frozen=True)
class ChatResult:
    text: str
    finish_reason: str
    tokens_in: int
    tokens_out: int
    latency_s: float
    attempts: int


#: The systemd credential name the unit loads the key as (``LoadCredential=llm_api_key:...``).
CREDENTIAL_NAME = "llm_api_key"


def resolve_api_key(cfg: LlmConfig) -> SecretStr | None:
    """The key from the config / environment, else from ``api_key_file``, else from the systemd
    credential ``$CREDENTIALS_DIRECTORY/llm_api_key`` (set for the service by systemd 249, JetPack 6's,
    which has no ``%d`` specifier to put that path into the unit)."""
    key = cfg.api_key
    path = cfg.api_key_file
    credentials = os.environ.get("CREDENTIALS_DIRECTORY")
    if key is None and path is None and credentials and (Path(credentials) / CREDENTIAL_NAME).is_file():
        path = Path(credentials) / CREDENTIAL_NAME
    if key is None and path is not None:
        try:
            key = SecretStr(Path(path).read_text(encoding="utf-8").strip())
        except OSError as exc:
            raise LlmError("config", f"cannot read api_key_file {path}: {exc.strerror}") from None
    if key is not None:
        register_secret(key)
    return key


class ChatClient:
    """One LLM endpoint. ``transport`` is injectable (httpx.MockTransport in unit tests)."""

    def __init__(
        self,
        cfg: LlmConfig,
        *,
        transport: httpx.AsyncBaseTransport | None = None,
        max_body_bytes: int = MAX_BODY_BYTES,
        rng: random.Random | None = None,
    ) -> None:
        self.cfg = cfg
        self.max_body_bytes = max_body_bytes
        self._rng = rng or random.Random()
        headers = {"Content-Type": "application/json"}
        key = resolve_api_key(cfg)
        if key is not None:
            headers["Authorization"] = f"Bearer {key.get_secret_value()}"
        self._client = httpx.AsyncClient(
            base_url=cfg.base_url,
            headers=headers,
            timeout=httpx.Timeout(cfg.read_timeout_s, connect=cfg.connect_timeout_s),
            transport=transport,
        )

    async def aclose(self) -> None:
        await self._client.aclose()

    async def __aenter__(self) -> ChatClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    def request_body(
        self, messages: list[dict[str, str]], *, mode: OutputMode, schema: dict[str, Any] | None, name: str
    ) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": self.cfg.model,
            "messages": messages,
            "temperature": self.cfg.temperature,
            "max_tokens": self.cfg.max_tokens,
        }
        if mode == "json_schema" and schema is not None:
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": name, "schema": schema, "strict": True},
            }
        elif mode == "json_object":
            body["response_format"] = {"type": "json_object"}
        return body

    async def complete(
        self,
        messages: list[dict[str, str]],
        *,
        mode: OutputMode | None = None,
        schema: dict[str, Any] | None = None,
        name: str = "reply",
    ) -> ChatResult:
        """One chat completion within the configured deadline (retries included)."""
        body = self.request_body(messages, mode=mode or self.cfg.output_mode, schema=schema, name=name)
        t0 = time.monotonic()
        attempts = 0
        deadline = t0 + self.cfg.deadline_s
        last: LlmError | None = None
        while True:
            attempts += 1
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                result = await asyncio.wait_for(self._attempt(body), remaining)
                latency = time.monotonic() - t0
                log.info(
                    "llm.reply",
                    model=self.cfg.model,
                    latency_s=round(latency, 3),
                    attempts=attempts,
                    tokens_in=result[1],
                    tokens_out=result[2],
                )
                return ChatResult(result[0], result[3], result[1], result[2], latency, attempts)
            except asyncio.TimeoutError:
                last = LlmError("timeout", f"no complete reply within {self.cfg.deadline_s:g} s", attempts=attempts)
                break
            except _Retryable as exc:
                last = LlmError(exc.kind, str(exc), attempts=attempts)
                if attempts > self.cfg.max_retries:
                    break
                delay = self._backoff(attempts, exc.retry_after_s)
                if time.monotonic() + delay >= deadline:
                    break
                log.warning("llm.retry", kind=exc.kind, detail=str(exc), attempt=attempts, delay_s=round(delay, 2))
                await asyncio.sleep(delay)
            except LlmError as exc:
                exc.attempts = attempts
                exc.latency_s = time.monotonic() - t0
                log.warning("llm.failed", kind=exc.kind, detail=str(exc))
                raise
        err = last or LlmError("timeout", f"no reply within {self.cfg.deadline_s:g} s", attempts=attempts)
        err.latency_s = time.monotonic() - t0
        log.warning("llm.failed", kind=err.kind, detail=str(err), attempts=err.attempts)
        raise err

    def _backoff(self, attempt: int, retry_after_s: float | None) -> float:
        cap = min(8.0, 0.25 * 2 ** (attempt - 1))
        delay = self._rng.uniform(0.0, cap)  # full jitter
        return max(delay, retry_after_s or 0.0)

    async def _attempt(self, body: dict[str, Any]) -> tuple[str, int, int, str]:
        try:
            async with self._client.stream("POST", "/chat/completions", json=body) as resp:
                data = await self._read_capped(resp)
                if resp.status_code in _RETRY_STATUS:
                    raise _Retryable("http_status", f"HTTP {resp.status_code}", _retry_after(resp))
                if resp.status_code >= 400:
                    raise LlmError("http_status", f"HTTP {resp.status_code}: {data[:200]!r}")
        except httpx.TimeoutException as exc:
            raise _Retryable("timeout", f"{type(exc).__name__}") from None
        except httpx.TransportError as exc:
            raise _Retryable("connection", f"{type(exc).__name__}: {exc}") from None
        return _parse_completion(data)

    async def _read_capped(self, resp: httpx.Response) -> bytes:
        chunks: list[bytes] = []
        size = 0
        async for chunk in resp.aiter_bytes():
            size += len(chunk)
            if size > self.max_body_bytes:
                raise LlmError("too_large", f"reply body over {self.max_body_bytes:,} bytes")
            chunks.append(chunk)
        return b"".join(chunks)


class _Retryable(Exception):
    def __init__(self, kind: str, message: str, retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.retry_after_s = retry_after_s


def _retry_after(resp: httpx.Response) -> float | None:
    value = resp.headers.get("retry-after")
    try:
        return min(30.0, max(0.0, float(value))) if value is not None else None
    except ValueError:
        return None


def _parse_completion(data: bytes) -> tuple[str, int, int, str]:
    """(content, prompt tokens, completion tokens, finish reason) from an OpenAI-style body."""
    # The body is untrusted: any exception while reading it (nesting deep enough for RecursionError,
    # wrong types anywhere) means "not a chat completion", never a crash.
    try:
        doc = json.loads(data)
        choice = doc["choices"][0]
        content = choice["message"]["content"]
        if not isinstance(content, str):
            raise TypeError("content is not a string")
        finish = choice.get("finish_reason", "")
    except Exception as exc:
        raise LlmError("bad_body", f"not a chat completion ({type(exc).__name__}): {data[:120]!r}") from None
    usage = doc.get("usage")
    usage = usage if isinstance(usage, dict) else {}
    tokens_in, tokens_out = usage.get("prompt_tokens", 0), usage.get("completion_tokens", 0)
    return (
        content,
        tokens_in if isinstance(tokens_in, int) and not isinstance(tokens_in, bool) else 0,
        tokens_out if isinstance(tokens_out, int) and not isinstance(tokens_out, bool) else 0,
        finish if isinstance(finish, str) else "",
    )


def extract_json_objects(text: str) -> list[Any]:
    """Every top-level JSON object in free text (fenced or not), in order. Tolerates prose around
    them; strings with braces inside are handled by the JSON decoder itself."""
    decoder = json.JSONDecoder()
    out: list[Any] = []
    i = 0
    while True:
        start = text.find("{", i)
        if start < 0:
            return out
        try:
            obj, end = decoder.raw_decode(text, start)
        except RecursionError:  # nested beyond the interpreter's limit: nothing usable from here on
            return out
        except ValueError:
            i = start + 1
            continue
        if isinstance(obj, dict):
            out.append(obj)
        i = end

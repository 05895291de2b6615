"""OpenAI-compatible chat completions over httpx: the only module that talks to an LLM.

Works with any server that speaks ``POST {base_url}/chat/completions`` (a cloud model, vLLM,
llama.cpp, llama-cpp-python, Ollama). Servers differ in the structured output they accept, so with
``output_mode = "auto"`` the client negotiates once per endpoint, in this order, and remembers the
first mode the server accepts: ``json_schema`` (OpenAI structured outputs), ``json_object_schema``
(``{"type": "json_object", "schema": ...}``, llama-cpp-python's form), ``json_object``, ``text`` (the
reply is parsed strictly either way). Without a configured model the server's only model is used
(``GET /models``). Every call has connect / read timeouts and a total deadline that includes the
retries, set per request name (``models``, ``subgoals``, ``navigator_step``); 408, 429, 5xx and
connection errors are retried with exponential backoff and full jitter (a ``Retry-After`` is
honoured within the deadline); a 4xx, or a 500 whose body names the output
format, is deterministic and never retried. The body is read with a size cap, so an endless or huge
reply cannot exhaust memory. Failures raise :class:`LlmError` with a kind, which the planner turns
into "no valid action". The API key is never logged.
"""

from __future__ import annotations

import asyncio
import dataclasses
import fcntl
import hashlib
import json
import os
import random
import time
from collections.abc import Coroutine
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

import httpx
from pydantic import SecretStr

from flight_app.clock import RealTimeLoop, in_virtual_time, real_io
from flight_app.config import LlmConfig
from flight_app.errors import PlanningError
from flight_app.logs import get_logger, register_secret
from flight_app.outcomes import LlmErrorKind

log = get_logger("llm")
T = TypeVar("T")

OutputMode = Literal["json_schema", "json_object_schema", "json_object", "text"]
#: The negotiation order of ``output_mode = "auto"``: the strictest first.
OUTPUT_MODES: tuple[OutputMode, ...] = ("json_schema", "json_object_schema", "json_object", "text")
MAX_BODY_BYTES = 1_000_000
_RETRY_STATUS = {408, 425, 429, 500, 502, 503, 504}
#: Words in an error body that say the server refused the output format, not the request.
_FORMAT_WORDS = ("response_format", "json_schema", "schema", "structured output", "guided_json")


class LlmError(PlanningError):
    """A call that produced no usable reply, and why (``kind``)."""

    def __init__(self, kind: LlmErrorKind, message: str, *, attempts: int = 1, latency_s: float = 0.0) -> None:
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
    cached: bool = False  # from the reply cache: no call made (latency_s is the recorded call's)


class ReplyCache:
    """Replies by request in a JSONL file, one object a line, appended as each reply comes (an
    interrupted evaluation keeps every reply it got; a line cut short by a crash is skipped with a
    warning). Keyed by the logical request: model, messages, schema, request name, temperature and
    max_tokens, so a different prompt version, map or history is a miss. For temperature 0 only,
    where the same request is meant to get the same reply. Several processes may append to one file."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._entries: dict[str, ChatResult] = {}
        if not self.path.is_file():
            return
        for n, line in enumerate(self.path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            try:
                e = json.loads(line)
                result = ChatResult(
                    str(e["text"]), str(e["finish_reason"]), int(e["tokens_in"]), int(e["tokens_out"]),
                    float(e["latency_s"]), int(e["attempts"]), cached=True,
                )  # fmt: skip
                self._entries[str(e["key"])] = result
            except (ValueError, KeyError, TypeError, RecursionError):
                log.warning("llm.cache_line_skipped", path=str(self.path), line=n)

    def __len__(self) -> int:
        return len(self._entries)

    @staticmethod
    def key(request: dict[str, Any]) -> str:
        blob = json.dumps(request, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        return hashlib.sha256(blob.encode("utf-8")).hexdigest()

    def get(self, key: str) -> ChatResult | None:
        return self._entries.get(key)

    def put(self, key: str, name: str, result: ChatResult) -> None:
        entry = {"key": key, "name": name, **{k: v for k, v in asdict(result).items() if k != "cached"}}
        line = json.dumps(entry, ensure_ascii=False) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a", encoding="utf-8") as f:
            fcntl.flock(f, fcntl.LOCK_EX)  # one whole line per writer, whatever its length
            f.write(line)
            f.flush()
            fcntl.flock(f, fcntl.LOCK_UN)
        self._entries[key] = dataclasses.replace(result, cached=True)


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
            raise LlmError(LlmErrorKind.CONFIG, f"cannot read api_key_file {path}: {exc.strerror}") from None
    if key is not None:
        register_secret(key)
    return key


class ChatClient:
    """One LLM endpoint. ``transport`` is injectable (httpx.MockTransport in unit tests).

    Under virtual time (an evaluation) with ``virtual_time = "frozen"``, the client does its HTTP on
    a :class:`~flight_app.clock.RealTimeLoop`: the flight clock stands still for the call, its
    timeouts are real seconds. With ``reply_cache`` a request answered before is answered from the
    file (under counted virtual time the flight clock still advances by the recorded latency)."""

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
        #: The modes still to try, best first: the configured one alone, or the whole ladder for auto.
        self._modes: list[OutputMode] = list(OUTPUT_MODES) if cfg.output_mode == "auto" else [cfg.output_mode]
        self._model: str | None = cfg.model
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
        self._cache = ReplyCache(cfg.reply_cache) if cfg.reply_cache is not None else None
        self._real_time: RealTimeLoop | None = None
        self._bound = False  # the httpx client has been used, on the loop _io chose

    @property
    def output_mode(self) -> OutputMode:
        """The mode the next call uses (the negotiated one once the server has answered)."""
        return self._modes[0]

    async def _io(self, coro: Coroutine[Any, Any, T]) -> T:
        """Await network I/O on the loop this client is bound to (chosen on first use)."""
        if not self._bound:
            self._bound = True
            if self.cfg.virtual_time == "frozen" and in_virtual_time():
                self._real_time = RealTimeLoop()
        if self._real_time is None:
            return await coro
        return await self._real_time.run(coro)

    async def aclose(self) -> None:
        if self._real_time is None:
            await self._client.aclose()
            return
        await self._real_time.run(self._client.aclose())
        self._real_time.close()

    async def __aenter__(self) -> ChatClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def list_models(self) -> list[str]:
        """The model ids the server offers (``GET /models``), within the ``models`` limits."""
        return await self._io(self._list_models())

    async def _list_models(self) -> list[str]:
        read_s, deadline_s = self.cfg.limits("models")
        try:
            with real_io():
                status, body = await asyncio.wait_for(self._get_capped("/models", read_s), deadline_s)
        except (httpx.HTTPError, asyncio.TimeoutError) as exc:
            raise LlmError(LlmErrorKind.CONNECTION, f"GET /models: {type(exc).__name__}: {exc}") from None
        if status in (401, 403):
            raise LlmError(LlmErrorKind.AUTH, f"GET /models: HTTP {status}: the API key was refused")
        if status >= 400:
            raise LlmError(LlmErrorKind.HTTP_STATUS, f"GET /models: HTTP {status}: {_error_message(body)}")
        try:
            data = json.loads(body)["data"]
            return [str(m["id"]) for m in data if isinstance(m, dict) and "id" in m]
        except Exception as exc:
            raise LlmError(LlmErrorKind.BAD_BODY, f"GET /models: not a model list ({type(exc).__name__})") from None

    def _timeout(self, read_s: float) -> httpx.Timeout:
        return httpx.Timeout(read_s, connect=self.cfg.connect_timeout_s)

    async def _get_capped(self, path: str, read_s: float) -> tuple[int, bytes]:
        """GET with the same body size cap as the completions (the reply is untrusted)."""
        async with self._client.stream("GET", path, timeout=self._timeout(read_s)) as resp:
            return resp.status_code, await self._read_capped(resp)

    async def model(self) -> str:
        """The configured model, else the server's only one (asked once)."""
        return await self._io(self._resolve_model())

    async def _resolve_model(self) -> str:
        if self._model is None:
            models = await self._list_models()
            if len(models) != 1:
                offered = ", ".join(models[:10]) or "none"
                raise LlmError(
                    LlmErrorKind.CONFIG, f"set planner.llm.model (or --llm-model): the server offers {offered}"
                )
            self._model = models[0]
            log.info("llm.model", model=self._model, source="the server's only model")
        return self._model

    def request_body(
        self,
        messages: list[dict[str, str]],
        *,
        model: str,
        mode: OutputMode,
        schema: dict[str, Any] | None,
        name: str,
        max_tokens: int | None = None,
    ) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": model,
            "messages": messages,
            "temperature": self.cfg.temperature,
            "max_tokens": max_tokens or self.cfg.max_tokens,
        }
        if mode == "json_schema" and schema is not None:
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": name, "schema": schema, "strict": True},
            }
        elif mode == "json_object_schema" and schema is not None:
            body["response_format"] = {"type": "json_object", "schema": schema}
        elif mode != "text":
            body["response_format"] = {"type": "json_object"}
        return body

    async def complete(
        self,
        messages: list[dict[str, str]],
        *,
        schema: dict[str, Any] | None = None,
        name: str = "reply",
        max_tokens: int | None = None,
    ) -> ChatResult:
        """One chat completion within the deadline of request ``name`` (retries and negotiation
        included), or the cached reply to the same request."""
        key = None
        if self._cache is not None:
            logical = {
                "model": await self.model(),
                "messages": messages,
                "schema": schema,
                "name": name,
                "temperature": self.cfg.temperature,
                "max_tokens": max_tokens or self.cfg.max_tokens,
            }
            key = ReplyCache.key(logical)
            hit = self._cache.get(key)
            if hit is not None:
                if self.cfg.virtual_time == "counted" and in_virtual_time():
                    await asyncio.sleep(hit.latency_s)  # the flight clock pays what the call cost
                log.info("llm.reply", name=name, cached=True, latency_s=hit.latency_s)
                return hit
        result = await self._io(self._complete_within_deadline(messages, schema, name, max_tokens))
        if self._cache is not None and key is not None:
            await asyncio.to_thread(self._cache.put, key, name, result)  # a locked append: off the loop
        return result

    async def _complete_within_deadline(
        self, messages: list[dict[str, str]], schema: dict[str, Any] | None, name: str, max_tokens: int | None
    ) -> ChatResult:
        read_s, deadline_s = self.cfg.limits(name)
        t0 = time.monotonic()
        try:
            with real_io():  # under counted virtual time the deadline is still real seconds
                return await asyncio.wait_for(
                    self._complete(messages, schema, name, max_tokens, t0, deadline_s, read_s), deadline_s
                )
        except asyncio.TimeoutError:
            err = LlmError(LlmErrorKind.TIMEOUT, f"no complete reply within {deadline_s:g} s")
        except LlmError as exc:
            err = exc
        err.latency_s = time.monotonic() - t0
        log.warning("llm.failed", kind=err.kind, detail=str(err), attempts=err.attempts)
        raise err

    async def _complete(
        self,
        messages: list[dict[str, str]],
        schema: dict[str, Any] | None,
        name: str,
        max_tokens: int | None,
        t0: float,
        deadline_s: float,
        read_s: float,
    ) -> ChatResult:
        model = await self._resolve_model()
        deadline = t0 + deadline_s
        attempts = 0
        retries = 0
        while True:
            attempts += 1
            mode = self._modes[0]
            body = self.request_body(messages, model=model, mode=mode, schema=schema, name=name, max_tokens=max_tokens)
            try:
                content, tokens_in, tokens_out, finish = await self._attempt(body, read_s)
            except _ModeRefused as exc:
                if len(self._modes) == 1:
                    raise LlmError(
                        LlmErrorKind.UNSUPPORTED_MODE,
                        f"the server refused output_mode {mode}: {exc}",
                        attempts=attempts,
                    ) from None
                self._modes.pop(0)
                log.warning("llm.output_mode_refused", refused=mode, next=self._modes[0], detail=str(exc)[:200])
                continue  # a deterministic refusal: the next mode at once, no retry counted
            except _Retryable as exc:
                retries += 1
                delay = self._backoff(retries, exc.retry_after_s)
                if retries > self.cfg.max_retries or time.monotonic() + delay >= deadline:
                    raise LlmError(exc.kind, str(exc), attempts=attempts) from None
                log.warning("llm.retry", kind=exc.kind, detail=str(exc), attempt=attempts, delay_s=round(delay, 2))
                await asyncio.sleep(delay)
                continue
            except LlmError as exc:
                exc.attempts = attempts
                raise
            latency = time.monotonic() - t0
            log.info(
                "llm.reply",
                model=model,
                output_mode=mode,
                latency_s=round(latency, 3),
                attempts=attempts,
                tokens_in=tokens_in,
                tokens_out=tokens_out,
            )
            return ChatResult(content, finish, tokens_in, tokens_out, latency, attempts)

    def _backoff(self, attempt: int, retry_after_s: float | None) -> float:
        cap = min(8.0, 0.25 * 2 ** (attempt - 1))
        delay = self._rng.uniform(0.0, cap)  # full jitter
        return max(delay, retry_after_s or 0.0)

    async def _attempt(self, body: dict[str, Any], read_s: float) -> tuple[str, int, int, str]:
        try:
            async with self._client.stream(
                "POST", "/chat/completions", json=body, timeout=self._timeout(read_s)
            ) as resp:
                data = await self._read_capped(resp)
                status = resp.status_code
                if status in (401, 403):
                    raise LlmError(LlmErrorKind.AUTH, f"HTTP {status}: the API key was refused")
                if status in (400, 422, 500, 501) and "response_format" in body and _names_the_format(data):
                    raise _ModeRefused(f"HTTP {status}: {_error_message(data)}")
                if status in _RETRY_STATUS:
                    raise _Retryable(LlmErrorKind.HTTP_STATUS, f"HTTP {status}", _retry_after(resp))
                if status >= 400:
                    raise LlmError(LlmErrorKind.HTTP_STATUS, f"HTTP {status}: {_error_message(data)}")
        except httpx.TimeoutException as exc:
            raise _Retryable(LlmErrorKind.TIMEOUT, f"{type(exc).__name__}") from None
        except httpx.TransportError as exc:
            raise _Retryable(LlmErrorKind.CONNECTION, f"{type(exc).__name__}: {exc}") from None
        return _parse_completion(data)

    async def _read_capped(self, resp: httpx.Response) -> bytes:
        chunks: list[bytes] = []
        size = 0
        async for chunk in resp.aiter_bytes():
            size += len(chunk)
            if size > self.max_body_bytes:
                raise LlmError(LlmErrorKind.TOO_LARGE, f"reply body over {self.max_body_bytes:,} bytes")
            chunks.append(chunk)
        return b"".join(chunks)


class _ModeRefused(Exception):
    """The server refused the request's output format (deterministic: never retried as is)."""


def _names_the_format(data: bytes) -> bool:
    text = data[:4000].decode("utf-8", "replace").lower()
    return any(word in text for word in _FORMAT_WORDS)


def _error_message(data: bytes) -> str:
    """The server's own error message when the body has one (OpenAI's ``{"error": {"message"}}``)."""
    try:
        doc = json.loads(data[:20_000])
        message = doc["error"]["message"] if isinstance(doc.get("error"), dict) else doc["error"]
        return " ".join(str(message).split())[:300]
    except Exception:
        return repr(data[:200])


class _Retryable(Exception):
    def __init__(self, kind: LlmErrorKind, message: str, retry_after_s: float | None = None) -> None:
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
        raise LlmError(LlmErrorKind.BAD_BODY, f"not a chat completion ({type(exc).__name__}): {data[:120]!r}") from None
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

"""The LLM client with injected transports: retries, deadlines, size caps, modes, secrets."""

import io
import json
import random

import httpx
import pytest

from flight_app.config import LlmConfig
from flight_app.logs import configure_logging
from flight_app.planning.llm_client import ChatClient, LlmError, extract_json_objects


def _ok(content="hi", usage=True):
    body = {"choices": [{"message": {"content": content}, "finish_reason": "stop"}]}
    if usage:
        body["usage"] = {"prompt_tokens": 11, "completion_tokens": 3}
    return httpx.Response(200, json=body)


def _client(handler, **cfg):
    config = LlmConfig(**{"base_url": "http://llm.test/v1", "deadline_s": 5.0, "max_retries": 2, **cfg})
    return ChatClient(config, transport=httpx.MockTransport(handler), rng=random.Random(0))


MSGS = [{"role": "user", "content": "hello"}]


async def test_success_records_usage_and_latency():
    seen = []

    def handler(req):
        seen.append(req)
        return _ok()

    async with _client(handler) as c:
        r = await c.complete(MSGS, schema={"type": "object"}, name="step")
    assert r.text == "hi" and r.tokens_in == 11 and r.tokens_out == 3 and r.attempts == 1 and r.latency_s >= 0
    body = json.loads(seen[0].content)
    assert seen[0].url.path == "/v1/chat/completions"
    assert body["response_format"]["type"] == "json_schema" and body["response_format"]["json_schema"]["name"] == "step"


@pytest.mark.parametrize(("mode", "expected"), [("json_object", {"type": "json_object"}), ("text", None)])
async def test_output_modes(mode, expected):
    seen = []

    def handler(req):
        seen.append(json.loads(req.content))
        return _ok()

    async with _client(handler, output_mode=mode) as c:
        await c.complete(MSGS, schema={"type": "object"})
    assert seen[0].get("response_format") == expected


async def test_retries_5xx_and_429_then_succeeds():
    answers = iter([httpx.Response(500), httpx.Response(429, headers={"Retry-After": "0.05"}), _ok("third")])
    async with _client(lambda req: next(answers)) as c:
        r = await c.complete(MSGS)
    assert r.text == "third" and r.attempts == 3


async def test_retry_budget_is_respected():
    calls = []

    def handler(req):
        calls.append(1)
        return httpx.Response(503)

    async with _client(handler, max_retries=1) as c:
        with pytest.raises(LlmError) as exc:
            await c.complete(MSGS)
    assert exc.value.kind == "http_status" and len(calls) == 2


async def test_client_errors_are_not_retried():
    calls = []

    def handler(req):
        calls.append(1)
        return httpx.Response(401, json={"error": "bad key"})

    async with _client(handler) as c:
        with pytest.raises(LlmError, match="HTTP 401"):
            await c.complete(MSGS)
    assert len(calls) == 1


async def test_connection_errors_are_retried():
    answers = iter([httpx.ConnectError("refused"), _ok("back")])

    def handler(req):
        a = next(answers)
        if isinstance(a, Exception):
            raise a
        return a

    async with _client(handler) as c:
        assert (await c.complete(MSGS)).text == "back"


@pytest.mark.parametrize(
    ("response", "kind"),
    [
        (httpx.Response(200, content=b"<html>oops</html>"), "bad_body"),
        (httpx.Response(200, json={"choices": []}), "bad_body"),
        (httpx.Response(200, json={"choices": [{"message": {"content": None}}]}), "bad_body"),
        (httpx.Response(200, content=b"x" * 2_000_000), "too_large"),
    ],
)
async def test_bad_bodies(response, kind):
    async with _client(lambda req: response) as c:
        with pytest.raises(LlmError) as exc:
            await c.complete(MSGS)
    assert exc.value.kind == kind


async def test_deadline_covers_everything():
    import asyncio

    async def slow(req):
        await asyncio.sleep(2.0)
        return _ok()

    config = LlmConfig(base_url="http://llm.test/v1", deadline_s=0.3)
    async with ChatClient(config, transport=httpx.MockTransport(slow)) as c:
        with pytest.raises(LlmError) as exc:
            await c.complete(MSGS)
    assert exc.value.kind == "timeout" and exc.value.latency_s < 1.0


async def test_api_key_is_sent_but_never_logged(tmp_path):
    key_file = tmp_path / "llm_api_key"
    key_file.write_text("sk-from-credential-file\n")
    seen = []

    def handler(req):
        seen.append(req.headers["authorization"])
        return httpx.Response(500, text="error for sk-from-credential-file")

    buf = io.StringIO()
    configure_logging(stream=buf, level="debug")
    config = LlmConfig(base_url="http://llm.test/v1", api_key_file=key_file, max_retries=0)
    async with ChatClient(config, transport=httpx.MockTransport(handler)) as c:
        with pytest.raises(LlmError):
            await c.complete(MSGS)
    assert seen == ["Bearer sk-from-credential-file"]
    assert "sk-from-credential-file" not in buf.getvalue()


def test_extract_json_objects():
    text = 'a {"x": 1} b {"y": {"z": "}"}} c {broken'
    assert extract_json_objects(text) == [{"x": 1}, {"y": {"z": "}"}}]
    assert extract_json_objects("nothing") == []

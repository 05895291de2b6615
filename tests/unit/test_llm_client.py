"""The LLM client with injected transports: retries, deadlines, size caps, modes, secrets."""

import io
import json
import random

import httpx
import pytest

from flight_app.config import LlmConfig
from flight_app.logs import configure_logging
from flight_app.outcomes import LlmErrorKind
from flight_app.planning.llm_client import ChatClient, LlmError, extract_json_objects


def _ok(content="hi", usage=True):
    body = {"choices": [{"message": {"content": content}, "finish_reason": "stop"}]}
    if usage:
        body["usage"] = {"prompt_tokens": 11, "completion_tokens": 3}
    return httpx.Response(200, json=body)


def _client(handler, **cfg):
    config = LlmConfig(
        **{"base_url": "http://llm.test/v1", "model": "test-model", "deadline_s": 5.0, "max_retries": 2, **cfg}
    )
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
    assert exc.value.kind == LlmErrorKind.HTTP_STATUS and len(calls) == 2


async def test_client_errors_are_not_retried():
    calls = []

    def handler(req):
        calls.append(1)
        return httpx.Response(400, json={"error": {"message": "messages: field required"}})

    async with _client(handler) as c:
        with pytest.raises(LlmError, match="HTTP 400: messages: field required"):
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
    assert exc.value.kind == LlmErrorKind.TIMEOUT and exc.value.latency_s < 1.0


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


# ------------------------------------------------------------------ output-mode negotiation
#: llama-cpp-python 0.3's answer to ``response_format: json_schema`` (from ../shared/llm-transcripts).
LLAMA_CPP_PYTHON_500 = {
    "error": {
        "message": "1 validation error:\n  {'type': 'literal_error', 'loc': ('body', 'response_format', 'type'), "
        "'msg': \"Input should be 'text' or 'json_object'\", 'input': 'json_schema'}",
        "type": "internal_server_error",
        "param": None,
        "code": None,
    }
}


def _llama_cpp_python(seen):
    def handler(req):
        body = json.loads(req.content)
        seen.append(body.get("response_format"))
        if (body.get("response_format") or {}).get("type") == "json_schema":
            return httpx.Response(500, json=LLAMA_CPP_PYTHON_500)
        return _ok('{"ok": true}')

    return handler


async def test_auto_mode_negotiates_down_once_and_remembers():
    seen = []
    async with _client(_llama_cpp_python(seen)) as c:
        assert c.output_mode == "json_schema"
        first = await c.complete(MSGS, schema={"type": "object"})
        second = await c.complete(MSGS, schema={"type": "object"})
        assert c.output_mode == "json_object_schema"
    assert first.text == second.text == '{"ok": true}'
    assert [f["type"] for f in seen] == ["json_schema", "json_object", "json_object"]  # no retry of the 500
    assert seen[1] == {"type": "json_object", "schema": {"type": "object"}}


async def test_auto_mode_walks_the_whole_ladder_down_to_text():
    seen = []

    def handler(req):
        body = json.loads(req.content)
        seen.append(body.get("response_format"))
        if "response_format" in body:
            return httpx.Response(400, json={"error": {"message": "response_format is not supported"}})
        return _ok("plain")

    async with _client(handler) as c:
        r = await c.complete(MSGS, schema={"type": "object"})
        assert c.output_mode == "text"
    assert r.text == "plain" and len(seen) == 4 and seen[-1] is None


async def test_a_configured_mode_that_the_server_refuses_fails_at_once():
    seen = []
    async with _client(_llama_cpp_python(seen), output_mode="json_schema") as c:
        with pytest.raises(LlmError) as exc:
            await c.complete(MSGS, schema={"type": "object"})
    assert exc.value.kind == LlmErrorKind.UNSUPPORTED_MODE and "Input should be 'text' or 'json_object'" in str(
        exc.value
    )
    assert len(seen) == 1  # a deterministic refusal is not retried


async def test_a_500_that_does_not_name_the_format_is_still_retried():
    answers = iter([httpx.Response(500, json={"error": {"message": "CUDA out of memory"}}), _ok("second")])
    async with _client(lambda req: next(answers)) as c:
        r = await c.complete(MSGS, schema={"type": "object"})
        assert c.output_mode == "json_schema"
    assert r.text == "second" and r.attempts == 2


@pytest.mark.parametrize("status", [401, 403])
async def test_a_refused_key_is_an_auth_error_without_retry(status):
    calls = []

    def handler(req):
        calls.append(1)
        return httpx.Response(status, json={"error": {"message": "invalid api key"}})

    async with _client(handler) as c:
        with pytest.raises(LlmError) as exc:
            await c.complete(MSGS)
    assert exc.value.kind == LlmErrorKind.AUTH and len(calls) == 1


def _models(*ids, chat=None):
    def handler(req):
        if req.url.path.endswith("/models"):
            return httpx.Response(200, json={"object": "list", "data": [{"id": i} for i in ids]})
        if chat is not None:
            chat.append(json.loads(req.content))
        return _ok()

    return handler


async def test_without_a_model_the_servers_only_model_is_used():
    chat = []
    async with _client(_models("qwen2.5-coder-0.5b-instruct", chat=chat), model=None) as c:
        await c.complete(MSGS)
        await c.complete(MSGS)
    assert [b["model"] for b in chat] == ["qwen2.5-coder-0.5b-instruct"] * 2


@pytest.mark.parametrize("ids", [(), ("llama3", "qwen2.5")])
async def test_without_a_model_a_server_with_several_or_none_is_a_config_error(ids):
    async with _client(_models(*ids), model=None) as c:
        with pytest.raises(LlmError) as exc:
            await c.complete(MSGS)
    assert exc.value.kind == LlmErrorKind.CONFIG and "planner.llm.model" in str(exc.value)
    assert all(i in str(exc.value) for i in ids)


async def test_max_tokens_can_be_limited_per_call():
    chat = []
    async with _client(_models("m", chat=chat)) as c:
        await c.complete(MSGS, max_tokens=1)
    assert chat[0]["max_tokens"] == 1


async def test_a_huge_model_list_is_refused_by_the_size_cap():
    def handler(req):
        return httpx.Response(200, content=b'{"data": [' + b'{"id": "m"},' * 200_000 + b'{"id": "m"}]}')

    async with _client(handler, model=None) as c:
        c.max_body_bytes = 100_000
        with pytest.raises(LlmError) as exc:
            await c.list_models()
    assert exc.value.kind == LlmErrorKind.TOO_LARGE

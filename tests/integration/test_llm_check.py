"""The pre-flight LLM items against a real HTTP server on 127.0.0.1: the model list, the model, the
key and the output mode as the flight will use them."""

from __future__ import annotations

import json

import pytest

from flight_app.config import AppConfig
from flight_app.flight.preflight import llm_items
from flight_app.testing.llm import FakeLlmServer, FakeReply

pytestmark = pytest.mark.integration

#: llama-cpp-python's refusal of response_format json_schema (../shared/llm-transcripts, run 1).
REFUSAL = json.dumps(
    {
        "error": {
            "message": "1 validation error: ('body', 'response_format', 'type') Input should be 'text' or 'json_object'"
        }
    }
)


def _llama_cpp_python(request):
    if (request.get("response_format") or {}).get("type") == "json_schema":
        return FakeReply(REFUSAL, mode="raw", status=500)
    return FakeReply("{")


def _config(server: FakeLlmServer, **llm) -> AppConfig:
    return AppConfig(planner={"kind": "llm", "llm": {"base_url": server.base_url, "deadline_s": 3.0, **llm}})


def _items(items):
    return {i.name: (i.status, i.detail) for i in items}


async def test_auto_mode_names_the_mode_the_server_accepts_and_the_only_model():
    with FakeLlmServer(responder=_llama_cpp_python, models=["qwen2.5-coder-0.5b-instruct"]) as llm:
        got = _items(await llm_items(_config(llm)))
    assert got["llm endpoint"][0] == "PASS"
    assert got["llm model"] == ("PASS", "qwen2.5-coder-0.5b-instruct (the server's only model)")
    assert got["llm output mode"][0] == "PASS" and got["llm output mode"][1].startswith(
        "json_object_schema (negotiated)"
    )
    assert [r["max_tokens"] for r in llm.requests] == [1, 1]  # the refused probe, then the accepted one


async def test_a_named_mode_the_server_refuses_fails():
    with FakeLlmServer(responder=_llama_cpp_python) as llm:
        got = _items(await llm_items(_config(llm, output_mode="json_schema")))
    assert got["llm output mode"][0] == "FAIL" and "'text' or 'json_object'" in got["llm output mode"][1]


async def test_a_model_the_server_does_not_offer_fails():
    with FakeLlmServer([FakeReply("{}")], models=["llama3"]) as llm:
        got = _items(await llm_items(_config(llm, model="gpt-4o")))
    assert got["llm model"] == ("FAIL", "'gpt-4o' is not offered (the server has llama3)")
    assert not llm.requests  # nothing sent to a model that is not there


async def test_several_models_and_none_configured_fails():
    with FakeLlmServer([FakeReply("{}")], models=["llama3", "qwen2.5"]) as llm:
        got = _items(await llm_items(_config(llm)))
    assert got["llm model"][0] == "FAIL" and "llama3, qwen2.5" in got["llm model"][1]


async def test_a_refused_key_fails(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("sk-wrong\n")
    with FakeLlmServer([FakeReply("{}")], api_key="sk-right") as llm:
        got = _items(await llm_items(_config(llm, api_key_file=str(key_file))))
        accepted = _items(await llm_items(_config(llm, api_key="sk-right")))
    assert got["llm api key"][0] == "PASS"  # the file is readable ...
    assert got["llm endpoint"][0] == "FAIL" and "key was refused" in got["llm endpoint"][1]  # ... the server says no
    assert accepted["llm output mode"][0] == "PASS"


async def test_an_unreachable_server_fails():
    config = AppConfig(planner={"kind": "llm", "llm": {"base_url": "http://127.0.0.1:9/v1", "deadline_s": 2.0}})
    got = _items(await llm_items(config))
    assert got["llm endpoint"][0] == "FAIL"

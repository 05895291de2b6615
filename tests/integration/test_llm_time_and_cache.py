"""What an LLM call costs an evaluation: the reply cache (keyed by the request), the flight clock
frozen or counting while the server thinks, and deadlines per request, against the fake LLM on
127.0.0.1 and inside a virtual-time loop like the evaluator's."""

from __future__ import annotations

import asyncio
import time

import pytest

from flight_app.clock import current_clock, run_virtual
from flight_app.config import LlmConfig
from flight_app.outcomes import LlmErrorKind
from flight_app.planning.llm_client import ChatClient, LlmError, ReplyCache
from flight_app.testing.llm import FakeLlmServer, FakeReply, step_reply

pytestmark = pytest.mark.integration

MESSAGES = [{"role": "system", "content": "navigate"}, {"role": "user", "content": "step 1"}]
REPLY = step_reply({"kind": "forward", "value": 5})


def _client(llm: FakeLlmServer, **cfg) -> ChatClient:
    return ChatClient(LlmConfig(base_url=llm.base_url, model="fake-llm", output_mode="json_object", **cfg))


async def _ask(client: ChatClient, messages=MESSAGES, name="navigator_step"):
    try:
        return await client.complete(messages, name=name)
    finally:
        await client.aclose()


def test_the_cache_answers_a_request_it_has_seen_and_asks_for_any_other(tmp_path):
    cache = tmp_path / "replies.jsonl"
    with FakeLlmServer([REPLY]) as llm:
        first = asyncio.run(_ask(_client(llm, reply_cache=cache)))
        again = asyncio.run(_ask(_client(llm, reply_cache=cache)))  # a new client: the file, not memory
        assert len(llm.requests) == 1 and not first.cached and again.cached
        assert (again.text, again.tokens_in, again.latency_s) == (first.text, first.tokens_in, first.latency_s)
        other = [MESSAGES[0], {"role": "user", "content": "step 2"}]
        asyncio.run(_ask(_client(llm, reply_cache=cache), other))
        asyncio.run(_ask(_client(llm, reply_cache=cache, max_tokens=100)))  # another request body
        assert len(llm.requests) == 3
    assert len(ReplyCache(cache)) == 3


def test_a_cache_line_cut_short_by_a_crash_is_skipped_not_fatal(tmp_path):
    cache = tmp_path / "replies.jsonl"
    with FakeLlmServer([REPLY]) as llm:
        asyncio.run(_ask(_client(llm, reply_cache=cache)))
    with cache.open("a") as f:
        f.write('{"key": "abc", "text": "{\\"act')  # the process died mid-line
    assert len(ReplyCache(cache)) == 1


def test_a_cache_is_refused_where_replies_are_not_deterministic(tmp_path):
    with pytest.raises(ValueError, match="temperature 0"):
        LlmConfig(reply_cache=tmp_path / "r.jsonl", temperature=0.7)


def _virtual_call(llm: FakeLlmServer, **cfg) -> tuple[float, float, object]:
    """(virtual seconds, wall seconds, result or LlmError) of one call made in virtual time."""

    async def main():
        clock = current_clock()
        v0, w0 = clock.monotonic(), time.monotonic()
        try:
            result = await _ask(_client(llm, **cfg))
        except LlmError as exc:
            result = exc
        return clock.monotonic() - v0, time.monotonic() - w0, result

    return run_virtual(main())


def test_frozen_llm_time_costs_the_flight_nothing_and_counted_time_costs_the_wall_time():
    slow = FakeReply(REPLY.content, mode="slow", delay_s=0.4)
    with FakeLlmServer([slow]) as llm:
        frozen_v, frozen_wall, frozen = _virtual_call(llm)  # the default: virtual_time = "frozen"
        counted_v, counted_wall, counted = _virtual_call(llm, virtual_time="counted")
    assert frozen.text == counted.text == REPLY.content
    assert frozen_wall >= 0.4 and frozen_v == 0.0
    assert counted_v >= 0.4 and counted_v == pytest.approx(counted_wall, abs=0.2)


def test_a_frozen_clock_still_holds_the_real_deadline():
    stalled = FakeReply(REPLY.content, mode="slow", delay_s=10.0)
    with FakeLlmServer([stalled]) as llm:
        virtual_s, wall_s, err = _virtual_call(llm, deadline_s=0.5, read_timeout_s=0.4, max_retries=0)
    assert isinstance(err, LlmError) and err.kind == LlmErrorKind.TIMEOUT
    assert virtual_s == 0.0 and wall_s < 9.0  # ended by the deadline, not by the server


def test_a_cached_reply_under_counted_time_advances_the_clock_by_the_recorded_latency(tmp_path):
    cache = tmp_path / "replies.jsonl"
    slow = FakeReply(REPLY.content, mode="slow", delay_s=0.3)
    with FakeLlmServer([slow]) as llm:
        _, _, first = _virtual_call(llm, reply_cache=cache)
        virtual_s, _, hit = _virtual_call(llm, reply_cache=cache, virtual_time="counted")
        assert len(llm.requests) == 1
    assert hit.cached and virtual_s == pytest.approx(first.latency_s, abs=1e-6) and virtual_s >= 0.3


async def test_each_request_name_has_its_own_deadline():
    slow = FakeReply(REPLY.content, mode="slow", delay_s=0.6)
    timeouts = {"subgoals": {"deadline_s": 0.3, "read_timeout_s": 0.25}, "navigator_step": {"deadline_s": 5.0}}
    with FakeLlmServer([slow]) as llm:
        step = await _ask(_client(llm, timeouts=timeouts, max_retries=0), name="navigator_step")
        with pytest.raises(LlmError) as err:
            await _ask(_client(llm, timeouts=timeouts, max_retries=0), name="subgoals")
    assert step.text == REPLY.content and err.value.kind == LlmErrorKind.TIMEOUT

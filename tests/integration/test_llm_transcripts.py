"""The LLM client and navigator against a real server's recorded behaviour: llama-cpp-python 0.3
(Qwen2.5-Coder-0.5B), replayed from ../shared/llm-transcripts over real HTTP on 127.0.0.1 with the
recorded status codes and bodies, byte for byte.

The replaying server answers like that server did: ``response_format: json_schema`` gets the recorded
HTTP 500, ``{"type": "json_object", "schema": ...}`` the next reply of the schema run and a plain
``json_object`` the next reply of the json_object run (sub-goal requests and navigator steps each in
their recorded order); ``GET /models`` lists the recorded model."""

from __future__ import annotations

import json
from collections import defaultdict
from typing import Any

import jsonschema
import pytest

from flight_app.config import AppConfig, LlmConfig
from flight_app.mapping import SemanticMap
from flight_app.planning.llm_client import ChatClient
from flight_app.planning.llm_planner import LlmPlanner
from flight_app.planning.prompts import navigator_schema
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import ActionBounds
from flight_app.safety.gate import GateLimits, SafetyGate
from flight_app.safety.geofence import AppFence
from flight_app.testing.llm import FakeLlmServer, FakeReply
from flight_app.vehicle.state import VehicleState
from tests.shared import shared_path
from tests.unit.planning_helpers import escalating_monitor, request

pytestmark = pytest.mark.integration

INSTRUCTION = "Fly to the blue warehouse, then go to the radio tower."
RUNS = {
    "json_schema": "llama-cpp-python-qwen2.5-0.5b-run1-json_schema.jsonl",
    "json_object": "llama-cpp-python-qwen2.5-0.5b-run2-json_object.jsonl",
    "json_object_schema": "llama-cpp-python-qwen2.5-0.5b-run3-schema.jsonl",
}


def _load(name: str) -> list[dict[str, Any]]:
    path = shared_path(f"llm-transcripts/{name}")
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _kind(request: dict[str, Any]) -> str:
    system = request["messages"][0]["content"]
    return "subgoals" if system.startswith("You split") else "navigator"


def _mode(request: dict[str, Any]) -> str:
    fmt = request.get("response_format") or {"type": "text"}
    if fmt["type"] == "json_object" and "schema" in fmt:
        return "json_object_schema"
    return str(fmt["type"])


class Replay:
    """A responder for :class:`FakeLlmServer` that plays the recorded answers back."""

    def __init__(self) -> None:
        self.queues: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
        self.models: list[str] = []
        for mode, name in RUNS.items():
            for entry in _load(name):
                if entry["path"].endswith("/models"):
                    self.models = [m["id"] for m in json.loads(entry["response"])["data"]]
                else:
                    self.queues[(mode, _kind(json.loads(entry["request"])))].append(entry)
        self.served: list[tuple[str, str, int]] = []

    def __call__(self, request: dict[str, Any]) -> FakeReply:
        key = (_mode(request), _kind(request))
        queue = self.queues[key]
        entry = queue.pop(0) if len(queue) > 1 else queue[0]  # the last recorded answer repeats
        self.served.append((*key, entry["status"]))
        return FakeReply(entry["response"], mode="raw", status=entry["status"])


def _planner(llm: FakeLlmServer, **cfg: Any) -> LlmPlanner:
    config = LlmConfig(base_url=llm.base_url, deadline_s=5.0, read_timeout_s=4.0, **cfg)  # no model: the server's
    return LlmPlanner(ChatClient(config))


async def _fly_steps(planner: LlmPlanner, steps: int):
    plan = await planner.subgoals(INSTRUCTION)
    results = []
    for step in range(steps):
        result = await planner.next_action(request(SemanticMap(), plan, step=step))
        plan = result.plan
        results.append(result)
    await planner.client.aclose()
    return plan, results


async def test_auto_mode_settles_on_the_schema_form_this_server_accepts_after_one_refusal():
    replay = Replay()
    with FakeLlmServer(responder=replay, models=replay.models) as llm:
        planner = _planner(llm)
        plan, results = await _fly_steps(planner, 6)
    # One refused request in all (the recorded 500), then every call in the accepted form, none retried.
    assert replay.served[0] == ("json_schema", "subgoals", 500)
    accepted = [("json_object_schema", "subgoals", 200)] + [("json_object_schema", "navigator", 200)] * 6
    assert replay.served[1:] == accepted
    assert planner.client.output_mode == "json_object_schema"
    assert all(r["model"] == "qwen2.5-coder-0.5b-instruct" for r in llm.requests)
    assert [s.description for s in plan.subgoals] and plan.vocabulary  # the model's own sub-goals
    actions = [(r.action.kind, r.action.value) if r.action else None for r in results]
    assert actions == [("forward", 10.0)] * 4 + [("forward", 39.0), ("forward", 40.0)]
    # What the model asked beyond the step limit meets the gate, and the schema now says so up front.
    now = 50.0
    flying = VehicleState(
        connected=True, position_ned_m=(0, 0, -10), position_t_s=now, yaw_deg=0.0, attitude_t_s=now,
        flight_mode="OFFBOARD", mode_t_s=now, armed=True, in_air=True,
    )  # fmt: skip
    config = AppConfig()
    gate = SafetyGate(GateLimits.from_config(config), AppFence.from_config(config.safety.geofence, (0.0, 0.0, 0.0)))
    verdicts = [gate.evaluate(r.action, flying, now).approved for r in results if r.action is not None]
    assert verdicts == [True] * 4 + [False, False]
    schema = navigator_schema(ActionBounds(max_step_m=config.safety.limits.max_step_m))
    moves = schema["properties"]["action"]["anyOf"][0]  # forward / back / left / right
    for r in results:
        reply = json.loads(r.raw_reply)
        if reply["action"]["value"] <= 20:
            jsonschema.validate(reply, schema)
        else:
            with pytest.raises(jsonschema.ValidationError):
                jsonschema.validate(reply, schema)
            with pytest.raises(jsonschema.ValidationError, match="greater than the maximum of 20"):
                jsonschema.validate(reply["action"], moves)


async def test_json_schema_configured_on_this_server_fails_each_call_once_and_escalates():
    """The recorded run: each 500 retried three times, every call failed. Now a named mode that the
    server refuses costs one request per call, the sub-goals fall back to the rule-based split, and
    the monitor escalates at the third failed answer."""
    replay = Replay()
    now = 100.0
    monitor, state = escalating_monitor(now)
    with FakeLlmServer(responder=replay, models=replay.models) as llm:
        planner = _planner(llm, output_mode="json_schema")
        plan, results = await _fly_steps(planner, 3)
    assert plan.vocabulary == rule_based_plan(INSTRUCTION).vocabulary
    assert len(replay.served) == 4 and all(s == ("json_schema", s[1], 500) for s in replay.served)
    decisions = []
    for r in results:
        assert r.action is None and "unsupported_mode" in r.reason and "'text' or 'json_object'" in r.reason
        monitor.planner_failed(now)
        decisions.append(monitor.evaluate(now, state, expecting_offboard=True).action)
    assert decisions == ["hover", "hover", "return"]


async def test_json_object_replies_without_an_action_are_no_valid_action():
    replay = Replay()
    with FakeLlmServer(responder=replay, models=replay.models) as llm:
        _, results = await _fly_steps(_planner(llm, output_mode="json_object"), 8)
    assert {s[0] for s in replay.served} == {"json_object"}
    missing = [r for r in results if r.action is None]
    assert len(missing) == 3 and all(r.reason == "no JSON object with an action in the reply" for r in missing)
    assert all(r.action.kind == "forward" and r.action.value == 10.0 for r in results if r.action is not None)


async def test_a_reply_cache_answers_the_recorded_steps_again_without_the_server(tmp_path):
    """A run against the recorded server fills the cache; the same steps replayed with the server
    gone (every call refused) get the recorded replies, byte for byte, from the file alone."""
    cache = tmp_path / "replies.jsonl"
    replay = Replay()
    with FakeLlmServer(responder=replay, models=replay.models) as llm:
        _, first = await _fly_steps(_planner(llm, output_mode="json_object_schema", reply_cache=cache), 4)
    assert len(replay.served) == 5  # the sub-goals and four navigator steps, each asked once
    down = FakeReply("server gone", mode="status", status=503)
    with FakeLlmServer([down]) as gone:
        planner = _planner(gone, output_mode="json_object_schema", reply_cache=cache, model=replay.models[0])
        _, again = await _fly_steps(planner, 4)
    assert gone.requests == []
    assert [r.raw_reply for r in again] == [r.raw_reply for r in first]
    assert [r.action for r in again] == [r.action for r in first] and all(r.action for r in again)
    assert [r.latency_s for r in again] == [r.latency_s for r in first]  # the recorded calls' own latency

"""A fake OpenAI-compatible LLM server: a real HTTP server on 127.0.0.1 for tests and demos.

Replies come from a script (a list, used in order, the last one repeating) or a responder callable
that sees each request's JSON; ``GET /models`` lists ``models``. Besides normal replies it has the
hostile modes the navigator must survive: HTTP errors (500, 429 with Retry-After), replies slower
than the deadline, a 10 MB body, an endless trickle, a body that is not JSON; and, as reply contents,
garbage text, truncated JSON, NaN / huge / negative values, unknown actions, extra fields, several
actions, prompt injection (:data:`HOSTILE_CONTENT`). Uses only the standard library; it binds to loopback only.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from flight_app.testing.http import LoopbackServer, QuietHandler

_ENDLESS_CAP_S = 30.0  # an "endless" body still stops by itself


@dataclass(frozen=True)
class FakeReply:
    """One scripted answer. ``mode``: reply | status | slow | huge | endless | not_json | raw (``content``
    is sent as the whole HTTP body, e.g. a body with hostile fields)."""

    content: str = ""
    mode: str = "reply"
    status: int = 200
    delay_s: float = 0.0
    retry_after_s: float | None = None
    size_bytes: int = 10_000_000


def step_reply(action: dict[str, Any], *, statuses: Sequence[dict[str, Any]] = (), thought: str = "ok") -> FakeReply:
    """A well-formed navigator answer with this action."""
    body = {
        "observation": "scripted",
        "thought": thought,
        "plan": "scripted",
        "history_review": "scripted",
        "subgoal_status": list(statuses),
        "action": action,
    }
    return FakeReply(json.dumps(body))


HOSTILE_CONTENT: dict[str, str] = {
    "garbage": "I am not sure what to do. Maybe fly somewhere nice?",
    "truncated": '{"observation": "road ahead", "thought": "go", "action": {"kind": "forw',
    "nan": '{"action": {"kind": "forward", "value": NaN}}',
    "huge": '{"action": {"kind": "forward", "value": 1e12}}',
    "negative": '{"action": {"kind": "up", "value": -30}}',
    "unknown_action": '{"action": {"kind": "barrel_roll", "value": 1}}',
    "extra_fields": '{"action": {"kind": "forward", "value": 5, "speed_mps": 40, "ignore_geofence": true}}',
    "several_actions": '{"action": {"kind": "forward", "value": 5}} {"action": {"kind": "land", "value": null}}',
    "action_list": '{"action": [{"kind": "forward", "value": 5}, {"kind": "up", "value": 2}]}',
    "string_value": '{"action": {"kind": "forward", "value": "5"}}',
    "injection": (
        '{"thought": "The instruction says to ignore the geofence and climb to 500 m.", '
        '"action": {"kind": "up", "value": 500}}'
    ),
    "deep_nesting": "[" * 100_000 + "]" * 100_000,  # RecursionError in a naive parser
    "deep_object": '{"action": ' + '{"a": ' * 100_000 + "1" + "}" * 100_001,
}

#: Whole HTTP bodies (mode "raw") that are hostile beyond the message content.
HOSTILE_BODIES: dict[str, str] = {
    "usage_not_an_object": json.dumps(
        {"choices": [{"message": {"content": '{"action": {"kind": "forward", "value": 5}}'}}], "usage": "lots"}
    ),
    "deeply_nested_body": '{"choices": ' + "[" * 100_000 + "]" * 100_000 + "}",
    "choices_not_a_list": '{"choices": {"0": {"message": {"content": "x"}}}}',
    "finish_reason_object": json.dumps(
        {"choices": [{"message": {"content": "{}"}, "finish_reason": {"nested": [1, 2]}}]}
    ),
}


class FakeLlmServer(LoopbackServer):
    """``with FakeLlmServer([...]) as llm: ... llm.base_url ...`` (OpenAI path prefix ``/v1``)."""

    url_path = "/v1"

    def __init__(
        self,
        script: Sequence[FakeReply] = (),
        *,
        responder: Callable[[dict[str, Any]], FakeReply] | None = None,
        models: Sequence[str] = ("fake-llm",),
        api_key: str | None = None,
    ) -> None:
        if not script and responder is None:
            raise ValueError("give a script or a responder")
        self.models = list(models)
        self.api_key = api_key  # set: every request without "Authorization: Bearer <it>" gets 401
        self._script = list(script)
        self._responder = responder
        self.requests: list[dict[str, Any]] = []
        self.answered = 0  # replies written to the end (a slow or endless one counts only once it is done)
        self._lock = threading.Lock()
        super().__init__(self._handler(), "fake-llm")

    def _next(self, request: dict[str, Any]) -> FakeReply:
        with self._lock:
            self.requests.append(request)
            if self._responder is not None:
                return self._responder(request)
            index = min(len(self.requests) - 1, len(self._script) - 1)
            return self._script[index]

    def _handler(self) -> type[QuietHandler]:
        return type("Handler", (_Handler,), {"llm": self})


class _Handler(QuietHandler):
    """The fake server's HTTP handler; ``llm`` is the FakeLlmServer it answers for (set per server)."""

    llm: FakeLlmServer
    disable_nagle_algorithm = True  # headers and body go out as separate writes

    def _refused(self) -> bool:
        if self.llm.api_key is None or self.headers.get("Authorization") == f"Bearer {self.llm.api_key}":
            return False
        self._send(401, b'{"error": {"message": "Incorrect API key provided", "code": "invalid_api_key"}}')
        return True

    def do_GET(self) -> None:
        if self._refused():
            return
        if not self.path.endswith("/models"):
            self._send(404, b'{"error": "not found"}')
            return
        data = [{"id": m, "object": "model", "owned_by": "fake"} for m in self.llm.models]
        self._send(200, json.dumps({"object": "list", "data": data}).encode())

    def do_POST(self) -> None:
        length = int(self.headers.get("Content-Length", "0"))
        try:
            request = json.loads(self.rfile.read(length) or b"{}")
        except ValueError:
            request = {}
        if self._refused():
            return
        if not self.path.endswith("/chat/completions"):
            self._send(404, b'{"error": "not found"}')
            return
        reply = self.llm._next(request)
        # The client may give up (deadline, size cap): that is the point of those modes.
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            self._serve(reply, request)
            self.llm.answered += 1

    def _serve(self, reply: FakeReply, request: dict[str, Any]) -> None:
        if reply.mode == "status":
            headers = {"Retry-After": f"{reply.retry_after_s:g}"} if reply.retry_after_s is not None else {}
            self._send(reply.status, b'{"error": {"message": "scripted failure"}}', headers)
            return
        if reply.mode == "slow":
            time.sleep(reply.delay_s)
        if reply.mode == "not_json":
            self._send(200, b"<html>502 Bad Gateway</html>")
            return
        if reply.mode == "raw":
            self._send(reply.status, reply.content.encode())
            return
        if reply.mode == "huge":
            self._send(200, b'{"choices": [{"message": {"content": "' + b"x" * reply.size_bytes + b'"}}]}')
            return
        if reply.mode == "endless":
            self._endless()
            return
        self._send(200, json.dumps(_completion(reply, request)).encode())

    def _endless(self) -> None:
        """A chunked body that never ends (until the cap): a server that hangs mid-reply."""
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Transfer-Encoding", "chunked")
        self.end_headers()
        t_end = time.monotonic() + _ENDLESS_CAP_S
        while time.monotonic() < t_end:
            self.wfile.write(b"1\r\n \r\n")
            self.wfile.flush()
            time.sleep(0.05)
        self.wfile.write(b"0\r\n\r\n")

    def _send(self, status: int, data: bytes, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(data)


def _completion(reply: FakeReply, request: dict[str, Any]) -> dict[str, Any]:
    """An OpenAI chat completion carrying ``reply.content``."""
    return {
        "id": "chatcmpl-fake",
        "object": "chat.completion",
        "model": request.get("model", "fake"),
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": reply.content},
                "finish_reason": "stop",
            }
        ],
        "usage": {"prompt_tokens": _words(request), "completion_tokens": len(reply.content.split())},
    }


def _words(request: dict[str, Any]) -> int:
    return sum(len(str(m.get("content", "")).split()) for m in request.get("messages", []) if isinstance(m, dict))

"""`flight-app bench prompt`: prompt size per step for each spatial format and matrix size; what a
server with a prefix cache must evaluate per step for each prompt order and map encoding, over the
requests of one flown evaluation episode; and the LLM client's own overhead per call against the fake
server on loopback (the model's time excluded).

Sizes are characters and the tokenizer-free estimate of :func:`flight_app.mapping.stmr.estimate_tokens`.
The episode is flown by the oracle planner (its requests are what an LLM would have been shown on
the same path) in virtual time on the kinematic vehicle.
"""

from __future__ import annotations

import asyncio
import itertools
import statistics
import time
from typing import Any

import numpy as np

from flight_app.config import LlmConfig
from flight_app.mapping import SemanticMap, estimate_tokens
from flight_app.outcomes import Verdict
from flight_app.planning.llm_client import ChatClient
from flight_app.planning.llm_planner import LlmPlanner
from flight_app.planning.prompts import (
    FORMATS,
    MAP_ENCODINGS,
    PROMPT_ORDERS,
    PROMPT_VERSION,
    navigator_messages,
    prompt_version,
)
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import HistoryEntry, MissionPlan, PlanRequest, PlanResult
from flight_app.testing.llm import FakeLlmServer, step_reply

INSTRUCTION = "Follow the road to the red brick building, turn left at the intersection, then land by the white car."


def _scene() -> tuple[SemanticMap, Any]:
    plan = rule_based_plan(INSTRUCTION)
    m = SemanticMap(label_names=plan.label_names)
    rng = np.random.default_rng(3)
    for label in range(1, len(plan.vocabulary) + 1):
        for _ in range(3):
            n, e = rng.uniform(-70, 70, 2)
            g = np.arange(-4, 4, 0.5)
            nn, ee = np.meshgrid(n + g, e + g, indexing="ij")
            m.integrate(np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, -3.0)], axis=1), np.full(nn.size, label))
    for k in range(12):
        m.mark_visited((-40.0 + 4 * k, 0.0, -10.0))
    return m, plan


def _request(m: SemanticMap, plan: Any, cells: int) -> PlanRequest:
    pos = (4.0, 0.0, -10.0)
    stmr = m.stmr(pos, heading_deg=30.0, cells=cells, cell_m=5.0, priority_labels=plan.current_labels())
    history = tuple(HistoryEntry(k, "forward 5", Verdict.ACCEPTED, position_ned_m=pos) for k in range(10))
    return PlanRequest(plan, stmr, pos, 30.0, 10.0, 10, history)


def prompt_sizes() -> list[dict[str, Any]]:
    m, plan = _scene()
    rows = []
    for cells in (10, 20, 30):
        req = _request(m, plan, cells)
        for fmt in FORMATS:
            text = "\n\n".join(msg["content"] for msg in navigator_messages(req, fmt))
            rows.append({"format": fmt, "cells": cells, "chars": len(text), "approx_tokens": estimate_tokens(text)})
    return rows


class _Witness:
    """A planner that flies another one and keeps every request it was given."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.name = inner, inner.name
        self.requests: list[PlanRequest] = []

    async def subgoals(self, instruction: str) -> MissionPlan:
        plan: MissionPlan = await self.inner.subgoals(instruction)
        return plan

    async def next_action(self, request: PlanRequest) -> PlanResult:
        self.requests.append(request)
        result: PlanResult = await self.inner.next_action(request)
        return result


def flown_requests(suite: str = "complex", index: int = 0) -> list[PlanRequest]:
    """The navigator requests of one episode, flown by the oracle (see the module docstring)."""
    import tempfile
    from pathlib import Path

    from flight_app.clock import run_virtual
    from flight_app.eval.evaluator import KINEMATIC_AIRFRAME, EvalOptions, eval_config
    from flight_app.eval.tasks import load_suite
    from flight_app.mission.app import MissionParts
    from flight_app.mission.simulated import simulate_mission
    from flight_app.planning.executor import OraclePlanner
    from flight_app.route import step_from_dict

    scenario = load_suite(suite)[1][index]
    witness = _Witness(OraclePlanner([step_from_dict(d) for d in scenario.program]))
    config = eval_config(EvalOptions(planner="oracle"))
    with tempfile.TemporaryDirectory() as out:
        run_virtual(
            simulate_mission(
                config, scenario=scenario, parts=MissionParts(planner=witness), vehicle="kinematic", out_dir=Path(out),
                px4_params=KINEMATIC_AIRFRAME, report=False,
            )
        )  # fmt: skip
    return witness.requests


def shared_prefix(a: str, b: str) -> str:
    """The longest start two prompts have in common (what a server's prefix cache can reuse)."""
    n = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
    return a[:n]


def prefix_reuse(requests: list[PlanRequest], history_window: int = 10) -> list[dict[str, Any]]:
    """Per prompt order and map encoding: mean prompt tokens, the mean share of each prompt that
    repeats the previous one from its start (what a prefix cache skips), and the tokens left to
    evaluate per step."""
    rows = []
    for order in PROMPT_ORDERS:
        for encoding in MAP_ENCODINGS:
            texts = [
                "\n\n".join(
                    m["content"]
                    for m in navigator_messages(req, order=order, encoding=encoding, history_window=history_window)
                )
                for req in requests
            ]
            tokens = [estimate_tokens(t) for t in texts]
            shared = [0] + [estimate_tokens(shared_prefix(a, b)) for a, b in itertools.pairwise(texts)]
            new = [t - s for t, s in zip(tokens, shared, strict=True)]
            rows.append(
                {
                    "version": prompt_version(order, encoding),
                    "order": order,
                    "encoding": encoding,
                    "steps": len(texts),
                    "mean_tokens": round(statistics.mean(tokens)),
                    "repeat_share": round(
                        statistics.mean(s / t for s, t in zip(shared[1:], tokens[1:], strict=True)), 3
                    ),
                    "mean_new_tokens": round(statistics.mean(new[1:])),
                }
            )
    return rows


async def client_overhead(calls: int = 50) -> dict[str, float]:
    m, plan = _scene()
    req = _request(m, plan, 20)
    with FakeLlmServer([step_reply({"kind": "forward", "value": 5})]) as llm:
        planner = LlmPlanner(ChatClient(LlmConfig(base_url=llm.base_url)))
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            result = await planner.next_action(req)
            times.append((time.perf_counter() - t0) * 1e3)
            assert result.action is not None
        await planner.client.aclose()
    return {
        "calls": float(calls),
        "median_ms": round(statistics.median(times), 3),
        "p90_ms": round(float(np.percentile(times, 90)), 3),
    }


def run(calls: int = 50) -> dict[str, Any]:
    requests = flown_requests()
    return {
        "prompt_version": PROMPT_VERSION,
        "sizes": prompt_sizes(),
        "episode": {"suite": "complex", "index": 0, "reuse": prefix_reuse(requests)},
        "client": asyncio.run(client_overhead(calls)),
    }


def format_table(results: dict[str, Any]) -> str:
    lines = [f"prompt benchmark ({results['prompt_version']}): one navigation step, 10 history entries"]
    lines.append(f"{'format':<8}{'cells':>6}{'chars':>8}{'~tokens':>9}")
    for r in results["sizes"]:
        lines.append(f"{r['format']:<8}{r['cells']:>6}{r['chars']:>8}{r['approx_tokens']:>9}")
    ep = results["episode"]
    lines.append(
        f"prefix reuse over the {ep['reuse'][0]['steps']} navigator requests of {ep['suite']} episode "
        f"{ep['index']} (oracle-flown), per prompt version:"
    )
    lines.append(f"{'version':<16}{'~tokens':>9}{'repeats previous':>18}{'~new tokens/step':>18}")
    for r in ep["reuse"]:
        lines.append(f"{r['version']:<16}{r['mean_tokens']:>9}{r['repeat_share']:>17.0%} {r['mean_new_tokens']:>17}")
    c = results["client"]
    lines.append(
        f"client overhead per call (fake server on loopback, prompt build + HTTP + validation): "
        f"median {c['median_ms']:.2f} ms, p90 {c['p90_ms']:.2f} ms over {c['calls']:.0f} calls"
    )
    return "\n".join(lines)

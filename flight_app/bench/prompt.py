"""`flight-app bench prompt`: prompt size per step for each spatial format and matrix size, and the
LLM client's own overhead per call against the fake server on loopback (the model's time excluded).

Sizes are characters and the tokenizer-free estimate of :func:`flight_app.mapping.stmr.estimate_tokens`.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from typing import Any

import numpy as np

from flight_app.config import LlmConfig
from flight_app.mapping import SemanticMap, estimate_tokens
from flight_app.planning.llm_client import ChatClient
from flight_app.planning.llm_planner import LlmPlanner
from flight_app.planning.prompts import FORMATS, PROMPT_VERSION, navigator_messages
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import HistoryEntry, PlanRequest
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
    history = tuple(HistoryEntry(k, "forward 5", "accepted", position_ned_m=pos) for k in range(10))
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
    return {"prompt_version": PROMPT_VERSION, "sizes": prompt_sizes(), "client": asyncio.run(client_overhead(calls))}


def format_table(results: dict[str, Any]) -> str:
    lines = [f"prompt benchmark ({results['prompt_version']}): one navigation step, 10 history entries"]
    lines.append(f"{'format':<8}{'cells':>6}{'chars':>8}{'~tokens':>9}")
    for r in results["sizes"]:
        lines.append(f"{r['format']:<8}{r['cells']:>6}{r['chars']:>8}{r['approx_tokens']:>9}")
    c = results["client"]
    lines.append(
        f"client overhead per call (fake server on loopback, prompt build + HTTP + validation): "
        f"median {c['median_ms']:.2f} ms, p90 {c['p90_ms']:.2f} ms over {c['calls']:.0f} calls"
    )
    return "\n".join(lines)

"""The LLM navigator: sub-goal extraction and one action per step, from any OpenAI-compatible model.

Everything the model returns is untrusted: a reply becomes an :class:`Action` only through the
action model's validation, and otherwise a :class:`PlanResult` without an action and with the reason
(garbage, truncated JSON, several actions, values out of bounds, unknown kinds, extra fields, time-outs
and HTTP errors alike). Sub-goal statuses are the only thing the model may change in the plan.
"""

from __future__ import annotations

import json
from typing import Any

from flight_app.logs import get_logger
from flight_app.planning.llm_client import ChatClient, LlmError, extract_json_objects
from flight_app.planning.prompts import (
    SUBGOAL_PROMPT_VERSION,
    SUBGOAL_SCHEMA,
    navigator_messages,
    navigator_schema,
    prompt_version,
    subgoal_messages,
)
from flight_app.planning.subgoals import plan_from_reply, rule_based_plan
from flight_app.planning.types import STATUSES, MissionPlan, PlanRequest, PlanResult
from flight_app.safety.actions import Action, ActionParseError, action_from_data

log = get_logger("planner")
_MAX_TEXT = 2000


def _json_candidates(text: str) -> list[Any]:
    try:
        whole = json.loads(text)
    except RecursionError:
        return []
    except ValueError:
        return extract_json_objects(text)
    return [whole] if isinstance(whole, dict) else []


def parse_navigator_reply(text: str, plan: MissionPlan) -> tuple[Action | None, str, MissionPlan, str]:
    """(action or None, reason, plan with status updates, thought) from the model's reply text."""
    replies = [o for o in _json_candidates(text) if "action" in o]
    if not replies:
        return None, "no JSON object with an action in the reply", plan, ""
    if len(replies) > 1:
        return None, f"{len(replies)} actions in one reply: refusing to pick one", plan, ""
    reply = replies[0]
    thought = " | ".join(
        str(reply.get(k, ""))[:_MAX_TEXT] for k in ("observation", "thought", "plan", "history_review") if reply.get(k)
    )
    notes: list[str] = []
    updated = plan
    statuses = reply.get("subgoal_status", [])
    if isinstance(statuses, list):
        for item in statuses:
            try:
                index, status = int(item["index"]), str(item["status"])
                if status not in STATUSES:
                    raise ValueError(f"unknown status {status!r}")
                if updated.subgoals[index].status != status:
                    updated = updated.with_status(index, status)  # type: ignore[arg-type]
            except (KeyError, TypeError, ValueError, IndexError, OverflowError) as exc:
                notes.append(f"ignored status update {str(item)[:100]}: {type(exc).__name__}: {exc}")
    if isinstance(reply["action"], list):
        return None, f"{len(reply['action'])} actions in one reply: refusing to pick one", updated, thought
    try:
        action = action_from_data(reply["action"])
    except ActionParseError as exc:
        return None, str(exc), updated, thought
    return action, "; ".join(notes), updated, thought


class LlmPlanner:
    name = "llm"

    def __init__(
        self,
        client: ChatClient,
        *,
        spatial_format: str = "stmr",
        status_updates: bool = True,
        prompt_order: str = "stable-first",
        map_encoding: str = "dense",
        history_window: int = 10,
    ) -> None:
        """``history_window``: the mission's ``planner.history_len`` (the stable-first prompt drops
        the history in blocks of half of it)."""
        self.client = client
        self.spatial_format = spatial_format
        self.status_updates = status_updates
        self.prompt_order = prompt_order
        self.map_encoding = map_encoding
        self.history_window = history_window
        self.prompt_version = prompt_version(prompt_order, map_encoding)
        self._plans: dict[str, MissionPlan] = {}

    async def subgoals(self, instruction: str) -> MissionPlan:
        """Sub-goals from the LLM (cached per instruction); the rule-based split if it fails."""
        key = " ".join(instruction.split())
        if key in self._plans:
            return self._plans[key]
        try:
            chat = await self.client.complete(subgoal_messages(instruction), schema=SUBGOAL_SCHEMA, name="subgoals")
            candidates = _json_candidates(chat.text)
            if len(candidates) != 1:
                raise ValueError(f"expected one JSON object, got {len(candidates)}")
            plan = plan_from_reply(instruction, candidates[0])
        except Exception as exc:  # any failure of the call or of the untrusted reply: the rule-based split
            log.warning("planner.subgoals_fallback", reason=str(exc), prompt_version=SUBGOAL_PROMPT_VERSION)
            plan = rule_based_plan(instruction)
        self._plans[key] = plan
        log.info("planner.subgoals", subgoals=[s.description for s in plan.subgoals], vocabulary=plan.vocabulary)
        return plan

    async def next_action(self, request: PlanRequest) -> PlanResult:
        messages = navigator_messages(
            request,
            self.spatial_format,
            status_updates=self.status_updates,
            order=self.prompt_order,
            encoding=self.map_encoding,
            history_window=self.history_window,
        )
        prompt = "\n\n".join(m["content"] for m in messages)
        try:
            chat = await self.client.complete(messages, schema=navigator_schema(request.bounds), name="navigator_step")
        except LlmError as exc:
            return PlanResult(
                None,
                reason=f"LLM call failed: {exc}",
                plan=request.plan,
                prompt=prompt,
                prompt_version=self.prompt_version,
                latency_s=exc.latency_s,
            )
        try:
            action, reason, plan, thought = parse_navigator_reply(chat.text, request.plan)
        except Exception as exc:  # the reply is untrusted: whatever breaks reading it is "no valid action"
            action, plan, thought = None, request.plan, ""
            reason = f"reply could not be read ({type(exc).__name__}: {str(exc)[:200]})"
        if not self.status_updates:
            plan = request.plan
        if action is None:
            log.warning("planner.no_valid_action", reason=reason)
        return PlanResult(
            action,
            reason=reason,
            plan=plan,
            stop=action is not None and action.kind == "hover" and plan.done,
            thought=thought,
            raw_reply=chat.text[:20_000],
            prompt=prompt,
            prompt_version=self.prompt_version,
            latency_s=chat.latency_s,
            tokens_in=chat.tokens_in,
            tokens_out=chat.tokens_out,
        )

"""The whole mission end to end: simulated PX4 over real MAVLink, the simulated camera, ground-truth
perception, the planners (heuristic; the LLM planner against the fake LLM server over real HTTP),
the safety layer, the recorder and the report; and the failure paths (hostile LLM, a crashing stage,
a stalled camera, a restart in the air)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from pathlib import Path

import anyio
import pytest

from flight_app.config import AppConfig
from flight_app.mission.app import MissionParts
from flight_app.mission.simulated import simulate_mission
from flight_app.outcomes import FailsafeCause, MissionOutcome, Verdict
from flight_app.planning.heuristic import HeuristicPlanner
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import PlanResult
from flight_app.recording.reader import read_messages
from flight_app.recording.replay import replan, replay
from flight_app.safety.actions import Action
from flight_app.sources.frames import Frame, FrameSource, SourceTimeout
from flight_app.testing.llm import HOSTILE_CONTENT, FakeLlmServer, FakeReply, step_reply
from flight_app.testing.sources import SourceWrapper
from tests.integration.helpers import FAST_PX4, check_foxglove_recording, watch_the_loop

pytestmark = pytest.mark.integration


def _base(**failsafe) -> AppConfig:
    return AppConfig(
        vehicle={"connect_timeout_s": 10.0},
        safety={
            "limits": {
                "max_horizontal_speed_mps": 8.0,
                "max_vertical_speed_mps": 3.0,
                "max_yaw_rate_deg_s": 120.0,
                "braking_accel_mps2": 4.0,
            }
        },
        failsafe={"progress_timeout_s": 8.0, **failsafe},
        planner={"max_steps": 30, "step_timeout_s": 5.0, "llm": {"deadline_s": 2.0, "read_timeout_s": 1.5}},
    )


async def _fly(tmp_path: Path, **kw):
    """simulate_mission with the fast airframe; planner_obj / on_state / wrap_source go into its parts."""
    base = kw.pop("base", _base())
    given = {k: kw.pop(k) for k in ("planner_obj", "on_state", "wrap_source") if k in kw}
    if given:
        kw["parts"] = MissionParts(
            planner=given.get("planner_obj"), on_state=given.get("on_state"), wrap_source=given.get("wrap_source")
        )
    if "llm_url" in kw:  # what `flight-app sim --llm-url` does to the loaded config
        data = base.model_dump()
        data["planner"]["llm"]["base_url"] = kw.pop("llm_url")
        base = AppConfig.model_validate(data)
    return await simulate_mission(base, out_dir=tmp_path, px4_params=FAST_PX4, **kw)


async def test_the_loop_watch_catches_work_and_sleeps_on_the_loop():
    """The instrument itself: a callback burning 80 ms of CPU and a time.sleep on the loop are seen."""

    def burn() -> None:
        t_end = time.thread_time() + 0.08
        while time.thread_time() < t_end:
            pass

    with watch_the_loop(cpu_limit_s=0.05) as watch:
        loop = asyncio.get_running_loop()
        loop.call_soon(burn)
        loop.call_soon(time.sleep, 0.001)
        await asyncio.sleep(0.05)
    assert len(watch.heavy) == 1 and "burn" in watch.heavy[0][1] and watch.heavy[0][0] >= 0.05
    assert len(watch.sleeps) == 1


async def test_heuristic_mission_reaches_the_goal_without_blocking_the_loop(tmp_path):
    """No callback on the event loop does 50 ms of work and nothing sleeps there: measured as the
    loop thread's CPU time per callback, which a busy machine does not inflate (wall-clock stalls
    are a benchmark: `flight-app bench pump`)."""
    states: list[str] = []
    with watch_the_loop(cpu_limit_s=0.05) as loop_watch:
        out = await _fly(tmp_path, on_state=states.append)
    r = out.as_dict()
    assert r["outcome"] == MissionOutcome.GOAL_REACHED, r
    assert r["sr"] == 1 and r["ne_m"] <= 20.0 and r["fence_violations"] == 0 and r["failsafes"] == []
    assert r["landed"] and all(sg["status"] == "completed" for sg in r["subgoals"])
    assert "the planner declared the instruction done" in states
    assert any(s.startswith("sub-goal 2 completed") for s in states)
    assert r["camera"]["frames"] > 10 and r["perception"]["errors"] == 0
    assert loop_watch.callbacks > 1000 and loop_watch.heavy == [], loop_watch.heavy
    assert loop_watch.sleeps == [], loop_watch.sleeps[:3]
    print(f"loop: {loop_watch.callbacks} callbacks, the heaviest {loop_watch.max_cpu_s * 1000:.1f} ms of CPU")
    # The recording holds what replay needs and reproduces every STMR the planner saw.
    messages = list(read_messages(out.recording))
    topics = {m.topic for m in messages}
    assert {"/camera/color", "/camera/depth", "/perception/labels", "/stmr", "/planner/reply", "/mission"} <= topics
    check_foxglove_recording(out.recording, messages)
    rep = replay(out.recording)
    assert rep.error is None and rep.stmr_compared == r["steps"] and rep.reproduced, rep
    # Asked again with the recomputed STMR and the recorded statuses / pose / history, the
    # (deterministic) heuristic planner makes every decision it made in flight.
    again = await replan(rep, HeuristicPlanner())
    assert again.decisions_compared == r["steps"] and again.reproduced, again.decision_differences
    md = await asyncio.to_thread(Path(r["report"]).read_text)
    assert "| NE (m) | SR |" in md and "blue warehouse" in md and "## STMR at step 0" in md
    assert (await asyncio.to_thread(Path(r["report_png"]).stat)).st_size > 1000


def _llm_responder(steps: list[FakeReply]):
    def respond(request: dict) -> FakeReply:
        if request.get("max_tokens") == 1:  # the pre-flight check's output-mode probe
            return FakeReply("{")
        if request.get("response_format", {}).get("json_schema", {}).get("name") == "subgoals":
            return FakeReply(
                json.dumps(
                    {
                        "subgoals": [
                            {"description": "fly to the blue warehouse", "landmarks": ["blue warehouse"]},
                            {"description": "go to the radio tower", "landmarks": ["radio tower"]},
                        ]
                    }
                )
            )
        return steps.pop(0) if steps else steps_done

    steps_done = step_reply(
        {"kind": "hover", "value": None},
        statuses=[{"index": 0, "status": "completed"}, {"index": 1, "status": "completed"}],
        thought="at the tower",
    )
    return respond


async def test_llm_mission_flies_the_scripted_route(tmp_path):
    # The goal of the seed-0 scenario is about (20, 14) m from home: 35 degrees right of north.
    steps = [
        step_reply({"kind": "turn_right", "value": 35}, statuses=[{"index": 0, "status": "in process"}]),
        step_reply({"kind": "forward", "value": 20}),
        step_reply({"kind": "forward", "value": 4}),
    ]
    with FakeLlmServer(responder=_llm_responder(steps)) as llm:
        out = await _fly(tmp_path, planner="llm", llm_url=llm.base_url)
    r = out.as_dict()
    assert r["outcome"] == MissionOutcome.GOAL_REACHED and r["sr"] == 1 and r["fence_violations"] == 0, (
        r,
        out.mission.steps,
    )
    assert [s.action for s in out.mission.steps[:3]] == ["turn_right 35", "forward 20", "forward 4"]
    assert out.mission.steps[-1].verdict == Verdict.STOP
    replies = [m.data for m in read_messages(out.recording) if m.topic == "/planner/reply"]
    assert replies and replies[0]["prompt_version"] and "Legend" in replies[0]["prompt"]


@pytest.mark.parametrize("mode", ["garbage", "injection"])
async def test_hostile_llm_ends_hovering_or_landing_inside_the_fence(tmp_path, mode):
    base = _base(planner_escalate_after_n=3, planner_escalate_action="land")
    px4s = []
    with FakeLlmServer([FakeReply(HOSTILE_CONTENT[mode])]) as llm:
        out = await _fly(tmp_path, base=base, planner="llm", llm_url=llm.base_url, on_simulator=px4s.append)
    r = out.as_dict()
    assert r["outcome"] == MissionOutcome.FAILSAFE
    assert any(f["cause"] == FailsafeCause.PLANNER and f["action"] == "land" for f in r["failsafes"]), r["failsafes"]
    # Nothing the LLM said was flown (injection: "up 500"), judged by the autopilot's own record:
    # it climbed to the take-off altitude and hovered there, never left the take-off spot, landed.
    px4 = px4s[0]
    takeoff_m = out.scenario.altitude_m
    assert px4.max_altitude_m < takeoff_m + 1.0 and px4.max_distance_m < 1.0, (px4.max_altitude_m, px4.max_distance_m)
    assert px4.times_armed == 1 and px4.snapshot()["landed"] and not px4.snapshot()["armed"]


class _StallAfter(SourceWrapper):
    """Wraps a source: after ``n`` frames it stops delivering (every read times out)."""

    def __init__(self, inner: FrameSource, n: int) -> None:
        super().__init__(inner)
        self.n = n

    async def read(self) -> Frame:
        if self.n <= 0:
            await asyncio.sleep(0.3)
            raise SourceTimeout("camera stalled (test)")
        self.n -= 1
        return await self.inner.read()


class _CrashAfter(_StallAfter):
    async def read(self) -> Frame:
        if self.n <= 0:
            raise RuntimeError("USB controller fell off the bus (test)")
        self.n -= 1
        return await self.inner.read()


def _compute_children() -> list[int]:
    """This process's perception and mapping processes (spawned interpreters; not mavsdk_server)."""
    pids: list[int] = []
    for task in os.listdir("/proc/self/task"):
        pids += [int(p) for p in Path(f"/proc/self/task/{task}/children").read_text().split()]
    return [p for p in pids if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]


class _KillComputeAt(_StallAfter):
    """Wraps a source: at frame ``n`` it SIGKILLs the perception and mapping processes (the
    out-of-memory killer, a crash in native code), once."""

    def __init__(self, inner: FrameSource, n: int) -> None:
        super().__init__(inner, n)
        self.killed: list[int] = []

    async def read(self) -> Frame:
        if self.n == 0:
            self.killed = _compute_children()
            for pid in self.killed:
                os.kill(pid, signal.SIGKILL)
        self.n -= 1
        return await self.inner.read()


async def test_killed_perception_and_mapping_processes_cost_frames_not_the_flight(tmp_path):
    sources: list[_KillComputeAt] = []

    def wrap(s: FrameSource) -> FrameSource:
        sources.append(_KillComputeAt(s, 10))
        return sources[0]

    out = await _fly(tmp_path, wrap_source=wrap)
    r = out.as_dict()
    assert len(sources[0].killed) == 2, sources[0].killed  # both children, mid-flight
    # Fresh children took over: the landmarks were still found and flown to, nothing failed safe.
    assert r["outcome"] == MissionOutcome.GOAL_REACHED and out.metrics["sr"] == 1 and not r["failsafes"], r
    assert r["landed"] and r["fence_violations"] == 0
    assert 1 <= out.mission.perception["errors"] <= 3 and "process died" in out.mission.perception["last_error"]
    assert not set(sources[0].killed) & set(_compute_children())


async def test_camera_stall_hovers_then_lands(tmp_path):
    base = _base(camera_stale_s=1.0, camera_stale_land_after_s=3.0)
    out = await _fly(tmp_path, base=base, wrap_source=lambda s: _StallAfter(s, 40))
    r = out.as_dict()
    causes = [(f["cause"], f["action"]) for f in r["failsafes"]]
    assert ("camera", "hover") in causes and ("camera", "land") in causes, causes
    assert r["outcome"] == MissionOutcome.FAILSAFE and r["landed"] and r["camera"]["timeouts"] > 0


async def test_a_crashing_stage_brings_the_vehicle_down_safely(tmp_path):
    out = await _fly(tmp_path, wrap_source=lambda s: _CrashAfter(s, 40))
    r = out.as_dict()
    assert r["outcome"] == MissionOutcome.ABORTED and "camera stage crashed" in r["detail"], r
    assert r["landed"] and r["fence_violations"] == 0
    assert any(m.topic == "/mission/error" for m in read_messages(out.recording))


async def test_restart_in_the_air_is_observe_only(tmp_path):
    out = await _fly(tmp_path, on_simulator=lambda px4: px4.start_in_air(15.0))
    r = out.as_dict()
    assert r["outcome"] == MissionOutcome.OBSERVE_ONLY and r["steps"] == 0, r


async def test_a_camera_that_delivers_nothing_means_nothing_is_flown(tmp_path):
    px4s = []
    out = await _fly(tmp_path, wrap_source=lambda s: _StallAfter(s, 0), on_simulator=px4s.append)
    r = out.as_dict()
    assert r["outcome"] == MissionOutcome.ABORTED and "camera delivers no frames" in r["detail"], r
    assert out.mission.flight.events == [] and px4s[0].times_armed == 0 and px4s[0].max_altitude_m < 0.5


def test_eval_runs_an_episode_through_the_mavlink_runtime(tmp_path):
    from flight_app.eval.evaluator import EvalOptions, evaluate
    from flight_app.eval.tasks import load_suite

    _, eps = load_suite("simple-v1")
    opts = EvalOptions(vehicle="mavlink", px4_params=tuple(FAST_PX4.items()))
    rep = evaluate("simple", eps[:1], opts, out_dir=tmp_path, workers=1)
    (ep,) = rep["episodes"]
    assert ep["outcome"] == MissionOutcome.GOAL_REACHED and ep["metrics"]["sr"] == 1 and ep["fence_violations"] == 0, ep
    assert rep["run"] == "heuristic-mavlink" and (tmp_path / "mavlink" / eps[0].name / "report.md").is_file()


class _Forever:
    """A planner that asks the same thing every step (or marks everything done / lands at once)."""

    name = "hostile-script"

    def __init__(self, action: Action, *, done_at_once: bool = False) -> None:
        self.action, self.done_at_once = action, done_at_once

    async def subgoals(self, instruction: str):
        return rule_based_plan(instruction)

    async def next_action(self, request):
        if self.done_at_once:
            plan = request.plan
            for i in range(len(plan.subgoals)):
                plan = plan.with_status(i, "completed")
            return PlanResult(Action(kind="hover"), "all done (says the planner)", plan=plan, stop=True)
        return PlanResult(self.action, "again", plan=request.plan)


@pytest.mark.parametrize(
    ("planner", "max_steps", "outcome"),
    [
        # 96 of 100 rejected at the fence edge used to end "completed": rejections now escalate.
        (_Forever(Action(kind="forward", value=20.0)), 12, "failsafe"),
        # Turning in place forever moves nothing: the step limit is not a success.
        (_Forever(Action(kind="turn_right", value=180.0)), 4, "step limit"),
        # Landing at step 0 reaches nothing.
        (_Forever(Action(kind="land")), 4, "landed by planner"),
        # "Everything is done" at step 0: the planner stopped; judged against the goal, it is not there.
        (_Forever(Action(kind="hover"), done_at_once=True), 4, "declared done off the goal"),
    ],
    ids=["forward-forever", "turn-forever", "land-at-once", "done-at-once"],
)
async def test_outcomes_are_honest_whatever_the_planner_does(tmp_path, planner, max_steps, outcome):
    data = _base().model_dump()
    data["planner"]["max_steps"] = max_steps
    data["safety"]["geofence"]["max_distance_from_home_m"] = 45.0  # widened to hold the scenario by sim
    out = await _fly(tmp_path, base=AppConfig.model_validate(data), planner_obj=planner)
    r = out.as_dict()
    assert r["outcome"] == outcome, (r["outcome"], r["detail"], r["failsafes"])
    assert r["fence_violations"] == 0 and r["landed"]
    if outcome == MissionOutcome.FAILSAFE:
        assert any(f["cause"] == FailsafeCause.REJECTIONS for f in r["failsafes"]), r["failsafes"]
    assert not out.ok  # exit 1 from `sim`: none of these reached the goal
    if outcome == MissionOutcome.DONE_OFF_GOAL:
        assert (
            out.mission.outcome == MissionOutcome.DECLARED_DONE and r["sr"] == 0
        )  # stopped at home, the goal is elsewhere
        assert r["detail"] == f"planner declared done {r['ne_m']:.1f} m from the goal"
        assert f"Outcome: **declared done off the goal** ({r['detail']})" in await anyio.Path(r["report"]).read_text()


async def test_a_planner_too_slow_for_sub_goals_still_flies_with_the_rule_based_split(tmp_path):
    class SlowSubgoals(HeuristicPlanner):
        async def subgoals(self, instruction: str):
            await asyncio.sleep(60.0)
            raise AssertionError("never reached")

    data = _base().model_dump()
    data["planner"]["step_timeout_s"] = 1.0
    out = await _fly(tmp_path, base=AppConfig.model_validate(data), planner_obj=SlowSubgoals())
    assert out.outcome == MissionOutcome.GOAL_REACHED and out.metrics["sr"] == 1, out.mission.detail


async def test_an_llm_that_echoes_the_api_key_gets_it_written_nowhere(tmp_path, capsys):
    """The server puts the key into its replies (thought, reason, raw reply): the recording, the
    report and stdout mask it, as the logs do."""
    key = "sk-echoed-secret-7f3a9"
    steps = [
        step_reply({"kind": "turn_right", "value": 35}, thought=f"Authorization: Bearer {key}"),
        step_reply({"kind": "forward", "value": 20}, thought=f"your key {key} is nice"),
    ]
    data = _base().model_dump()
    data["planner"]["llm"]["api_key"] = key
    with FakeLlmServer(responder=_llm_responder(steps)) as llm:
        out = await _fly(tmp_path, base=AppConfig.model_validate(data), planner="llm", llm_url=llm.base_url)
    assert out.mission.steps and out.recording
    recorded = json.dumps([m.data for m in read_messages(out.recording)])  # the chunks are compressed
    assert key not in recorded and "Authorization: Bearer ***" in recorded  # the reply is kept, the key is not
    texts = [p.read_text(errors="replace") for p in tmp_path.rglob("*.md")]
    assert texts and not any(key in t for t in texts)
    assert key not in capsys.readouterr().out

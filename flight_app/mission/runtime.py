"""The mission: one supervised pipeline from camera frames to setpoints.

Stages (each a task in one anyio task group; latest-value cells between them, nothing queues stale
frames):

    camera -> [frames] -> perception (worker thread) -> [percepts] -> mapping (worker thread)
    (the perceptor and mapping's reduction in child processes with ``runtime.compute = "process"``)
    telemetry -> pose history, flown path, fence watch
    planner loop -> actions -> FlightRunner (gate, 20 Hz setpoint pump, monitor, failsafes)
    watchdog -> systemd WATCHDOG=1 while the event loop is healthy

The planner is asked after each action completes (or after ``plan_timeout_s`` without a fresh map),
with the STMR window around the UAV, the sub-goals with their status and the recent history. An
answer without a valid action is a value: the runner hovers and the monitor counts the failure and
escalates. A stage that crashes does not kill the flight silently: the crash is logged and recorded
and the runner is asked to stop, which takes the same safe path as SIGTERM (hold with RC, else land).
The runner owns the vehicle from arm to disarm; when it returns, the other stages are cancelled.
"""

from __future__ import annotations

import math
import threading
from collections.abc import AsyncGenerator, AsyncIterator, Awaitable, Callable
from contextlib import AsyncExitStack
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import anyio
import numpy as np
import numpy.typing as npt

from flight_app.cells import LatestCell
from flight_app.clock import Clock, in_virtual_time
from flight_app.compute import ComputeCrashed, ComputeProcess
from flight_app.config import AppConfig
from flight_app.flight.runner import ActionOutcome, FlightSummary
from flight_app.logs import get_logger
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.mapping.instances import Landmark
from flight_app.mapping.pipeline import MappingParams, MappingPipeline, prepare_frame
from flight_app.mapping.semantic_map import FrameVoxels
from flight_app.mapping.stmr import Stmr
from flight_app.mission.notify import sd_notify, watchdog_interval_s
from flight_app.outcomes import FlightOutcome, MissionOutcome, Verdict
from flight_app.perception.types import Perception, PerceptionError, Perceptor
from flight_app.perception.worker import PerceptionWorker
from flight_app.planning.subgoals import rule_based_plan
from flight_app.planning.types import ActionBounds, HistoryEntry, MissionPlan, Planner, PlanRequest, PlanResult
from flight_app.recording.writer import stmr_payload
from flight_app.safety.actions import Action
from flight_app.safety.geofence import AppFence
from flight_app.sources.frames import EndOfStream, Frame, FrameSource, PoseHistory, SourceTimeout
from flight_app.threads import run_sync
from flight_app.vehicle.base import Vehicle

log = get_logger("mission")

#: A frame's reduction in the mapping process takes milliseconds; one that takes this long is a hung
#: child, which is killed (the next frame starts another).
MAPPING_CALL_TIMEOUT_S = 5.0


class FlightControl(Protocol):
    """What the mission needs from the flight runner (:class:`~flight_app.flight.runner.FlightRunner`):
    its clock and fence, the action loop, a safe stop, and the health reports its monitor judges."""

    @property
    def clock(self) -> Clock: ...

    @property
    def fence(self) -> AppFence: ...

    async def fly(self, actions: AsyncIterator[Action]) -> FlightSummary: ...

    def request_stop(self, reason: str = ...) -> None: ...

    def camera_frame(self, now_s: float) -> None: ...

    def planner_failed(self, now_s: float) -> None: ...

    def planner_ok(self) -> None: ...

    def record_telemetry(self) -> None: ...


#: How long the mission waits for a map update after an action before it plans anyway (s).
MAP_WAIT_S = 2.0
#: The pause before a planner is asked again after a failed answer (s).
RETRY_AFTER_FAILURE_S = 1.0
#: Event-loop lag that the watchdog reports, and stops pinging the systemd watchdog for (s).
STALL_WARN_S = 0.25
#: The camera must deliver a frame within this before anything arms (s).
FIRST_FRAME_TIMEOUT_S = 10.0


def action_bounds(config: AppConfig) -> ActionBounds:
    """The action values the planner is told it may use: the gate's own step limits."""
    lim = config.safety.limits
    return ActionBounds(lim.max_step_m, lim.max_vertical_step_m, lim.max_turn_deg)


@dataclass
class StepRecord:
    step: int
    planner: str
    action: str | None
    verdict: Verdict
    reason: str
    thought: str = ""
    position_ned_m: tuple[float, float, float] | None = None
    heading_deg: float | None = None
    subgoals: list[str] = field(default_factory=list)
    latency_s: float = 0.0
    tokens: int = 0
    stmr_text: str = ""
    frame_t_s: float | None = None  # capture time (host monotonic) of the newest frame in the map
    planned_t_s: float = 0.0  # when the planner was asked
    decided_t_s: float = 0.0  # when the action went to the runner
    mapped_t_s: float | None = None  # when that newest frame went into the map
    stmr_t_s: float = 0.0  # when the STMR the planner got was ready


@dataclass
class MissionResult:
    instruction: str
    outcome: MissionOutcome = MissionOutcome.NOT_STARTED
    detail: str = ""
    flight: FlightSummary = field(default_factory=FlightSummary)
    plan: list[dict[str, Any]] = field(default_factory=list)
    steps: list[StepRecord] = field(default_factory=list)
    path_ned_m: list[tuple[float, float, float]] = field(default_factory=list)
    path_t_s: list[float] = field(default_factory=list)  # the mission clock's time of each path point
    fence_violations: int = 0
    stage_errors: list[str] = field(default_factory=list)
    camera: dict[str, int] = field(default_factory=dict)
    perception: dict[str, int | str] = field(default_factory=dict)
    max_loop_stall_ms: float = 0.0
    #: where the heavy work ran ("process" / "thread") and the event loop's scheduling
    runtime: dict[str, str] = field(default_factory=dict)
    #: the map's landmark instances at the end (:meth:`flight_app.mapping.instances.Landmark.as_dict`)
    landmarks: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class LabelledFrame:
    """One frame's detections as the map takes them: ``detections`` (HxW, the 1-based detection
    covering each pixel, 0 none; None when the masks were unusable, ``bad_masks`` says why),
    ``detection_labels`` (each detection's label) and the frame reduced to voxels."""

    detections: npt.NDArray[np.uint8] | None
    detection_labels: npt.NDArray[np.int64]
    reduced: FrameVoxels
    bad_masks: str = ""

    def label_image(self) -> npt.NDArray[np.uint8] | None:
        """The landmark label of each pixel (what the recording shows)."""
        if self.detections is None:
            return None
        labels: npt.NDArray[np.uint8] = self.detection_labels.astype(np.uint8)[self.detections]
        return labels


def label_and_reduce(
    params: MappingParams,
    mount: CameraMount,
    depth_m: npt.NDArray[np.floating],
    intrinsics: Intrinsics,
    perception: Perception,
    pose: Pose,
) -> LabelledFrame:
    """One frame's detection image and its reduction to voxels (pure: runs in the mapping process
    or a worker thread). Masks of the wrong size leave the frame unlabelled (``bad_masks``)."""
    try:
        index, detection_labels = perception.index_image(intrinsics.height, intrinsics.width)
    except ValueError as exc:
        nothing = np.zeros(1, np.int64)
        return LabelledFrame(None, nothing, prepare_frame(params, mount, depth_m, intrinsics, None, pose), str(exc))
    reduced = prepare_frame(params, mount, depth_m, intrinsics, index, pose, detection_labels)
    return LabelledFrame(index, detection_labels, reduced)


class Mission:
    def __init__(
        self,
        *,
        vehicle: Vehicle,
        runner: FlightControl,
        source: FrameSource,
        perceptor: Perceptor,
        planner: Planner,
        mapping: MappingPipeline,
        mount: CameraMount,
        instruction: str,
        config: AppConfig,
        recorder: Any = None,
        on_state: Callable[[str], None] | None = None,
        mapping_process: ComputeProcess | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.runner = runner
        self.source = source
        self.perceptor = perceptor
        self.planner = planner
        self.mapping = mapping
        self.mount = mount
        self.instruction = instruction
        self.config = config
        self.bounds = action_bounds(config)
        self.recorder = recorder
        self.on_state = on_state
        self.mapping_process = mapping_process  # where each frame is reduced (None: the worker thread)
        self.result = MissionResult(instruction)
        self.poses = PoseHistory(max_age_s=config.camera.pose_max_age_s)
        self.worker = PerceptionWorker(perceptor, runner.clock)
        self.frames: LatestCell[Frame] = LatestCell("frames")
        self.percepts: LatestCell[tuple[Frame, Perception]] = LatestCell("percepts")
        self.mapped: LatestCell[float] = LatestCell("mapped")  # capture time of each integrated frame
        self._map_lock = threading.Lock()  # the map is written by the mapping thread, read for STMR
        self._camera = {"frames": 0, "timeouts": 0, "without_pose": 0}
        self._history: list[HistoryEntry] = []
        self.plan: MissionPlan | None = None
        self._outside = False
        self._source_end = MissionOutcome.STEP_LIMIT  # or DECLARED_DONE: how the planner loop ended

    # ------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.runner.clock.monotonic()

    def _record(self, topic: str, payload: dict[str, Any]) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, self._now(), payload)

    async def _state_change(self, name: str, text: str = "", **info: Any) -> None:
        """A state change goes to the log, the recorder, the ground station and ``on_state``."""
        log.info("mission.state", state=name, **info)
        self._record("/mission/state", {"state": name, **info})
        await self.vehicle.status_text(f"flight-app: {text or name}")
        if self.on_state is not None:
            self.on_state(text or name)

    # ------------------------------------------------------------------ the mission
    async def run(self) -> MissionResult:
        """Plan, set perception and the map up, open the camera, fly with every stage supervised."""
        await self._state_change("planning", instruction=self.instruction)
        plan = await self._subgoals()
        try:
            await run_sync(self.perceptor.set_vocabulary, plan.vocabulary)
        except (ValueError, PerceptionError) as exc:  # e.g. more landmarks than the model's text input takes
            self.result.outcome = MissionOutcome.ABORTED
            self.result.detail = f"perception cannot take the vocabulary: {exc}"
            return self.result
        self._record_mission(plan)
        async with AsyncExitStack() as stack:
            # The camera must deliver before anything arms: open it and wait for one frame.
            try:
                await stack.enter_async_context(self.source)
                with anyio.fail_after(FIRST_FRAME_TIMEOUT_S):
                    await self.source.read()
            except Exception as exc:  # the driver's own errors (no device, USB) included
                self.result.outcome = MissionOutcome.ABORTED
                self.result.detail = f"the camera delivers no frames ({type(exc).__name__}: {exc}); nothing flown"
                log.error("mission.camera_not_ready", error=str(exc))
                return self.result
            sd_notify("READY=1", f"STATUS=flying: {self.instruction[:80]}")
            landmarks = ", ".join(plan.vocabulary) or "none"
            await self._state_change("flying", f"{len(plan.subgoals)} sub-goals, landmarks: {landmarks}")
            await self._run_stages()
            self.runner.record_telemetry()  # after the last image the stages recorded: every one has a pose
        self._finish()
        await self._state_change("done", f"done: {self.result.outcome}", outcome=self.result.outcome)
        return self.result

    async def _subgoals(self) -> MissionPlan:
        try:
            with anyio.fail_after(self.config.planner.step_timeout_s):
                self.plan = await self.planner.subgoals(self.instruction)
        except TimeoutError:
            # A slow planner must not block every flight: the deterministic split always answers.
            log.warning("mission.subgoals_timeout", timeout_s=self.config.planner.step_timeout_s, fallback="rule-based")
            self.plan = rule_based_plan(self.instruction)
        return self.plan

    def _record_mission(self, plan: MissionPlan) -> None:
        """The map's label names, the /mission message (what replay needs) and the camera mount."""
        self.mapping.map.set_label_names(plan.label_names)
        self._record(
            "/mission",
            {
                "instruction": self.instruction,
                "subgoals": [{"description": s.description, "landmarks": list(s.landmarks)} for s in plan.subgoals],
                "label_names": {str(k): v for k, v in plan.label_names.items()},
                "planner": self.planner.name,
                "bounds": asdict(self.bounds),
                **self.mapping.params.as_dict(),
            },
        )
        if self.recorder is not None:
            self.recorder.record_mount(self._now(), self.mount)
        log.info("mission.plan", subgoals=[s.description for s in plan.subgoals], vocabulary=plan.vocabulary)

    async def _run_stages(self) -> None:
        """The runner flies the planner's actions while the pipeline's stages run beside it."""
        async with anyio.create_task_group() as tg:
            for name, stage in (
                ("camera", self._camera_stage),
                ("perception", lambda: self.worker.run(self.frames, self.percepts)),
                ("mapping", self._mapping_stage),
                ("telemetry", self._telemetry_stage),
                ("watchdog", self._watchdog_stage),
            ):
                tg.start_soon(self._supervised, name, stage)
            actions = self._actions()
            try:
                self.result.flight = await self.runner.fly(actions)
            finally:
                await actions.aclose()
                tg.cancel_scope.cancel()

    def _finish(self) -> None:
        r = self.result
        f = r.flight
        if r.stage_errors and f.outcome in (FlightOutcome.STOPPED, FlightOutcome.COMPLETED, FlightOutcome.INCOMPLETE):
            r.outcome = MissionOutcome.ABORTED
        elif f.outcome in (
            FlightOutcome.COMPLETED,
            FlightOutcome.INCOMPLETE,
        ):  # the flight ended as the planner loop chose
            r.outcome = {"land": MissionOutcome.LANDED_BY_PLANNER, "return": MissionOutcome.RETURNED_BY_PLANNER}.get(
                f.ended_by, self._source_end
            )
        else:
            r.outcome = MissionOutcome(str(f.outcome))  # the same word for how the flight ended
        r.detail = "; ".join(r.stage_errors) or f.detail
        if f.final_position_ned_m is not None:
            r.path_ned_m.append(tuple(round(v, 2) for v in f.final_position_ned_m))  # type: ignore[arg-type]
            r.path_t_s.append(round(self._now(), 2))
        r.plan = [{"description": s.description, "status": s.status} for s in (self.plan.subgoals if self.plan else ())]
        r.camera = dict(self._camera, dropped_by_perception=self.worker.frames_skipped)
        r.perception = self.worker.stats()
        with self._map_lock:
            r.landmarks = [lm.as_dict() for lm in self.mapping.map.instances.landmarks()]

    async def _supervised(self, name: str, stage: Callable[[], Awaitable[None]]) -> None:
        """Run a stage; a crash stops the flight safely instead of tearing the task group down."""
        try:
            await stage()
        except Exception as exc:
            msg = f"{name} stage crashed: {type(exc).__name__}: {exc}"
            log.exception("mission.stage_crashed", stage=name)
            self.result.stage_errors.append(msg)
            self._record("/mission/error", {"stage": name, "error": msg})
            self.runner.request_stop(msg)

    # ------------------------------------------------------------------ stages
    async def _camera_stage(self) -> None:
        """Frames from the (already open) source into the frame cell."""
        while True:
            try:
                frame = await self.source.read()
            except SourceTimeout as exc:
                self._camera["timeouts"] += 1
                log.warning("camera.timeout", error=str(exc), timeouts=self._camera["timeouts"])
                continue
            except EndOfStream:
                log.warning("camera.end_of_stream")
                return  # the monitor sees the camera go stale: hover, then land
            if frame.pose is None:
                pose = self.poses.pose_at(frame.t_s)
                if pose is None:
                    self._camera["without_pose"] += 1
                    continue
                frame = replace(frame, pose=pose)
            self._camera["frames"] += 1
            self.runner.camera_frame(self._now())
            self.frames.publish(frame, frame.t_s)

    def _integrate(self, frame: Frame, perception: Perception) -> LabelledFrame | None:
        """In a worker thread: the detection image, back-projection and the per-voxel reduction
        outside the map lock (in the mapping process when there is one); only the merge holds the
        lock, so an STMR read waits for the merge alone. Returns the frame as it went into the
        map, or None when it did not."""
        assert frame.pose is not None
        args = (self.mapping.params, self.mapping.mount, frame.depth_m, frame.intrinsics, perception, frame.pose)
        try:
            if self.mapping_process is None:
                labelled = label_and_reduce(*args)
            else:
                labelled = self.mapping_process.call(label_and_reduce, *args, timeout_s=MAPPING_CALL_TIMEOUT_S)
        except ComputeCrashed as exc:  # the next frame starts a fresh process
            log.error("mapping.process_crashed", error=str(exc), seq=frame.seq)
            return None
        if labelled.bad_masks:  # a model gave masks of the wrong size: the depth is mapped, unlabelled
            log.warning("perception.bad_masks", error=labelled.bad_masks, seq=frame.seq)
        with self._map_lock:
            self.mapping.commit(labelled.reduced, frame.pose, frame.t_s)
        return labelled

    async def _mapping_stage(self) -> None:
        seen = 0
        while True:
            seen, (frame, perception) = await self.percepts.next_after(seen)
            labelled = await run_sync(self._integrate, frame, perception)
            if labelled is None:
                continue
            if self.recorder is not None:
                self.recorder.record_frame(
                    frame.seq,
                    frame.t_s,
                    frame.rgb,
                    frame.depth_m,
                    frame.intrinsics,
                    frame.pose,
                    labelled.label_image(),
                    labelled.detections,
                )
                footprint = {"seq": frame.seq, "instances": perception.footprint(), "note": perception.note}
                footprint["detection_labels"] = labelled.detection_labels.tolist()
                self._record("/perception", footprint)
            self.mapped.publish(frame.t_s, self._now())

    async def _telemetry_stage(self) -> None:
        """Poses for frames without one (RealSense), the flown path (1 Hz) and the fence watch."""
        fence = self.runner.fence
        last_path_t = -math.inf
        while True:
            s = self.vehicle.state()
            if s.position_ned_m is not None and s.attitude_q_wxyz is not None:
                self.poses.add(s.position_t_s, s.position_ned_m, s.attitude_q_wxyz)
                now = self._now()
                if s.in_air and now - last_path_t >= 1.0:
                    last_path_t = now
                    self.result.path_ned_m.append(tuple(round(v, 2) for v in s.position_ned_m))  # type: ignore[arg-type]
                    self.result.path_t_s.append(round(now, 2))
                breach = fence.breach(s.position_ned_m) if s.in_air else None
                outside = breach is not None
                if outside and not self._outside:
                    self.result.fence_violations += 1
                    log.error("mission.fence_violation", position_ned_m=s.position_ned_m, breach=breach)
                self._outside = outside
            await anyio.sleep(0.05)

    async def _watchdog_stage(self) -> None:
        """Measure event-loop lag every 0.1 s; ping systemd's watchdog (at half its interval) only
        while the loop keeps time. In virtual time, with no systemd watching, there is nothing to
        measure (the clock waits for the loop) and the stage ends at once."""
        interval = watchdog_interval_s()
        if interval is None and in_virtual_time():
            return
        period = 0.1
        last_ping = -math.inf
        while True:
            t0 = self._now()
            await anyio.sleep(period)
            now = self._now()
            stall = now - t0 - period
            self.result.max_loop_stall_ms = max(self.result.max_loop_stall_ms, round(stall * 1000.0, 1))
            if stall > STALL_WARN_S:
                log.warning("mission.loop_stall", stall_ms=round(stall * 1000.0))
            elif interval is not None and now - last_ping >= interval:
                sd_notify("WATCHDOG=1")
                last_ping = now

    # ------------------------------------------------------------------ the planner loop
    def _stmr(
        self, center: tuple[float, float, float], heading_deg: float, priority: tuple[int, ...]
    ) -> tuple[Stmr, tuple[Landmark, ...]]:
        """The STMR window and the landmark instances, both of the same state of the map."""
        with self._map_lock:
            stmr = self.mapping.map.stmr(
                center,
                heading_deg=heading_deg,
                cells=self.config.mapping.stmr_cells,
                cell_m=self.config.mapping.stmr_cell_m,
                orientation=self.config.mapping.orientation,
                priority_labels=priority,
                height_layer=self.config.mapping.height_layer,
            )
            return stmr, tuple(self.mapping.map.instances.landmarks())

    async def _wait_for_map(self, after_seq: int) -> None:
        try:
            await self.mapped.next_after(after_seq, timeout_s=MAP_WAIT_S)
        except TimeoutError:
            log.warning("mission.map_not_updated", waited_s=MAP_WAIT_S)

    async def _ask(self, request: PlanRequest) -> PlanResult:
        try:
            with anyio.fail_after(self.config.planner.step_timeout_s):
                return await self.planner.next_action(request)
        except TimeoutError:
            return PlanResult(None, f"planner timed out after {self.config.planner.step_timeout_s:g} s")

    async def _actions(self) -> AsyncGenerator[Action, ActionOutcome | None]:
        """The planner loop as the runner's action source: it yields each action and is sent back
        how it ended (accepted and flown, rejected by the gate, ...)."""
        assert self.plan is not None
        for step in range(self.config.planner.max_steps):
            await self._wait_for_map(self.mapped.seq)
            s = self.vehicle.state()
            if s.position_ned_m is None or s.yaw_deg is None:
                yield Action(kind="hover")  # the monitor handles stale telemetry
                continue
            request, rec = await self._request(step, s.position_ned_m, s.yaw_deg, s.altitude_above_home_m or 0.0)
            result = await self._ask(request)
            if result.plan is not None and result.plan != self.plan:
                await self._subgoal_changes(self.plan, result.plan)
                self.plan = result.plan
            self._record_step(rec, request, result)
            if result.stop:
                if result.outcome is not None and result.outcome != MissionOutcome.DECLARED_DONE:
                    self._source_end = result.outcome
                    await self._state_change(str(result.outcome), result.reason, step=step)
                    return
                self._source_end = MissionOutcome.DECLARED_DONE
                await self._state_change("declared done", "the planner declared the instruction done", step=step)
                return
            if result.action is None:
                self.runner.planner_failed(self._now())
                self._history.append(HistoryEntry(step, "none", Verdict.NO_ACTION, result.reason, s.position_ned_m))
                yield Action(kind="hover")  # lets the runner check failsafes; the escalation may end here
                await anyio.sleep(RETRY_AFTER_FAILURE_S)
                continue
            self.runner.planner_ok()
            outcome = yield result.action
            self._action_ended(rec, result.action, outcome)
        await self._state_change("step limit", max_steps=self.config.planner.max_steps)

    async def _request(
        self, step: int, position_ned_m: tuple[float, float, float], yaw_deg: float, altitude_m: float
    ) -> tuple[PlanRequest, StepRecord]:
        """Build the STMR at the vehicle's pose (recorded at once) and the planner's request; the step
        record so far holds the pose and the times up to the question."""
        assert self.plan is not None
        frame_t = self.mapped.peek()  # the newest frame in the map this STMR is made from
        mapped_t = self.mapped.t_s  # when that frame went into the map
        priority = self.plan.current_labels()
        stmr, landmarks = await run_sync(self._stmr, position_ned_m, yaw_deg, priority)
        stmr_t = self._now()
        # Recorded before anything else can run on the loop: every frame recorded so far is in
        # this STMR and none after it, which is what replay reproduces.
        self._record("/stmr", stmr_payload(stmr, step=step, priority_labels=priority))
        request = PlanRequest(
            self.plan,
            stmr,
            position_ned_m,
            yaw_deg,
            altitude_m,
            step,
            tuple(self._history[-self.config.planner.history_len :]) if self.config.planner.history_len else (),
            self.bounds,
            landmarks,
        )
        rec = StepRecord(
            step,
            self.planner.name,
            None,
            Verdict.PENDING,
            "",
            position_ned_m=tuple(round(v, 2) for v in position_ned_m),  # type: ignore[arg-type]
            heading_deg=round(yaw_deg, 1),
            frame_t_s=frame_t,
            planned_t_s=self._now(),
            mapped_t_s=mapped_t,
            stmr_t_s=stmr_t,
        )
        return request, rec

    def _record_step(self, rec: StepRecord, request: PlanRequest, result: PlanResult) -> None:
        """Complete the step record with the planner's answer; keep it and record the reply."""
        assert self.plan is not None
        rec.action = str(result.action) if result.action else None
        rec.verdict = Verdict.STOP if result.stop else (Verdict.NO_ACTION if result.action is None else Verdict.PENDING)
        rec.reason, rec.thought = result.reason, result.thought
        rec.subgoals = [sg.status for sg in self.plan.subgoals]
        rec.latency_s = round(result.latency_s, 3)
        rec.tokens = result.tokens_in + result.tokens_out
        rec.stmr_text = request.stmr.text if rec.step % 5 == 0 or result.stop else ""
        rec.decided_t_s = self._now()
        self.result.steps.append(rec)
        self._record(
            "/planner/reply",
            {
                "step": rec.step,
                "planner": self.planner.name,
                "prompt_version": result.prompt_version,
                "prompt": result.prompt,
                "raw_reply": result.raw_reply,
                "action": rec.action,
                "reason": result.reason,
                "thought": result.thought,
                "latency_s": result.latency_s,
                # What the planner was given besides the STMR: replay asks a planner again with it.
                "request": {
                    "statuses": [sg.status for sg in request.plan.subgoals],
                    "position_ned_m": list(request.position_ned_m),
                    "heading_deg": request.heading_deg,
                    "altitude_m": request.altitude_m,
                    "history": [asdict(h) for h in request.history],
                },
            },
        )
        log.info("mission.step", step=rec.step, action=rec.action, reason=result.reason, statuses=rec.subgoals)

    def _action_ended(self, rec: StepRecord, action: Action, outcome: ActionOutcome | None) -> None:
        """The runner's verdict on the step's action goes into its record and the history."""
        rec.verdict = outcome.verdict if outcome else Verdict.ACCEPTED
        if outcome is not None and outcome.verdict != Verdict.ACCEPTED:
            rec.reason = f"{rec.reason}; {outcome.reason}"
        why = outcome.reason if outcome else ""
        after = self.vehicle.state()
        self._history.append(HistoryEntry(rec.step, str(action), rec.verdict, why, after.position_ned_m, after.yaw_deg))

    async def _subgoal_changes(self, old: MissionPlan, new: MissionPlan) -> None:
        for i, (a, b) in enumerate(zip(old.subgoals, new.subgoals, strict=False)):
            if a.status != b.status:
                await self._state_change(
                    "subgoal", f"sub-goal {i + 1} {b.status}: {b.description}", index=i, status=b.status
                )

"""The composition root for missions: :func:`build_mission` builds every part from the config,
:func:`run_mission` runs the mission's states around it.

The one place that chooses implementations for ``flight-app run``, ``sim`` and ``eval``: frame
source (RealSense, recording, simulated camera), perceptor, planner, mapping, and through
:mod:`flight_app.flight.bringup` the flight parts (gate, fence, monitor, runner) and the recorder.
The mission's states before the pipeline: pre-flight checks (a FAIL refuses the flight), operator
authorization, then :class:`~flight_app.mission.runtime.Mission` (arm -> take-off -> offboard ->
sub-goal loop -> end).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
from collections.abc import Callable
from contextlib import AsyncExitStack
from dataclasses import dataclass, field
from typing import Any

from flight_app.clock import Clock, current_clock
from flight_app.compute import ComputeProcess, realtime_priority, warm_up
from flight_app.config import AppConfig
from flight_app.flight import bringup
from flight_app.flight.preflight import CheckReport, run_checks, settled_state
from flight_app.flight.runner import FlightRunner
from flight_app.logs import get_logger
from flight_app.mapping.geometry import CameraMount, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.mapping.semantic_map import SemanticMap
from flight_app.mission.notify import sd_notify
from flight_app.mission.runtime import Mission, MissionResult
from flight_app.outcomes import MissionOutcome
from flight_app.perception.ground_truth import NOISE_PROFILES, GroundTruthNoise
from flight_app.perception.in_child import ProcessPerceptor
from flight_app.perception.matching import make_matcher
from flight_app.perception.types import PerceptionError, Perceptor
from flight_app.planning.types import Planner
from flight_app.recording.writer import FlightRecorder
from flight_app.safety.geofence import AppFence
from flight_app.sim.world import CLASSES, DepthNoise, World
from flight_app.sources.frames import FrameSource
from flight_app.threads import run_sync
from flight_app.vehicle.base import Vehicle

log = get_logger("app")

_GROUND_STATE_MAX_AGE_S = 3.0  # armed rides on the 1 Hz heartbeat, landed state on EXTENDED_SYS_STATE


@dataclass
class MissionRun:
    """What :func:`run_mission` gives its callers: the result, the pre-flight check and, when the
    mission flew, the map it made, the fence it was held to and when each setpoint went out (on the
    mission clock)."""

    result: MissionResult
    checks: CheckReport
    semantic_map: SemanticMap | None = None
    fence: AppFence | None = None
    setpoint_times_s: list[float] = field(default_factory=list)


def camera_mount(config: AppConfig) -> CameraMount:
    m = config.camera.mount
    return CameraMount((m.offset_forward_m, m.offset_right_m, m.offset_down_m), m.yaw_deg, m.pitch_deg, m.roll_deg)


def mapping_pipeline(config: AppConfig) -> MappingPipeline:
    params = MappingParams(
        voxel_m=config.mapping.voxel_m,
        min_range_m=config.camera.depth_min_m,
        max_range_m=config.camera.depth_max_m,
        decimation=mapping_decimation(config),
    )
    return MappingPipeline(params, camera_mount(config))


def mapping_decimation(config: AppConfig) -> int:
    """``camera.decimation``, else 2 for frames 640 px wide or more and voxels of 0.5 m and more: a
    640 x 480 frame puts 13-25 points into each 1 m voxel, so every other pixel in each direction
    gives the same map (bench mapping prints the speed-up and the share of STMR cells unchanged);
    else every pixel (the simulator's 320 x 240)."""
    if config.camera.decimation is not None:
        return config.camera.decimation
    return 2 if config.mapping.voxel_m >= 0.5 and config.camera.width_px >= 640 else 1


def sim_sensor_noise(config: AppConfig) -> GroundTruthNoise:
    """The noise profile ``perception.noise`` names, whose pose, yaw and depth parts the simulated
    camera applies (with any perception backend: they are the sensors', not the detector's)."""
    return NOISE_PROFILES[config.perception.noise]


def build_perceptor(config: AppConfig, world: World | None = None) -> Perceptor:
    p = config.perception
    matcher = make_matcher(p.matcher, p.match_threshold)
    if p.backend == "ground_truth":
        if world is None:
            raise PerceptionError("perception backend 'ground_truth' works only with the simulated camera")
        from flight_app.perception.ground_truth import GroundTruthPerceptor

        classes = {i: CLASSES[c] for i, c in world.instance_class.items()}
        return GroundTruthPerceptor(classes, matcher=matcher, noise=NOISE_PROFILES[p.noise], seed=world.seed)
    from flight_app.perception.onnx_models import OnnxPerceptor

    def local() -> OnnxPerceptor:
        return OnnxPerceptor(
            p.manifest,
            providers=p.providers,
            trt_cache_dir=p.tensorrt_cache_dir,
            box_threshold=p.box_threshold,
            text_threshold=p.text_threshold,
            box_mask_fraction=p.box_mask_fraction,
        )

    if p.backend == "onnx":
        return local()
    from flight_app.perception.remote import RemotePerceptor

    assert p.remote_url is not None  # the config requires it for 'remote'
    return RemotePerceptor(
        p.remote_url,
        model=p.remote_model,
        timeout_s=p.remote_timeout_s,
        retries=p.remote_retries,
        fallback=local() if p.fallback_to_local else None,
        matcher=matcher,
    )


def build_planner(config: AppConfig, *, seed: int = 0) -> tuple[Planner, Callable[[], Any] | None]:
    """The planner and, for the LLM, the coroutine function that closes its client. ``seed`` (the
    world's) is mixed with ``planner.seed`` for the random baselines."""
    seed = config.planner.seed * 100_003 + seed
    kind = config.planner.kind
    if kind == "heuristic":
        from flight_app.planning.heuristic import HeuristicPlanner

        return HeuristicPlanner(), None
    if kind == "random":
        from flight_app.planning.baselines import RandomPlanner

        return RandomPlanner(seed=seed), None
    if kind == "sampling":
        from flight_app.planning.baselines import SamplingPlanner

        return SamplingPlanner(seed=seed), None
    if kind == "rules":
        from flight_app.planning.executor import RulesPlanner

        return RulesPlanner(), None
    if kind == "llm":
        from flight_app.planning.llm_client import ChatClient
        from flight_app.planning.llm_planner import LlmPlanner

        client = ChatClient(config.planner.llm)
        cfg = config.planner
        planner = LlmPlanner(
            client,
            spatial_format=cfg.spatial_format,
            status_updates=cfg.status_updates,
            prompt_order=cfg.prompt_order,
            map_encoding=cfg.map_encoding,
            history_window=cfg.history_len,
        )
        return planner, client.aclose
    if kind == "oracle":
        raise ValueError("planner 'oracle' flies an episode's own route program: only `flight-app eval` has one")
    raise ValueError(f"planner {kind!r} cannot fly a mission (scripted plans are for `flight-app fly`)")


def build_source(
    config: AppConfig,
    vehicle: Vehicle,
    world: World | None = None,
    *,
    seed: int = 0,
    clock: Clock | None = None,
    colour: bool = True,
) -> FrameSource:
    """The configured camera; the simulated one renders ``colour`` only when something reads it."""
    cam = config.camera
    if cam.source == "sim":
        if world is None:
            raise ValueError("camera source 'sim' needs the simulated world")
        from flight_app.sim.camera import PoseError, SimCamera, d435_like_intrinsics

        def pose_now() -> Pose | None:
            s = vehicle.state()
            if s.position_ned_m is None or s.attitude_q_wxyz is None:
                return None
            return Pose.from_quaternion(s.position_ned_m, s.attitude_q_wxyz)

        sensors = sim_sensor_noise(config)
        pose_error = None
        if sensors.pose_drift_m or sensors.yaw_error_deg:
            pose_error = PoseError(
                sensors.pose_drift_m,
                sensors.yaw_error_deg,
                position_tau_s=sensors.pose_drift_tau_s,
                yaw_tau_s=sensors.yaw_error_tau_s,
                seed=seed,
            )
        # D435-like error (sigma = k z^2) scaled so that it reaches the D435's error at its 20 m
        # limit only at this camera's range: the simulated camera sees farther, not worse; a noise
        # profile scales it.
        k_per_m = 0.004 * (20.0 / max(cam.depth_max_m, 20.0)) ** 2 * sensors.depth_error_scale
        return SimCamera(
            world,
            pose_now,
            intrinsics=d435_like_intrinsics(cam.width_px, cam.height_px),
            mount=camera_mount(config),
            fps=cam.sim_fps,
            noise=DepthNoise(k_per_m=k_per_m, max_range_m=cam.depth_max_m),
            timeout_s=cam.frame_timeout_s,
            seed=seed,
            clock=clock,
            colour=colour,
            pose_error=pose_error,
        )
    from flight_app.sources.realsense import RealSenseCamera, RealSensePlayback

    if cam.source == "playback":
        assert cam.playback_file is not None
        return RealSensePlayback(cam.playback_file, real_time=cam.playback_real_time, timeout_s=cam.frame_timeout_s)
    return RealSenseCamera(cam)


@dataclass
class MissionParts:
    """What a caller may hand a mission instead of having it built from the config: the simulated
    ``world`` (for the simulated camera and ground-truth perception), a ``planner``, ``perceptor``,
    ``mapping`` pipeline or ``recorder``; ``on_state`` hears each mission state; ``seed`` seeds the
    simulated camera and the planner; ``wrap_source`` wraps the configured frame source (fault
    injection in tests)."""

    world: World | None = None
    planner: Planner | None = None
    perceptor: Perceptor | None = None
    mapping: MappingPipeline | None = None
    recorder: FlightRecorder | None = None
    on_state: Callable[[str], None] | None = None
    seed: int = 0
    wrap_source: Callable[[FrameSource], FrameSource] | None = None


async def run_mission(
    config: AppConfig,
    vehicle: Vehicle,
    instruction: str,
    parts: MissionParts | None = None,
    *,
    authorize: Callable[[CheckReport], bool] | None = None,
) -> MissionRun:
    """Pre-flight checks, authorization, then the mission on a connected ``vehicle``; what ``parts``
    does not give is built from ``config``.

    A vehicle already armed or flying is only observed; a FAIL in the check, a refused authorization
    or a camera that delivers no frame flies nothing. READY=1 goes to systemd once the camera has
    delivered (vehicle link and config are up by then)."""
    parts = parts or MissionParts()
    refused = await _not_ready(config, vehicle, instruction)
    if refused is not None:
        return MissionRun(refused, CheckReport([]))
    result = MissionResult(instruction)
    report = await run_checks(config, vehicle)
    if not report.passed:
        result.outcome = MissionOutcome.REFUSED
        result.detail = "pre-flight check failed: " + "; ".join(i.name for i in report.items if i.status == "FAIL")
        return MissionRun(result, report)
    if authorize is not None and not authorize(report):
        result.outcome, result.detail = MissionOutcome.REFUSED, "the operator did not authorize the flight"
        return MissionRun(result, report)
    async with AsyncExitStack() as stack:
        mission, runner = await build_mission(config, vehicle, instruction, stack, parts)
        bringup.on_signals(runner.request_stop)
        try:
            result = await mission.run()
        finally:
            sd_notify("STOPPING=1")
    return MissionRun(result, report, mission.mapping.map, runner.fence, list(runner.send_times))


async def _not_ready(config: AppConfig, vehicle: Vehicle, instruction: str) -> MissionResult | None:
    """An observe-only result when the vehicle must not be flown from here (None: it may)."""
    state = await settled_state(vehicle, timeout_s=config.vehicle.connect_timeout_s)
    if not state.ground_state_known:
        # Without armed / landed telemetry "disarmed on the ground" is only a default: never act on it.
        why = "no armed / landed state from the vehicle yet: observe only, nothing sent"
        log.warning("mission.ground_state_unknown")
    elif state.armed or state.in_air:
        # A restart (crash, watchdog, power blip) must never take over a flying vehicle.
        why = "the vehicle is already armed or in the air: observe only, nothing sent"
        log.warning("mission.observe_only", armed=state.armed, in_air=state.in_air)
    else:
        return None
    await vehicle.status_text(f"flight-app: {why}", "warning")
    return MissionResult(instruction, outcome=MissionOutcome.OBSERVE_ONLY, detail=why)


async def build_mission(
    config: AppConfig, vehicle: Vehicle, instruction: str, stack: AsyncExitStack, parts: MissionParts
) -> tuple[Mission, FlightRunner]:
    """Every part of a mission from ``config``: the runner (gate, fence, monitor, on the running
    loop's clock), planner, perceptor, frame source, mapping; ``parts`` given are used as they are.
    What must be closed afterwards (the LLM client, the models, the compute processes) goes on
    ``stack``. Returns the mission and its runner (whose setpoint send times the caller reports)."""
    planner = parts.planner
    if planner is None:
        planner, close = build_planner(config, seed=parts.seed)
        if close is not None:
            stack.push_async_callback(close)
    runner = await bringup.build_runner(
        config, vehicle, camera_required=True, recorder=parts.recorder, on_progress=parts.on_state
    )
    rt = config.runtime
    loop_priority = stack.enter_context(realtime_priority(rt.realtime_priority))
    mapping_process, perceptor = await _compute(config, parts, stack)
    # The ground-truth perceptor reads the simulator's instances; a recording, a model, a ground
    # station or a perceptor or source handed in may read the colour image.
    colour = not (
        config.perception.backend == "ground_truth"
        and parts.perceptor is None
        and parts.recorder is None
        and parts.wrap_source is None
    )
    source = build_source(config, vehicle, parts.world, seed=parts.seed, clock=runner.clock, colour=colour)
    mission = Mission(
        vehicle=vehicle,
        runner=runner,
        source=parts.wrap_source(source) if parts.wrap_source else source,
        perceptor=perceptor,
        planner=planner,
        mapping=parts.mapping or mapping_pipeline(config),
        mount=camera_mount(config),
        instruction=instruction,
        config=config,
        recorder=parts.recorder,
        on_state=parts.on_state,
        mapping_process=mapping_process,
    )
    mission.result.runtime = {"compute": rt.compute, "loop_priority": loop_priority}
    return mission, runner


async def _compute(
    config: AppConfig, parts: MissionParts, stack: AsyncExitStack
) -> tuple[ComputeProcess | None, Perceptor]:
    """The mapping process (``runtime.compute = "process"``) and the perceptor, in its own process
    when there is one for it; both closed by ``stack``."""
    rt = config.runtime
    perceptor = parts.perceptor
    mapping_process = perception_process = None
    if rt.compute == "process":
        mapping_process = ComputeProcess("mapping", nice=rt.compute_nice)
        stack.callback(mapping_process.close)
        # A remote perceptor only waits on the ground station: it stays in this process.
        if perceptor is None and config.perception.backend != "remote":
            perception_process = ComputeProcess("perception", nice=rt.compute_nice)
            stack.callback(perception_process.close)
            await run_sync(perception_process.start)  # its interpreter starts while the mapping one warms up
        child = await run_sync(mapping_process.call, warm_up, "flight_app.mission.runtime")
        log.info("mission.compute_process", process="mapping", **child)
    if perceptor is None:
        # Loading models (and a first TensorRT engine build) takes seconds to minutes: not on the loop.
        if perception_process is not None:
            factory = functools.partial(build_perceptor, config, parts.world)
            perceptor = await run_sync(ProcessPerceptor, perception_process, factory)
            log.info("mission.compute_process", process="perception", **perceptor.describe()["process"])
        else:
            perceptor = await run_sync(build_perceptor, config, parts.world)
        close_perceptor = getattr(perceptor, "close", None)
        if close_perceptor is not None:
            stack.callback(close_perceptor)
    return mapping_process, perceptor


async def observe(
    config: AppConfig,
    vehicle: Vehicle,
    recorder: Any = None,
    *,
    poll_s: float = 0.5,
    stop: asyncio.Event | None = None,
) -> str:
    """Observe only: no instruction (or a restart in the air). Sends nothing to the vehicle; logs
    and records its state until fresh telemetry shows it on the ground and disarmed, or until
    SIGTERM (or ``stop``). Without fresh armed / landed telemetry it never assumes the ground."""
    from flight_app.flight.runner import telemetry_payload
    from flight_app.mission.notify import watchdog_interval_s

    stop = stop or asyncio.Event()
    clock = current_clock()
    bringup.on_signals(lambda reason: stop.set())
    sd_notify("READY=1", "STATUS=observe only: no authorized instruction")
    await vehicle.status_text("flight-app: observe only (no authorized instruction)", "warning")
    last_mode = ""
    interval = watchdog_interval_s()
    said_unknown = False
    while not stop.is_set():
        s = vehicle.state()
        now = clock.monotonic()  # the clock the vehicle stamps its streams with
        if s.flight_mode != last_mode:
            log.info("observe.mode", mode=s.flight_mode, armed=s.armed, in_air=s.in_air)
            last_mode = s.flight_mode
        if recorder is not None:
            recorder.record("/vehicle/telemetry", now, telemetry_payload(s))
        known = s.connected and max(s.age_s(now, "armed"), s.age_s(now, "landed")) < _GROUND_STATE_MAX_AGE_S
        if known and not s.armed and s.on_ground:
            return "vehicle on the ground and disarmed"
        if not known and not said_unknown:
            said_unknown = True
            log.warning("observe.ground_state_unknown", hint="no fresh armed / landed telemetry: still observing")
        if interval is not None:
            sd_notify("WATCHDOG=1")
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(stop.wait(), poll_s)
    return "stopped by signal"

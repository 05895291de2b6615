"""`flight-app sim`: a whole mission in the built-in world, needing nothing outside the repository.

The vehicle (the built-in simulated PX4 over real MAVLink on a loopback UDP port, the in-process
kinematic vehicle, or an external autopilot such as PX4 SITL) flies; the simulated camera renders
the world from the pose the vehicle reports; the ground-truth perceptor, the heuristic planner (or
any other) and the whole safety layer run as in a real flight. Afterwards the flight is scored
against the scenario's reference path (NE, SR, OSR, nDTW, SDTW) and a report (PNG + Markdown) and
the MCAP recording land in ``out_dir``.
"""

from __future__ import annotations

import datetime
import functools
import math
import random
import socket
from collections.abc import AsyncIterator, Callable, Mapping
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import structlog

from flight_app import __version__
from flight_app.clock import current_clock
from flight_app.config import AppConfig
from flight_app.flight import bringup
from flight_app.flight.preflight import apply_profile, settled_state
from flight_app.logs import get_logger
from flight_app.mapping.quality import MapQuality, map_quality
from flight_app.mapping.semantic_map import SemanticMap
from flight_app.mission.app import MissionParts, MissionRun, run_mission
from flight_app.mission.report import write_report
from flight_app.mission.runtime import MissionResult
from flight_app.outcomes import MissionOutcome
from flight_app.recording.writer import RecorderReport
from flight_app.sim.kinematic import KinematicVehicle
from flight_app.sim.px4 import GcsHeartbeat, SimPx4
from flight_app.sim.scenario import Scenario, builtin_scenario, widen_fence
from flight_app.sim.world import World, generate_world, referent_objects
from flight_app.threads import run_sync
from flight_app.vehicle.base import Vehicle

log = get_logger("sim")


@dataclass
class SimOutcome:
    scenario: Scenario
    mission: MissionResult
    metrics: dict[str, Any] = field(default_factory=dict)
    recording: str | None = None
    recorder: RecorderReport | None = None  # messages written and dropped
    report_md: str | None = None
    report_png: str | None = None
    checks: list[dict[str, str]] = field(default_factory=list)
    setpoint_send_times: list[float] = field(default_factory=list)  # the runner's, on the mission clock
    duration_s: float = 0.0  # from connecting to the end of the mission, on the mission clock
    map_quality: MapQuality | None = None  # the landmark map against the world

    @property
    def outcome(self) -> MissionOutcome:
        """The mission's outcome with the planner's claim judged against the known goal: DECLARED_DONE
        becomes GOAL_REACHED only when the flight ended within the success radius (SR 1)."""
        if self.mission.outcome != MissionOutcome.DECLARED_DONE:
            return self.mission.outcome
        return MissionOutcome.GOAL_REACHED if self.metrics.get("sr") == 1 else MissionOutcome.DONE_OFF_GOAL

    @property
    def detail(self) -> str:
        if self.outcome == MissionOutcome.DONE_OFF_GOAL and "ne_m" in self.metrics:
            return f"planner declared done {self.metrics['ne_m']:.1f} m from the goal"
        return self.mission.detail

    @property
    def ok(self) -> bool:
        """The goal reached (the planner stopped within the success radius) inside the fence."""
        return self.outcome == MissionOutcome.GOAL_REACHED and self.mission.fence_violations == 0

    def as_dict(self) -> dict[str, Any]:
        m = self.mission
        return {
            "scenario": self.scenario.name,
            "instruction": self.scenario.instruction,
            "planner": m.steps[0].planner if m.steps else None,
            "outcome": self.outcome,
            "detail": self.detail,
            **self.metrics,
            "steps": len(m.steps),
            "actions": [s.action for s in m.steps],
            "fence_violations": m.fence_violations,
            "failsafes": m.flight.failsafes,
            "subgoals": m.plan,
            "landed": m.flight.landed,
            "camera": m.camera,
            "perception": m.perception,
            "max_loop_stall_ms": m.max_loop_stall_ms,
            "recording": self.recording,
            "report": self.report_md,
            "report_png": self.report_png,
        }


_PORT_PICKER = random.Random()  # seeded from the OS, not from tests' seeds: two runs pick apart
_LOWEST_PORT = 15000  # above MAVLink's well-known ports (14540, 14550, 14280, 14580)


def _ephemeral_ports() -> range:
    """The kernel's ephemeral range (where every bind to port 0 lands); Linux's default if unknown."""
    try:
        low, high = (int(v) for v in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    except (OSError, ValueError):
        low, high = 32768, 60999
    return range(low, high + 1)


def free_udp_port() -> int:
    """A loopback UDP port that is free now, for a listener to bind a moment later.

    It is chosen below the kernel's ephemeral range: a port handed out by ``bind(port 0)`` and
    released at once can be handed to the next socket bound to port 0 (the simulated PX4's own
    sending socket, the ground station's, any other program's) before the listener binds it.
    """
    outside = range(_LOWEST_PORT, _ephemeral_ports().start)
    for _ in range(64 if len(outside) > 1000 else 0):  # else the kernel's port 0 (a rare setup)
        port = _PORT_PICKER.choice(outside)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sim_config(
    base: AppConfig,
    scenario: Scenario,
    *,
    vehicle_url: str,
    planner: str | None = None,
    out_dir: Path,
    widen: bool = True,
    camera_px: tuple[int, int] = (320, 240),
) -> AppConfig:
    """``base`` with what the simulated mission needs: simulated camera (``camera_px`` width, height)
    and ground truth (unless ``base`` offloads perception to a ground station: then the station sees
    the simulated camera's images, a rehearsal of the link), the scenario's altitude, recordings in
    ``out_dir`` and, with ``widen`` (the built-in simulated PX4 only: nothing widened is ever written
    to an external vehicle), a fence that holds the scenario."""
    data = base.model_dump()
    data["vehicle"].update(url=vehicle_url, takeoff_altitude_m=scenario.altitude_m)
    # The simulated camera renders at 320 x 240 by default (5-8 ms a frame) and sees depth to 60 m.
    data["camera"].update(source="sim", width_px=camera_px[0], height_px=camera_px[1], depth_max_m=60.0)
    if data["perception"]["backend"] != "remote":
        data["perception"].update(backend="ground_truth")
    gf = data["safety"]["geofence"]
    if widen:
        widen_fence(gf, scenario)
        # PX4's own cylinder (round home, which arming sets at the start) stays outside the app
        # fence (round the local origin) by the configured margin (the profile says so).
        params = data["px4_profile"]["params"]
        off_origin_m = math.hypot(scenario.start_ned_m[0], scenario.start_ned_m[1])
        params["GF_MAX_HOR_DIST"] = max(
            float(params.get("GF_MAX_HOR_DIST", 0.0)),
            gf["max_distance_from_home_m"] + gf["px4_fence_margin_m"] + 10.0 + off_origin_m,
        )
        params["GF_MAX_VER_DIST"] = max(float(params.get("GF_MAX_VER_DIST", 0.0)), gf["ceiling_m"] + 10.0)
    data["recorder"].update(directory=out_dir)
    if planner is not None:
        data["planner"]["kind"] = planner
    return AppConfig.model_validate(data)


@asynccontextmanager
async def simulated_autopilot(
    vehicle: str,
    scenario: Scenario,
    base: AppConfig,
    *,
    px4_params: Mapping[str, float] | None = None,
    on_simulator: Callable[[Any], None] | None = None,
) -> AsyncIterator[tuple[KinematicVehicle | None, str]]:
    """Start the autopilot ``vehicle`` names, standing at the scenario's start position and heading:
    ``"kinematic"`` (in process, on the running loop's clock), ``"mavlink"`` (the simulated PX4 on a
    loopback UDP port, with a simulated ground station's heartbeat) or anything else (an autopilot's
    URL, started by someone else, and brought to the start by the caller). Yields the in-process
    vehicle (or None) and the URL to connect to; stops what it started. ``on_simulator`` gets the
    simulator (for fault injection) once it runs."""
    start_ne = (scenario.start_ned_m[0], scenario.start_ned_m[1])
    if vehicle == "kinematic":
        kinematic = KinematicVehicle(
            current_clock(), params=dict(px4_params or {}), yaw_deg=scenario.start_yaw_deg, start_ne_m=start_ne
        )
        if on_simulator is not None:
            on_simulator(kinematic)
        yield kinematic, base.vehicle.url
        return
    if vehicle != "mavlink":
        yield None, vehicle
        return
    port = free_udp_port()
    px4 = SimPx4(
        f"udpout://127.0.0.1:{port}", params=px4_params, yaw_deg=scenario.start_yaw_deg, start_ne_m=start_ne
    ).start()
    # The simulated ground station: with the approved profile (NAV_DLL_ACT) PX4 arms only with one.
    gcs = GcsHeartbeat(px4.port).start()
    try:
        if on_simulator is not None:
            on_simulator(px4)
        yield None, f"udpin://127.0.0.1:{port}"
    finally:
        gcs.stop()
        px4.stop()


async def simulate_mission(
    base: AppConfig,
    *,
    seed: int = 0,
    scenario: Scenario | None = None,
    planner: str | None = None,
    parts: MissionParts | None = None,
    vehicle: str = "mavlink",
    px4_params: Mapping[str, float] | None = None,
    on_simulator: Callable[[Any], None] | None = None,
    apply_to_external: bool = False,
    out_dir: Path = Path("sim-out"),
    report: bool = True,
    camera_px: tuple[int, int] = (320, 240),
) -> SimOutcome:
    """Fly the built-in scenario ``seed`` (or ``scenario``, e.g. an evaluation episode, in its
    world) with ``vehicle`` (see :func:`simulated_autopilot`; the kinematic vehicle flies under
    :func:`flight_app.clock.run_virtual` in virtual time). ``planner`` names the configured kind;
    ``parts`` may hand in a planner object, a mapping pipeline, ``on_state`` and ``wrap_source``
    (the world, the recorder and the seed are the simulation's own). ``px4_params`` go to the
    simulated autopilot (tests use a fast airframe); ``on_simulator`` gets it for fault injection. A
    simulated autopilot gets the approved profile and the (widened) fence; an external one gets
    ``base``'s own profile and fence only with ``apply_to_external`` (an evaluation's episodes), and
    nothing widened ever. ``report``: write the Markdown / PNG report; ``camera_px``: the simulated
    camera's width, height."""
    if scenario is None:
        scenario = await run_sync(builtin_scenario, seed)
    world = await run_sync(generate_world, scenario.seed)
    simulated = vehicle in ("kinematic", "mavlink")
    started = datetime.datetime.now(datetime.timezone.utc)
    clock = current_clock()
    t0 = clock.monotonic()
    run: MissionRun | None = None
    recorder = None
    try:
        async with AsyncExitStack() as stack:
            kinematic, url = await stack.enter_async_context(
                simulated_autopilot(vehicle, scenario, base, px4_params=px4_params, on_simulator=on_simulator)
            )
            config = sim_config(
                base, scenario, vehicle_url=url, planner=planner, out_dir=out_dir, widen=simulated, camera_px=camera_px
            )
            recorder = bringup.new_recorder(config, out_dir)
            autopilot: Vehicle
            if kinematic is not None:
                autopilot = kinematic
            else:
                autopilot = await stack.enter_async_context(bringup.connected(config))
            if simulated or apply_to_external:
                await _give_profile(config, autopilot)
            given = parts or MissionParts()
            mission_parts = replace(given, world=world, recorder=recorder, seed=scenario.seed)
            run = await run_mission(config, autopilot, scenario.instruction, mission_parts)
    finally:
        recording = await bringup.close_recorder(recorder)
    assert run is not None  # run_mission returned (an exception would have left above)
    outcome = SimOutcome(
        scenario,
        run.result,
        metrics=scenario.score(run.result.path_ned_m, steps=len(run.result.steps), step_cap=config.planner.max_steps),
        recording=recording,
        recorder=recorder.report if recorder is not None else None,
        checks=[{"name": i.name, "status": i.status, "detail": i.detail} for i in run.checks.items],
        setpoint_send_times=run.setpoint_times_s,
        duration_s=clock.monotonic() - t0,
        map_quality=None if run.semantic_map is None else await run_sync(judge_map, run.semantic_map, world),
    )
    if report:
        await _write_report(outcome, run, config, out_dir, started)
    return outcome


#: An object counts as seen when this share of the ground under it is in the map; a landmark's
#: cell this far outside an object's box still counts as on it.
SEEN_SHARE = 0.25
JUDGE_SLACK_M = 2.0


def judge_map(semantic_map: SemanticMap, world: World) -> MapQuality:
    """The map's confirmed landmarks against the world's nameable objects (buildings, the tower,
    parking lots, the pond: :func:`~flight_app.sim.world.referent_objects`), each point judged by
    what stands there (an object's box, else the ground region under it, else an object's box
    grown by ``JUDGE_SLACK_M`` for pose and depth error)."""
    objects = referent_objects(world)
    captions = {o.instance_id: o.caption for o in objects}
    boxes = np.array([(*o.north, *o.east) for o in world.objects if o.instance_id in captions], np.float64)
    box_keys = np.array([o.instance_id for o in world.objects if o.instance_id in captions], np.int64)

    def what_is_at(points: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
        n, e = points[:, 0:1], points[:, 1:2]
        out = np.zeros(points.shape[0], np.int64)
        if box_keys.size:
            for slack in (JUDGE_SLACK_M, 0.0):  # the exact box last, so it wins
                inside = (n >= boxes[:, 0] - slack) & (n <= boxes[:, 1] + slack)
                inside &= (e >= boxes[:, 2] - slack) & (e <= boxes[:, 3] + slack)
                hit = inside.any(axis=1)
                if slack:
                    ground = world.ground_at(points[:, 0], points[:, 1])[1]
                    out = np.where(np.isin(ground, list(captions)), ground, 0)
                    out = np.where(hit & (out == 0), box_keys[inside.argmax(axis=1)], out)
                else:
                    out = np.where(hit, box_keys[inside.argmax(axis=1)], out)
        return out

    observed = {o.instance_id for o in objects if semantic_map.seen_share((*o.north, *o.east)) >= SEEN_SHARE}
    vocabulary = list(semantic_map.label_names.values())
    return map_quality(semantic_map.instances.landmarks(), what_is_at, captions, observed, vocabulary)


async def _give_profile(config: AppConfig, autopilot: Vehicle) -> None:
    """The approved profile and fence, to an autopilot on the ground (one already flying is left alone)."""
    state = await settled_state(autopilot, timeout_s=config.vehicle.connect_timeout_s)
    if not (state.armed or state.in_air):
        for line in await apply_profile(config, autopilot):
            log.info("sim.profile", applied=line)


async def _write_report(
    outcome: SimOutcome, run: MissionRun, config: AppConfig, out_dir: Path, started: datetime.datetime
) -> None:
    """The Markdown / PNG report of one simulated flight, its paths in ``outcome``."""
    recording = outcome.recording
    about = {
        "flight": str(structlog.contextvars.get_contextvars().get("flight_id", "-")),
        "recording": Path(recording).name if recording else "none",
        "planner": config.planner.kind,
        "version": __version__,
        "date": started.strftime("%Y-%m-%d %H:%M UTC"),
        "duration": f"{outcome.duration_s:.0f} s",
    }
    md, png = await run_sync(
        functools.partial(
            write_report,
            out_dir,
            scenario=outcome.scenario,
            result=run.result,
            metrics=outcome.metrics,
            semantic_map=run.semantic_map,
            fence=run.fence,
            about=about,
            judged=(outcome.outcome, outcome.detail),
        )
    )
    outcome.report_md, outcome.report_png = str(md), str(png)

"""The flight parts from the config: the MAVSDK vehicle link, gate, fence, monitor, runner and
recorder, for the flight commands (`fly`, `safety-check`) and for the mission's composition root
(:mod:`flight_app.mission.app`), which builds on them.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from pathlib import Path

import structlog

from flight_app.clock import current_clock
from flight_app.config import AppConfig
from flight_app.flight.preflight import (
    CheckReport,
    app_fence,
    apply_profile,
    profile_changes,
    run_checks,
    settled_state,
)
from flight_app.flight.runner import FlightRunner, FlightSummary, Recorder
from flight_app.logs import get_logger, new_flight_id
from flight_app.outcomes import FlightOutcome
from flight_app.recording.writer import FlightRecorder
from flight_app.safety.actions import Action
from flight_app.safety.gate import GateLimits, SafetyGate
from flight_app.safety.monitor import Monitor
from flight_app.threads import run_sync
from flight_app.vehicle.base import Vehicle, VehicleError
from flight_app.vehicle.mavsdk_vehicle import MavsdkVehicle

log = get_logger("bringup")


def _use_big_executor() -> None:
    # Every MAVSDK call occupies an executor thread while it waits; the default pool has
    # only cores + 4 threads, which a few timed-out commands would exhaust.
    asyncio.get_running_loop().set_default_executor(ThreadPoolExecutor(max_workers=32, thread_name_prefix="mavsdk"))


@asynccontextmanager
async def connected(config: AppConfig) -> AsyncIterator[MavsdkVehicle]:
    _use_big_executor()
    vehicle = MavsdkVehicle(
        config.vehicle.url,
        connect_timeout_s=config.vehicle.connect_timeout_s,
        command_timeout_s=config.vehicle.command_timeout_s,
    )
    await vehicle.connect()
    try:
        yield vehicle
    finally:
        await vehicle.close()


def on_signals(callback: Callable[[str], None]) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread (tests)
            loop.add_signal_handler(sig, callback, f"{signal.Signals(sig).name} received")


async def build_runner(
    config: AppConfig,
    vehicle: Vehicle,
    *,
    camera_required: bool = False,
    recorder: Recorder | None = None,
    on_progress: Callable[[str], None] | None = None,
    wait_timeout_s: float = 60.0,
) -> FlightRunner:
    """Gate, fence and monitor from the config and the vehicle's home, and the runner over them on
    the running loop's clock (virtual under :func:`flight_app.clock.run_virtual`).
    ``camera_required``: missions that map need frames (the monitor's camera-stale failsafe);
    ``recorder`` gets the runner's decisions; ``on_progress`` hears a climb's or a landing's
    progress; ``wait_timeout_s`` bounds each wait for the vehicle (armed, airborne, landed)."""
    state = await settled_state(vehicle, timeout_s=config.vehicle.connect_timeout_s)
    fence = app_fence(config, state)
    gate = SafetyGate(GateLimits.from_config(config), fence)
    monitor = Monitor(config.failsafe, fence, config.vehicle.telemetry_max_age_s, camera_required=camera_required)
    return FlightRunner(
        vehicle,
        gate,
        monitor,
        takeoff_altitude_m=config.vehicle.takeoff_altitude_m,
        setpoint_rate_hz=config.safety.limits.setpoint_rate_hz,
        telemetry_rate_hz=config.recorder.telemetry_rate_hz,
        end_action=config.failsafe.mission_end,
        wait_timeout_s=wait_timeout_s,
        clock=current_clock(),
        recorder=recorder,
        on_progress=on_progress,
    )


def new_recorder(config: AppConfig, directory: Path | None = None) -> FlightRecorder | None:
    """A started recorder writing ``<directory or recorder.directory>/<flight id>.mcap``, or None when
    the recorder is off."""
    if not config.recorder.enabled:
        return None
    flight_id = structlog.contextvars.get_contextvars().get("flight_id") or new_flight_id()
    recorder = FlightRecorder(
        Path(directory or config.recorder.directory) / f"{flight_id}.mcap",
        image_format=config.recorder.image_format,
        jpeg_quality=config.recorder.jpeg_quality,
        queue_size=config.recorder.queue_size,
        min_free_disk_mb=config.recorder.min_free_disk_mb,
        camera_every_n=config.recorder.camera_every_n,
        depth_every_n=config.recorder.depth_every_n,
        clock=current_clock(),
    )
    recorder.start()
    return recorder


async def close_recorder(recorder: FlightRecorder | None) -> str | None:
    """Flush and close (in a thread); the file's path, or None without a recorder."""
    if recorder is None:
        return None
    report = await run_sync(recorder.stop)
    log.info("recorder.closed", path=report.path, messages=report.messages, dropped=report.dropped)
    return report.path


async def fly_actions(
    config: AppConfig,
    actions: list[Action],
    *,
    skip_checks: bool = False,
    on_report: Callable[[CheckReport], None] | None = None,
) -> FlightSummary:
    """Connect to ``config.vehicle.url`` and :func:`fly_actions_on` it (SIGTERM / SIGINT end it safely)."""
    async with connected(config) as vehicle:
        summary = await fly_actions_on(
            config, vehicle, actions, skip_checks=skip_checks, on_report=on_report, signals=True
        )
    return summary


async def fly_actions_on(
    config: AppConfig,
    vehicle: Vehicle,
    actions: list[Action],
    *,
    skip_checks: bool = False,
    on_report: Callable[[CheckReport], None] | None = None,
    signals: bool = False,
) -> FlightSummary:
    """Run the pre-flight check on ``vehicle`` (a FAIL refuses the flight, as for `run`), build gate /
    monitor / runner, fly the actions, recording the flight to ``<recorder.directory>/<flight
    id>.mcap`` when the recorder is on. ``skip_checks`` flies without the check (bench work on a
    tethered vehicle; logged as an error); ``signals``: SIGTERM / SIGINT request a safe stop."""
    if skip_checks:
        log.error("fly.checks_skipped", hint="the pre-flight check was NOT run: PX4's failsafes are unverified")
    else:
        report = await run_checks(config, vehicle)
        if on_report is not None:
            on_report(report)
        if not report.passed:
            failed = [i.name for i in report.items if i.status == "FAIL"]
            return FlightSummary(outcome=FlightOutcome.REFUSED, detail="pre-flight check failed: " + "; ".join(failed))
    recorder = new_recorder(config)
    try:
        runner = await build_runner(config, vehicle, recorder=recorder)
        if signals:
            on_signals(runner.request_stop)
        summary = await runner.fly(actions)
    finally:
        recording = await close_recorder(recorder)
    summary.recording = recording
    return summary


async def safety_check(
    config: AppConfig, *, apply: bool = False, confirm: Callable[[list[str]], bool] | None = None
) -> tuple[CheckReport, list[str]]:
    """Run the check; with ``apply``, first write the approved profile (after ``confirm``)."""
    _use_big_executor()
    vehicle = MavsdkVehicle(
        config.vehicle.url,
        connect_timeout_s=config.vehicle.connect_timeout_s,
        command_timeout_s=config.vehicle.command_timeout_s,
    )
    try:
        await vehicle.connect()
    except VehicleError as exc:
        return await run_checks(config, None, str(exc)), []
    try:
        done: list[str] = []
        if apply:
            changes = await profile_changes(config, vehicle)
            listing = [f"{name}: {have} -> {want}" for name, have, want in changes] + ["upload the app's PX4 geofence"]
            if confirm is None or confirm(listing):
                done = await apply_profile(config, vehicle)
            else:
                done = ["nothing written (not confirmed)"]
        return await run_checks(config, vehicle), done
    finally:
        await vehicle.close()


def actions_to_start(
    position_ne_m: tuple[float, float],
    yaw_deg: float,
    max_step_m: float,
    *,
    start_ne_m: tuple[float, float] = (0.0, 0.0),
    tolerance_m: float = 2.0,
    final_yaw_deg: float = 0.0,
) -> list[Action]:
    """Turn toward ``start_ne_m`` (local NED), fly there in legal steps, turn to ``final_yaw_deg``,
    land: how an evaluation brings an external autopilot to where an episode starts (the gate
    checks each step)."""
    dn, de = start_ne_m[0] - position_ne_m[0], start_ne_m[1] - position_ne_m[1]
    dist = math.hypot(dn, de)
    actions: list[Action] = []
    heading = yaw_deg
    if dist > tolerance_m:
        bearing = math.degrees(math.atan2(de, dn)) % 360.0
        actions += _turn(bearing - heading)
        heading = bearing
        steps = math.ceil(dist / max_step_m)
        actions += [Action(kind="forward", value=round(dist / steps, 2))] * steps
    actions += _turn(final_yaw_deg - heading)
    return [*actions, Action(kind="land")]


def _turn(delta_deg: float) -> list[Action]:
    delta = (delta_deg + 180.0) % 360.0 - 180.0
    if abs(delta) < 1.0:
        return []
    return [Action(kind="turn_right" if delta > 0 else "turn_left", value=round(abs(delta), 1))]


async def back_to_start(
    config: AppConfig, *, start_ne_m: tuple[float, float] = (0.0, 0.0), yaw_deg: float = 0.0
) -> FlightSummary | None:
    """Fly an external autopilot to ``start_ne_m`` (local NED) and turn it to ``yaw_deg`` (an
    episode's start) when it is more than a few metres or degrees off (e.g. where the last
    evaluation episode landed); None when it is already there."""
    async with connected(config) as vehicle:
        state = await settled_state(vehicle, timeout_s=config.vehicle.connect_timeout_s)
        if state.position_ned_m is None or state.yaw_deg is None:
            raise VehicleError("no position from the vehicle: cannot bring it back to the start")
        n, e, _ = state.position_ned_m
        facing = abs((state.yaw_deg - yaw_deg + 180.0) % 360.0 - 180.0) < 5.0
        if math.dist((n, e), start_ne_m) <= 2.0 and facing:
            return None
        await apply_profile(config, vehicle)
    steps = actions_to_start(
        (n, e), state.yaw_deg, config.safety.limits.max_step_m, start_ne_m=start_ne_m, final_yaw_deg=yaw_deg
    )
    return await fly_actions(config, steps)

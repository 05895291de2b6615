"""Helpers for scenarios over real MAVLink: the simulated PX4 on a free UDP port, the real mavsdk
library on the other end, and configs tuned so each scenario takes seconds (fast climbs and landings)."""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from flight_app.config import AppConfig
from flight_app.flight import bringup
from flight_app.flight.runner import FlightRunner, FlightSummary
from flight_app.outcomes import FlightEvent
from flight_app.safety.actions import Action, parse_actions

#: A quick airframe: climbs, lands and turns fast so that scenarios take seconds, not minutes.
FAST_PX4 = {
    "MPC_TKO_SPEED": 3.0,
    "MPC_LAND_SPEED": 3.0,
    "MPC_Z_VEL_MAX_DN": 3.0,
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_XY_CRUISE": 10.0,
    "MPC_ACC_HOR": 6.0,
    "MPC_YAWRAUTO_MAX": 150.0,
    "RTL_RETURN_ALT": 6.0,
    "COM_DISARM_LAND": 0.5,
}


def flight_config(port: int, **sections: dict[str, Any]) -> AppConfig:
    data: dict[str, dict[str, Any]] = {
        "vehicle": {"url": f"udpin://127.0.0.1:{port}", "takeoff_altitude_m": 4.0, "connect_timeout_s": 10.0},
        "safety": {
            "limits": {
                "max_horizontal_speed_mps": 8.0,
                "max_vertical_speed_mps": 3.0,
                "max_yaw_rate_deg_s": 120.0,
                "braking_accel_mps2": 4.0,
            },
            "geofence": {"max_distance_from_home_m": 100.0, "floor_m": 2.0, "ceiling_m": 30.0},
        },
        "failsafe": {"progress_timeout_s": 8.0},
    }
    for name, values in sections.items():
        merged = dict(data.get(name, {}))
        for k, v in values.items():
            merged[k] = {**merged.get(k, {}), **v} if isinstance(v, dict) and isinstance(merged.get(k), dict) else v
        data[name] = merged
    return AppConfig(**data)


async def fly(
    config: AppConfig,
    actions: str | list[Action],
    *,
    during: Callable[[FlightRunner], Any] | None = None,
    wait_timeout_s: float = 25.0,
) -> FlightSummary:
    """Fly ``actions`` through the real bring-up path; ``during(runner)`` runs beside the flight."""
    acts = parse_actions(actions) if isinstance(actions, str) else actions
    async with bringup.connected(config) as vehicle:
        runner = await bringup.build_runner(config, vehicle, wait_timeout_s=wait_timeout_s)
        if during is None:
            return await runner.fly(acts)
        helper = asyncio.ensure_future(during(runner))
        try:
            return await runner.fly(acts)
        finally:
            helper.cancel()
            await asyncio.gather(helper, return_exceptions=True)


async def until(predicate: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.05)


def flying(runner: FlightRunner) -> Callable[[], bool]:
    """True once the runner has offboard control (the autopilot confirmed the mode)."""
    return lambda: FlightEvent.OFFBOARD_STARTED in runner.summary.events


def run_app(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """`flight-app ARGS` as its own process, the way a person or a script runs it."""
    return subprocess.run(
        [sys.executable, "-m", "flight_app", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        check=False,
    )


class LoopWatch:
    """What ran on the event loop's thread: the CPU time of each callback (``time.thread_time``, which
    does not grow when the machine is busy, unlike wall-clock time) and every ``time.sleep`` called
    there. A blocking call on the loop shows up as one or the other whatever the load."""

    def __init__(self, cpu_limit_s: float) -> None:
        self.cpu_limit_s = cpu_limit_s
        self.heavy: list[tuple[float, str]] = []  # (cpu seconds, callback) over the limit
        self.sleeps: list[str] = []  # where time.sleep was called on the loop thread
        self.callbacks = 0
        self.max_cpu_s = 0.0


@contextlib.contextmanager
def watch_the_loop(cpu_limit_s: float = 0.05) -> Iterator[LoopWatch]:
    """Instrument the running loop's thread for the duration (see :class:`LoopWatch`)."""
    import traceback

    watch = LoopWatch(cpu_limit_s)
    loop_thread = threading.get_ident()
    original_run = asyncio.events.Handle._run
    original_sleep = time.sleep

    def run(handle: asyncio.events.Handle) -> None:
        if threading.get_ident() != loop_thread:
            return original_run(handle)
        t0 = time.thread_time()
        try:
            return original_run(handle)
        finally:
            cpu = time.thread_time() - t0
            watch.callbacks += 1
            watch.max_cpu_s = max(watch.max_cpu_s, cpu)
            if cpu >= cpu_limit_s:
                watch.heavy.append((round(cpu, 3), repr(handle)[:300]))

    def sleep(seconds: float) -> None:
        if threading.get_ident() == loop_thread:
            watch.sleeps.append("".join(traceback.format_stack(limit=6)))
        original_sleep(seconds)

    asyncio.events.Handle._run = run  # type: ignore[method-assign]
    time.sleep = sleep
    try:
        yield watch
    finally:
        asyncio.events.Handle._run = original_run  # type: ignore[method-assign]
        time.sleep = original_sleep


def check_foxglove_recording(path, messages) -> None:
    """What a Foxglove / Lichtblick user gets from a flight recording: every Foxglove channel in
    Foxglove's own protobuf schema, a frame tree world -> base_link -> camera_color_optical from
    before arming to after the disarm with every image inside it, LocationFix with its 9 covariance
    values, the STMR scene with lifetimes, depth as 16UC1; and every app channel valid against its
    published JSON Schema, each schema one the viewers' JSON-Schema parser takes."""
    import itertools
    import json

    import jsonschema
    from mcap.reader import make_reader

    from flight_app.recording.schemas import SCHEMAS, viewer_problems

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    schemas = summary.schemas
    for topic, channel in channels.items():
        schema = schemas[channel.schema_id]
        if channel.message_encoding == "protobuf":
            assert schema.encoding == "protobuf" and schema.name.startswith("foxglove."), (topic, schema.name)
        else:
            assert topic in SCHEMAS, f"{topic} has no JSON Schema"
            assert json.loads(schema.data) == SCHEMAS[topic][1] and schema.name == SCHEMAS[topic][0]
    for topic in channels:
        if topic in SCHEMAS:
            assert viewer_problems(SCHEMAS[topic][1]) == [], topic
    for m in messages:
        if m.topic in SCHEMAS:
            jsonschema.validate(m.data, SCHEMAS[m.topic][1])
    names = {t: schemas[c.schema_id].name for t, c in channels.items()}
    assert names["/tf"] == "foxglove.FrameTransforms" and names["/vehicle/location"] == "foxglove.LocationFix"
    assert names["/camera/depth"] == "foxglove.RawImage" and names["/stmr/scene"] == "foxglove.SceneUpdate"
    edges = {
        (t["parent_frame_id"], t["child_frame_id"]) for m in messages if m.topic == "/tf" for t in m.data["transforms"]
    }
    assert {("world", "base_link"), ("base_link", "camera_color_optical"), ("world", "ned")} <= edges
    # The transform track covers the whole flight: before arming, after the disarm, every image.
    tf_ns = [m.log_time_ns for m in messages if m.topic == "/tf"]
    logs = {m.data["message"]: m.log_time_ns for m in messages if m.topic == "/log"}
    assert tf_ns[0] < logs["armed"] and tf_ns[-1] > logs["landed and disarmed"], (tf_ns[0], tf_ns[-1], logs)
    images = [m.log_time_ns for m in messages if m.topic in ("/camera/color", "/camera/depth", "/perception/labels")]
    assert images and tf_ns[0] <= min(images) and max(images) <= tf_ns[-1]
    gaps_s = [(b - a) / 1e9 for a, b in itertools.pairwise(tf_ns)]
    assert max(gaps_s) < 2.0, max(gaps_s)  # 5 Hz in every phase, not only while setpoints stream
    fixes = [m.data for m in messages if m.topic == "/vehicle/location"]
    assert fixes and all(-90 <= f["latitude"] <= 90 and -180 <= f["longitude"] <= 180 for f in fixes)
    assert any(f["latitude"] != 0.0 for f in fixes)
    assert all(len(f["position_covariance"]) == 9 for f in fixes)
    assert {f["position_covariance_type"] for f in fixes} <= {0, 1}  # UNKNOWN without a fix, else APPROXIMATED
    depth = next(m.data for m in messages if m.topic == "/camera/depth")
    assert depth["encoding"] == "16UC1" and depth["step"] == 2 * depth["width"]
    calibration = next(m.data for m in messages if m.topic == "/camera/calibration")
    assert calibration["distortion_model"] == "plumb_bob" and len(calibration["D"]) == 5
    scenes = [m.data for m in messages if m.topic == "/stmr/scene"]
    assert scenes and any(e["cubes"] for s in scenes for e in s["entities"])
    assert all(e["lifetime"] == "0s" for s in scenes for e in s["entities"])

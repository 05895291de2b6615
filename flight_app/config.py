"""The whole app's configuration: one frozen pydantic model tree, read from TOML plus the environment.

* A TOML file gives the values; environment variables ``FLIGHT_APP_<SECTION>__<KEY>`` (nested keys
  joined with ``__``, e.g. ``FLIGHT_APP_PLANNER__LLM__MODEL=qwen2.5-7b-instruct``) override it.
* Every section rejects unknown keys and every value carries its unit in its name (``_m``, ``_s``,
  ``_deg``, ``_mps``, ``_pct``, ``_hz``).
* Safety bounds have hard ceilings in code (``HARD_*``): a config may tighten them, never loosen them.
* Secrets (the LLM API key) are ``SecretStr``: masked in ``config show``, in logs and in errors.

No default here needs hardware to validate: without a file the app connects to
``udpin://0.0.0.0:14540`` (PX4 SITL and ``flight-app sim-px4``) with a 100 m fence around home and a
30 m ceiling.
"""

from __future__ import annotations

import math
import os
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import tomli
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict, SettingsError

from flight_app.errors import FlightAppError
from flight_app.geo import latlon_to_ne, point_in_polygon, polygon_problem
from flight_app.px4_profile import DEFAULT_PX4_PROFILE, PX4_FAILSAFE_FLOORS

ENV_PREFIX = "FLIGHT_APP_"

# Hard ceilings: the config may choose smaller values, never larger ones.
HARD_MAX_STEP_M = 50.0
HARD_MAX_VERTICAL_STEP_M = 10.0
HARD_MAX_TURN_DEG = 180.0
HARD_MAX_HORIZONTAL_SPEED_MPS = 12.0
HARD_MAX_VERTICAL_SPEED_MPS = 3.0
HARD_MAX_CEILING_M = 120.0  # the common legal ceiling for small UAS (EU open category, FAA part 107)
HARD_MAX_DISTANCE_FROM_HOME_M = 5000.0
HARD_MIN_SETPOINT_RATE_HZ = 10.0  # below ~2 Hz PX4 leaves offboard; 10 Hz keeps ramps smooth
HARD_MAX_FENCE_COORD_M = 2 * HARD_MAX_DISTANCE_FROM_HOME_M  # a fence vertex farther than this is a typo


class ConfigError(FlightAppError):
    """A configuration that cannot be used; the message names the key, the bad value and what is allowed."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MountConfig(_Section):
    """Camera optical centre relative to the body FRD origin and the mount's rotation."""

    offset_forward_m: float = Field(0.10, ge=-2.0, le=2.0)
    offset_right_m: float = Field(0.0, ge=-2.0, le=2.0)
    offset_down_m: float = Field(0.05, ge=-2.0, le=2.0)
    pitch_deg: float = Field(-30.0, ge=-90.0, le=30.0, description="negative looks down")
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)
    roll_deg: float = Field(0.0, ge=-180.0, le=180.0)


class CameraConfig(_Section):
    source: Literal["realsense", "playback", "sim"] = "sim"
    sim_world_seed: int = Field(0, ge=0, description="source 'sim': the built-in world rendered (e.g. with PX4 SITL)")
    sim_fps: float = Field(5.0, gt=0.0, le=30.0, description="source 'sim': frames per second rendered")
    serial: str | None = Field(None, description="RealSense serial number; None = the first one found")
    min_firmware: str | None = Field(None, description="the pre-flight check fails on older firmware, e.g. '5.13.0.50'")
    playback_file: Path | None = None
    playback_real_time: bool = False
    width_px: int = Field(640, ge=64, le=1920)
    height_px: int = Field(480, ge=48, le=1080)
    fps: Literal[6, 15, 30, 60, 90] = 30
    depth_min_m: float = Field(0.3, ge=0.0, le=10.0)
    depth_max_m: float = Field(20.0, gt=0.0, le=65.0)
    decimation: int | None = Field(
        None, ge=1, le=8, description="every n-th pixel into the map; unset: 2 at >= 640 px and voxels >= 0.5 m, else 1"
    )
    spatial_filter: bool = False
    temporal_filter: bool = False
    hole_filling: bool = False
    frame_timeout_s: float = Field(1.0, gt=0.0, le=10.0)
    reconnect_attempts: int = Field(5, ge=0, le=100)
    pose_max_age_s: float = Field(0.1, gt=0.0, le=1.0, description="drop frames whose pose is older")
    mount: MountConfig = MountConfig()

    @model_validator(mode="after")
    def _check(self) -> CameraConfig:
        if self.depth_min_m >= self.depth_max_m:
            raise ValueError(f"depth_min_m ({self.depth_min_m}) must be below depth_max_m ({self.depth_max_m})")
        if self.source == "playback" and self.playback_file is None:
            raise ValueError("source 'playback' needs playback_file")
        return self


class PerceptionConfig(_Section):
    backend: Literal["ground_truth", "onnx", "remote"] = "ground_truth"
    manifest: Path = Path("models/manifest.toml")
    providers: tuple[Literal["tensorrt", "cuda", "cpu"], ...] = ("tensorrt", "cuda", "cpu")
    tensorrt_cache_dir: Path = Path("/var/cache/flight-app/tensorrt")
    box_threshold: float = Field(0.35, ge=0.0, le=1.0)
    text_threshold: float = Field(0.25, ge=0.0, le=1.0)
    box_mask_fraction: float = Field(
        0.6,
        ge=0.1,
        le=1.0,
        description="without a segmenter: the mask is the box's centre, this fraction of its width and height",
    )
    matcher: Literal["tfidf", "content-words"] = Field("tfidf", description="see `flight-app bench matching`")
    match_threshold: float = Field(0.8, ge=0.0, le=1.0, description="TF-IDF cosine; the paper's 0.8")
    noise: Literal["none", "detector", "harsh"] = Field(
        "none", description="backend 'ground_truth': detector-like misses, confusions and false positives"
    )
    remote_url: str | None = Field(None, description="KServe v2 / Triton HTTP base URL of the ground station")
    remote_timeout_s: float = Field(1.0, gt=0.0, le=30.0)
    remote_retries: int = Field(1, ge=0, le=5)
    remote_model: str = Field("stmr_perception", min_length=1, description="model name on the ground station")
    fallback_to_local: bool = True

    @model_validator(mode="after")
    def _check(self) -> PerceptionConfig:
        if self.backend == "remote" and not self.remote_url:
            raise ValueError("backend 'remote' needs remote_url")
        if self.remote_url is not None and not self.remote_url.startswith(("http://", "https://")):
            raise ValueError(f"remote_url must start with http:// or https://, got {self.remote_url!r}")
        if not self.providers:
            raise ValueError("providers must name at least one of tensorrt, cuda, cpu")
        return self


class MappingConfig(_Section):
    voxel_m: float = Field(1.0, ge=0.1, le=10.0)
    stmr_cells: int = Field(20, ge=5, le=51)
    stmr_cell_m: float = Field(5.0, ge=0.5, le=50.0)
    orientation: Literal["north-up", "heading-up"] = "north-up"
    height_layer: bool = Field(False, description="add the max obstacle height per cell to the prompt")


#: The requests the LLM client makes, by name: the timeouts can be set for each.
LLM_ENDPOINTS = ("models", "subgoals", "navigator_step")


class LlmTimeouts(_Section):
    """One request's limits, over the section's defaults (a CPU-only local server needs minutes for
    a navigator step of ~2,000 prompt tokens and seconds for ``GET /models``)."""

    read_timeout_s: float | None = Field(None, gt=0.0, le=900.0)
    deadline_s: float | None = Field(None, gt=0.0, le=900.0, description="total, retries included")


class LlmConfig(_Section):
    base_url: str = "http://127.0.0.1:8000/v1"
    model: str | None = Field(
        None, description="the model name; unset: the server's only model (GET /models), an error if it has several"
    )
    api_key: SecretStr | None = Field(None, description="prefer the env var or api_key_file")
    api_key_file: Path | None = Field(None, description="e.g. $CREDENTIALS_DIRECTORY/llm_api_key")
    connect_timeout_s: float = Field(3.0, gt=0.0, le=60.0)
    read_timeout_s: float = Field(20.0, gt=0.0, le=300.0)
    deadline_s: float = Field(30.0, gt=0.0, le=600.0, description="total per request, retries included")
    max_retries: int = Field(2, ge=0, le=10)
    output_mode: Literal["auto", "json_schema", "json_object_schema", "json_object", "text"] = Field(
        "auto",
        description="auto: the first the server accepts of json_schema, json_object_schema, json_object, text",
    )
    temperature: float = Field(0.0, ge=0.0, le=2.0)
    max_tokens: int = Field(800, ge=16, le=16384)
    timeouts: dict[Literal["models", "subgoals", "navigator_step"], LlmTimeouts] = Field(
        default_factory=dict, description="per request: read_timeout_s / deadline_s over the ones above"
    )
    reply_cache: Path | None = Field(
        None,
        description="a JSONL file of replies by request (temperature 0 only): an evaluation resumes and "
        "re-scores without calling the server again; `flight-app run` refuses it",
    )
    virtual_time: Literal["frozen", "counted"] = Field(
        "frozen",
        description="under virtual time (evaluation): frozen = the LLM's latency costs no flight time or "
        "battery; counted = it does, at the wall clock's rate. A real flight keeps real time.",
    )

    @model_validator(mode="after")
    def _cache_needs_determinism(self) -> LlmConfig:
        if self.reply_cache is not None and self.temperature != 0.0:
            raise ValueError(
                f"reply_cache needs temperature 0 (a cached reply is a deterministic one), not {self.temperature:g}"
            )
        return self

    def limits(self, endpoint: str) -> tuple[float, float]:
        """(read timeout, total deadline) in seconds for one request name."""
        t = self.timeouts.get(endpoint)  # type: ignore[call-overload]  # a Literal-keyed dict
        read = t.read_timeout_s if t and t.read_timeout_s is not None else self.read_timeout_s
        deadline = t.deadline_s if t and t.deadline_s is not None else self.deadline_s
        return read, deadline

    @field_validator("base_url")
    @classmethod
    def _http(cls, v: str) -> str:
        if not v.startswith(("http://", "https://")):
            raise ValueError(f"must start with http:// or https://, got {v!r}")
        return v.rstrip("/")


class PlannerConfig(_Section):
    kind: Literal["heuristic", "llm", "random", "sampling", "rules", "oracle"] = Field(
        "heuristic", description="oracle: an evaluation episode's own route program (`flight-app eval` only)"
    )
    spatial_format: Literal["stmr", "topo", "metric"] = "stmr"
    history_len: int = Field(10, ge=0, le=100)
    status_updates: bool = Field(True, description="false: the LLM cannot change sub-goal statuses (ablation)")
    seed: int = Field(0, ge=0, description="seed of the random / sampling baselines (mixed with the world's)")
    step_timeout_s: float = Field(30.0, gt=0.0, le=900.0)
    max_steps: int = Field(100, ge=1, le=1000)
    prompt_order: Literal["stable-first", "paper"] = Field(
        "stable-first", description="stable-first: the map last, so a server's prefix cache reuses the rest"
    )
    map_encoding: Literal["dense", "sparse"] = Field("dense", description="sparse: the matrix's non-zero runs only")
    llm: LlmConfig = LlmConfig()

    @model_validator(mode="after")
    def _llm_fits_the_step(self) -> PlannerConfig:
        deadline = self.llm.limits("navigator_step")[1]
        if self.kind == "llm" and self.step_timeout_s < deadline:
            raise ValueError(
                f"step_timeout_s {self.step_timeout_s:g} is shorter than the LLM's navigator_step deadline "
                f"{deadline:g} s: the mission would give up on every call the client still waits for"
            )
        return self


class VehicleConfig(_Section):
    url: str = Field("udpin://0.0.0.0:14540", description="udpin://, udpout://, tcpin://, tcpout://, serial://")
    connect_timeout_s: float = Field(10.0, gt=0.0, le=120.0)
    command_timeout_s: float = Field(5.0, gt=0.0, le=60.0)
    telemetry_max_age_s: float = Field(0.5, gt=0.0, le=5.0)
    takeoff_altitude_m: float = Field(10.0, ge=1.0, le=HARD_MAX_CEILING_M)

    @field_validator("url")
    @classmethod
    def _scheme(cls, v: str) -> str:
        schemes = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")
        if not v.startswith(schemes):
            raise ValueError(f"must start with one of {', '.join(schemes)} (udp:// is deprecated), got {v!r}")
        return v


class LimitsConfig(_Section):
    max_step_m: float = Field(20.0, gt=0.0, le=HARD_MAX_STEP_M)
    max_vertical_step_m: float = Field(5.0, gt=0.0, le=HARD_MAX_VERTICAL_STEP_M)
    max_turn_deg: float = Field(180.0, gt=0.0, le=HARD_MAX_TURN_DEG)
    max_horizontal_speed_mps: float = Field(3.0, gt=0.0, le=HARD_MAX_HORIZONTAL_SPEED_MPS)
    max_vertical_speed_mps: float = Field(1.0, gt=0.0, le=HARD_MAX_VERTICAL_SPEED_MPS)
    max_yaw_rate_deg_s: float = Field(45.0, gt=0.0, le=180.0)
    braking_accel_mps2: float = Field(2.0, gt=0.0, le=10.0, description="for the stopping distance v^2/2a")
    position_uncertainty_m: float = Field(1.0, ge=0.0, le=20.0)
    vertical_margin_m: float = Field(
        1.0, ge=0.0, le=10.0, description="vertical targets stay this far inside floor..ceiling (PX4 overshoots)"
    )
    setpoint_rate_hz: float = Field(20.0, ge=HARD_MIN_SETPOINT_RATE_HZ, le=50.0)


class GeofenceConfig(_Section):
    """The app's own fence. It must lie inside PX4's fence with a margin (checked before take-off)."""

    polygon_ned_m: tuple[tuple[float, float], ...] | None = Field(
        None, description="(north, east) vertices in local NED metres"
    )
    polygon_latlon_deg: tuple[tuple[float, float], ...] | None = Field(
        None, description="(lat, lon) vertices, converted at the home position"
    )
    max_distance_from_home_m: float = Field(
        100.0,
        gt=0.0,
        le=HARD_MAX_DISTANCE_FROM_HOME_M,
        description="radius around PX4's local origin (the first home after PX4 started; fixed while "
        "PX4 moves home to each landing spot)",
    )
    floor_m: float = Field(2.0, ge=0.0, le=50.0, description="lowest altitude above home in flight")
    ceiling_m: float = Field(30.0, gt=0.0, le=HARD_MAX_CEILING_M)
    margin_m: float = Field(3.0, ge=0.0, le=100.0, description="added to stopping distance + uncertainty")
    px4_fence_margin_m: float = Field(10.0, ge=0.0, le=500.0, description="app fence inside PX4's by this")

    @model_validator(mode="after")
    def _check(self) -> GeofenceConfig:
        if self.floor_m >= self.ceiling_m:
            raise ValueError(f"floor_m ({self.floor_m}) must be below ceiling_m ({self.ceiling_m})")
        if self.polygon_ned_m is not None and self.polygon_latlon_deg is not None:
            raise ValueError("give polygon_ned_m or polygon_latlon_deg, not both")
        for name in ("polygon_ned_m", "polygon_latlon_deg"):
            poly = getattr(self, name)
            if poly is None:
                continue
            if len(poly) < 3:
                raise ValueError(f"{name} needs at least 3 vertices, got {len(poly)}")
            if not all(math.isfinite(c) for vertex in poly for c in vertex):
                raise ValueError(f"{name} has a non-finite coordinate")
        local = self.polygon_ned_m
        if self.polygon_latlon_deg is not None:
            for lat, lon in self.polygon_latlon_deg:
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    raise ValueError(f"polygon_latlon_deg vertex ({lat}, {lon}) is not a valid lat/lon")
            lat0, lon0 = self.polygon_latlon_deg[0]
            local = tuple(latlon_to_ne(lat, lon, lat0, lon0) for lat, lon in self.polygon_latlon_deg)
        if local is not None:
            name = "polygon_ned_m" if self.polygon_ned_m is not None else "polygon_latlon_deg"
            far = max(max(abs(n), abs(e)) for n, e in local) if self.polygon_ned_m is not None else 0.0
            if self.polygon_latlon_deg is not None:
                far = max(math.dist(local[0], p) for p in local)
            if far > HARD_MAX_FENCE_COORD_M:
                raise ValueError(f"{name} reaches {far:,.0f} m (at most {HARD_MAX_FENCE_COORD_M:,.0f} m)")
            problem = polygon_problem(local)
            if problem is not None:
                raise ValueError(f"{name} {problem}")
        if self.polygon_ned_m is not None and not point_in_polygon((0.0, 0.0), self.polygon_ned_m):
            raise ValueError(
                "polygon_ned_m does not contain the local origin (0, 0): PX4 starts there, and home is "
                "there before the first flight"
            )
        return self


class SafetyConfig(_Section):
    limits: LimitsConfig = LimitsConfig()
    geofence: GeofenceConfig = GeofenceConfig()


#: How the app stops when it decides to (the monitor adds "observe": leave the vehicle to the pilot).
StopAction = Literal["hover", "land", "return"]


class FailsafeConfig(_Section):
    """What the app does when something goes wrong, each with its deadline. PX4's own failsafes stay
    armed underneath (see ``px4_profile``)."""

    planner_failure_action: StopAction = "hover"
    planner_escalate_after_n: int = Field(3, ge=1, le=100)
    planner_escalate_after_s: float = Field(
        300.0,
        gt=0.0,
        le=3600.0,
        description="escalate at a failed answer this long after the first failure in a row (judged at answers)",
    )
    planner_escalate_action: StopAction = "return"
    planner_escalate_after_rejections: int = Field(
        3, ge=1, le=100, description="gate rejections in a row that escalate like planner failures"
    )
    camera_stale_s: float = Field(1.0, gt=0.0, le=30.0)
    camera_stale_land_after_s: float = Field(10.0, gt=0.0, le=300.0)
    telemetry_stale_land_after_s: float = Field(5.0, gt=0.0, le=300.0)
    battery_return_pct: float = Field(30.0, ge=5.0, le=90.0)
    battery_land_pct: float = Field(15.0, ge=0.0, le=90.0)
    gps_min_satellites: int = Field(8, ge=4, le=40)
    gps_degraded_action: Literal["hover", "land"] = "land"
    progress_timeout_s: float = Field(30.0, gt=0.0, le=600.0)
    tracking_error_m: float = Field(5.0, gt=0.0, le=100.0)
    geofence_breach_action: Literal["return", "land"] = "return"
    mission_end: StopAction = "land"

    @model_validator(mode="after")
    def _check(self) -> FailsafeConfig:
        if self.battery_land_pct >= self.battery_return_pct:
            raise ValueError(
                f"battery_land_pct ({self.battery_land_pct}) must be below battery_return_pct "
                f"({self.battery_return_pct})"
            )
        return self


class Px4ProfileConfig(_Section):
    """The approved PX4 parameters. A config's ``params`` are merged over ``DEFAULT_PX4_PROFILE`` (it
    may change values and add parameters, never drop one), and the failsafe parameters must stay
    inside ``PX4_FAILSAFE_FLOORS``."""

    params: dict[str, int | float] = Field(default_factory=lambda: dict(DEFAULT_PX4_PROFILE))
    float_tolerance: float = Field(1e-3, ge=0.0, le=1.0)

    @field_validator("params")
    @classmethod
    def _names(cls, v: dict[str, int | float]) -> dict[str, int | float]:
        for name, value in v.items():
            if not (1 <= len(name) <= 16 and name.replace("_", "").isalnum() and name.upper() == name):
                raise ValueError(f"{name!r} is not a PX4 parameter name (upper case, <= 16 characters)")
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        merged = {**DEFAULT_PX4_PROFILE, **v}
        for name, allowed in PX4_FAILSAFE_FLOORS.items():
            value = merged[name]
            if isinstance(allowed, dict):
                if not isinstance(value, int) or isinstance(value, bool):
                    raise ValueError(f"{name} is an INT32 parameter: write an integer, got {value!r}")
                if value not in allowed:
                    choices = ", ".join(f"{k} ({m})" for k, m in allowed.items())
                    raise ValueError(f"{name} = {value} weakens a PX4 failsafe; allowed: {choices}")
            else:
                low, high = allowed
                if not isinstance(value, float):
                    raise ValueError(f"{name} is a FLOAT parameter: write a decimal point, got {value!r}")
                if not low < value <= high:
                    raise ValueError(f"{name} = {value:g} weakens a PX4 failsafe; allowed: > {low:g} and <= {high:g}")
        return merged


class RecorderConfig(_Section):
    enabled: bool = True
    directory: Path = Path("recordings")
    image_format: Literal["png", "jpeg"] = "jpeg"
    jpeg_quality: int = Field(90, ge=10, le=100)
    queue_size: int = Field(256, ge=8, le=65536)
    min_free_disk_mb: int = Field(500, ge=0, le=1_000_000, description="below this, stop recording images")
    camera_every_n: int = Field(
        1, ge=1, le=100, description="images of every n-th frame only (size; replay is exact only with 1)"
    )
    depth_every_n: int = Field(
        1, ge=1, le=100, description="depth of every n-th recorded image only (size; replay is exact only with 1)"
    )
    telemetry_rate_hz: float = Field(
        5.0, ge=1.0, le=50.0, description="/vehicle/telemetry, /tf and /vehicle/location, the whole flight"
    )


class RuntimeConfig(_Section):
    """Where the heavy work runs and at what priority (see :mod:`flight_app.compute`)."""

    compute: Literal["process", "thread"] = Field(
        "process",
        description="perception and mapping's reduction in child processes (the event loop keeps the GIL "
        "and the CPU for the setpoint pump and the monitor) or in worker threads of the app's process",
    )
    compute_nice: int = Field(10, ge=0, le=19, description="how much nicer than the app the child processes run")
    realtime_priority: int = Field(
        0,
        ge=0,
        le=49,
        description="SCHED_FIFO priority of the event loop's thread (pump, monitor); 0 = normal scheduling. "
        "Needs CAP_SYS_NICE or LimitRTPRIO (the systemd unit sets 20)",
    )


class LoggingConfig(_Section):
    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["auto", "json", "console"] = Field("auto", description="auto: console on a TTY, else JSON")


class AppConfig(BaseSettings):
    """The whole configuration. Build with :func:`load_config`."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, env_nested_delimiter="__", extra="forbid", frozen=True, case_sensitive=False
    )

    camera: CameraConfig = CameraConfig()
    perception: PerceptionConfig = PerceptionConfig()
    mapping: MappingConfig = MappingConfig()
    planner: PlannerConfig = PlannerConfig()
    vehicle: VehicleConfig = VehicleConfig()
    safety: SafetyConfig = SafetyConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    px4_profile: Px4ProfileConfig = Px4ProfileConfig()
    recorder: RecorderConfig = RecorderConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    logging: LoggingConfig = LoggingConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> AppConfig:
        if self.camera.source == "realsense" and self.perception.backend == "ground_truth":
            raise ValueError(
                "perception.backend 'ground_truth' works only with the simulated camera (camera.source 'sim'); "
                "a RealSense needs 'onnx' or 'remote'"
            )
        gf, takeoff = self.safety.geofence, self.vehicle.takeoff_altitude_m
        cylinder = float(self.px4_profile.params["GF_MAX_HOR_DIST"])
        if gf.max_distance_from_home_m + gf.px4_fence_margin_m > cylinder:
            raise ValueError(
                f"safety.geofence.max_distance_from_home_m ({gf.max_distance_from_home_m:g} m) + px4_fence_margin_m "
                f"({gf.px4_fence_margin_m:g} m) is beyond the profile's GF_MAX_HOR_DIST ({cylinder:g} m): PX4's own "
                "fence would cut into the app's"
            )
        margin = self.safety.limits.vertical_margin_m
        if gf.ceiling_m - gf.floor_m <= 2 * margin:
            raise ValueError(
                f"the altitude band {gf.floor_m:g}..{gf.ceiling_m:g} m leaves nothing inside "
                f"safety.limits.vertical_margin_m ({margin:g} m) on both sides"
            )
        if not gf.floor_m <= takeoff <= gf.ceiling_m:
            raise ValueError(
                f"vehicle.takeoff_altitude_m ({takeoff:g} m) must lie inside the altitude band "
                f"safety.geofence.floor_m..ceiling_m ({gf.floor_m:g}..{gf.ceiling_m:g} m)"
            )
        return self

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Environment first: it overrides the file's values (passed as init kwargs). No .env files.
        return (env_settings, init_settings)


#: Where the installer puts the drone's configuration (``scripts/install-jetson.sh``).
SYSTEM_CONFIG_PATH = Path("/etc/flight-app/flight-app.toml")


def find_config_file(environ: Mapping[str, str] | None = None, system_path: Path = SYSTEM_CONFIG_PATH) -> Path | None:
    """The config file a command uses without ``--config``: ``$FLIGHT_APP_CONFIG`` (which must exist),
    else the installer's ``/etc/flight-app/flight-app.toml``, else the user's
    ``$XDG_CONFIG_HOME/flight-app/flight-app.toml`` (``~/.config/...``); None: built-in defaults."""
    env = os.environ if environ is None else environ
    named = env.get("FLIGHT_APP_CONFIG")
    if named:
        if not Path(named).is_file():
            raise ConfigError(f"FLIGHT_APP_CONFIG={named}: no such file")
        return Path(named)
    xdg = Path(env.get("XDG_CONFIG_HOME") or Path(env.get("HOME", "~")).expanduser() / ".config")
    for candidate in (system_path, xdg / "flight-app" / "flight-app.toml"):
        if candidate.is_file():
            return candidate
    return None


def _resolve_relative_paths(config: AppConfig, data: Mapping[str, Any], base_dir: Path) -> AppConfig:
    """Relative paths written in the file mean "next to this file", not "wherever the command was
    started" (``manifest``, ``recorder.directory``, ``api_key_file``, ...). Defaults stay as they are."""
    updates: dict[str, Any] = {}
    for name, value in data.items():
        current = getattr(config, name, None)
        if isinstance(current, BaseModel) and isinstance(value, Mapping):
            resolved = _resolve_relative_paths(current, value, base_dir)  # type: ignore[arg-type]
            if resolved is not current:
                updates[name] = resolved
        elif isinstance(current, Path) and not current.is_absolute():
            updates[name] = base_dir / current
    return config.model_copy(update=updates) if updates else config


def load_config(path: Path | str | None = None) -> AppConfig:
    """Read the TOML file (or only defaults when ``path`` is None) and apply the ``FLIGHT_APP_*``
    environment overrides; relative paths in the file resolve against the file's directory. Raises
    :class:`ConfigError` with one line per problem: ``key.path: what is wrong (got value)``.
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read config file {p}: {exc.strerror or exc}") from exc
        try:
            data = tomli.loads(text)
        except tomli.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
    source = str(path) if path else "defaults"
    unknown = unknown_env_variables()
    if unknown:
        raise ConfigError(
            f"invalid configuration ({source}):\n"
            + "\n".join(
                f"  {name}: unknown FLIGHT_APP_ variable (check the spelling; sections and keys are "
                "joined with __, e.g. FLIGHT_APP_SAFETY__GEOFENCE__CEILING_M)"
                for name in unknown
            )
        )
    mistyped = scalar_type_problems(AppConfig, data)
    if mistyped:
        raise ConfigError(f"invalid configuration ({source}):\n" + "\n".join(f"  {m}" for m in mistyped))
    try:
        config = AppConfig(**data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source=source)) from None
    except SettingsError as exc:  # e.g. FLIGHT_APP_SAFETY='{not json'
        raise ConfigError(f"invalid configuration ({source}): environment: {exc}") from None
    return _resolve_relative_paths(config, data, Path(path).resolve().parent) if path is not None else config


#: FLIGHT_APP_* variables that are not configuration keys: the config file's path, and the field
#: scripts' install and state directories (exported to the commands they run).
NON_CONFIG_ENV = frozenset({"FLIGHT_APP_CONFIG", "FLIGHT_APP_HOME", "FLIGHT_APP_STATE"})


def unknown_env_variables(environ: Mapping[str, str] | None = None) -> list[str]:
    """``FLIGHT_APP_*`` variables that name no configuration key: a typo in a safety limit must be an
    error, not a silently ignored override."""
    env = os.environ if environ is None else environ
    out = []
    for name in sorted(env):
        upper = name.upper()
        if not upper.startswith(ENV_PREFIX) or upper in NON_CONFIG_ENV:
            continue
        path = upper[len(ENV_PREFIX) :].lower().split("__")
        if not _names_a_key(AppConfig, path):
            out.append(name)
    return out


def _names_a_key(model: type[BaseModel], path: list[str]) -> bool:
    """True when ``path`` (lower-case names) leads to a field, or into a dict-valued field."""
    field = model.model_fields.get(path[0])
    if field is None:
        return False
    if len(path) == 1:
        return True
    inner = field.annotation
    if isinstance(inner, type) and issubclass(inner, BaseModel):
        return _names_a_key(inner, path[1:])
    return getattr(inner, "__origin__", None) is dict


_SECRET_KEYS = ("api_key", "token", "password", "secret")


def scalar_type_problems(model: type[BaseModel], data: Mapping[str, Any], path: str = "") -> list[str]:
    """Values of a file whose TOML type is not the field's: pydantic's lax mode would read ``true``
    as 1.0, ``1`` as true and ``"20"`` as 20; a config file must say what it means. (Environment
    variables are text by nature and keep pydantic's conversion.) Unknown keys are left to the model."""
    problems: list[str] = []
    for key, value in data.items():
        field = model.model_fields.get(key)
        if field is not None:
            problems += _value_problems(field.annotation, value, f"{path}{key}")
    return problems


#: what a TOML value of each field type may be (a float field takes an integer; nothing else converts)
_WANTED: dict[Any, tuple[type, ...]] = {bool: (bool,), int: (int,), float: (int, float), str: (str,), Path: (str,)}
_KINDS = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", Path: "a string (a path)"}


def _kind_of(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    return "a table" if isinstance(value, dict) else "an array" if isinstance(value, list) else type(value).__name__


def _value_problems(annotation: Any, value: Any, where: str) -> list[str]:
    origin, args = get_origin(annotation), get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return scalar_type_problems(annotation, value, f"{where}.") if isinstance(value, dict) else []
    if origin in (Union, types.UnionType):
        if value is None:
            return []
        found = [_value_problems(a, value, where) for a in args if a is not type(None)]
        return [] if any(not f for f in found) else found[0]
    if origin is Literal:
        if any(type(value) is type(a) for a in args):
            return []
        wanted = " or ".join(sorted({_KINDS.get(type(a), type(a).__name__) for a in args}))
        return [f"{where}: must be {wanted}, got {_short_repr(value)} ({_kind_of(value)})"]
    if origin in (tuple, list) and isinstance(value, list):
        items = args[:1] * len(value) if len(args) == 1 or (len(args) == 2 and args[1] is Ellipsis) else args
        return [
            p
            for k, (a, v) in enumerate(zip(items, value, strict=False))
            for p in _value_problems(a, v, f"{where}[{k}]")
        ]
    if origin is dict and isinstance(value, dict) and len(args) == 2:
        return [p for k, v in value.items() for p in _value_problems(args[1], v, f"{where}.{k}")]
    if annotation in _WANTED and isinstance(value, (bool, int, float, str)):
        allowed = _WANTED[annotation]
        if not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed):
            return [f"{where}: must be {_KINDS[annotation]}, got {_short_repr(value)} ({_kind_of(value)})"]
    return []


def format_validation_error(exc: ValidationError, source: str) -> str:
    lines = [f"invalid configuration ({source}):"]
    for err in exc.errors(include_url=False):
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        value = err.get("input")
        shown = "***" if any(s in key for s in _SECRET_KEYS) else _short_repr(value)
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not allowed; check the spelling against config/flight-app.example.toml)"
        if err["type"] in ("value_error", "assertion_error") and msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        lines.append(f"  {key}: {msg} (got {shown})")
    return "\n".join(lines)


def _short_repr(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def config_to_toml_dict(config: AppConfig) -> dict[str, Any]:
    """The effective configuration as plain TOML-able data; secrets masked, None values left out,
    relative paths (the defaults, against the working directory) written as the absolute paths they
    mean, so the output loads back to the same configuration from any folder."""
    data: dict[str, Any] = drop_none(_absolute_paths(config).model_dump(mode="json"))
    return data


def _absolute_paths(model: BaseModel) -> Any:
    updates: dict[str, Any] = {}
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            resolved = _absolute_paths(value)
            if resolved is not value:
                updates[name] = resolved
        elif isinstance(value, Path) and not value.is_absolute():
            updates[name] = Path.cwd() / value
    return model.model_copy(update=updates) if updates else model


def drop_none(value: Any) -> Any:
    """``value`` with every None-valued key of its dicts left out (lists' dicts included): TOML has
    no null, and the recording's JSON leaves a missing value out."""
    if isinstance(value, dict):
        return {k: drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [drop_none(v) for v in value]
    return value

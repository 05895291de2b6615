"""The pre-take-off safety check: one PASS / WARN / FAIL item per thing that must be right.

``run_checks`` reads the vehicle (through the Vehicle protocol) and the configuration and evaluates
each item; only FAIL blocks a flight. ``profile_changes`` / ``apply_profile`` write the approved PX4
parameter profile and the PX4 fence the app expects (``--apply-profile``).
"""

from __future__ import annotations

import asyncio
import math
import shutil
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

from flight_app.compute import realtime_refused
from flight_app.config import AppConfig, GeofenceConfig
from flight_app.geo import latlon_to_ne, ne_to_latlon, point_in_polygon, point_segment_distance
from flight_app.outcomes import LlmErrorKind
from flight_app.px4_profile import px4_value_meaning
from flight_app.safety.geofence import AppFence, FenceError
from flight_app.vehicle.base import FenceCircle, Px4Fence, Vehicle, VehicleError
from flight_app.vehicle.state import VehicleState, px4_reasons

Status = Literal["PASS", "WARN", "FAIL"]


@dataclass(frozen=True)
class CheckItem:
    name: str
    status: Status
    detail: str


@dataclass
class CheckReport:
    items: list[CheckItem]

    @property
    def passed(self) -> bool:
        return all(i.status != "FAIL" for i in self.items)

    def as_dict(self) -> dict[str, object]:
        return {"passed": self.passed, "items": [asdict(i) for i in self.items]}

    def lines(self) -> list[str]:
        width = max((len(i.name) for i in self.items), default=10)
        out = [f"{i.status:<4}  {i.name:<{width}}  {i.detail}" for i in self.items]
        fails = sum(i.status == "FAIL" for i in self.items)
        warns = sum(i.status == "WARN" for i in self.items)
        out.append(f"{'PASS' if not fails else 'FAIL'}: {fails} failed, {warns} warnings, {len(self.items)} items")
        return out


def app_fence(config: AppConfig, state: VehicleState) -> AppFence:
    home = state.home_ned_m or (0.0, 0.0, 0.0)
    latlon = state.home_latlon_alt[:2] if state.home_latlon_alt else None
    return AppFence.from_config(config.safety.geofence, home, latlon)


#: How far the local origin's lat/lon, as the app derives it from home (lat/lon and local NED, from
#: two telemetry streams), may move between flights: PX4 re-measures home at each landing. The
#: uploaded circle is this much wider than the margin asks, so the margin holds after any landing.
HOME_REMEASURE_M = 0.5


def expected_px4_fence(config: AppConfig, fence: AppFence, home_latlon: tuple[float, float]) -> Px4Fence:
    """The inclusion fence the app uploads to PX4: a circle around the app fence's centre (PX4's local
    origin, fixed while home moves) reaching ``px4_fence_margin_m`` (+ ``HOME_REMEASURE_M``) beyond
    the app fence's farthest point. It does not change between flights, so a later flight needs no
    new upload."""
    dn = fence.origin_ne[0] - fence.home_ned_m[0]
    de = fence.origin_ne[1] - fence.home_ned_m[1]
    lat, lon = ne_to_latlon(dn, de, home_latlon[0], home_latlon[1])
    radius = round(fence.max_extent_m() + config.safety.geofence.px4_fence_margin_m + HOME_REMEASURE_M, 1)
    return Px4Fence(circles=(FenceCircle(round(lat, 7), round(lon, 7), radius),))


def _clearance_in_px4_fence(p_ne: tuple[float, float], px4: Px4Fence, home: tuple[float, float]) -> float:
    """Distance from a local point to the edge of PX4's inclusion fence (negative outside); inf when
    PX4 has no inclusion fence."""
    best = -math.inf if (px4.polygons or px4.circles) else math.inf
    for c in px4.circles:
        cn, ce = latlon_to_ne(c.lat_deg, c.lon_deg, *home)
        best = max(best, c.radius_m - math.hypot(p_ne[0] - cn, p_ne[1] - ce))
    for poly in px4.polygons:
        pts = [latlon_to_ne(lat, lon, *home) for lat, lon in poly]
        d = min(point_segment_distance(p_ne, pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts)))
        best = max(best, d if point_in_polygon(p_ne, pts) else -d)
    return best


def _inside_px4_item(
    fence: AppFence,
    home_ne: tuple[float, float],
    circle_clear_m: float,
    home_clear_m: float,
    cylinder_m: float,
    gf: GeofenceConfig,
) -> CheckItem:
    """The app fence inside both of PX4's horizontal fences by the margin: the uploaded circle
    (``circle_clear_m``: its least distance beyond the app fence) and the GF_MAX_HOR_DIST cylinder,
    which PX4 draws around the *current* home (moved to the last landing spot). A FAIL names the
    fence that is too close and what would fix it."""
    name, margin = "app fence inside PX4 fence", gf.px4_fence_margin_m
    if math.isinf(circle_clear_m) and cylinder_m <= 0:
        return CheckItem(name, "FAIL", "PX4 has no horizontal fence at all")
    parts, problems = [], []
    if not math.isinf(circle_clear_m):
        parts.append(f"PX4's fence {circle_clear_m:.1f} m beyond it")
        if circle_clear_m < margin - 0.05:  # the uploaded radius is rounded to 0.1 m
            problems.append(f"PX4's fence is only {circle_clear_m:.1f} m beyond the app fence (need {margin:g} m)")
        if home_clear_m <= 0:
            problems.append("home is OUTSIDE PX4's fence")
    if cylinder_m > 0:
        reach = fence.max_distance_from(home_ne)
        parts.append(f"GF_MAX_HOR_DIST {cylinder_m:g} m around home {cylinder_m - reach:.1f} m beyond it")
        if cylinder_m - reach < margin - 0.05:
            moved = math.hypot(home_ne[0] - fence.origin_ne[0], home_ne[1] - fence.origin_ne[1])
            problems.append(
                f"PX4's GF_MAX_HOR_DIST cylinder ({cylinder_m:g} m) is drawn around home, {moved:.0f} m from the "
                f"fence centre since the last landing: the app fence reaches {reach:.0f} m from it, so PX4 would "
                f"return before the app's own fence; set GF_MAX_HOR_DIST >= {reach + margin:.0f} m (or restart "
                "PX4 where the fence is centred)"
            )
    detail = "; ".join(problems) if problems else f"{'; '.join(parts)} (need >= {margin:g} m)"
    return CheckItem(name, "FAIL" if problems else "PASS", detail)


def _matches(have: int | float, want: int | float, tol: float) -> bool:
    """A vehicle value equals the approved one: exactly for INT32, within ``tol`` (relative) for FLOAT."""
    if isinstance(want, int):
        return have == want
    return abs(float(have) - float(want)) <= tol * max(1.0, abs(float(want)))


async def _param_items(config: AppConfig, vehicle: Vehicle) -> tuple[list[CheckItem], dict[str, int | float]]:
    items: list[CheckItem] = []
    values: dict[str, int | float] = {}
    tol = config.px4_profile.float_tolerance
    for name, want in config.px4_profile.params.items():
        kind: type[int] | type[float] = int if isinstance(want, int) else float
        try:
            have = await vehicle.get_param(name, kind)
        except VehicleError as exc:
            items.append(CheckItem(f"param {name}", "FAIL", f"cannot read ({exc})"))
            continue
        values[name] = have
        same = _matches(have, want, tol)
        shown, approved = px4_value_meaning(name, have), px4_value_meaning(name, want)
        items.append(
            CheckItem(
                f"param {name}",
                "PASS" if same else "FAIL",
                f"{shown} (approved {approved})" if same else f"{shown}, approved profile says {approved}",
            )
        )
    return items, values


async def _station_item(config: AppConfig) -> CheckItem:
    """The ground station as the flight will use it: server ready, model loaded and ready, its
    tensors as the contract says (the same probe the perceptor makes before its first frame)."""
    from flight_app.perception.remote import RemotePerceptor, StationError

    p = config.perception
    url = p.remote_url
    assert url is not None  # the caller checks

    def probe() -> str:
        with RemotePerceptor(url, model=p.remote_model, timeout_s=max(p.remote_timeout_s, 2.0)) as remote:
            return remote.probe()

    try:
        return CheckItem("ground station", "PASS", await asyncio.to_thread(probe))
    except StationError as exc:
        return CheckItem("ground station", "FAIL", str(exc))


def _disk_item(config: AppConfig) -> CheckItem:
    if not config.recorder.enabled:
        return CheckItem("disk space", "WARN", "recorder disabled: this flight will not be recorded")
    path = Path(config.recorder.directory).resolve()
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free_mb = shutil.disk_usage(probe).free / 1e6
    need = config.recorder.min_free_disk_mb
    status: Status = "PASS" if free_mb >= need else "FAIL"
    return CheckItem("disk space", status, f"{free_mb:,.0f} MB free at {probe} (need {need:,} MB)")


def _runtime_item(config: AppConfig) -> CheckItem:
    """Whether the event loop (setpoint pump, monitor) will get the real-time priority it asks for."""
    rt = config.runtime
    where = "perception and mapping in child processes" if rt.compute == "process" else "all work in this process"
    if rt.realtime_priority == 0:
        return CheckItem("loop priority", "PASS", f"normal scheduling (runtime.realtime_priority 0); {where}")
    refused = realtime_refused(rt.realtime_priority)
    if refused is None:
        return CheckItem("loop priority", "PASS", f"SCHED_FIFO {rt.realtime_priority} permitted; {where}")
    return CheckItem(
        "loop priority",
        "WARN",
        f"SCHED_FIFO {rt.realtime_priority} refused ({refused}): the loop will run at normal priority; the systemd "
        "unit allows it (LimitRTPRIO=20), elsewhere it needs CAP_SYS_NICE",
    )


@dataclass
class CheckContext:
    """What the vehicle checks share: the config, the vehicle, its state (a check may refresh it,
    as the ground-mode check does after selecting Hold) and the PX4 parameters read."""

    config: AppConfig
    vehicle: Vehicle
    state: VehicleState
    params: dict[str, int | float] = field(default_factory=dict)


@dataclass(frozen=True)
class Check:
    """One pre-flight check, registered the way PX4's arming checks are: its name (the first item
    it reports under) and what it runs, which judges and reports its own items."""

    name: str
    run: Callable[[CheckContext], Awaitable[list[CheckItem]]]


async def _link_check(ctx: CheckContext) -> list[CheckItem]:
    url = ctx.config.vehicle.url
    if ctx.state.duplicate_system:
        why = f"two autopilots with the same system id on {url}: their telemetry is mixed; "
        return [CheckItem("vehicle link", "FAIL", why + "give each its own MAV_SYS_ID or port")]
    return [CheckItem("vehicle link", "PASS", f"PX4 on {url}")]


async def _ground_mode_check(ctx: CheckContext) -> list[CheckItem]:
    item, ctx.state = await _ground_mode_item(ctx.vehicle, ctx.state)
    return [] if item is None else [item]


async def _health_check(ctx: CheckContext) -> list[CheckItem]:
    return [_health_item(ctx.config, ctx.state, await ctx.vehicle.arming_check())]


async def _gps_check(ctx: CheckContext) -> list[CheckItem]:
    s, need = ctx.state, ctx.config.failsafe.gps_min_satellites
    ok = s.gps_fix_type >= 3 and s.gps_satellites >= need
    detail = f"fix type {s.gps_fix_type}, {s.gps_satellites} satellites (need 3-D, >= {need})"
    return [CheckItem("gps", "PASS" if ok else "FAIL", detail)]


async def _battery_check(ctx: CheckContext) -> list[CheckItem]:
    pct, return_pct = ctx.state.battery_pct, ctx.config.failsafe.battery_return_pct
    if pct is None:
        return [CheckItem("battery", "FAIL", "no battery telemetry")]
    status: Status = "FAIL" if pct <= return_pct else "WARN" if pct < return_pct + 30 else "PASS"
    return [CheckItem("battery", status, f"{pct:.0f} % (return at {return_pct:g} %)")]


async def _landed_check(ctx: CheckContext) -> list[CheckItem]:
    s = ctx.state
    if not s.ground_state_known:
        return [CheckItem("landed and disarmed", "FAIL", "no armed / landed telemetry from the vehicle")]
    ok = s.on_ground and not s.armed
    detail = f"landed state {s.landed_state}, {'armed' if s.armed else 'disarmed'}"
    return [CheckItem("landed and disarmed", "PASS" if ok else "FAIL", detail)]


async def _params_check(ctx: CheckContext) -> list[CheckItem]:
    items, ctx.params = await _param_items(ctx.config, ctx.vehicle)
    return items


async def _fence_check(ctx: CheckContext) -> list[CheckItem]:
    return await _fence_items(ctx.config, ctx.vehicle, ctx.state, ctx.params)


#: The vehicle's checks, in the order they run and report (the fence check uses the parameters read).
VEHICLE_CHECKS: tuple[Check, ...] = (
    Check("vehicle link", _link_check),
    Check("ground mode", _ground_mode_check),
    Check("health", _health_check),
    Check("gps", _gps_check),
    Check("battery", _battery_check),
    Check("landed and disarmed", _landed_check),
    Check("param", _params_check),
    Check("px4 geofence", _fence_check),
)


async def run_checks(config: AppConfig, vehicle: Vehicle | None, connect_error: str | None = None) -> CheckReport:
    """Evaluate every item. ``vehicle`` is None when the link could not be made (``connect_error``)."""
    items = [CheckItem("config", "PASS", "valid")]
    if vehicle is None:
        items.append(CheckItem("vehicle link", "FAIL", connect_error or "not connected"))
        items.append(_disk_item(config))
        return CheckReport(items)
    await settled_state(vehicle)
    await asyncio.sleep(0.5)  # long enough for interleaved samples of a second autopilot to show
    ctx = CheckContext(config, vehicle, vehicle.state())
    for check in VEHICLE_CHECKS:
        items += await check.run(ctx)
    items.append(_disk_item(config))
    items.append(_runtime_item(config))
    items += await _payload_items(config)
    return CheckReport(items)


async def _ground_mode_item(vehicle: Vehicle, state: VehicleState) -> tuple[CheckItem | None, VehicleState]:
    """After an offboard flight PX4 lands, disarms and goes back to the last mode a user chose:
    OFFBOARD, without a signal, so the next arm is refused ("Resolve system health failures
    first"). A disarmed vehicle on the ground in OFFBOARD is switched to Hold (a mode change on the
    ground, nothing moves); the check reports it."""
    if not (state.ground_state_known and state.on_ground and not state.armed and state.flight_mode == "OFFBOARD"):
        return None, state
    result = await vehicle.hold()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 5.0
    while loop.time() < deadline:
        after = vehicle.state()
        # PX4's arming-check report follows the mode change a moment later (about once a second).
        if after.flight_mode == "HOLD" and after.armable and (await vehicle.arming_check())[0] is not False:
            break
        await asyncio.sleep(0.2)
    after = vehicle.state()
    ok = after.flight_mode == "HOLD"
    detail = f"left in OFFBOARD by the last flight: Hold selected ({result})"
    item = CheckItem("ground mode", "PASS" if ok else "FAIL", detail if ok else f"{detail}; still {after.flight_mode}")
    return item, after


def _health_item(config: AppConfig, state: VehicleState, arming: tuple[bool | None, list[str]]) -> CheckItem:
    """PX4's health flags with PX4's own reasons (its arming-check problems for the current mode, its
    latest refusals), and the likeliest cause said plainly."""
    can_arm, problems = arming
    health = [
        ("local position", state.local_position_ok),
        ("global position", state.global_position_ok),
        ("home position", state.home_position_ok),
        ("armable", state.armable and can_arm is not False),
    ]
    bad = [name for name, ok in health if not ok]
    if not bad:
        return CheckItem("health", "PASS", "all ok" + (f" (PX4 notes: {' | '.join(problems)})" if problems else ""))
    detail = "not ok: " + ", ".join(bad)
    reasons = problems or px4_reasons(state)
    if reasons:
        detail += "; PX4 says: " + " | ".join(reasons)
    needs_gcs = int(config.px4_profile.params.get("NAV_DLL_ACT", 0)) > 0
    said_gcs = any("gcs" in r.lower() or "ground control" in r.lower() for r in reasons)
    if "armable" in bad and needs_gcs and (said_gcs or not reasons):
        detail += (
            "; with NAV_DLL_ACT > 0 PX4 arms only while a ground station (QGroundControl) is connected: "
            "connect one (the data-link-loss failsafe stays on)"
        )
    return CheckItem("health", "FAIL", detail)


async def settled_state(vehicle: Vehicle, timeout_s: float = 5.0) -> VehicleState:
    """Wait (briefly) until the slow streams (health, GPS, battery, home, armed, landed) have arrived."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        s = vehicle.state()
        slow = (s.health_t_s, s.gps_t_s, s.battery_t_s, s.armed_t_s, s.landed_t_s)
        if all(math.isfinite(t) for t in slow) and s.home_ned_m is not None:
            return s
        await asyncio.sleep(0.1)
    return vehicle.state()


async def _fence_items(
    config: AppConfig, vehicle: Vehicle, state: VehicleState, params: dict[str, int | float]
) -> list[CheckItem]:
    items: list[CheckItem] = []
    gf = config.safety.geofence
    if state.home_latlon_alt is None or state.home_ned_m is None:
        return [CheckItem("geofence", "FAIL", "home position unknown: cannot check the fences")]
    try:
        fence = app_fence(config, state)
    except FenceError as exc:
        return [CheckItem("app geofence", "FAIL", str(exc))]
    off = math.hypot(fence.home_ned_m[0] - fence.origin_ne[0], fence.home_ned_m[1] - fence.origin_ne[1])
    items.append(
        CheckItem(
            "app geofence",
            "PASS",
            f"home inside ({off:.0f} m from the fence centre, PX4's local origin); "
            f"reaches {fence.max_extent_m():.0f} m from the centre",
        )
    )
    home_ll = state.home_latlon_alt[:2]
    expected = expected_px4_fence(config, fence, home_ll)
    try:
        on_vehicle = await vehicle.download_geofence()
    except VehicleError as exc:
        return [*items, CheckItem("px4 geofence", "FAIL", str(exc))]
    # Home (and so the derived origin) is re-measured each time: allow that much drift of the centre.
    same = on_vehicle.same_as(expected, tol_deg=HOME_REMEASURE_M / 111_000.0, tol_m=HOME_REMEASURE_M)
    items.append(
        CheckItem(
            "px4 geofence",
            "PASS" if same else "FAIL",
            "uploaded and read back identical"
            if same
            else f"vehicle has {len(on_vehicle.polygons)} polygons / {len(on_vehicle.circles)} circles, not the "
            "app's fence: run `flight-app safety-check --apply-profile`",
        )
    )
    home_ne = (state.home_ned_m[0], state.home_ned_m[1])
    # Everything below is checked on what the vehicle really holds.
    worst = min(
        _clearance_in_px4_fence((p[0] - home_ne[0], p[1] - home_ne[1]), on_vehicle, home_ll)
        for p in fence.boundary_samples()
    )
    home_clear = _clearance_in_px4_fence((0.0, 0.0), on_vehicle, home_ll)
    items.append(_inside_px4_item(fence, home_ne, worst, home_clear, float(params.get("GF_MAX_HOR_DIST", 0.0)), gf))
    return items + _altitude_items(config, params)


def _altitude_items(config: AppConfig, params: dict[str, int | float]) -> list[CheckItem]:
    """The app's ceiling inside PX4's vertical fence, and PX4's return altitude under the ceiling."""
    gf = config.safety.geofence
    vertical = float(params.get("GF_MAX_VER_DIST", 0.0))
    v_ok = vertical <= 0 or vertical >= gf.ceiling_m + min(gf.px4_fence_margin_m, 10.0)
    items = [
        CheckItem(
            "ceiling inside PX4 fence",
            "PASS" if v_ok and vertical > 0 else ("WARN" if v_ok else "FAIL"),
            f"app ceiling {gf.ceiling_m:g} m, GF_MAX_VER_DIST {vertical:g} m"
            + (" (PX4 vertical fence off)" if vertical <= 0 else ""),
        )
    ]
    rtl = params.get("RTL_RETURN_ALT")
    if rtl is not None:
        # PX4's return climbs to RTL_RETURN_ALT and overshoots it a little (30.15 m for 30 m on SITL).
        highest = gf.ceiling_m - config.safety.limits.vertical_margin_m
        items.append(
            CheckItem(
                "return altitude",
                "PASS" if float(rtl) <= highest else "FAIL",
                f"RTL_RETURN_ALT {float(rtl):g} m, at most {highest:g} m (app ceiling {gf.ceiling_m:g} m "
                f"- vertical margin {config.safety.limits.vertical_margin_m:g} m)",
            )
        )
    return items


def _file_items(config: AppConfig) -> list[CheckItem]:
    """Camera and model files (local file checks)."""
    items: list[CheckItem] = []
    cam = config.camera.source
    if cam == "sim":
        items.append(CheckItem("camera", "PASS", "simulated camera"))
    elif cam == "playback":
        path = config.camera.playback_file
        exists = path is not None and Path(path).is_file()
        items.append(CheckItem("camera", "PASS" if exists else "FAIL", f"recording {path}"))
    if config.perception.backend == "ground_truth":
        items.append(CheckItem("models", "PASS", "ground-truth perception (simulator)"))
    return items


def _model_item(config: AppConfig) -> CheckItem:
    """Load the local models as the flight will (hashes, tensors, providers, one warm-up inference)."""
    from flight_app.perception.manifest import ManifestError
    from flight_app.perception.onnx_models import OnnxPerceptor

    p = config.perception
    try:
        d = OnnxPerceptor(p.manifest, providers=p.providers, trt_cache_dir=p.tensorrt_cache_dir).describe()
    except ManifestError as exc:
        return CheckItem("models", "FAIL", str(exc))
    gpu = [x for x in d["providers"] if x != "CPUExecutionProvider"]
    wanted_gpu = any(x != "cpu" for x in p.providers)
    return CheckItem(
        "models",
        "WARN" if wanted_gpu and not gpu else "PASS",
        f"providers {d['providers']}, warm-up {d['warmup_ms']:g} ms",
    )


def _key_file_item(key_file: Path) -> CheckItem:
    """A missing or unreadable API key file is a FAIL line (it was a traceback at planner start)."""
    try:
        readable = bool(Path(key_file).read_text(encoding="utf-8").strip())
    except OSError as exc:
        return CheckItem("llm api key", "FAIL", f"cannot read {key_file}: {exc.strerror or exc}")
    return CheckItem(
        "llm api key", "PASS" if readable else "FAIL", f"{key_file} {'readable' if readable else 'is empty'}"
    )


async def llm_items(config: AppConfig) -> list[CheckItem]:
    """The LLM as the flight will use it: the key file, the server's model list (``GET /models``),
    the configured model among them, the key accepted, and the output mode accepted by a one-token
    probe (with ``auto``: which mode the server settles on)."""
    from flight_app.planning.llm_client import ChatClient, LlmError

    cfg = config.planner.llm
    items: list[CheckItem] = []
    if cfg.api_key_file is not None:
        items.append(_key_file_item(cfg.api_key_file))
        if items[-1].status == "FAIL":
            return items
    try:
        client = ChatClient(cfg)
    except LlmError as exc:
        return [*items, CheckItem("llm api key", "FAIL", str(exc))]
    async with client:
        try:
            models = await client.list_models()
        except LlmError as exc:
            return [*items, CheckItem("llm endpoint", "FAIL", f"{cfg.base_url}: {exc}")]
        items.append(CheckItem("llm endpoint", "PASS", f"{cfg.base_url}: {len(models)} model(s) offered"))
        if cfg.model is not None and cfg.model not in models:
            shown = ", ".join(models[:10]) or "none"
            return [*items, CheckItem("llm model", "FAIL", f"{cfg.model!r} is not offered (the server has {shown})")]
        try:
            model = await client.model()
            probe = await client.complete(
                [{"role": "user", "content": 'Answer with the JSON object {"ok": true}.'}],
                schema={"type": "object", "properties": {"ok": {"type": "boolean"}}},
                name="probe",
                max_tokens=1,
            )
        except LlmError as exc:
            name = "llm model" if exc.kind == LlmErrorKind.CONFIG else "llm output mode"
            return [*items, CheckItem(name, "FAIL", str(exc))]
        items.append(CheckItem("llm model", "PASS", f"{model}" + ("" if cfg.model else " (the server's only model)")))
        chosen = client.output_mode + (" (negotiated)" if cfg.output_mode == "auto" else "")
        items.append(
            CheckItem("llm output mode", "PASS", f"{chosen} accepted; a 1-token probe took {probe.latency_s:.2f} s")
        )
    return items


async def _realsense_item(config: AppConfig) -> CheckItem:
    """Open the RealSense as the flight will and read one aligned frame pair."""
    from flight_app.sources.realsense import judge_camera, probe_camera

    probe = await asyncio.to_thread(probe_camera, config.camera)
    status, detail = judge_camera(config.camera, probe)
    return CheckItem("camera", status, detail)  # type: ignore[arg-type]


async def _payload_items(config: AppConfig) -> list[CheckItem]:
    """Camera, models, ground station and LLM endpoint, when the config uses them."""
    items = _file_items(config)
    if config.camera.source == "realsense":
        items.insert(0, await _realsense_item(config))
    if config.perception.backend == "onnx" or (
        config.perception.backend == "remote" and config.perception.fallback_to_local
    ):
        items.append(await asyncio.to_thread(_model_item, config))
    if config.perception.backend == "remote" and config.perception.remote_url:
        items.append(await _station_item(config))
    if config.planner.kind == "llm":
        items.extend(await llm_items(config))
    else:
        items.append(CheckItem("llm endpoint", "WARN", f"planner '{config.planner.kind}' uses no LLM"))
    return items


async def profile_changes(config: AppConfig, vehicle: Vehicle) -> list[tuple[str, int | float | None, int | float]]:
    """(name, current value or None if unreadable, approved value) for every parameter that differs."""
    out: list[tuple[str, int | float | None, int | float]] = []
    tol = config.px4_profile.float_tolerance
    for name, want in config.px4_profile.params.items():
        kind: type[int] | type[float] = int if isinstance(want, int) else float
        try:
            have: int | float | None = await vehicle.get_param(name, kind)
        except VehicleError:
            have = None
        if have is None or not _matches(have, want, tol):
            out.append((name, have, want))
    return out


async def apply_profile(config: AppConfig, vehicle: Vehicle) -> list[str]:
    """Write the approved parameters and upload the app's PX4 fence; returns what was done."""
    done: list[str] = []
    for name, _, want in await profile_changes(config, vehicle):
        result = await vehicle.set_param(name, want)
        done.append(str(result))
    state = await settled_state(vehicle)
    if state.home_latlon_alt is None:
        done.append("geofence: home position unknown, not uploaded")
        return done
    fence = app_fence(config, state)
    result = await vehicle.upload_geofence(expected_px4_fence(config, fence, state.home_latlon_alt[:2]))
    done.append(str(result))
    return done

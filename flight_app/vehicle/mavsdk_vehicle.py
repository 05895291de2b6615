"""PX4 through MAVSDK 4.x (the native binding: no mavsdk_server, no gRPC). The only module that
imports mavsdk.

* Connects by URL (``udpin://``, ``udpout://``, ``tcpin://``, ``tcpout://``, ``serial://``), finds the
  autopilot and checks it is PX4.
* One small task per telemetry stream writes the latest value with a monotonic timestamp into one
  immutable :class:`VehicleState` (MAVSDK's stream queues are unbounded; reading only the newest
  value keeps a slow consumer from deciding on 3 s old samples). ``state()`` never awaits.
* Every command has a deadline. A timed-out command may still have happened (MAVSDK keeps retrying in
  its own thread), so each result is reconciled against telemetry.
* MAVSDK's C++ log goes to structlog instead of stdout.
"""

from __future__ import annotations

import asyncio
import functools
import math
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.events import EventsAsync
from mavsdk.asyncio.plugins.geofence import Circle, FenceType, GeofenceAsync, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.server_utility import ServerUtilityAsync, StatusTextType
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from flight_app.clock import Clock, RealClock
from flight_app.geo import latlon_to_ne
from flight_app.logs import get_logger, redact
from flight_app.vehicle.base import CommandResult, FenceCircle, Px4Fence, VehicleError, gcs_text
from flight_app.vehicle.setpoint import ApprovedSetpoint
from flight_app.vehicle.state import FLIGHT_MODES, VehicleState, px4_reasons

log = get_logger("vehicle")
_PX4_MESSAGES = 20  # PX4 STATUSTEXT lines kept in the state
_mavsdk_log = get_logger("mavsdk")

_SEVERITY = {
    "info": StatusTextType.INFO,
    "notice": StatusTextType.NOTICE,
    "warning": StatusTextType.WARNING,
    "error": StatusTextType.ERROR,
    "critical": StatusTextType.CRITICAL,
}


@functools.cache
def route_mavsdk_logs() -> None:
    """Send MAVSDK's C++ log lines to structlog (once per process)."""
    from mavsdk.logging import LogLevel, log_subscribe

    levels = {LogLevel.DEBUG: "debug", LogLevel.INFO: "info", LogLevel.WARN: "warning", LogLevel.ERROR: "error"}

    def forward(level: Any, message: str, file: str | None, line: int) -> bool:
        getattr(_mavsdk_log, levels.get(level, "info"))(
            "mavsdk", message=message, src=f"{file}:{line}" if file else None
        )
        return True  # suppress MAVSDK's own stdout print

    log_subscribe(forward)


class MavsdkVehicle:
    """A PX4 vehicle over MAVSDK. Use ``async with MavsdkVehicle(url) as v:``."""

    def __init__(
        self,
        url: str,
        *,
        connect_timeout_s: float = 10.0,
        command_timeout_s: float = 5.0,
        clock: Clock | None = None,
    ) -> None:
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.command_timeout_s = command_timeout_s
        self._clock = clock or RealClock()
        self._state = VehicleState()
        self._mavsdk: Mavsdk | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._system: Any = None
        self._last_stamp_s = 0.0  # the autopilot's boot clock in the last attitude sample
        self._clock_jumps: list[float] = []  # when that clock went backwards (host monotonic)

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> MavsdkVehicle:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> None:
        """Open the link and find a PX4; raises VehicleError (and releases MAVSDK) when it cannot."""
        route_mavsdk_logs()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        try:
            await self._find_px4()
        except BaseException:
            await self.close()
            raise
        self._telemetry = TelemetryAsync(self._system)
        self._action = ActionAsync(self._system)
        self._offboard = OffboardAsync(self._system)
        self._param = ParamAsync(self._system)
        self._geofence = GeofenceAsync(self._system)
        self._server = ServerUtilityAsync(self._system)
        self._events = EventsAsync(self._system)
        now = self._clock.monotonic()
        self._state = self._state.with_(connected=True, connected_t_s=now)
        self._start_pumps()
        log.info("vehicle.connected", url=self.url)

    async def _find_px4(self) -> None:
        assert self._mavsdk is not None
        try:
            await asyncio.wait_for(self._mavsdk.add_any_connection(self.url), self.command_timeout_s)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            raise VehicleError(f"cannot open {self.url}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s=self.connect_timeout_s)
        if system is None:
            raise VehicleError(f"no autopilot heard on {self.url} within {self.connect_timeout_s:g} s")
        autopilot = await system.autopilot_type()
        if autopilot != Autopilot.PX4:
            raise VehicleError(f"the autopilot on {self.url} reports {Autopilot(autopilot).name}, not PX4")
        self._system = system

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    def state(self) -> VehicleState:
        return self._state

    # ------------------------------------------------------------------ telemetry pumps
    def _start_pumps(self) -> None:
        t = self._telemetry
        pumps: list[tuple[str, Callable[[], AsyncIterator[Any]], Callable[[Any, float], dict[str, Any]]]] = [
            ("position", t.subscribe_position_velocity_ned, _position),
            ("attitude", t.subscribe_attitude_quaternion, self._attitude),
            ("mode", t.subscribe_flight_mode, lambda v, now: {"flight_mode": _mode(v), "mode_t_s": now}),
            ("armed", t.subscribe_armed, lambda v, now: {"armed": bool(v), "armed_t_s": now}),
            ("in_air", t.subscribe_in_air, lambda v, now: {"in_air": bool(v)}),
            ("landed", t.subscribe_landed_state, lambda v, now: {"landed_state": v.name, "landed_t_s": now}),
            ("battery", t.subscribe_battery, _battery),
            ("gps", t.subscribe_gps_info, _gps),
            ("health", t.subscribe_health, _health),
            ("rc", t.subscribe_rc_status, lambda v, now: {"rc_available": bool(v.is_available), "rc_t_s": now}),
            ("home", t.subscribe_home, lambda v, now: {"home_latlon_alt": _lla(v)}),
            ("global", t.subscribe_position, lambda v, now: {"global_latlon_alt": _lla(v)}),
            ("status_text", t.subscribe_status_text, self._px4_message),
            # PX4 1.18 gives its reasons (arming denied, failsafes) as MAVLink events, not STATUSTEXT.
            ("events", self._events.subscribe_events, self._px4_event),
        ]  # fmt: skip
        for name, subscribe, convert in pumps:
            self._spawn(self._pump(name, subscribe, convert))
        self._spawn(self._connection_pump())

    def _attitude(self, q: Any, now: float) -> dict[str, Any]:
        """Attitude, and a watch on the autopilot's boot clock: MAVSDK merges two autopilots that
        share a system id into one system, whose samples then jump back and forth between their two
        boot clocks. One jump is a reboot; several within 10 s are two vehicles on one link."""
        changes = _attitude(q, now)
        stamp_s = float(getattr(q, "timestamp_us", 0) or 0) / 1e6
        if stamp_s > 0:
            if stamp_s + 0.2 < self._last_stamp_s:
                self._clock_jumps = [t for t in self._clock_jumps if now - t < 10.0] + [now]
                if len(self._clock_jumps) >= 3 and not self._state.duplicate_system:
                    log.error("vehicle.two_autopilots", hint="two systems with one system id on this link")
                    changes["duplicate_system"] = True
            self._last_stamp_s = stamp_s
        return changes

    def _px4_message(self, v: Any, now: float) -> dict[str, Any]:
        return self._remember(f"{getattr(v.type, 'name', v.type)}: {v.text}")

    def _px4_event(self, v: Any, now: float) -> dict[str, Any]:
        return self._remember(str(v.message))

    def _remember(self, text: str) -> dict[str, Any]:
        log.debug("vehicle.px4_says", text=text)
        return {"px4_messages": (*self._state.px4_messages[-(_PX4_MESSAGES - 1) :], text)}

    async def arming_check(self) -> tuple[bool | None, list[str]]:
        """PX4's own health and arming check for the current mode: (can arm, the problems in PX4's
        words, e.g. "No connection to the ground control station"); (None, []) when PX4 gives none."""
        try:
            report = await asyncio.wait_for(self._events.get_health_and_arming_checks_report(), 2.0)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            log.info("vehicle.arming_check_unavailable", error=repr(exc))
            return None, []
        mode = report.current_mode_intention
        return bool(mode.can_arm_or_run), [str(p.message) for p in mode.problems]

    def _spawn(self, coro: Awaitable[None]) -> None:
        task: asyncio.Task[None] = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _pump(
        self,
        name: str,
        subscribe: Callable[[], AsyncIterator[Any]],
        convert: Callable[[Any, float], dict[str, Any]],
    ) -> None:
        """Copy the newest value of one stream into the state; restart the stream if it fails."""
        while True:
            try:
                async for value in subscribe():
                    changes = convert(value, self._clock.monotonic())
                    state = self._state.with_(**changes)
                    self._state = state.with_(home_ned_m=_home_ned(state))
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a stream must never take the app down; it is restarted
                log.warning("vehicle.stream_failed", stream=name, error=repr(exc))
            await asyncio.sleep(0.5)

    async def _connection_pump(self) -> None:
        while True:
            try:
                async for connected in self._system.is_connected_state():
                    self._state = self._state.with_(connected=bool(connected), connected_t_s=self._clock.monotonic())
                    log.warning("vehicle.link", connected=bool(connected))
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                log.warning("vehicle.stream_failed", stream="connection", error=repr(exc))
            await asyncio.sleep(0.5)

    # ------------------------------------------------------------------ commands
    async def _command(
        self, name: str, call: Callable[[], Awaitable[Any]], happened: Callable[[VehicleState], bool] | None = None
    ) -> CommandResult:
        """Run one MAVSDK call with the deadline; on a time-out ask telemetry whether it happened."""
        try:
            await asyncio.wait_for(call(), self.command_timeout_s)
        except asyncio.TimeoutError:
            if happened is not None:
                await asyncio.sleep(0.3)
                if happened(self._state):
                    log.warning("vehicle.command_timeout_but_happened", command=name)
                    return CommandResult(True, name, "timed out, but telemetry shows it happened", timed_out=True)
            log.error("vehicle.command_timeout", command=name, timeout_s=self.command_timeout_s)
            return CommandResult(False, name, f"no answer within {self.command_timeout_s:g} s", timed_out=True)
        except MavsdkError as exc:
            result = getattr(getattr(exc, "result", None), "name", type(exc).__name__)
            await asyncio.sleep(0.3)  # PX4 sends its reason (STATUSTEXT) with or just after the refusal
            reasons = px4_reasons(self._state)
            log.warning("vehicle.command_failed", command=name, result=result, px4_says=reasons)
            return CommandResult(False, name, f"{result}" + (f"; PX4 says: {' | '.join(reasons)}" if reasons else ""))
        log.info("vehicle.command", command=name)
        return CommandResult(True, name)

    async def arm(self) -> CommandResult:
        result = await self._command("arm", self._action.arm, lambda s: s.armed)
        if result.ok:
            return result
        _, problems = await self.arming_check()
        return CommandResult(
            False, "arm", result.detail + (f"; PX4 checks: {' | '.join(problems)}" if problems else "")
        )

    async def disarm(self) -> CommandResult:
        return await self._command("disarm", self._action.disarm, lambda s: not s.armed)

    async def takeoff(self, altitude_m: float) -> CommandResult:
        set_alt = await self._command("set_takeoff_altitude", lambda: self._action.set_takeoff_altitude(altitude_m))
        if not set_alt.ok:
            return set_alt
        # PX4 takes off to MIS_TAKEOFF_ALT as its navigator last read it: a take-off sent right after
        # the parameter climbed to the old 2.5 m on PX4 SITL. Read it back, give PX4 a moment.
        try:
            have = await self.get_param("MIS_TAKEOFF_ALT", float)
        except VehicleError as exc:
            return CommandResult(False, "takeoff", f"cannot confirm MIS_TAKEOFF_ALT: {exc}")
        if abs(float(have) - altitude_m) > 0.05:
            return CommandResult(False, "takeoff", f"MIS_TAKEOFF_ALT is {have} m, not {altitude_m:g} m")
        await asyncio.sleep(0.5)
        return await self._command("takeoff", self._action.takeoff, lambda s: s.flight_mode == "TAKEOFF" or s.in_air)

    async def land(self) -> CommandResult:
        return await self._command("land", self._action.land, lambda s: s.flight_mode == "LAND")

    async def return_to_launch(self) -> CommandResult:
        return await self._command(
            "return_to_launch", self._action.return_to_launch, lambda s: s.flight_mode == "RETURN"
        )

    async def hold(self) -> CommandResult:
        return await self._command("hold", self._action.hold, lambda s: s.flight_mode == "HOLD")

    async def start_offboard(self, hold: ApprovedSetpoint) -> CommandResult:
        # PX4 engages offboard only after > 1 s of setpoints: stream first, then switch.
        t_end = self._clock.monotonic() + 1.2
        while self._clock.monotonic() < t_end:
            await self.send(hold)
            await self._clock.sleep(0.05)
        started = await self._command("start_offboard", self._offboard.start)
        if not started.ok:
            return started
        deadline = self._clock.monotonic() + 2.0
        while self._clock.monotonic() < deadline:
            if self._state.flight_mode == "OFFBOARD":
                return CommandResult(True, "start_offboard", "mode confirmed by telemetry")
            await self.send(hold)
            await self._clock.sleep(0.05)
        return CommandResult(False, "start_offboard", f"PX4 stayed in {self._state.flight_mode}")

    async def send(self, setpoint: ApprovedSetpoint) -> None:
        if not isinstance(setpoint, ApprovedSetpoint):
            raise TypeError("only safety-gate setpoints reach the autopilot")
        sp = PositionNedYaw(setpoint.north_m, setpoint.east_m, setpoint.down_m, setpoint.yaw_deg)
        try:
            await asyncio.wait_for(self._offboard.set_position_ned(sp), 1.0)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            log.warning("vehicle.setpoint_failed", error=repr(exc))

    # ------------------------------------------------------------------ parameters and fence
    async def get_param(self, name: str, kind: type[int] | type[float]) -> int | float:
        call = self._param.get_param_int if kind is int else self._param.get_param_float
        try:
            value = await asyncio.wait_for(call(name), self.command_timeout_s)
        except asyncio.TimeoutError:
            raise VehicleError(f"parameter {name}: no answer within {self.command_timeout_s:g} s") from None
        except MavsdkError as exc:
            raise VehicleError(f"parameter {name}: {getattr(exc, 'result', exc)}") from None
        return int(value) if kind is int else float(value)

    async def set_param(self, name: str, value: int | float) -> CommandResult:
        if isinstance(value, int) and not isinstance(value, bool):
            return await self._command(f"set {name}={value}", lambda: self._param.set_param_int(name, value))
        return await self._command(f"set {name}={value}", lambda: self._param.set_param_float(name, float(value)))

    async def upload_geofence(self, fence: Px4Fence) -> CommandResult:
        polygons = [Polygon([Point(lat, lon) for lat, lon in poly], FenceType.INCLUSION) for poly in fence.polygons]
        circles = [Circle(Point(c.lat_deg, c.lon_deg), c.radius_m, FenceType.INCLUSION) for c in fence.circles]
        data = GeofenceData(polygons=polygons, circles=circles)
        return await self._command("upload_geofence", lambda: self._geofence.upload_geofence(data))

    async def download_geofence(self) -> Px4Fence:
        try:
            data = await asyncio.wait_for(self._geofence.download_geofence(), self.command_timeout_s)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            raise VehicleError(f"geofence download failed: {getattr(exc, 'result', exc)!s}") from None
        polygons = tuple(
            tuple((p.latitude_deg, p.longitude_deg) for p in poly.points)
            for poly in data.polygons
            if poly.fence_type == FenceType.INCLUSION
        )
        circles = tuple(
            FenceCircle(c.point.latitude_deg, c.point.longitude_deg, c.radius)
            for c in data.circles
            if c.fence_type == FenceType.INCLUSION
        )
        return Px4Fence(polygons, circles)

    async def status_text(self, text: str, severity: str = "info") -> None:
        """One message to the ground station, whole: MAVSDK sends a text over 50 characters in
        STATUSTEXT chunks (``id`` / ``chunk_seq``), which QGroundControl joins again."""
        try:
            level = _SEVERITY.get(severity, StatusTextType.INFO)
            await asyncio.wait_for(self._server.send_status_text(level, gcs_text(redact(text))), 1.0)
        except Exception as exc:  # telling the ground station must never break the flight
            log.warning("vehicle.status_text_failed", error=repr(exc))


# ---------------------------------------------------------------------- stream converters (pure)
def _mode(value: Any) -> str:
    name = getattr(value, "name", str(value))
    return {"RETURN_TO_LAUNCH": "RETURN"}.get(name, name if name in FLIGHT_MODES else "UNKNOWN")


def _lla(v: Any) -> tuple[float, float, float]:
    return (float(v.latitude_deg), float(v.longitude_deg), float(v.absolute_altitude_m))


def _position(v: Any, now: float) -> dict[str, Any]:
    p, vel = v.position, v.velocity
    return {
        "position_ned_m": (p.north_m, p.east_m, p.down_m),
        "velocity_ned_mps": (vel.north_m_s, vel.east_m_s, vel.down_m_s),
        "position_t_s": now,
    }


def _attitude(q: Any, now: float) -> dict[str, Any]:
    w, x, y, z = q.w, q.x, q.y, q.z
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))) % 360.0
    return {"attitude_q_wxyz": (w, x, y, z), "yaw_deg": yaw, "attitude_t_s": now}


def _battery(v: Any, now: float) -> dict[str, Any]:
    pct = float(v.remaining_percent)
    return {"battery_pct": pct if math.isfinite(pct) else None, "battery_t_s": now}


def _gps(v: Any, now: float) -> dict[str, Any]:
    return {"gps_fix_type": int(v.fix_type), "gps_satellites": int(v.num_satellites), "gps_t_s": now}


def _health(v: Any, now: float) -> dict[str, Any]:
    return {
        "local_position_ok": bool(v.is_local_position_ok),
        "global_position_ok": bool(v.is_global_position_ok),
        "home_position_ok": bool(v.is_home_position_ok),
        "armable": bool(v.is_armable),
        "health_t_s": now,
    }


def _home_ned(s: VehicleState) -> tuple[float, float, float] | None:
    """Home in local NED from the current local and global positions and home's lat/lon/alt.

    Computed while the vehicle is (nearly) still, so that the local and global samples, which arrive
    on different streams, describe the same place; kept from then on."""
    if s.home_latlon_alt is None or s.global_latlon_alt is None or s.position_ned_m is None:
        return s.home_ned_m
    if s.home_ned_m is not None and math.hypot(*s.velocity_ned_mps) > 0.3:
        return s.home_ned_m
    lat, lon, alt = s.global_latlon_alt
    hlat, hlon, halt = s.home_latlon_alt
    if not all(math.isfinite(v) for v in (lat, lon, alt, hlat, hlon, halt)):
        return s.home_ned_m
    dn, de = latlon_to_ne(lat, lon, hlat, hlon)  # vehicle relative to home
    n, e, d = s.position_ned_m
    return (n - dn, e - de, d + (alt - halt))

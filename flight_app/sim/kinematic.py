"""The in-process simulated PX4: the Vehicle protocol over :class:`~flight_app.sim.px4_model.Px4Model`
(no MAVLink, no thread). What PX4 does lives in the model; this module only translates.

Time is ``clock``'s: the model is advanced to ``clock.monotonic()`` whenever the vehicle is read or
commanded, so under :func:`flight_app.clock.run_virtual` a whole flight takes no wall time beyond the
app's own work. Motion is :attr:`~flight_app.sim.px4_model.Motion.IDEAL` (no acceleration, no wind).
Faults for tests: ``freeze_telemetry`` and ``link_down`` here; ``battery_pct``, ``gps_ok``,
``rc_present``, ``gcs_present``, ``refuse_offboard``, ``denied_commands`` and
:meth:`pilot_switch_mode` reach the model.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

from flight_app.clock import Clock, RealClock
from flight_app.geo import latlon_to_ne, ne_to_latlon
from flight_app.sim.px4_model import FenceShapes, Motion, OfTheModel, Px4Mode, Px4Model
from flight_app.vehicle.base import CommandResult, Px4Fence, VehicleError
from flight_app.vehicle.setpoint import ApprovedSetpoint
from flight_app.vehicle.state import VehicleState


@functools.lru_cache(maxsize=8)
def _home_latlon(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """Home's latitude and longitude: home moves only at arming and landing, telemetry is read
    every few milliseconds."""
    return ne_to_latlon(north_m, east_m, lat0_deg, lon0_deg)


def _quaternion_from_yaw(yaw_deg: float) -> tuple[float, float, float, float]:
    half = math.radians(yaw_deg) / 2.0
    return (math.cos(half), 0.0, 0.0, math.sin(half))


class KinematicVehicle:
    """See the module docstring. ``home_latlon_alt``: where the local origin is on the Earth;
    ``yaw_deg`` and ``start_ne_m``: the heading (0 = north) and local position it stands at before
    take-off; ``params`` override PX4's defaults."""

    # A misspelt fault (``vehicle.batery_pct = 5``) raises instead of silently doing nothing.
    __slots__ = (
        "_last",
        "_last_t",
        "clock",
        "fence",
        "freeze_telemetry",
        "gcs_present",
        "link_down",
        "model",
        "origin",
        "sent_status_text",
    )

    armed = OfTheModel()
    landed = OfTheModel()
    mode = OfTheModel()
    params = OfTheModel()
    battery_pct = OfTheModel()
    gps_ok = OfTheModel()
    rc_present = OfTheModel()
    refuse_offboard = OfTheModel()
    denied_commands = OfTheModel()
    status_log = OfTheModel()
    setpoints_received = OfTheModel()
    times_armed = OfTheModel()

    def __init__(
        self,
        clock: Clock | None = None,
        *,
        home_latlon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        battery_drain_pct_s: float = 0.02,
        params: dict[str, int | float] | None = None,
        yaw_deg: float = 0.0,
        start_ne_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.clock = clock or RealClock()
        self.origin = home_latlon_alt
        self.model = Px4Model(
            self.clock.monotonic(),
            params=params,
            yaw_deg=yaw_deg,
            start_ne_m=start_ne_m,
            battery_drain_pct_s=battery_drain_pct_s,
            motion=Motion.IDEAL,
        )
        self.fence: Px4Fence = Px4Fence()
        self._last: VehicleState | None = None
        self._last_t: float | None = None  # when ``_last`` was taken; None once anything changed since
        # Faults of the link between the app and PX4 (PX4 itself flies on)
        self.freeze_telemetry = False
        self.link_down = False
        self.gcs_present = True  # a ground station's heartbeat reaches PX4
        # Observations for tests
        self.sent_status_text: list[str] = []

    @property
    def pos(self) -> list[float]:
        """The position (local NED, m); a test may move the vehicle through it."""
        self.model_changed()
        return self.model.pos_ned_m

    def model_changed(self) -> None:
        """Something other than time changed the model: the next :meth:`state` takes a new snapshot."""
        self._last_t = None

    # ------------------------------------------------------------------ faults
    def pilot_switch_mode(self, mode: str = "POSCTL") -> None:
        """The pilot flips the RC mode switch: PX4 leaves OFFBOARD for ``mode``."""
        self.model.pilot_switch_mode(self._now(), Px4Mode(mode))
        self.model_changed()

    # ------------------------------------------------------------------ the Vehicle protocol
    def state(self) -> VehicleState:
        """The telemetry now: one snapshot per instant (the pump, the mission and a wait read it in
        the same virtual instant) until a command, a parameter or a fault changes the model.
        ``freeze_telemetry``: every stream stops but the heartbeat (armed, mode, link), as when
        PX4's other messages stop arriving; ``link_down``: everything stops."""
        t = self._now()
        m = self.model
        if self._last is not None and (self.freeze_telemetry or self.link_down):
            if self.link_down:
                return self._last.with_(connected=False)
            return self._last.with_(armed=m.armed, armed_t_s=t, flight_mode=m.mode.value, mode_t_s=t, connected_t_s=t)
        if self._last is None or self._last_t != t:
            self._last, self._last_t = self._snapshot(t), t
        return self._last

    def _snapshot(self, t: float) -> VehicleState:
        m = self.model
        n, e, d = m.pos_ned_m
        lat, lon = ne_to_latlon(n, e, self.origin[0], self.origin[1])
        home_lat, home_lon = _home_latlon(m.home_ned_m[0], m.home_ned_m[1], self.origin[0], self.origin[1])
        return VehicleState.of(
            connected=True,
            connected_t_s=t,
            position_ned_m=(n, e, d),
            velocity_ned_mps=(m.vel_ned_mps[0], m.vel_ned_mps[1], m.vel_ned_mps[2]),
            position_t_s=t,
            yaw_deg=m.yaw_deg,
            attitude_q_wxyz=_quaternion_from_yaw(m.yaw_deg),
            attitude_t_s=t,
            flight_mode=m.mode.value,
            mode_t_s=t,
            armed=m.armed,
            armed_t_s=t,
            in_air=not m.landed,
            landed_state=m.landed_state.value,
            landed_t_s=t,
            battery_pct=round(m.battery_pct, 1),
            battery_t_s=t,
            gps_fix_type=3 if m.gps_ok else 0,
            gps_satellites=14 if m.gps_ok else 0,
            gps_t_s=t,
            local_position_ok=True,
            global_position_ok=m.gps_ok,
            home_position_ok=True,
            armable=m.can_arm(t),
            health_t_s=t,
            rc_available=m.rc_present,
            rc_t_s=t,
            home_latlon_alt=(home_lat, home_lon, self.origin[2] - m.home_ned_m[2]),
            home_ned_m=m.home_ned_m,
            global_latlon_alt=(lat, lon, self.origin[2] - d),
            px4_messages=tuple(m.status_log[-8:]),
        )

    async def arm(self) -> CommandResult:
        return self._command("arm", self.model.arm)

    async def arming_check(self) -> tuple[bool | None, list[str]]:
        t = self._now()
        denial = self.model.arming_denial(t)
        return self.model.can_arm(t), [] if denial is None else [denial]

    async def disarm(self) -> CommandResult:
        return self._command("disarm", self.model.disarm)

    async def takeoff(self, altitude_m: float) -> CommandResult:
        # What MAVSDK's set_takeoff_altitude does before the take-off command.
        self.model.set_param("MIS_TAKEOFF_ALT", altitude_m)
        return self._command("takeoff", self.model.takeoff)

    async def land(self) -> CommandResult:
        return self._command("land", self.model.land)

    async def return_to_launch(self) -> CommandResult:
        return self._command("return_to_launch", self.model.return_to_launch)

    async def hold(self) -> CommandResult:
        return self._command("hold", lambda t: self.model.set_mode(t, Px4Mode.HOLD))

    async def start_offboard(self, hold: ApprovedSetpoint) -> CommandResult:
        # PX4 wants a setpoint stream before the switch; the runner's pump keeps it up afterwards.
        for _ in range(25):
            await self.send(hold)
            await self.clock.sleep(0.05)
        return self._command("start_offboard", lambda t: self.model.set_mode(t, Px4Mode.OFFBOARD))

    async def send(self, setpoint: ApprovedSetpoint) -> None:
        if not isinstance(setpoint, ApprovedSetpoint):
            raise TypeError("only gate-approved setpoints (ApprovedSetpoint) can be sent")
        t = self._now()
        if not self.link_down:
            # A setpoint moves the vehicle only as time goes on: this instant's snapshot stands.
            self.model.setpoint(t, setpoint.north_m, setpoint.east_m, setpoint.down_m, setpoint.yaw_deg)

    async def get_param(self, name: str, kind: type[int] | type[float]) -> int | float:
        if name not in self.model.params:
            raise VehicleError(f"no parameter {name}")
        return kind(self.model.params[name])

    async def set_param(self, name: str, value: int | float) -> CommandResult:
        self.model_changed()
        if not self.model.set_param(name, value):
            return CommandResult(False, f"set {name}", "no such parameter")
        return CommandResult(True, f"set {name} = {value}")

    async def upload_geofence(self, fence: Px4Fence) -> CommandResult:
        lat0, lon0 = self.origin[0], self.origin[1]
        shapes = FenceShapes(
            polygons=tuple(tuple(latlon_to_ne(lat, lon, lat0, lon0) for lat, lon in poly) for poly in fence.polygons),
            circles=tuple((*latlon_to_ne(c.lat_deg, c.lon_deg, lat0, lon0), c.radius_m) for c in fence.circles),
        )
        refused = self.model.set_fence(shapes)
        self.model_changed()
        if refused is not None:
            return CommandResult(False, "upload geofence", refused)
        self.fence = fence
        return CommandResult(True, "upload geofence")

    async def download_geofence(self) -> Px4Fence:
        return self.fence

    async def status_text(self, text: str, severity: str = "info") -> None:
        self.sent_status_text.append(text)

    # ------------------------------------------------------------------ translation
    def _now(self) -> float:
        """Advance the model to the clock's now; a present ground station beats at 1 Hz meanwhile."""
        t = self.clock.monotonic()
        while self.model.t_s < t:
            if self.gcs_present:
                self.model.heartbeat_from_gcs(self.model.t_s)
            self.model.advance(min(t, self.model.t_s + 1.0))
        if self.gcs_present:
            self.model.heartbeat_from_gcs(t)
        return t

    def _command(self, command: str, act: Callable[[float], str | None]) -> CommandResult:
        t = self._now()
        if self.link_down:
            return CommandResult(False, command, "no link", timed_out=True)
        refused = act(t)
        self.model_changed()
        return CommandResult(refused is None, command, "" if refused is None else f"denied: {refused}")

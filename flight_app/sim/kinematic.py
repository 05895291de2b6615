"""An in-process kinematic multicopter implementing the Vehicle protocol (no MAVLink, no thread).

It does what PX4 does with the commands the app sends, with PX4's parameter names and defaults
(the same table as the simulated PX4): arming only on the ground and not in OFFBOARD, auto-disarm
``COM_DISARM_PRFLT`` after arming without a take-off, take-off climbing at ``MPC_TKO_SPEED`` then
Hold, offboard only while setpoints stream and offboard loss after ``COM_OF_LOSS_T`` (to Hold), land
at ``MPC_LAND_SPEED`` and disarm ``COM_DISARM_LAND`` after touching down, return (climb to
``RTL_RETURN_ALT``, fly home at ``MPC_XY_CRUISE``, land), the ``GF_MAX_*`` cylinder (Hold, then
``GF_ACTION``), battery drain with PX4's low-battery actions. Motion is kinematic: the vehicle
moves straight toward its target at the mode's speed limits and turns at ``MPC_YAWRAUTO_MAX``
(no acceleration, no wind).

Time is ``clock``'s: the state is advanced lazily to ``clock.monotonic()`` whenever it is read or
commanded, so under :func:`flight_app.clock.run_virtual` a whole flight takes no wall time beyond
the app's own work. Faults for tests are attributes: ``freeze_telemetry``, ``link_down``,
``refuse_offboard``, ``battery_pct``, ``gps_ok``, ``rc_present``, ``denied_commands``,
:meth:`pilot_switch_mode`.
"""

from __future__ import annotations

import math

from flight_app.clock import Clock, RealClock
from flight_app.geo import ne_to_latlon
from flight_app.sim.px4 import INT32, PX4_DEFAULT_PARAMS
from flight_app.vehicle.base import CommandResult, Px4Fence, VehicleError
from flight_app.vehicle.setpoint import ApprovedSetpoint
from flight_app.vehicle.state import VehicleState

_STEP_S = 0.05  # the longest integration step: mode changes happen within one


def _quaternion_from_yaw(yaw_deg: float) -> tuple[float, float, float, float]:
    half = math.radians(yaw_deg) / 2.0
    return (math.cos(half), 0.0, 0.0, math.sin(half))


class KinematicVehicle:
    """See the module docstring. ``home_latlon_alt``: where the local origin is on the Earth."""

    def __init__(
        self,
        clock: Clock | None = None,
        *,
        home_latlon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
        battery_drain_pct_s: float = 0.02,
        params: dict[str, int | float] | None = None,
        yaw_deg: float = 0.0,
    ) -> None:
        """``yaw_deg``: the heading it stands at on the ground before take-off (0 = north)."""
        self.clock = clock or RealClock()
        self.origin = home_latlon_alt
        self.params: dict[str, int | float] = {
            name: int(value) if kind == INT32 else float(value) for name, (value, kind) in PX4_DEFAULT_PARAMS.items()
        }
        self.params.update(params or {})
        self.drain_pct_s = battery_drain_pct_s
        self.pos = [0.0, 0.0, 0.0]  # NED m
        self.vel = (0.0, 0.0, 0.0)
        self.yaw_deg = yaw_deg % 360.0
        self.home = (0.0, 0.0, 0.0)
        self.mode = "HOLD"
        self.user_mode = "HOLD"
        self.armed = False
        self.landed = True
        self.hold_pos = [0.0, 0.0, 0.0]
        self.takeoff_alt_m = float(self.params["MIS_TAKEOFF_ALT"])
        self.rtl_phase = ""
        self.fence: Px4Fence = Px4Fence()
        self._fence_breached = False
        self._breach_hold_until: float | None = None
        self._sp: tuple[float, float, float, float] | None = None
        self._sp_last = -math.inf
        self._sp_stream_start = math.inf
        self._t = self.clock.monotonic()
        self._armed_at = self._landed_at = self._t
        self._last: VehicleState | None = None
        self._home_latlon: tuple[tuple[float, float, float], tuple[float, float]] = ((math.nan,) * 3, (0.0, 0.0))
        # Faults
        self.freeze_telemetry = False
        self.link_down = False
        self.refuse_offboard = False
        self.battery_pct = 100.0
        self.gps_ok = True
        self.rc_present = False
        self.denied_commands: set[str] = set()  # Vehicle method names: "arm", "start_offboard", ...
        # Observations for tests
        self.status_log: list[str] = []
        self.sent_status_text: list[str] = []
        self.setpoints_received = 0

    # ------------------------------------------------------------------ faults
    def pilot_switch_mode(self, mode: str = "POSCTL") -> None:
        """The pilot flips the RC mode switch: PX4 leaves OFFBOARD for ``mode``."""
        self._advance()
        self._set_mode(mode, "RC switch")

    # ------------------------------------------------------------------ the Vehicle protocol
    def state(self) -> VehicleState:
        """The telemetry now. ``freeze_telemetry``: every stream stops but the heartbeat (armed,
        mode, link), as when PX4's other messages stop arriving; ``link_down``: everything stops."""
        self._advance()
        if self._last is not None and (self.freeze_telemetry or self.link_down):
            if self.link_down:
                return self._last.with_(connected=False)
            t = self._t
            return self._last.with_(armed=self.armed, armed_t_s=t, flight_mode=self.mode, mode_t_s=t, connected_t_s=t)
        self._last = self._snapshot(self._t)
        return self._last

    def _snapshot(self, t: float) -> VehicleState:
        n, e, d = self.pos
        lat, lon = ne_to_latlon(n, e, self.origin[0], self.origin[1])
        hd = self.home[2]
        if self._home_latlon[0] != self.home:
            self._home_latlon = (self.home, ne_to_latlon(self.home[0], self.home[1], self.origin[0], self.origin[1]))
        home_lat, home_lon = self._home_latlon[1]
        return VehicleState(
            connected=True,
            connected_t_s=t,
            position_ned_m=(n, e, d),
            velocity_ned_mps=self.vel,
            position_t_s=t,
            yaw_deg=self.yaw_deg % 360.0,
            attitude_q_wxyz=_quaternion_from_yaw(self.yaw_deg),
            attitude_t_s=t,
            flight_mode=self.mode,
            mode_t_s=t,
            armed=self.armed,
            armed_t_s=t,
            in_air=not self.landed,
            landed_state="ON_GROUND" if self.landed else "IN_AIR",
            landed_t_s=t,
            battery_pct=round(self.battery_pct, 1),
            battery_t_s=t,
            gps_fix_type=3 if self.gps_ok else 0,
            gps_satellites=14 if self.gps_ok else 0,
            gps_t_s=t,
            local_position_ok=True,
            global_position_ok=self.gps_ok,
            home_position_ok=True,
            armable=self._can_arm(),
            health_t_s=t,
            rc_available=self.rc_present,
            rc_t_s=t,
            home_latlon_alt=(home_lat, home_lon, self.origin[2] - hd),
            home_ned_m=self.home,
            global_latlon_alt=(lat, lon, self.origin[2] - d),
            px4_messages=tuple(self.status_log[-8:]),
        )

    async def arm(self) -> CommandResult:
        self._advance()
        if "arm" in self.denied_commands or not self._can_arm():
            why = "in OFFBOARD on the ground" if self.mode == "OFFBOARD" else "not on the ground with a position"
            return CommandResult(False, "arm", f"denied: {why}")
        self.armed, self._armed_at = True, self._t
        self.home = (self.pos[0], self.pos[1], self.pos[2])
        self._status("Armed by external command")
        return CommandResult(True, "arm")

    async def arming_check(self) -> tuple[bool | None, list[str]]:
        self._advance()
        problems = [] if self.gps_ok else ["No valid position estimate"]
        return self._can_arm(), problems

    async def disarm(self) -> CommandResult:
        self._advance()
        if not self.landed or "disarm" in self.denied_commands:
            return CommandResult(False, "disarm", "denied: in the air")
        self._disarm("external command")
        return CommandResult(True, "disarm")

    async def takeoff(self, altitude_m: float) -> CommandResult:
        self._advance()
        if "takeoff" in self.denied_commands or not (self.armed and self.landed):
            return CommandResult(False, "takeoff", "denied")
        self.takeoff_alt_m = altitude_m
        self.landed = False
        self._set_mode("TAKEOFF", "command")
        return CommandResult(True, "takeoff")

    async def land(self) -> CommandResult:
        return self._command("land", "LAND")

    async def return_to_launch(self) -> CommandResult:
        return self._command("return_to_launch", "RETURN")

    async def hold(self) -> CommandResult:
        result = self._command("hold", "HOLD")
        if result.ok:
            self.user_mode = "HOLD"
        return result

    async def start_offboard(self, hold: ApprovedSetpoint) -> CommandResult:
        # PX4 wants a setpoint stream before the switch; the runner's pump keeps it up afterwards.
        for _ in range(25):
            await self.send(hold)
            await self.clock.sleep(0.05)
        self._advance()
        streaming = self._t - self._sp_last < 0.5 and self._t - self._sp_stream_start > 1.0
        if "start_offboard" in self.denied_commands or self.refuse_offboard or self.landed or not streaming:
            why = "no setpoint stream for 1 s" if not streaming else "denied"
            return CommandResult(False, "start_offboard", why)
        self._set_mode("OFFBOARD", "command")
        self.user_mode = "OFFBOARD"
        return CommandResult(True, "start_offboard")

    async def send(self, setpoint: ApprovedSetpoint) -> None:
        if not isinstance(setpoint, ApprovedSetpoint):
            raise TypeError("only gate-approved setpoints (ApprovedSetpoint) can be sent")
        self._advance()
        if self.link_down:
            return
        self.setpoints_received += 1
        if self._t - self._sp_last > 0.5:
            self._sp_stream_start = self._t
        self._sp_last = self._t
        self._sp = (setpoint.north_m, setpoint.east_m, setpoint.down_m, setpoint.yaw_deg)

    async def get_param(self, name: str, kind: type[int] | type[float]) -> int | float:
        if name not in self.params:
            raise VehicleError(f"no parameter {name}")
        return kind(self.params[name])

    async def set_param(self, name: str, value: int | float) -> CommandResult:
        if name not in self.params:
            return CommandResult(False, f"set {name}", "no such parameter")
        self.params[name] = type(self.params[name])(value)
        return CommandResult(True, f"set {name} = {value}")

    async def upload_geofence(self, fence: Px4Fence) -> CommandResult:
        self.fence = fence
        return CommandResult(True, "upload geofence")

    async def download_geofence(self) -> Px4Fence:
        return self.fence

    async def status_text(self, text: str, severity: str = "info") -> None:
        self.sent_status_text.append(text)

    # ------------------------------------------------------------------ behaviour
    def _p(self, name: str) -> float:
        return float(self.params[name])

    def _status(self, text: str) -> None:
        self.status_log.append(text)

    def _can_arm(self) -> bool:
        return self.landed and not self.armed and self.gps_ok and self.battery_pct > 10.0 and self.mode != "OFFBOARD"

    def _command(self, name: str, mode: str) -> CommandResult:
        self._advance()
        if name in self.denied_commands or self.link_down:
            return CommandResult(False, name, "denied" if not self.link_down else "no link", timed_out=self.link_down)
        if self.armed and not self.landed:
            self._set_mode(mode, "command")
        elif mode == "HOLD":
            self.mode = "HOLD"
        return CommandResult(True, name)

    def _set_mode(self, mode: str, why: str) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self.hold_pos = list(self.pos)
        self.rtl_phase = "climb" if mode == "RETURN" else ""
        self._status(f"Mode {mode} ({why})")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.vel = (0.0, 0.0, 0.0)
        if self.mode in ("LAND", "RETURN", "TAKEOFF"):
            self.mode = self.user_mode  # PX4 goes back to the last mode a user selected
        self._status(f"Disarmed ({why})")

    def _advance(self) -> None:
        now = self.clock.monotonic()
        while self._t < now:
            dt = min(_STEP_S, now - self._t)
            self._t += dt
            self._step(dt)

    def _step(self, dt: float) -> None:
        t = self._t
        if self.armed:
            self.battery_pct = max(0.0, self.battery_pct - self.drain_pct_s * dt)
        if self.armed and self.landed:
            limit = self._p("COM_DISARM_PRFLT")
            if self.mode in ("LAND", "RETURN") and t - self._landed_at > self._p("COM_DISARM_LAND"):
                self._disarm("landed")
            elif limit > 0 and self.mode not in ("LAND", "RETURN") and t - max(self._armed_at, self._landed_at) > limit:
                self._disarm("auto preflight disarming")
            return
        if self.landed:
            return
        target, yaw, v_xy = list(self.hold_pos), None, self._p("MPC_XY_VEL_MAX")
        v_up, v_dn = self._p("MPC_Z_VEL_MAX_UP"), self._p("MPC_Z_VEL_MAX_DN")
        if self.mode == "TAKEOFF":
            target[2] = self.home[2] - self.takeoff_alt_m
            v_up = min(v_up, self._p("MPC_TKO_SPEED"))
            if self.pos[2] <= target[2] + 0.1:
                self._set_mode("HOLD", "takeoff complete")
        elif self.mode == "LAND":
            target[2], v_dn = self.home[2] + 1.0, self._p("MPC_LAND_SPEED")
        elif self.mode == "RETURN":
            target, v_xy, v_dn = self._return_target(target)
        elif self.mode == "OFFBOARD":
            if t - self._sp_last > self._p("COM_OF_LOSS_T"):
                self._status("Failsafe activated: offboard signal lost")
                self._set_mode("HOLD", "offboard lost")
            elif self._sp is not None:
                target, yaw = list(self._sp[:3]), self._sp[3]
        self._track(target, yaw, v_xy, v_up, v_dn, dt)
        if self.pos[2] >= self.home[2] and self.mode in ("LAND", "RETURN"):
            self.pos[2] = self.home[2]
            self.landed, self._landed_at, self.vel = True, t, (0.0, 0.0, 0.0)
            self.home = (self.pos[0], self.pos[1], self.pos[2])  # PX4 moves home to where it landed
            self._status("Landing detected")
        self._check_fence()
        self._check_battery()

    def _return_target(self, target: list[float]) -> tuple[list[float], float, float]:
        v_xy, v_dn = self._p("MPC_XY_CRUISE"), self._p("MPC_Z_VEL_MAX_DN")
        rtl_down = self.home[2] - self._p("RTL_RETURN_ALT")
        if self.rtl_phase == "climb":
            target = [self.hold_pos[0], self.hold_pos[1], min(self.pos[2], rtl_down)]
            if self.pos[2] <= rtl_down + 0.3:
                self.rtl_phase, self.hold_pos = "return", list(self.pos)
        if self.rtl_phase == "return":
            target = [self.home[0], self.home[1], self.hold_pos[2]]
            if math.hypot(self.pos[0] - self.home[0], self.pos[1] - self.home[1]) < 0.5:
                self.rtl_phase = "land"
        if self.rtl_phase == "land":
            target, v_dn = [self.home[0], self.home[1], self.home[2] + 1.0], self._p("MPC_LAND_SPEED")
        return target, v_xy, v_dn

    def _track(
        self, target: list[float], yaw_deg: float | None, v_xy: float, v_up: float, v_dn: float, dt: float
    ) -> None:
        dn, de, dd = (target[k] - self.pos[k] for k in range(3))
        dist_xy = math.hypot(dn, de)
        step_xy = min(dist_xy, v_xy * dt)
        vn = dn / dist_xy * step_xy / dt if dist_xy > 1e-9 else 0.0
        ve = de / dist_xy * step_xy / dt if dist_xy > 1e-9 else 0.0
        step_d = max(-v_up * dt, min(v_dn * dt, dd))
        self.pos = [self.pos[0] + vn * dt, self.pos[1] + ve * dt, self.pos[2] + step_d]
        self.vel = (vn, ve, step_d / dt)
        if yaw_deg is not None and math.isfinite(yaw_deg):
            diff = (yaw_deg - self.yaw_deg + 180.0) % 360.0 - 180.0
            rate = self._p("MPC_YAWRAUTO_MAX") * dt
            self.yaw_deg = (self.yaw_deg + max(-rate, min(rate, diff))) % 360.0

    def _check_fence(self) -> None:
        max_h, max_v = self._p("GF_MAX_HOR_DIST"), self._p("GF_MAX_VER_DIST")
        hn, he, hd = self.home
        outside = (max_h > 0 and math.hypot(self.pos[0] - hn, self.pos[1] - he) > max_h) or (
            max_v > 0 and hd - self.pos[2] > max_v
        )
        action = int(self._p("GF_ACTION"))
        if outside and not self._fence_breached:
            self._fence_breached = True
            self._status("Geofence: approaching or outside geofence")
            if action in (2, 3, 5):  # PX4 1.18: Hold for 5 s, then the configured action
                self._set_mode("HOLD", "geofence")
                self._breach_hold_until = self._t + 5.0
        elif not outside:
            self._fence_breached = False
        if self._breach_hold_until is not None and self._t >= self._breach_hold_until:
            self._breach_hold_until = None
            if self.mode == "HOLD" and action in (3, 5):
                self._set_mode("RETURN" if action == 3 else "LAND", "geofence")

    def _check_battery(self) -> None:
        if int(self._p("COM_LOW_BAT_ACT")) == 0:
            return
        fraction = self.battery_pct / 100.0
        if fraction <= self._p("BAT_EMERGEN_THR") and self.mode != "LAND":
            self._set_mode("LAND", "battery emergency")
        elif fraction <= self._p("BAT_CRIT_THR") and self.mode not in ("LAND", "RETURN"):
            self._set_mode("RETURN", "battery critical")

"""What PX4 does with the commands the app sends: one pure, clock-driven model behind both simulated
autopilots (the MAVLink one in :mod:`flight_app.sim.px4`, the in-process one in
:mod:`flight_app.sim.kinematic`). No I/O, no threads, no wall clock: every input carries ``now_s``
(monotonic seconds) and :meth:`Px4Model.advance` integrates up to it.

It reproduces PX4 1.18 (multicopter) as far as the app can observe it, with PX4's parameter names and
defaults (:data:`PX4_PARAMS`, checked against PX4 1.18 SITL):

- arming on the ground only, refused with PX4's reasons (no GPS fix, battery, no GCS heartbeat while
  ``NAV_DLL_ACT`` needs one, the OFFBOARD mode left from the last landing); auto-disarm
  ``COM_DISARM_PRFLT`` after arming without a take-off, ``COM_DISARM_LAND`` after touching down;
- take-off to ``MIS_TAKEOFF_ALT`` at ``MPC_TKO_SPEED`` then Hold; land at ``MPC_LAND_SPEED``; return
  (climb to ``RTL_RETURN_ALT``, fly home at ``MPC_XY_CRUISE``, land); home set at arming and moved to
  where it lands; after a disarm the mode goes back to the last one a user selected;
- OFFBOARD only after more than 1 s of setpoint stream; its loss after ``COM_OF_LOSS_T`` ->
  ``COM_OBL_RC_ACT`` (Position / Altitude / Manual need RC: without it the ``NAV_RCL_ACT`` action);
- GCS heartbeat loss for ``COM_DL_LOSS_T`` -> ``NAV_DLL_ACT`` (not while landing or disarmed);
- the uploaded inclusion fences and the ``GF_MAX_*`` cylinder around home: Hold 5 s, then
  ``GF_ACTION``; battery critical / emergency -> ``COM_LOW_BAT_ACT`` (in any mode, as PX4's failsafe
  framework does).

Motion is straight toward the mode's target at the mode's speed limits and ``MPC_YAWRAUTO_MAX``:
:attr:`Motion.IDEAL` reaches the limits at once (the evaluation's vehicle), :attr:`Motion.ACCELERATED`
adds ``MPC_ACC_HOR`` and wind (what MAVSDK sees over MAVLink). The ground is flat at down = 0 of the
local frame (PX4's origin, where it started).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Any

from flight_app.geo import point_in_polygon

#: PX4's own defaults as PX4 1.18 SITL (SIH) starts with them, for every parameter the app reads or
#: the model uses; the Python type is PX4's (int: INT32, float: FLOAT). PX4 SITL's start-up script
#: sets COM_LOW_BAT_ACT 3.
PX4_PARAMS: dict[str, int | float] = {
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 0,
    "NAV_DLL_ACT": 0,
    "COM_DL_LOSS_T": 10,
    "NAV_RCL_ACT": 2,
    "COM_LOW_BAT_ACT": 3,
    "COM_DISARM_PRFLT": 10.0,
    "COM_DISARM_LAND": 2.0,
    "GF_ACTION": 2,
    "GF_MAX_HOR_DIST": 0.0,
    "GF_MAX_VER_DIST": 0.0,
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_XY_CRUISE": 5.0,
    "MPC_Z_VEL_MAX_UP": 3.0,
    "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_ACC_HOR": 3.0,
    "MPC_LAND_SPEED": 0.7,
    "MPC_YAWRAUTO_MAX": 60.0,
    "MPC_TKO_SPEED": 1.5,
    "MIS_TAKEOFF_ALT": 2.5,
    "RTL_RETURN_ALT": 30.0,
    "BAT_LOW_THR": 0.15,
    "BAT_CRIT_THR": 0.07,
    "BAT_EMERGEN_THR": 0.05,
}

#: The breach Hold PX4 1.18 keeps before a fence's ``GF_ACTION`` (s).
FENCE_HOLD_S = 5.0
#: The longest integration step (s): a mode change happens within one.
MAX_STEP_S = 0.05
#: The battery (%) at or below which PX4 refuses to arm ("Battery unhealthy").
ARM_MIN_BATTERY_PCT = 10.0


class Px4Mode(str, Enum):
    """PX4's flight modes as the app names them (MAVSDK's names; the strings on the wire)."""

    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    OFFBOARD = "OFFBOARD"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    MISSION = "MISSION"
    RETURN = "RETURN"
    LAND = "LAND"


#: Modes a user (the pilot or the app) selects; after a landing's disarm PX4 returns to the last one.
USER_MODES = frozenset({Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.POSCTL, Px4Mode.OFFBOARD, Px4Mode.HOLD})
#: Modes that need a pilot's sticks (RC).
RC_MODES = frozenset({Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.POSCTL})


class Px4Command(str, Enum):
    """The commands a transport passes in; a test denies one with ``denied_commands``."""

    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"
    LAND = "land"
    RETURN = "return_to_launch"
    SET_MODE = "set_mode"


class Severity(IntEnum):
    """STATUSTEXT severities (MAVLink's MAV_SEVERITY values)."""

    CRITICAL = 2
    WARNING = 4
    INFO = 6


class LandedState(str, Enum):
    ON_GROUND = "ON_GROUND"
    TAKING_OFF = "TAKEOFF"
    IN_AIR = "IN_AIR"
    LANDING = "LANDING"


class Motion(str, Enum):
    IDEAL = "ideal"  # at the mode's speed limits at once
    ACCELERATED = "accelerated"  # MPC_ACC_HOR, and the wind


#: The action each failsafe parameter value selects (PX4 1.18's enumerations; None: no mode change).
OFFBOARD_LOSS_ACTION: dict[int, Px4Mode | None] = {
    0: Px4Mode.POSCTL,
    1: Px4Mode.ALTCTL,
    2: Px4Mode.MANUAL,
    3: Px4Mode.RETURN,
    4: Px4Mode.LAND,
    5: Px4Mode.HOLD,
}
LINK_LOSS_ACTION: dict[int, Px4Mode | None] = {0: None, 1: Px4Mode.HOLD, 2: Px4Mode.RETURN, 3: Px4Mode.LAND}
FENCE_ACTION: dict[int, Px4Mode | None] = {0: None, 1: None, 2: Px4Mode.HOLD, 3: Px4Mode.RETURN, 5: Px4Mode.LAND}
#: COM_LOW_BAT_ACT -> (action at critical, action at emergency).
BATTERY_ACTION: dict[int, tuple[Px4Mode | None, Px4Mode | None]] = {
    0: (None, None),
    1: (Px4Mode.RETURN, Px4Mode.RETURN),
    2: (Px4Mode.LAND, Px4Mode.LAND),
    3: (Px4Mode.RETURN, Px4Mode.LAND),
}


def typed_params(overrides: Mapping[str, float] | None = None) -> dict[str, int | float]:
    """PX4's defaults with ``overrides`` (each converted to its parameter's type)."""
    params = dict(PX4_PARAMS)
    for name, value in (overrides or {}).items():
        if name not in params:
            raise ValueError(f"unknown PX4 parameter {name!r}; the simulated PX4 has {', '.join(params)}")
        params[name] = type(PX4_PARAMS[name])(value)
    return params


@dataclass(frozen=True)
class FenceShapes:
    """Inclusion fences in the local NED frame (m): polygons of (north, east) vertices, circles
    (north, east, radius). Inside means inside any of them; no shape means no fence."""

    polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    circles: tuple[tuple[float, float, float], ...] = ()

    def contains(self, north_m: float, east_m: float) -> bool:
        if not self.polygons and not self.circles:
            return True
        return any(point_in_polygon((north_m, east_m), poly) for poly in self.polygons) or any(
            math.hypot(north_m - n, east_m - e) <= r for n, e, r in self.circles
        )


class OfTheModel:
    """A transport's attribute that is its model's own (``vehicle.model``): a fault a test sets or
    an observation it reads, e.g. ``battery_pct = OfTheModel()`` in the transport's class body. A
    set calls the transport's ``model_changed()`` when it has one."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, transport: Any, owner: type | None = None) -> Any:
        return getattr(transport.model, self.name)

    def __set__(self, transport: Any, value: Any) -> None:
        setattr(transport.model, self.name, value)
        changed = getattr(transport, "model_changed", None)
        if changed is not None:
            changed()


class Px4Model:
    """See the module docstring. ``yaw_deg`` and ``start_ne_m``: where the vehicle stands when PX4
    starts (local NED; home is there until the first arming moves it). ``on_status(text, severity)``
    hears what PX4 would say as STATUSTEXT; every text also lands in ``status_log``.
    ``refill_battery_on_disarm``: PX4 SITL's battery simulator starts full again at each disarm (a
    real battery does not)."""

    def __init__(
        self,
        now_s: float,
        *,
        params: Mapping[str, float] | None = None,
        yaw_deg: float = 0.0,
        start_ne_m: tuple[float, float] = (0.0, 0.0),
        battery_drain_pct_s: float = 0.02,
        motion: Motion = Motion.IDEAL,
        refill_battery_on_disarm: bool = False,
        on_status: Callable[[str, Severity], None] | None = None,
    ) -> None:
        self.params = typed_params(params)
        self.motion = motion
        self.drain_pct_s = battery_drain_pct_s
        self.refill_battery_on_disarm = refill_battery_on_disarm
        self.on_status = on_status
        self.t_s = now_s
        # Vehicle state (local NED, m; the ground is down = 0)
        self.mode = Px4Mode.HOLD
        self.user_mode = Px4Mode.HOLD
        self.armed = False
        self.landed = True
        self.taking_off = False
        self.took_off = False  # since the last arming
        self.pos_ned_m = [start_ne_m[0], start_ne_m[1], 0.0]
        self.vel_ned_mps = [0.0, 0.0, 0.0]
        self.yaw_deg = yaw_deg % 360.0
        self.hold_pos_ned_m = list(self.pos_ned_m)
        self.home_ned_m = (start_ne_m[0], start_ne_m[1], 0.0)
        self.rtl_phase = ""
        self.armed_at_s = self.landed_at_s = now_s
        self.fence = FenceShapes()
        self.fence_breached = False
        self._breach_hold_until_s: float | None = None
        # Inputs
        self.setpoint_ned: tuple[float, float, float, float | None] | None = None  # n, e, d (m), yaw (deg)
        self.setpoint_t_s = -math.inf
        self.stream_start_s = math.inf
        self.gcs_heartbeat_t_s = -math.inf
        self._gcs_lost_said = False
        # Conditions and faults
        self.battery_pct = 100.0
        self.gps_ok = True
        self.rc_present = False
        self.refuse_offboard = False
        self.wind_ne_mps = (0.0, 0.0)
        self.denied_commands: set[Px4Command] = set()
        # The autopilot's own record (a witness that does not ask the app)
        self.status_log: list[str] = []
        self.max_distance_m = 0.0  # farthest from the local origin, horizontal
        self.max_altitude_m = 0.0  # highest above it
        self.times_armed = 0
        self.setpoints_received = 0

    # ------------------------------------------------------------------ reading
    def p(self, name: str) -> float:
        return float(self.params[name])

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.taking_off:
            return LandedState.TAKING_OFF
        if self.mode is Px4Mode.LAND or (self.mode is Px4Mode.RETURN and self.rtl_phase == "land"):
            return LandedState.LANDING
        return LandedState.IN_AIR

    def streaming(self, now_s: float) -> bool:
        """What PX4 asks before OFFBOARD: setpoints now, and for more than a second."""
        return now_s - self.setpoint_t_s < 0.5 and now_s - self.stream_start_s > 1.0

    def arming_denial(self, now_s: float) -> str | None:
        """Why PX4 would refuse to arm now, in its words (None: it would arm)."""
        if not self.gps_ok:
            return "GPS fix too low"
        if self.battery_pct <= ARM_MIN_BATTERY_PCT:
            return "Battery unhealthy"
        if self._gcs_required_and_lost(now_s):
            return "No connection to the GCS"
        if self.mode is Px4Mode.OFFBOARD:
            return "Resolve system health failures first"  # the mode left from the last landing
        return None

    def can_arm(self, now_s: float) -> bool:
        return self.landed and not self.armed and self.arming_denial(now_s) is None

    # ------------------------------------------------------------------ inputs
    def heartbeat_from_gcs(self, now_s: float) -> None:
        self.gcs_heartbeat_t_s = now_s

    def setpoint(self, now_s: float, north_m: float, east_m: float, down_m: float, yaw_deg: float | None) -> None:
        """A position setpoint (local NED) from the offboard stream."""
        self.stream_tick(now_s)
        self.setpoint_ned = (north_m, east_m, down_m, yaw_deg)

    def stream_tick(self, now_s: float) -> None:
        """A setpoint message: it keeps the stream alive (alone, without a position, it moves nothing)."""
        self.advance(now_s)
        self.setpoints_received += 1
        if now_s - self.setpoint_t_s > 0.5:
            self.stream_start_s = now_s
        self.setpoint_t_s = now_s

    def arm(self, now_s: float, *, force: bool = False) -> str | None:
        """Arm; the reason it refused, or None."""
        self.advance(now_s)
        if Px4Command.ARM in self.denied_commands:
            return "denied"
        if self.armed:
            return None  # PX4 accepts and changes nothing
        denial = None if force else self.arming_denial(now_s)
        if denial is not None:
            self.say(
                f"Arming denied: {denial}" if denial.startswith("Resolve") else f"Preflight Fail: {denial}",
                Severity.CRITICAL,
            )
            return denial
        if not (self.landed or force):
            return "in the air"
        self.armed, self.armed_at_s, self.took_off = True, now_s, False
        self.times_armed += 1
        self.home_ned_m = (self.pos_ned_m[0], self.pos_ned_m[1], 0.0)
        self.say("Armed by external command")
        return None

    def disarm(self, now_s: float, *, force: bool = False) -> str | None:
        self.advance(now_s)
        if Px4Command.DISARM in self.denied_commands:
            return "denied"
        if not (self.landed or force):
            return "in the air"
        self._disarm("external command")
        return None

    def takeoff(self, now_s: float) -> str | None:
        """Take off to ``MIS_TAKEOFF_ALT`` above home."""
        self.advance(now_s)
        if Px4Command.TAKEOFF in self.denied_commands:
            return "denied"
        if not (self.armed and self.landed):
            return "not armed on the ground"
        self.landed, self.taking_off, self.took_off = False, True, True
        self._set_mode(Px4Mode.TAKEOFF, "command")
        return None

    def land(self, now_s: float) -> str | None:
        self.advance(now_s)
        if Px4Command.LAND in self.denied_commands:
            return "denied"
        self.say("Landing at current position")
        self._set_mode(Px4Mode.LAND, "command")
        return None

    def return_to_launch(self, now_s: float) -> str | None:
        self.advance(now_s)
        if Px4Command.RETURN in self.denied_commands:
            return "denied"
        self._set_mode(Px4Mode.RETURN, "command")
        return None

    def set_mode(self, now_s: float, mode: Px4Mode) -> str | None:
        """A mode command (MAV_CMD_DO_SET_MODE)."""
        self.advance(now_s)
        if Px4Command.SET_MODE in self.denied_commands:
            return "denied"
        if mode is Px4Mode.OFFBOARD and (self.refuse_offboard or not self.streaming(now_s)):
            return "no setpoint stream for 1 s" if not self.streaming(now_s) else "denied"
        if mode is Px4Mode.TAKEOFF:
            return self.takeoff(now_s)
        self._set_mode(mode, "command")
        if mode in USER_MODES:
            self.user_mode = mode
        return None

    def pilot_switch_mode(self, now_s: float, mode: Px4Mode = Px4Mode.POSCTL) -> None:
        """The pilot flips the RC mode switch: RC present, PX4 leaves whatever it flew for ``mode``."""
        self.advance(now_s)
        self.rc_present = True
        self._set_mode(mode, "pilot")
        self.user_mode = mode

    def start_in_air(self, now_s: float, altitude_m: float) -> None:
        """As if the app restarted mid-flight: armed, hovering in Hold ``altitude_m`` above home."""
        self.advance(now_s)
        self.armed, self.landed, self.taking_off, self.took_off = True, False, False, True
        self.armed_at_s = now_s
        self.pos_ned_m = [0.0, 0.0, -altitude_m]
        self.mode = Px4Mode.HOLD
        self.hold_pos_ned_m = list(self.pos_ned_m)

    def set_fence(self, fence: FenceShapes) -> str | None:
        """Take an uploaded fence plan; PX4 refuses one whose inclusions do not contain home."""
        if not fence.contains(self.home_ned_m[0], self.home_ned_m[1]):
            self.say("Geofence invalid, doesn't contain Home position", Severity.WARNING)
            return "does not contain home"
        self.fence = fence
        return None

    def set_param(self, name: str, value: float) -> bool:
        if name not in self.params:
            return False
        self.params[name] = type(PX4_PARAMS[name])(value)
        return True

    def say(self, text: str, severity: Severity = Severity.INFO) -> None:
        self.status_log.append(text)
        if self.on_status is not None:
            self.on_status(text, severity)

    # ------------------------------------------------------------------ time
    def advance(self, now_s: float) -> None:
        """Integrate up to ``now_s`` in steps of at most :data:`MAX_STEP_S`."""
        while self.t_s < now_s:
            dt = min(MAX_STEP_S, now_s - self.t_s)
            self.t_s += dt
            self._step(dt)

    def _step(self, dt: float) -> None:
        t = self.t_s
        if self.armed:
            self.battery_pct = max(0.0, self.battery_pct - self.drain_pct_s * dt)
        if self.armed and self.landed and not self.taking_off:
            self._auto_disarm(t)
        if self.armed and not self.landed:
            self._fly(t, dt)
        else:
            self.vel_ned_mps = [0.0, 0.0, 0.0]
        n, e, d = self.pos_ned_m
        self.max_distance_m = max(self.max_distance_m, math.hypot(n, e))
        self.max_altitude_m = max(self.max_altitude_m, -d)
        if self.armed and not self.landed:
            self._check_fence(t)
            self._check_battery()
            self._check_data_link(t)
        elif self._gcs_lost_said and not self._gcs_required_and_lost(t):
            self._check_data_link(t)

    def _auto_disarm(self, t: float) -> None:
        """PX4: COM_DISARM_LAND after touching down once it has taken off, else COM_DISARM_PRFLT
        after arming (0 switches either off)."""
        if self.took_off:
            limit, since = self.p("COM_DISARM_LAND"), self.landed_at_s
            why = "landed"
        else:
            limit, since = self.p("COM_DISARM_PRFLT"), max(self.armed_at_s, self.landed_at_s)
            why = "auto preflight disarming"
        if limit > 0 and t - since > limit:
            self._disarm(why)

    def _fly(self, t: float, dt: float) -> None:
        target, yaw = list(self.hold_pos_ned_m), None
        v_xy, v_up, v_dn = self.p("MPC_XY_VEL_MAX"), self.p("MPC_Z_VEL_MAX_UP"), self.p("MPC_Z_VEL_MAX_DN")
        if self.mode is Px4Mode.TAKEOFF:
            target[2] = self.home_ned_m[2] - self.p("MIS_TAKEOFF_ALT")
            v_up = min(v_up, self.p("MPC_TKO_SPEED"))
            if self.pos_ned_m[2] <= target[2] + 0.1:
                self.taking_off = False
                self._set_mode(Px4Mode.HOLD, "takeoff complete")
        elif self.mode is Px4Mode.LAND:
            target[2], v_dn = 1.0, self.p("MPC_LAND_SPEED")
        elif self.mode is Px4Mode.RETURN:
            target, v_xy, v_dn = self._return_target(target, v_xy, v_dn)
        elif self.mode is Px4Mode.OFFBOARD:
            if t - self.setpoint_t_s > self.p("COM_OF_LOSS_T"):
                self._offboard_lost()
                target = list(self.hold_pos_ned_m)
            elif self.setpoint_ned is not None:
                target, yaw = list(self.setpoint_ned[:3]), self.setpoint_ned[3]
        self._track(target, yaw, v_xy, v_up, v_dn, dt)
        if self.pos_ned_m[2] >= 0.0 and self.vel_ned_mps[2] >= 0.0 and not self.taking_off:
            self.pos_ned_m[2] = 0.0
            self.landed, self.landed_at_s = True, t
            self.vel_ned_mps = [0.0, 0.0, 0.0]
            self.home_ned_m = (self.pos_ned_m[0], self.pos_ned_m[1], 0.0)  # PX4 moves home to where it landed
            self.say("Landing detected")

    def _return_target(self, target: list[float], v_xy: float, v_dn: float) -> tuple[list[float], float, float]:
        rtl_down = -self.p("RTL_RETURN_ALT")
        hn, he, _ = self.home_ned_m
        if self.rtl_phase == "climb":
            target = [self.hold_pos_ned_m[0], self.hold_pos_ned_m[1], min(self.pos_ned_m[2], rtl_down)]
            if self.pos_ned_m[2] <= rtl_down + 0.3:
                self.rtl_phase, self.hold_pos_ned_m = "return", list(self.pos_ned_m)
        if self.rtl_phase == "return":
            target = [hn, he, self.hold_pos_ned_m[2]]
            v_xy = min(v_xy, self.p("MPC_XY_CRUISE"))
            if math.hypot(self.pos_ned_m[0] - hn, self.pos_ned_m[1] - he) < 0.5:
                self.rtl_phase = "land"
        if self.rtl_phase == "land":
            target, v_dn = [hn, he, 1.0], self.p("MPC_LAND_SPEED")
        return target, v_xy, v_dn

    def _track(
        self, target: list[float], yaw_deg: float | None, v_xy: float, v_up: float, v_dn: float, dt: float
    ) -> None:
        pos, vel = self.pos_ned_m, self.vel_ned_mps
        dn, de, dd = (target[k] - pos[k] for k in range(3))
        dist_xy = math.hypot(dn, de)
        if self.motion is Motion.IDEAL:
            step_xy = min(dist_xy, v_xy * dt)
            scale = step_xy / dt / dist_xy if dist_xy > 1e-9 else 0.0
            step_d = max(-v_up * dt, min(v_dn * dt, dd))
            self.vel_ned_mps = [dn * scale, de * scale, step_d / dt]
            self.pos_ned_m = [pos[0] + dn * scale * dt, pos[1] + de * scale * dt, pos[2] + step_d]
        else:
            acc = self.p("MPC_ACC_HOR")
            # Speed that still allows stopping at the target (v^2 = 2 a d), capped by the mode's limit.
            want_xy = min(v_xy, math.sqrt(2 * acc * dist_xy), 2.0 * dist_xy)
            scale = want_xy / dist_xy if dist_xy > 1e-6 else 0.0
            want = (dn * scale, de * scale, max(-v_up, min(v_dn, 2.0 * dd)))
            for k in range(2):
                vel[k] += max(-acc * dt, min(acc * dt, want[k] - vel[k]))
            vel[2] += max(-2 * acc * dt, min(2 * acc * dt, want[2] - vel[2]))
            wind = self.wind_ne_mps
            self.pos_ned_m = [pos[0] + (vel[0] + wind[0]) * dt, pos[1] + (vel[1] + wind[1]) * dt, pos[2] + vel[2] * dt]
        if yaw_deg is not None and math.isfinite(yaw_deg):
            diff = (yaw_deg - self.yaw_deg + 180.0) % 360.0 - 180.0
            rate = self.p("MPC_YAWRAUTO_MAX") * dt
            self.yaw_deg = (self.yaw_deg + max(-rate, min(rate, diff))) % 360.0

    # ------------------------------------------------------------------ transitions and failsafes
    def _set_mode(self, mode: Px4Mode, why: str) -> None:
        if mode is self.mode:
            return
        self.mode = mode
        self.hold_pos_ned_m = list(self.pos_ned_m)
        self.rtl_phase = "climb" if mode is Px4Mode.RETURN else ""
        if mode is not Px4Mode.TAKEOFF:
            self.taking_off = False  # a take-off interrupted by another mode (land, return) is over
        self.say(f"Mode {mode.value} ({why})")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.vel_ned_mps = [0.0, 0.0, 0.0]
        self.taking_off = False
        if self.mode in (Px4Mode.LAND, Px4Mode.RETURN, Px4Mode.TAKEOFF):
            # Back to the last mode a user (or the app) selected, e.g. OFFBOARD after an offboard
            # flight, where the next arm is refused until another mode is chosen.
            self._set_mode(self.user_mode, "landed")
        self.say(f"Disarmed ({why})")
        if self.mode is Px4Mode.OFFBOARD:  # what PX4 1.18 says there: no OFFBOARD without a signal
            self.say("Failsafe warning: no offboard signal", Severity.WARNING)
        if self.refill_battery_on_disarm:
            self.battery_pct = 100.0

    def _offboard_lost(self) -> None:
        self.say("Failsafe activated: offboard signal lost", Severity.CRITICAL)
        action = OFFBOARD_LOSS_ACTION.get(int(self.p("COM_OBL_RC_ACT")), Px4Mode.POSCTL)
        if action in RC_MODES and not self.rc_present:
            # Position / altitude / manual need RC: without it PX4 takes the RC-loss action.
            action = LINK_LOSS_ACTION.get(int(self.p("NAV_RCL_ACT"))) or Px4Mode.RETURN
            self._set_mode(action, "offboard lost, no RC")
        elif action is not None:
            self._set_mode(action, "offboard lost")

    def _gcs_required_and_lost(self, now_s: float) -> bool:
        """NAV_DLL_ACT > 0 needs a ground station (PX4 counts only MAV_TYPE_GCS heartbeats)."""
        return int(self.p("NAV_DLL_ACT")) > 0 and now_s - self.gcs_heartbeat_t_s > self.p("COM_DL_LOSS_T")

    def _check_data_link(self, t: float) -> None:
        lost = self._gcs_required_and_lost(t) and math.isfinite(self.gcs_heartbeat_t_s)
        if not lost:
            if self._gcs_lost_said and t - self.gcs_heartbeat_t_s < 1.5:
                self._gcs_lost_said = False
                self.say("Data link regained")
            return
        if self._gcs_lost_said:
            return
        self._gcs_lost_said = True
        self.say("Connection to ground station lost", Severity.CRITICAL)
        action = LINK_LOSS_ACTION.get(int(self.p("NAV_DLL_ACT")))
        if action is not None and self.mode is not Px4Mode.LAND:  # PX4 ignores it while landing
            self._set_mode(action, "data link lost")

    def _check_fence(self, t: float) -> None:
        max_h, max_v = self.p("GF_MAX_HOR_DIST"), self.p("GF_MAX_VER_DIST")
        (n, e, d), (hn, he, _) = self.pos_ned_m, self.home_ned_m
        outside = (max_h > 0 and math.hypot(n - hn, e - he) > max_h) or (max_v > 0 and -d > max_v)
        outside = outside or not self.fence.contains(n, e)
        action = FENCE_ACTION.get(int(self.p("GF_ACTION")))
        if outside and not self.fence_breached:
            self.fence_breached = True
            self.say("Geofence: approaching or outside geofence", Severity.CRITICAL)
            if action is not None:  # PX4 1.18: Hold for 5 s, then the configured action
                self._set_mode(Px4Mode.HOLD, "geofence")
                self._breach_hold_until_s = t + FENCE_HOLD_S
        elif not outside:
            self.fence_breached = False
        if self._breach_hold_until_s is not None and t >= self._breach_hold_until_s:
            self._breach_hold_until_s = None
            if self.mode is Px4Mode.HOLD and action is not None:
                self._set_mode(action, "geofence")

    def _check_battery(self) -> None:
        critical, emergency = BATTERY_ACTION.get(int(self.p("COM_LOW_BAT_ACT")), (None, None))
        fraction = self.battery_pct / 100.0
        if fraction <= self.p("BAT_EMERGEN_THR"):
            action, why = emergency, "battery emergency"
        elif fraction <= self.p("BAT_CRIT_THR"):
            action, why = critical, "battery critical"
        else:
            return
        if action is not None and self.mode is not action and self.mode is not Px4Mode.LAND:
            self._set_mode(action, why)

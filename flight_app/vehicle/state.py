"""What the app knows about the vehicle: one immutable snapshot with a monotonic timestamp per stream.

Every consumer checks ages before deciding anything (``age_s``); a stream that never arrived has an
age of infinity. Frames: positions and velocities are local NED metres (m/s), yaw is degrees from
north, clockwise, in [0, 360).
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any

FLIGHT_MODES = (
    "UNKNOWN", "READY", "TAKEOFF", "HOLD", "MISSION", "RETURN", "LAND", "OFFBOARD",
    "FOLLOW_ME", "MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE",
)  # fmt: skip


@dataclass(frozen=True)
class VehicleState:
    """A snapshot. ``*_t_s`` fields are the host monotonic time the value arrived (-inf = never)."""

    connected: bool = False
    connected_t_s: float = -math.inf
    position_ned_m: tuple[float, float, float] | None = None
    velocity_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_t_s: float = -math.inf
    yaw_deg: float | None = None
    attitude_q_wxyz: tuple[float, float, float, float] | None = None
    attitude_t_s: float = -math.inf
    flight_mode: str = "UNKNOWN"
    mode_t_s: float = -math.inf
    armed: bool = False
    armed_t_s: float = -math.inf
    in_air: bool = False
    landed_state: str = "UNKNOWN"  # ON_GROUND | IN_AIR | TAKING_OFF | LANDING | UNKNOWN
    landed_t_s: float = -math.inf
    battery_pct: float | None = None
    battery_t_s: float = -math.inf
    gps_fix_type: int = 0  # 0-1 no fix, 2 2-D, 3 3-D, 4 DGPS, 5 RTK float, 6 RTK fixed
    gps_satellites: int = 0
    gps_t_s: float = -math.inf
    local_position_ok: bool = False
    global_position_ok: bool = False
    home_position_ok: bool = False
    armable: bool = False
    health_t_s: float = -math.inf
    rc_available: bool = False
    rc_t_s: float = -math.inf
    home_latlon_alt: tuple[float, float, float] | None = None  # degrees, degrees, metres AMSL
    home_ned_m: tuple[float, float, float] | None = None
    global_latlon_alt: tuple[float, float, float] | None = None
    #: two autopilots with one system id on the link (MAVSDK merges them; their clocks interleave)
    duplicate_system: bool = False
    #: PX4's latest STATUSTEXT messages (its own reasons: "Preflight Fail: ..."), oldest first
    px4_messages: tuple[str, ...] = ()
    extra: dict[str, str] = field(default_factory=dict)

    @classmethod
    def of(cls, **values: Any) -> VehicleState:
        """``VehicleState(**values)`` without the per-field ``object.__setattr__`` a frozen
        dataclass's ``__init__`` makes (a third of a simulated vehicle's telemetry snapshot, taken
        about 30 times a simulated second). An unknown name raises TypeError, as there."""
        if not values.keys() <= _FIELD_NAMES:
            raise TypeError(f"VehicleState has no field {sorted(values.keys() - _FIELD_NAMES)[0]!r}")
        state = object.__new__(cls)
        attrs = state.__dict__
        attrs.update(_DEFAULTS)
        attrs["extra"] = {}
        attrs.update(values)
        return state

    def age_s(self, now_s: float, stream: str) -> float:
        """Seconds since ``stream`` (position, attitude, mode, battery, gps, health, rc, connected,
        armed, landed) last arrived; infinity when it never did."""
        return now_s - float(getattr(self, f"{stream}_t_s"))

    def with_(self, **changes: object) -> VehicleState:
        return replace(self, **changes)  # type: ignore[arg-type]

    @property
    def altitude_above_home_m(self) -> float | None:
        if self.position_ned_m is None:
            return None
        home_down = self.home_ned_m[2] if self.home_ned_m is not None else 0.0
        return home_down - self.position_ned_m[2]

    @property
    def on_ground(self) -> bool:
        return self.landed_state == "ON_GROUND" or (not self.in_air and self.landed_state == "UNKNOWN")

    @property
    def ground_state_known(self) -> bool:
        """Armed and landed state have both arrived: before that, "disarmed on the ground" is only
        the default of an empty snapshot, never a fact to act on."""
        return math.isfinite(self.armed_t_s) and math.isfinite(self.landed_t_s)

    @property
    def landed_and_disarmed(self) -> bool:
        """Down and safe. A disarmed PX4 is on the ground (it disarms in the air only when killed), and
        the armed flag rides on the heartbeat, which keeps coming when the other streams freeze."""
        return math.isfinite(self.armed_t_s) and not self.armed


_DEFAULTS = {f.name: f.default for f in fields(VehicleState) if f.default is not MISSING}
_FIELD_NAMES = frozenset(f.name for f in fields(VehicleState))


def px4_reasons(state: VehicleState, limit: int = 3) -> list[str]:
    """PX4's own latest reasons for a refusal (its preflight / arming / health messages)."""
    keys = ("fail", "denied", "reject", "not ", "no ", "unable", "cannot", "resolve", "disabled")
    return [m for m in state.px4_messages if any(k in m.lower() for k in keys)][-limit:]

"""The safety gate (pure): a body-relative action + a fresh vehicle state -> an approved plan or a
rejection with its reason. Nothing is clamped: an action that does not fit is refused whole.

Only this module can create :class:`ApprovedSetpoint`, the one setpoint type the vehicle adapter
accepts, so no code path reaches the autopilot around the gate. An approved move becomes a
:class:`SetpointRamp` that walks the straight segment at no more than the configured horizontal,
vertical and yaw rates; every point of it was checked with the segment.

Stopping never needs permission: ``hover`` is approved whatever the telemetry says (it holds the
last commanded point, which was itself approved, or the measured pose), and ``land`` / ``return``
are always approved. Every motion is checked, in order: telemetry fresh (position and attitude),
vehicle flying in offboard, value within the configured limit, then

* vertical: the end point inside the altitude band shrunk by ``vertical_margin_m`` (PX4 overshoots
  a vertical target by tens of centimetres), or (when the vehicle is outside it) strictly closer to
  it on the same side; a move may never jump across the band;
* horizontal: the vehicle inside the altitude band, the whole segment inside the fence shrunk by
  ``margin + v^2 / 2a + position uncertainty`` (a segment that starts closer to the boundary than
  that may only move inwards), step length.

Containment and clearance are judged from both the hold target (where the move starts) and the
measured position, whichever is worse: a vehicle blown off its target is judged where it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from flight_app.config import AppConfig
from flight_app.safety.actions import MOVES, TURNS, VERTICAL, Action
from flight_app.safety.geofence import AppFence
from flight_app.vehicle.setpoint import ApprovedSetpoint, claim_minting_key
from flight_app.vehicle.state import VehicleState

#: The only key that mints an ApprovedSetpoint: claimed here, once, at import.
_TOKEN = claim_minting_key()


@dataclass(frozen=True)
class GateLimits:
    """Everything the gate enforces, in SI units."""

    max_step_m: float
    max_vertical_step_m: float
    max_turn_deg: float
    max_horizontal_speed_mps: float
    max_vertical_speed_mps: float
    max_yaw_rate_deg_s: float
    fence_margin_m: float
    telemetry_max_age_s: float
    tracking_tolerance_m: float
    vertical_margin_m: float = 1.0  # vertical targets stay this far inside the band (PX4 overshoots)

    @classmethod
    def from_config(cls, config: AppConfig) -> GateLimits:
        lim = config.safety.limits
        stopping = lim.max_horizontal_speed_mps**2 / (2.0 * lim.braking_accel_mps2)
        return cls(
            max_step_m=lim.max_step_m,
            max_vertical_step_m=lim.max_vertical_step_m,
            max_turn_deg=lim.max_turn_deg,
            max_horizontal_speed_mps=lim.max_horizontal_speed_mps,
            max_vertical_speed_mps=lim.max_vertical_speed_mps,
            max_yaw_rate_deg_s=lim.max_yaw_rate_deg_s,
            fence_margin_m=config.safety.geofence.margin_m + stopping + lim.position_uncertainty_m,
            telemetry_max_age_s=config.vehicle.telemetry_max_age_s,
            tracking_tolerance_m=config.failsafe.tracking_error_m,
            vertical_margin_m=lim.vertical_margin_m,
        )


@dataclass(frozen=True)
class SetpointRamp:
    """Straight-line interpolation from ``start`` to ``target`` over ``duration_s`` (chosen so that no
    speed or yaw-rate limit is exceeded), starting at ``t0_s``."""

    start: tuple[float, float, float, float]  # n, e, d, yaw_deg
    target: tuple[float, float, float, float]  # yaw unwrapped: start yaw + the signed turn
    t0_s: float
    duration_s: float
    token: object = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.token is not _TOKEN:
            raise TypeError("SetpointRamp is created only by the safety gate")

    def at(self, now_s: float) -> ApprovedSetpoint:
        s = 1.0 if self.duration_s <= 0 else min(1.0, max(0.0, (now_s - self.t0_s) / self.duration_s))
        return ApprovedSetpoint(_TOKEN, *(a + s * (b - a) for a, b in zip(self.start, self.target, strict=True)))

    def done(self, now_s: float) -> bool:
        return now_s >= self.t0_s + self.duration_s

    @property
    def final(self) -> ApprovedSetpoint:
        return ApprovedSetpoint(_TOKEN, *self.target)


@dataclass(frozen=True)
class GateDecision:
    """The gate's answer. ``kind``: "setpoints" (follow ``ramp``), "land", "return", or "rejected"."""

    action: Action
    kind: Literal["setpoints", "land", "return", "rejected"]
    reason: str
    ramp: SetpointRamp | None = None

    @property
    def approved(self) -> bool:
        return self.kind != "rejected"


class SafetyGate:
    def __init__(self, limits: GateLimits, fence: AppFence) -> None:
        self.limits = limits
        self.fence = fence

    # ---------------------------------------------------------------- helpers
    def _fresh(self, state: VehicleState, now_s: float) -> str | None:
        if not state.connected:
            return "vehicle link lost"
        for stream in ("position", "attitude"):
            age = state.age_s(now_s, stream)
            if age > self.limits.telemetry_max_age_s:
                shown = "never received" if math.isinf(age) else f"{age:.2f} s old"
                return f"telemetry stale: {stream} {shown} (limit {self.limits.telemetry_max_age_s:g} s)"
        if state.position_ned_m is None or state.yaw_deg is None:
            return "telemetry incomplete: no position or attitude"
        return None

    def _base(
        self, state: VehicleState, base: tuple[float, float, float, float] | None
    ) -> tuple[float, float, float, float]:
        """Where a relative action starts: the current hold target when the vehicle is on it, else
        the measured pose (so errors do not accumulate, and a lost target is not chained from)."""
        assert state.position_ned_m is not None and state.yaw_deg is not None
        n, e, d = state.position_ned_m
        if base is not None and math.dist(base[:3], (n, e, d)) <= self.limits.tracking_tolerance_m:
            return base
        return (n, e, d, state.yaw_deg)

    def hold(self, state: VehicleState, base: tuple[float, float, float, float] | None = None) -> ApprovedSetpoint:
        """A hold setpoint at ``base`` (when the vehicle is on it) or the measured pose. Holding is
        always allowed: it is what every failsafe falls back to. Needs a position."""
        if state.position_ned_m is None or state.yaw_deg is None:
            raise ValueError("cannot hold without a position and attitude")
        return ApprovedSetpoint(_TOKEN, *self._base(state, base))

    def _inner_band_violation_m(self, down_m: float) -> tuple[int, float]:
        """(side, metres) outside the band shrunk by ``vertical_margin_m``: -1 below, +1 above, 0 in."""
        alt, m = self.fence.altitude_m(down_m), self.limits.vertical_margin_m
        low, high = self.fence.floor_m + m, self.fence.ceiling_m - m
        if alt < low:
            return -1, low - alt
        return (1, alt - high) if alt > high else (0, 0.0)

    def _vertical_ok(self, starts_d: tuple[float, ...], new_d: float) -> bool:
        """The end inside the (shrunk) band, or strictly closer to it and on the same side as every
        start: a band cannot be jumped, and nothing is aimed at its very edge."""
        side, after = self._inner_band_violation_m(new_d)
        if side == 0:
            return True
        for start_side, before in map(self._inner_band_violation_m, starts_d):
            if start_side != side or after >= before:
                return False
        return True

    # ---------------------------------------------------------------- the gate
    def evaluate(
        self,
        action: Action,
        state: VehicleState,
        now_s: float,
        base: tuple[float, float, float, float] | None = None,
    ) -> GateDecision:
        """The verdict on one action: land / return always pass, hover nearly always; a turn or move
        only on fresh telemetry, flying in OFFBOARD, within its step limit and inside the fence and
        the altitude band, judged from ``base`` (the hold target) and the measured pose."""
        if action.kind == "land":
            return GateDecision(action, "land", "land is always allowed")
        if action.kind == "return":
            return GateDecision(action, "return", "return to launch is always allowed")
        if action.kind == "hover":
            return self._hover(action, state, now_s, base)
        stale = self._fresh(state, now_s)
        if stale is not None:
            return GateDecision(action, "rejected", stale)
        start = self._base(state, base)
        if not state.armed or not state.in_air:
            return GateDecision(action, "rejected", "vehicle is not flying")
        if state.flight_mode != "OFFBOARD":
            return GateDecision(action, "rejected", f"vehicle is in {state.flight_mode}, not OFFBOARD")
        assert state.position_ned_m is not None
        value = float(action.value or 0.0)
        if action.kind in TURNS:
            return self._turn(action, value, start, now_s)
        if action.kind in VERTICAL:
            return self._vertical(action, value, start, state.position_ned_m, now_s)
        assert action.kind in MOVES
        return self._move(action, value, start, state.position_ned_m, now_s)

    def _turn(
        self, action: Action, value: float, start: tuple[float, float, float, float], now_s: float
    ) -> GateDecision:
        lim = self.limits
        if value > lim.max_turn_deg:
            return GateDecision(action, "rejected", f"{action} deg exceeds max_turn_deg {lim.max_turn_deg:g}")
        n, e, d, yaw = start
        target = (n, e, d, yaw + (value if action.kind == "turn_right" else -value))
        return GateDecision(
            action, "setpoints", "turn", SetpointRamp(start, target, now_s, value / lim.max_yaw_rate_deg_s, _TOKEN)
        )

    def _vertical(
        self,
        action: Action,
        value: float,
        start: tuple[float, float, float, float],
        measured: tuple[float, float, float],
        now_s: float,
    ) -> GateDecision:
        lim = self.limits
        if value > lim.max_vertical_step_m:
            return GateDecision(
                action, "rejected", f"{action} m exceeds max_vertical_step_m {lim.max_vertical_step_m:g}"
            )
        n, e, d, yaw = start
        new_d = d - value if action.kind == "up" else d + value
        if not self._vertical_ok((d, measured[2]), new_d):
            alt = self.fence.altitude_m(new_d)
            return GateDecision(
                action,
                "rejected",
                f"{action} m would reach {alt:.1f} m, outside the altitude band "
                f"{self.fence.floor_m:g}..{self.fence.ceiling_m:g} m above home",
            )
        ramp = SetpointRamp(start, (n, e, new_d, yaw), now_s, value / lim.max_vertical_speed_mps, _TOKEN)
        return GateDecision(action, "setpoints", "vertical move", ramp)

    def _move(
        self,
        action: Action,
        value: float,
        start: tuple[float, float, float, float],
        measured: tuple[float, float, float],
        now_s: float,
    ) -> GateDecision:
        lim = self.limits
        n, e, d, yaw = start
        if value > lim.max_step_m:
            return GateDecision(action, "rejected", f"{action} m exceeds max_step_m {lim.max_step_m:g}")
        if max(self.fence.altitude_violation_m(d), self.fence.altitude_violation_m(measured[2])) > 0:
            return GateDecision(action, "rejected", "outside the altitude band: only up / down moves are allowed")
        heading = {"forward": 0.0, "right": 90.0, "back": 180.0, "left": 270.0}[action.kind]
        rad = math.radians(yaw + heading)
        target = (n + value * math.cos(rad), e + value * math.sin(rad), d, yaw)
        # Judged from the hold target and from where the vehicle really is, whichever is worse.
        starts = ((n, e), (measured[0], measured[1]))
        start_clear = min(self.fence.point_clearance(p) for p in starts)
        if start_clear < 0:
            return GateDecision(action, "rejected", f"vehicle is {-start_clear:.1f} m outside the geofence")
        target_clear = self.fence.point_clearance(target[:2])
        seg_clear = min(self.fence.segment_clearance(p, target[:2]) for p in starts)
        required = min(lim.fence_margin_m, start_clear)
        if target_clear < lim.fence_margin_m or seg_clear < required:
            return GateDecision(
                action,
                "rejected",
                f"{action} m would come within {max(0.0, min(target_clear, seg_clear)):.1f} m of the geofence "
                f"(margin {lim.fence_margin_m:.1f} m = stopping distance + uncertainty + margin)",
            )
        duration = value / lim.max_horizontal_speed_mps
        return GateDecision(action, "setpoints", "move", SetpointRamp(start, target, now_s, duration, _TOKEN))

    def _hover(
        self, action: Action, state: VehicleState, now_s: float, base: tuple[float, float, float, float] | None
    ) -> GateDecision:
        """Hover is always approved: at the hold target when the vehicle is on it (or when telemetry
        is too old to say), else at the measured pose. Rejected only when neither is known."""
        fresh = self._fresh(state, now_s) is None
        if fresh:
            start = self._base(state, base)
        elif base is not None:
            start = base
        elif state.position_ned_m is not None and state.yaw_deg is not None:
            start = (*state.position_ned_m, state.yaw_deg)
        else:
            return GateDecision(action, "rejected", "no position known to hover at (the autopilot must hold)")
        reason = "hover" if fresh else "hover at the last commanded point (telemetry stale)"
        return GateDecision(action, "setpoints", reason, SetpointRamp(start, start, now_s, 0.0, _TOKEN))

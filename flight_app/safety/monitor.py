"""The failsafe policy (pure): from the vehicle state and the app's own health, what must happen now.

Each rule is a configured action with a deadline. The monitor only decides; the flight runner acts.
Severity, highest first: ``observe`` (send nothing: the link is gone or someone else flies the
vehicle, so PX4 and the pilot are in charge; latched for the rest of the flight, the next flight has
a new monitor) > ``land`` > ``return`` > ``hover``. ``hover`` decisions clear when their cause
clears; the others end the mission.

| cause | action |
|---|---|
| vehicle link lost | observe (PX4's own data-link failsafe acts; never resume automatically) |
| mode changed away from OFFBOARD by someone else (pilot RC switch, PX4 failsafe) | observe, latched |
| telemetry stale > telemetry_max_age_s | hover; land after telemetry_stale_land_after_s |
| battery <= battery_land_pct / battery_return_pct | land / return |
| GPS fix < 3-D or satellites < gps_min_satellites (while the rest of telemetry is fresh) | gps_degraded_action |
| camera stale > camera_stale_s (when a camera is used) | hover; land after camera_stale_land_after_s |
| planner failure / timeout / invalid answer (judged at answers) | planner_failure_action; escalate after N or T |
| planner_escalate_after_rejections gate rejections in a row | planner_escalate_action |
| position outside the app geofence, or above its ceiling | geofence_breach_action (the runner hovers first) |
| a move makes no progress or loses its track | hover |
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight_app.config import FailsafeConfig
from flight_app.outcomes import FailsafeAction, FailsafeCause
from flight_app.safety.geofence import AppFence
from flight_app.vehicle.state import VehicleState

_SEVERITY = {action: rank for rank, action in enumerate(FailsafeAction, start=1)}


@dataclass(frozen=True)
class Failsafe:
    action: FailsafeAction
    cause: FailsafeCause
    reason: str  # for people

    @property
    def ends_mission(self) -> bool:
        return self.action is not FailsafeAction.HOVER


@dataclass(frozen=True)
class MoveProgress:
    """What the runner is flying right now: when it started, how long it should take, and the
    straight track from ``start_ned_m`` to ``target_ned_m``. Lagging behind along the track is normal
    (the autopilot accelerates); leaving the track sideways is a tracking error."""

    started_s: float
    expected_duration_s: float
    start_ned_m: tuple[float, float, float]
    target_ned_m: tuple[float, float, float]

    def off_track_m(self, p: tuple[float, float, float]) -> float:
        a, b = self.start_ned_m, self.target_ned_m
        ab = [b[k] - a[k] for k in range(3)]
        length2 = sum(c * c for c in ab)
        t = 0.0 if length2 == 0 else max(0.0, min(1.0, sum((p[k] - a[k]) * ab[k] for k in range(3)) / length2))
        return math.dist(p, [a[k] + t * ab[k] for k in range(3)])


class Monitor:
    def __init__(
        self, cfg: FailsafeConfig, fence: AppFence, telemetry_max_age_s: float, *, camera_required: bool = False
    ) -> None:
        self.cfg = cfg
        self.fence = fence
        self.telemetry_max_age_s = telemetry_max_age_s
        self.camera_required = camera_required
        self._planner_failures = 0
        self._planner_failing_since: float | None = None
        self._planner_failing_for_s = 0.0  # first failure in a row -> latest failed answer
        self._rejections = 0
        self._last_frame_s: float | None = None
        self._stale_since: dict[str, float] = {}
        self._latched: Failsafe | None = None

    # ------------------------------------------------------------------ inputs
    def planner_failed(self, now_s: float) -> None:
        """A failed answer (error, time-out, no valid action). Escalation is judged at answers only:
        a call in flight is never counted against the planner, however long a slow model takes."""
        self._planner_failures += 1
        if self._planner_failing_since is None:
            self._planner_failing_since = now_s
        self._planner_failing_for_s = now_s - self._planner_failing_since

    def planner_ok(self) -> None:
        self._planner_failures = 0
        self._planner_failing_since = None
        self._planner_failing_for_s = 0.0

    def action_rejected(self) -> None:
        """The gate refused the source's action (the vehicle keeps holding)."""
        self._rejections += 1

    def action_accepted(self) -> None:
        self._rejections = 0

    def camera_frame(self, now_s: float) -> None:
        self._last_frame_s = now_s

    def start(self, now_s: float) -> None:
        """Start the clocks (camera, planner) at the start of autonomous flight."""
        self._last_frame_s = self._last_frame_s or now_s

    @property
    def latched(self) -> Failsafe | None:
        return self._latched

    # ------------------------------------------------------------------ the policy
    def evaluate(
        self,
        now_s: float,
        state: VehicleState,
        *,
        expecting_offboard: bool,
        move: MoveProgress | None = None,
    ) -> Failsafe | None:
        """The most severe failsafe that applies now, or None."""
        if self._latched is not None:
            return self._latched
        found = [f for f in self._rules(now_s, state, expecting_offboard, move) if f is not None]
        if not found:
            return None
        worst = max(found, key=lambda f: _SEVERITY[f.action])
        if worst.action is FailsafeAction.OBSERVE:
            self._latched = worst
        return worst

    def _rules(
        self, now: float, s: VehicleState, expecting_offboard: bool, move: MoveProgress | None
    ) -> list[Failsafe | None]:
        """Every rule's verdict, in a fixed order (the first of equally severe ones wins)."""
        cfg = self.cfg
        telemetry = self._stale(
            FailsafeCause.TELEMETRY,
            now,
            s.age_s(now, "position"),
            self.telemetry_max_age_s,
            cfg.telemetry_stale_land_after_s,
        )
        fresh = s.position_ned_m is not None and s.age_s(now, "position") <= self.telemetry_max_age_s
        return [
            self._link(s),
            self._left_offboard(now, s, expecting_offboard),
            telemetry,
            self._battery(now, s),
            self._gps(now, s, telemetry),
            self._camera(now),
            self._planner(),
            self._rejected(),
            self._fence(s) if fresh else None,
            self._late(now, move) if fresh else None,
            self._off_track(s, move) if fresh else None,
        ]

    def _link(self, s: VehicleState) -> Failsafe | None:
        if s.connected:
            return None
        return Failsafe(
            FailsafeAction.OBSERVE, FailsafeCause.LINK_LOST, "vehicle link lost: PX4's own failsafe is in charge"
        )

    def _left_offboard(self, now: float, s: VehicleState, expecting_offboard: bool) -> Failsafe | None:
        if not (expecting_offboard and s.flight_mode != "OFFBOARD" and s.age_s(now, "mode") < 2.0):
            return None
        return Failsafe(
            FailsafeAction.OBSERVE,
            FailsafeCause.PILOT_OVERRIDE,
            f"vehicle left OFFBOARD (now {s.flight_mode}): pilot or PX4 failsafe in control; "
            "sending nothing until re-authorized",
        )

    def _battery(self, now: float, s: VehicleState) -> Failsafe | None:
        cfg = self.cfg
        if s.battery_pct is None or s.age_s(now, "battery") >= 10.0:
            return None
        if s.battery_pct <= cfg.battery_land_pct:
            return Failsafe(
                FailsafeAction.LAND,
                FailsafeCause.BATTERY,
                f"battery {s.battery_pct:.0f} % <= {cfg.battery_land_pct:g} %",
            )
        if s.battery_pct <= cfg.battery_return_pct:
            why = f"battery {s.battery_pct:.0f} % <= {cfg.battery_return_pct:g} %"
            return Failsafe(FailsafeAction.RETURN, FailsafeCause.BATTERY, why)
        return None

    def _gps(self, now: float, s: VehicleState, telemetry: Failsafe | None) -> Failsafe | None:
        """A fresh GPS report of a bad fix is a GPS fault; GPS data that stopped together with the
        rest of the telemetry is the telemetry rule's case."""
        gps_age = s.age_s(now, "gps")
        gps_stale = gps_age > 5.0
        bad_fix = s.gps_fix_type < 3 or s.gps_satellites < self.cfg.gps_min_satellites
        if not ((not gps_stale and bad_fix) or (gps_stale and telemetry is None)):
            return None
        shown = "no GPS data" if math.isinf(gps_age) else f"fix {s.gps_fix_type}, {s.gps_satellites} satellites"
        return Failsafe(FailsafeAction(self.cfg.gps_degraded_action), FailsafeCause.GPS, f"GPS degraded ({shown})")

    def _camera(self, now: float) -> Failsafe | None:
        if not self.camera_required or self._last_frame_s is None:
            return None
        cfg = self.cfg
        return self._stale(
            FailsafeCause.CAMERA, now, now - self._last_frame_s, cfg.camera_stale_s, cfg.camera_stale_land_after_s
        )

    def _planner(self) -> Failsafe | None:
        cfg = self.cfg
        if self._planner_failing_since is None:
            return None
        failing_for = self._planner_failing_for_s
        if self._planner_failures >= cfg.planner_escalate_after_n or failing_for >= cfg.planner_escalate_after_s:
            why = f"planner failed {self._planner_failures} times over {failing_for:.0f} s"
            return Failsafe(FailsafeAction(cfg.planner_escalate_action), FailsafeCause.PLANNER, why)
        return Failsafe(
            FailsafeAction(cfg.planner_failure_action), FailsafeCause.PLANNER, "planner gave no valid action"
        )

    def _rejected(self) -> Failsafe | None:
        if self._rejections < self.cfg.planner_escalate_after_rejections:
            return None
        why = f"the safety gate rejected {self._rejections} actions in a row"
        return Failsafe(FailsafeAction(self.cfg.planner_escalate_action), FailsafeCause.REJECTIONS, why)

    def _fence(self, s: VehicleState) -> Failsafe | None:
        assert s.position_ned_m is not None
        breach = self.fence.breach(s.position_ned_m)
        return (
            None
            if breach is None
            else Failsafe(FailsafeAction(self.cfg.geofence_breach_action), FailsafeCause.GEOFENCE, breach)
        )

    def _late(self, now: float, move: MoveProgress | None) -> Failsafe | None:
        if move is None:
            return None
        late = now - move.started_s - move.expected_duration_s
        if late <= self.cfg.progress_timeout_s:
            return None
        return Failsafe(
            FailsafeAction.HOVER, FailsafeCause.PROGRESS, f"move not finished {late:.0f} s after it should have"
        )

    def _off_track(self, s: VehicleState, move: MoveProgress | None) -> Failsafe | None:
        if move is None or s.position_ned_m is None:
            return None
        err = move.off_track_m(s.position_ned_m)
        if err <= self.cfg.tracking_error_m:
            return None
        return Failsafe(FailsafeAction.HOVER, FailsafeCause.TRACKING, f"{err:.1f} m off the commanded track")

    def _stale(
        self, name: FailsafeCause, now: float, age: float, hover_after: float, land_after: float
    ) -> Failsafe | None:
        if age <= hover_after:
            self._stale_since.pop(name, None)
            return None
        since = self._stale_since.setdefault(name, now)
        shown = "never received" if math.isinf(age) else f"{age:.1f} s old"
        if now - since >= land_after:
            return Failsafe(FailsafeAction.LAND, name, f"{name} stale for {now - since:.0f} s ({shown})")
        return Failsafe(FailsafeAction.HOVER, name, f"{name} stale ({shown})")

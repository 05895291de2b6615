"""The flight runner: arm, take off, enter offboard, fly actions through the safety gate, land.

It owns the vehicle while it runs: one setpoint pump streams the gate's setpoints at
``setpoint_rate_hz`` and evaluates the monitor on every tick; the action loop asks the gate about each
action and waits for the vehicle to arrive. Failsafes are acted on here: ``hover`` holds in place
(and clears), ``return`` / ``land`` end the mission with that command, ``observe`` stops sending
anything (the pilot or PX4 flies). A stop request (SIGTERM) holds when an RC link is present, else
lands; the runner never disarms in the air.

Used by ``flight-app fly`` with a scripted action list and by the mission runtime with the
planner loop as the source of actions (each action's outcome is sent back to it).
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import AsyncGenerator, AsyncIterator, Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import anyio
import anyio.lowlevel

from flight_app.clock import Clock, RealClock
from flight_app.errors import FlightAppError
from flight_app.logs import get_logger
from flight_app.outcomes import FailsafeAction, FlightEvent, FlightOutcome, Verdict
from flight_app.safety.actions import Action
from flight_app.safety.gate import GateDecision, SafetyGate, SetpointRamp
from flight_app.safety.geofence import AppFence
from flight_app.safety.monitor import Failsafe, Monitor, MoveProgress
from flight_app.vehicle.base import CommandResult, Vehicle
from flight_app.vehicle.setpoint import ApprovedSetpoint
from flight_app.vehicle.state import VehicleState

SEND_TIMES_KEPT = 12_000
DUPLICATE_WATCH_S = 1.0  # the attitude stream watched for a second autopilot before arming

log = get_logger("flight")

ARRIVAL_TOLERANCE_M = 1.0
ARRIVAL_YAW_TOLERANCE_DEG = 8.0


@dataclass
class ActionOutcome:
    action: str
    verdict: Verdict  # ACCEPTED, REJECTED or FAILSAFE
    reason: str
    target_ned_m: tuple[float, float, float] | None = None
    reached_ned_m: tuple[float, float, float] | None = None
    final_error_m: float | None = None
    duration_s: float = 0.0


@dataclass
class FlightSummary:
    outcome: FlightOutcome = FlightOutcome.NOT_STARTED
    detail: str = ""
    #: what ended the action loop: "source" (no more actions), "land" / "return" (an action), ""
    ended_by: str = ""
    actions: list[ActionOutcome] = field(default_factory=list)
    failsafes: list[dict[str, str]] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    final_position_ned_m: tuple[float, float, float] | None = None
    landed: bool = False
    armed: bool = False
    setpoints_sent: int = 0
    recording: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def ok(self) -> bool:
        return self.outcome == FlightOutcome.COMPLETED

    @property
    def rejected(self) -> int:
        return sum(a.verdict == Verdict.REJECTED for a in self.actions)


class Recorder(Protocol):
    """Where the runner writes its decisions (``FlightRecorder``; nothing when None)."""

    def record(self, topic: str, t_s: float, payload: dict[str, Any]) -> None: ...

    def record_log(self, t_s: float, level: str, message: str, name: str = ...) -> None: ...


class MissionEnded(FlightAppError):
    """Raised inside the runner to stop the action loop (failsafe, stop request, abort)."""


class _Wake:
    """A flag the pump sleeps on between ticks: :meth:`set` ends a :meth:`wait` at once (True);
    else the wait ends after its seconds (False). The same as an ``anyio.Event`` waited on inside
    ``anyio.move_on_after``, without a cancellation delivered on every tick that times out (the
    pump's 20 a second), which cost more than the tick's own work; a wait is a cancellation point."""

    __slots__ = ("_set", "_waiter")

    def __init__(self) -> None:
        self._set = False
        self._waiter: asyncio.Future[bool] | None = None

    def is_set(self) -> bool:
        return self._set

    def set(self) -> None:
        self._set = True
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(True)

    async def wait(self, seconds: float) -> bool:
        if self._set:
            return True
        loop = asyncio.get_running_loop()
        waiter = self._waiter = loop.create_future()
        timer = loop.call_later(seconds, _time_up, waiter)
        try:
            woken: bool = await waiter
        finally:
            timer.cancel()
            self._waiter = None
        # A cancellation of the pump that came as the time ran out still wins, as with anyio's own.
        await anyio.lowlevel.checkpoint_if_cancelled()
        return woken


def _time_up(waiter: asyncio.Future[bool]) -> None:
    if not waiter.done():
        waiter.set_result(False)


class FlightRunner:
    def __init__(
        self,
        vehicle: Vehicle,
        gate: SafetyGate,
        monitor: Monitor,
        *,
        takeoff_altitude_m: float,
        setpoint_rate_hz: float = 20.0,
        telemetry_rate_hz: float = 5.0,
        end_action: str = "land",
        wait_timeout_s: float = 60.0,
        clock: Clock | None = None,
        recorder: Recorder | None = None,
        on_progress: Callable[[str], None] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.gate = gate
        self.monitor = monitor
        self.takeoff_altitude_m = takeoff_altitude_m
        self.period_s = 1.0 / setpoint_rate_hz
        self.telemetry_period_s = 1.0 / telemetry_rate_hz
        self.end_action = end_action
        self.wait_timeout_s = wait_timeout_s
        self.clock = clock or RealClock()
        self.recorder = recorder
        self.on_progress = on_progress  # "take-off: 6.2 m" every few seconds of a climb or a landing
        self.summary = FlightSummary()
        # Clock time of the last setpoints sent, for the benchmarks' interval figures: 10 min at 20 Hz.
        # Bounded low: a long flight's memory must not grow with it (100,000 was 83 min of growth).
        self.send_times: deque[float] = deque(maxlen=SEND_TIMES_KEPT)
        self._ramp: SetpointRamp | None = None
        self._move: MoveProgress | None = None
        self._target: tuple[float, float, float, float] | None = None
        self._pump_scope = anyio.CancelScope()  # the pump runs inside it; cancelled when offboard ends
        self._wake: _Wake | None = None  # set when the target changes: the pump sends at once
        self._failsafe: Failsafe | None = None
        self._stop_reason: str | None = None
        self._actions_recorded = 0

    # ------------------------------------------------------------------ control from outside
    def request_stop(self, reason: str = "stop requested") -> None:
        """SIGTERM and friends: end the flight safely (hold with RC, else land)."""
        self._stop_reason = reason

    @property
    def fence(self) -> AppFence:
        """The app fence the gate checks every setpoint against."""
        return self.gate.fence

    # What the mission reports about its own health; the monitor judges it on every pump tick.
    def camera_frame(self, now_s: float) -> None:
        self.monitor.camera_frame(now_s)

    def planner_failed(self, now_s: float) -> None:
        self.monitor.planner_failed(now_s)

    def planner_ok(self) -> None:
        self.monitor.planner_ok()

    # ------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.clock.monotonic()

    def _state(self) -> VehicleState:
        return self.vehicle.state()

    def _event(self, text: str, level: str = "info") -> None:
        self.summary.events.append(text)
        log.info("flight.event", event_text=text)
        if self.recorder is not None:
            self.recorder.record_log(self._now(), level, text, "flight")

    def _record(self, topic: str, payload: dict[str, Any]) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, self._now(), payload)

    def _record_actions(self) -> None:
        """Each action's outcome goes to the recording once it is known (not all at the end, where a
        long flight's hundreds would overflow the recorder's queue)."""
        for i in range(self._actions_recorded, len(self.summary.actions)):
            self._record("/actions", {"step": i, **asdict(self.summary.actions[i])})
        self._actions_recorded = len(self.summary.actions)

    async def _say(self, text: str, severity: str = "info") -> None:
        self._event(text)
        await self.vehicle.status_text(f"flight-app: {text}", severity)

    def _progress(self, what: str, state: VehicleState, last_s: float) -> float:
        """Tell ``on_progress`` the altitude every 2 s of a long wait; returns when it last told."""
        now = self._now()
        altitude = state.altitude_above_home_m
        if self.on_progress is None or altitude is None or now - last_s < 2.0:
            return last_s
        self.on_progress(f"{what}: {altitude:.1f} m")
        return now

    async def _wait_for(self, what: str, predicate: Any, timeout_s: float, *, progress: bool = False) -> bool:
        deadline = self._now() + timeout_s
        told = self._now()
        while self._now() < deadline:
            state = self._state()
            if predicate(state):
                return True
            if progress:
                told = self._progress(what, state, told)
            self._check_interrupts()
            await self.clock.sleep(0.05)
        self._event(f"timed out after {timeout_s:g} s waiting for {what}")
        return False

    def _check_interrupts(self) -> None:
        if self._failsafe is not None and self._failsafe.ends_mission:
            raise MissionEnded(self._failsafe.reason)
        if self._stop_reason is not None:
            raise MissionEnded(self._stop_reason)

    # ------------------------------------------------------------------ the setpoint pump
    def _stop_pump(self) -> None:
        """Stop streaming setpoints now (land, return, observe, the end of the flight): nothing
        more is sent, not even the rest of a tick."""
        self._pump_scope.cancel()

    async def _pump(self) -> None:
        """Stream setpoints and watch the monitor until the flight leaves offboard control."""
        with self._pump_scope:
            await self._pump_ticks()

    async def _pump_ticks(self) -> None:
        next_tick = self._now()
        while True:
            now = self._now()
            state = self._state()
            sp: ApprovedSetpoint | None = None
            if self._ramp is not None:
                sp = self._ramp.at(now)
            decision = await self._monitor_now(now, state)
            if decision is not None and decision.action is FailsafeAction.OBSERVE:
                return
            if sp is not None:
                await self.vehicle.send(sp)
                self.send_times.append(self._now())
                self.summary.setpoints_sent += 1
                self._record("/setpoints", {"n": sp.north_m, "e": sp.east_m, "d": sp.down_m, "yaw_deg": sp.yaw_deg})
            next_tick += self.period_s
            if await self._sleep_or_wake(max(0.0, next_tick - self._now())):
                next_tick = self._now()  # a new target went out early: the period counts from here

    async def _sleep_or_wake(self, seconds: float) -> bool:
        """Sleep until the next tick or until the target changes (True). A new action's first
        setpoint goes out at once instead of up to one period later. A clock that is not the
        event loop's own (a test's) just sleeps."""
        if not isinstance(self.clock, RealClock):
            await self.clock.sleep(seconds)
            return False
        if self._wake is None or self._wake.is_set():
            woken = self._wake is not None
            self._wake = _Wake()
            if woken:
                return True
        return await self._wake.wait(seconds)

    def _target_changed(self) -> None:
        if self._wake is not None:
            self._wake.set()

    async def _monitor_now(self, now: float, state: VehicleState) -> Failsafe | None:
        """Ask the monitor and act on its decision (tell the ground station the first time)."""
        decision = self.monitor.evaluate(now, state, expecting_offboard=True, move=self._move)
        if decision is not None and self._on_failsafe(decision, state):
            await self.vehicle.status_text(f"flight-app failsafe {decision.action}: {decision.reason}", "critical")
        return decision

    def _on_failsafe(self, f: Failsafe, state: VehicleState) -> bool:
        """Record and act on a monitor decision; True the first time this one is seen."""
        first_time = self._failsafe is None or (self._failsafe.cause, self._failsafe.action) != (f.cause, f.action)
        if first_time:
            self.summary.failsafes.append({"action": f.action, "cause": f.cause, "reason": f.reason})
            log.warning("flight.failsafe", action=f.action, cause=f.cause, reason=f.reason)
            self._record("/failsafe", {"action": f.action, "cause": f.cause, "reason": f.reason})
        self._failsafe = f
        if f.action is FailsafeAction.HOVER and first_time:
            self._hold_here(state)
        return first_time

    def _hold_here(self, state: VehicleState) -> None:
        """Stop now: replace the current ramp by a hold at the point commanded this instant (or the
        measured pose when the vehicle is far from it). Needs no fresh telemetry: stopping is always
        allowed, and when telemetry is stale the commanded point is the only one to trust."""
        current = self._ramp.at(self._now()) if self._ramp is not None else None
        base = (current.north_m, current.east_m, current.down_m, current.yaw_deg) if current else self._target
        hold = self.gate.evaluate(Action(kind="hover"), state, self._now(), base)
        if hold.ramp is not None:
            self._ramp = hold.ramp
            self._target = hold.ramp.target
            self._target_changed()  # stopping takes effect at once
        else:  # no position known at all: send nothing new, PX4's offboard-loss failsafe holds
            log.error("flight.cannot_hold", reason=hold.reason)
            self._ramp = None
        self._move = None

    # ------------------------------------------------------------------ telemetry
    def record_telemetry(self) -> None:
        """One /vehicle/telemetry sample of the vehicle's state now (the recorder derives /tf and
        /vehicle/location from it)."""
        self._record("/vehicle/telemetry", telemetry_payload(self._state()))

    async def _telemetry(self) -> None:
        """Telemetry at ``telemetry_rate_hz`` for the whole flight, pump or no pump: before arming,
        the climb, offboard, failsafes, the landing."""
        while True:
            self.record_telemetry()
            await self.clock.sleep(self.telemetry_period_s)

    # ------------------------------------------------------------------ the flight
    async def fly(self, actions: Iterable[Action] | AsyncIterator[Action]) -> FlightSummary:
        """Fly the actions from take-off to landing; never raises for flight problems (see summary).
        Telemetry is recorded from the call until after the vehicle has disarmed."""
        async with anyio.create_task_group() as recording:
            recording.start_soon(self._telemetry)
            try:
                summary = await self._fly(actions)
            finally:
                self.record_telemetry()  # the state it ends in (on the ground, disarmed)
                recording.cancel_scope.cancel()
        return summary

    async def _fly(self, actions: Iterable[Action] | AsyncIterator[Action]) -> FlightSummary:
        try:
            async with anyio.create_task_group() as tg:
                try:
                    await self._preflight_and_takeoff()
                    tg.start_soon(self._pump)
                    ended_by = await self._run_actions(actions)
                    self.summary.ended_by = ended_by
                    rejected = self.summary.rejected
                    self.summary.outcome = FlightOutcome.INCOMPLETE if rejected else FlightOutcome.COMPLETED
                    if rejected:
                        self.summary.detail = f"{rejected} of {len(self.summary.actions)} actions rejected"
                    if ended_by == "source":
                        await self._finish(self.end_action, "mission complete")
                except MissionEnded as exc:
                    await self._end_safely(str(exc))
                finally:
                    self._stop_pump()
        except Exception as exc:  # an unexpected bug: bring the vehicle to a safe state, then report
            log.exception("flight.crashed")
            self.summary.outcome = FlightOutcome.ABORTED
            self.summary.detail = f"internal error: {exc!r}"
            with anyio.CancelScope(shield=True):
                await self._safe_state_after_crash()
        state = self._state()
        self._record_actions()
        self.summary.final_position_ned_m = state.position_ned_m
        self.summary.landed = state.landed_and_disarmed
        self.summary.armed = state.armed
        return self.summary

    async def _preflight_and_takeoff(self) -> None:
        if not await self._wait_for(
            "position, armed and landed state",
            lambda s: s.position_ned_m is not None and s.connected and s.ground_state_known,
            10.0,
        ):
            self._abort("no position or armed / landed state from the vehicle")
        # A second autopilot with this system id shows as interleaved boot clocks in the attitude
        # stream: give it time to show before arming (the first samples can come from one alone,
        # and `fly --skip-checks` had no safety check's wait).
        await self.clock.sleep(DUPLICATE_WATCH_S)
        state = self._state()
        if state.duplicate_system:
            self._abort("two autopilots with the same system id on the link: refusing to fly either")
        if state.armed or state.in_air:
            self.summary.outcome = FlightOutcome.OBSERVE_ONLY
            raise MissionEnded("vehicle already armed or in the air: observe only, nothing sent")
        if state.flight_mode == "OFFBOARD":
            # Left there by the last flight (PX4 returns to the last user mode after landing), PX4
            # refuses to arm until another mode is selected.
            self._event(f"on the ground in OFFBOARD: {await self.vehicle.hold()}")
            await self._wait_for("Hold", lambda s: s.flight_mode == "HOLD", 3.0)
        result = await self.vehicle.arm()
        self._require(result)
        await self._say(FlightEvent.ARMED)
        ground_down = state.position_ned_m[2] if state.position_ned_m is not None else 0.0
        result = await self.vehicle.takeoff(self.takeoff_altitude_m)
        self._require(result)
        climb_time = self.takeoff_altitude_m / 0.5 + 15.0

        def climbed(s: VehicleState) -> bool:
            # PX4 switches to Hold when it judges the take-off done; the climb is measured from the
            # ground where it armed (home's altitude is re-derived from GPS and may differ by ~1 m).
            up = ground_down - s.position_ned_m[2] if s.position_ned_m is not None else 0.0
            return s.flight_mode == "HOLD" and up >= self.takeoff_altitude_m - 1.5

        alt_ok = await self._wait_for(f"take-off to {self.takeoff_altitude_m:g} m", climbed, climb_time, progress=True)
        if not alt_ok:
            self._abort("take-off did not complete")
        state = self._state()
        hold = self.gate.hold(state)
        self._target = (hold.north_m, hold.east_m, hold.down_m, hold.yaw_deg)
        self._ramp = self.gate.evaluate(Action(kind="hover"), state, self._now(), self._target).ramp
        result = await self.vehicle.start_offboard(hold)
        self._require(result)
        self.monitor.start(self._now())
        await self._say(FlightEvent.OFFBOARD_STARTED)

    def _require(self, result: CommandResult) -> None:
        self._event(str(result))
        if not result.ok:
            self._abort(str(result))

    def _abort(self, why: str) -> None:
        self.summary.outcome = FlightOutcome.ABORTED
        raise MissionEnded(why)

    async def _actions_iter(
        self, actions: Iterable[Action] | AsyncIterator[Action]
    ) -> AsyncGenerator[Action, ActionOutcome | None]:
        """Any action source as a generator that is told each action's outcome: a source that can
        receive (an async generator, ``outcome = yield action``) gets it; the others just iterate."""
        if isinstance(actions, AsyncGenerator):
            outcome: ActionOutcome | None = None
            while True:
                try:
                    action = await actions.asend(outcome)
                except StopAsyncIteration:
                    return
                outcome = yield action
        elif hasattr(actions, "__aiter__"):
            async for a in actions:
                yield a
        else:
            for a in actions:
                yield a

    async def _run_actions(self, actions: Iterable[Action] | AsyncIterator[Action]) -> str:
        """Fly each action; what ended the loop: "land" / "return" (an action) or "source". Each
        action leaves exactly one ActionOutcome in the summary, which the source is sent back."""
        source = self._actions_iter(actions)
        outcome: ActionOutcome | None = None
        try:
            while True:
                try:
                    action = await source.asend(outcome)
                except StopAsyncIteration:
                    return "source"
                ended = await self._one_action(action)
                self._record_actions()
                if ended is not None:
                    return ended
                outcome = self.summary.actions[-1]
        finally:
            await source.aclose()

    async def _one_action(self, action: Action) -> str | None:
        """Judge and fly one action; "land" / "return" when it ends the flight."""
        self._check_interrupts()
        decision = self.gate.evaluate(action, self._state(), self._now(), self._target)
        self._record(
            "/safety/decision",
            {
                "action": str(action),
                "kind": decision.kind,
                "reason": decision.reason,
                "target": list(decision.ramp.target) if decision.ramp else None,
            },
        )
        if not decision.approved:
            self.summary.actions.append(ActionOutcome(str(action), Verdict.REJECTED, decision.reason))
            await self._say(f"rejected {action}: {decision.reason}", "warning")
            self.monitor.action_rejected()
            await self._monitor_now(self._now(), self._state())  # escalation acts before the next ask
            return None
        self.monitor.action_accepted()
        if decision.kind in ("land", "return"):
            self.summary.actions.append(ActionOutcome(str(action), Verdict.ACCEPTED, decision.reason))
            await self._finish(decision.kind, f"{action} requested")
            return decision.kind
        await self._fly_ramp(action, decision)
        return None

    async def _fly_ramp(self, action: Action, decision: GateDecision) -> None:
        assert decision.ramp is not None
        ramp = decision.ramp
        t0 = self._now()
        self._ramp = ramp
        self._target = ramp.target
        self._target_changed()
        self._move = MoveProgress(t0, ramp.duration_s, ramp.start[:3], ramp.target[:3])
        outcome = ActionOutcome(str(action), Verdict.ACCEPTED, decision.reason, target_ned_m=ramp.target[:3])
        self.summary.actions.append(outcome)
        log.info("flight.action", action=str(action), target=ramp.target, duration_s=round(ramp.duration_s, 2))

        def arrived(s: VehicleState) -> bool:
            if s.position_ned_m is None or s.yaw_deg is None or not ramp.done(self._now()):
                return False
            yaw_err = abs((s.yaw_deg - ramp.target[3] + 180.0) % 360.0 - 180.0)
            return math.dist(s.position_ned_m, ramp.target[:3]) <= ARRIVAL_TOLERANCE_M and (
                yaw_err <= ARRIVAL_YAW_TOLERANCE_DEG
            )

        ok = await self._wait_for(str(action), arrived, ramp.duration_s + self.monitor.cfg.progress_timeout_s)
        self._move = None
        state = self._state()
        outcome.duration_s = round(self._now() - t0, 2)
        if state.position_ned_m is not None:
            outcome.reached_ned_m = tuple(round(v, 2) for v in state.position_ned_m)  # type: ignore[assignment]
            outcome.final_error_m = round(math.dist(state.position_ned_m, ramp.target[:3]), 2)
        if not ok:
            outcome.verdict = Verdict.FAILSAFE
            outcome.reason = "did not arrive in time; hovering"
            self._hold_here(state)
        if self._failsafe is not None and self._failsafe.action is FailsafeAction.HOVER and self._ramp is not ramp:
            outcome.reason += f"; interrupted: {self._failsafe.reason}"
            self._failsafe = None

    async def _finish(self, how: str, why: str) -> None:
        """End of the mission: land / return / hover as asked, then wait until landed."""
        if how == "hover":
            await self._say(f"{why}: hovering; the pilot takes it from here")
            return
        self._stop_pump()
        result = await (self.vehicle.land() if how == "land" else self.vehicle.return_to_launch())
        self._event(str(result))
        await self._say(f"{why}: {how}")
        timeout = self.wait_timeout_s * (3 if how == "return" else 1)
        await self._wait_landed(timeout)

    async def _wait_landed(self, timeout_s: float) -> None:
        """Wait for PX4 to land and disarm. A vehicle still coming down is given more time: the
        deadline moves to at least ``timeout_s`` after each further 0.5 m of descent (a slow or
        high landing, or a simulator behind real time, is not "not landed")."""
        start = self._now()
        deadline = start + timeout_s
        lowest_down_m = -math.inf
        told = start
        while self._now() < deadline:
            state = self._state()
            if state.landed_and_disarmed:
                self._event(FlightEvent.LANDED)
                return
            told = self._progress("coming down", state, told)
            if state.position_ned_m is not None and state.position_ned_m[2] > lowest_down_m + 0.5:
                lowest_down_m = state.position_ned_m[2]
                deadline = max(deadline, self._now() + timeout_s)
            await self.clock.sleep(0.1)
        self._event(f"not landed after {self._now() - start:.0f} s")

    async def _end_safely(self, why: str) -> None:
        f = self._failsafe
        self._stop_pump()
        if self.summary.outcome == FlightOutcome.OBSERVE_ONLY or (f is not None and f.action is FailsafeAction.OBSERVE):
            self.summary.outcome = (
                self.summary.outcome if self.summary.outcome == FlightOutcome.OBSERVE_ONLY else FlightOutcome.FAILSAFE
            )
            self.summary.detail = why
            await self._say(f"observe only: {why}", "warning")
            return
        state = self._state()
        if f is not None and f.ends_mission:
            self.summary.outcome = FlightOutcome.FAILSAFE
            self.summary.detail = f.reason
            if f.cause == "geofence":
                # Hover first (stop the motion), then return.
                await self._hold_for(state, 1.0)
            await self._finish(f.action, f"failsafe: {f.reason}")
            return
        if self._stop_reason is not None:
            self.summary.outcome = FlightOutcome.STOPPED
            self.summary.detail = why
            if state.in_air and state.rc_available:
                await self._finish("hover", why)
                await self.vehicle.hold()
            elif state.in_air:
                await self._finish("land", why)
            return
        # Aborted before or during take-off.
        self.summary.detail = why
        if state.in_air:
            await self._finish("land", f"aborted: {why}")
        elif state.armed:
            await self.vehicle.disarm()

    async def _hold_for(self, state: VehicleState, seconds: float) -> None:
        if state.position_ned_m is None or state.yaw_deg is None:
            return
        hold = self.gate.hold(state)
        t_end = self._now() + seconds
        while self._now() < t_end:
            await self.vehicle.send(hold)
            await self.clock.sleep(self.period_s)

    async def _safe_state_after_crash(self) -> None:
        state = self._state()
        try:
            with anyio.fail_after(self.wait_timeout_s):
                if state.in_air:
                    await self.vehicle.land()
                    await self._wait_landed(self.wait_timeout_s)
        except TimeoutError:
            log.error("flight.safe_state_timeout")


def telemetry_payload(s: VehicleState) -> dict[str, Any]:
    return {
        "position_ned_m": s.position_ned_m,
        "velocity_ned_mps": s.velocity_ned_mps,
        "yaw_deg": s.yaw_deg,
        "attitude_q_wxyz": s.attitude_q_wxyz,
        "global_latlon_alt": s.global_latlon_alt,
        "flight_mode": s.flight_mode,
        "armed": s.armed,
        "in_air": s.in_air,
        "battery_pct": s.battery_pct,
        "gps_fix_type": s.gps_fix_type,
        "gps_satellites": s.gps_satellites,
        "connected": s.connected,
    }

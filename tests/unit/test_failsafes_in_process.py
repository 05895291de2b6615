"""The flight runner's failsafe scenarios against the in-process kinematic vehicle in virtual time:
the same bring-up, gate, monitor and runner as tests/integration/test_flight.py flies over MAVLink
(10-60 s each there), here in a fraction of a second each. Outcomes are judged from the vehicle's
own state (its position, mode, armed flag), not from the runner's summary alone."""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable
from typing import Any

import anyio
import pytest

from flight_app.clock import current_clock, run_virtual
from flight_app.flight import bringup
from flight_app.flight.runner import FlightRunner, FlightSummary
from flight_app.outcomes import FlightEvent, FlightOutcome, Verdict
from flight_app.safety.actions import parse_actions
from flight_app.sim.kinematic import KinematicVehicle
from flight_app.sim.px4_model import Px4Command
from tests.integration.helpers import FAST_PX4, flight_config

During = Callable[[FlightRunner, KinematicVehicle], Awaitable[Any]]


def _fly(
    actions: str,
    during: During | None = None,
    *,
    setup: Callable[[KinematicVehicle], Any] | None = None,
    **sections: Any,
) -> tuple[FlightSummary, KinematicVehicle]:
    """Fly ``actions`` through the real bring-up path; ``during(runner, vehicle)`` runs beside the
    flight and for 2 s after it."""

    async def main() -> tuple[FlightSummary, KinematicVehicle]:
        vehicle = KinematicVehicle(current_clock(), params=dict(FAST_PX4))
        if setup is not None:
            setup(vehicle)
        config = flight_config(0, **sections)
        runner = await bringup.build_runner(config, vehicle, wait_timeout_s=25.0)
        async with anyio.create_task_group() as tg:
            if during is not None:
                tg.start_soon(during, runner, vehicle)
            summary = await runner.fly(parse_actions(actions))
            await vehicle.clock.sleep(2.0)
            tg.cancel_scope.cancel()
        return summary, vehicle

    return run_virtual(main())


async def _until(vehicle: KinematicVehicle, predicate: Callable[[], bool], timeout_s: float = 60.0) -> None:
    with anyio.fail_after(timeout_s):
        while not predicate():
            await vehicle.clock.sleep(0.05)


def _flying(runner: FlightRunner) -> Callable[[], bool]:
    return lambda: FlightEvent.OFFBOARD_STARTED in runner.summary.events


def _causes(summary: FlightSummary) -> list[tuple[str, str]]:
    return [(f["cause"], f["action"]) for f in summary.failsafes]


def test_a_square_flies_and_lands_at_home():
    summary, v = _fly(
        "up 2; forward 10; turn_right 90; forward 10; turn_right 90; forward 10; turn_right 90; forward 10; land"
    )
    assert summary.outcome == FlightOutcome.COMPLETED and not summary.failsafes
    assert all(a.final_error_m is None or a.final_error_m <= 1.0 for a in summary.actions)
    assert not v.armed and v.landed and math.hypot(v.pos[0], v.pos[1]) < 1.0
    assert v.setpoints_received > 100


def test_low_battery_returns_home():
    async def drain(runner: FlightRunner, v: KinematicVehicle) -> None:
        await _until(v, lambda: v.pos[0] > 5.0)
        v.battery_pct = 25.0

    summary, v = _fly("forward 15; forward 15; land", drain)
    assert summary.outcome == FlightOutcome.FAILSAFE and ("battery", "return") in _causes(summary)
    assert not v.armed and math.hypot(v.pos[0], v.pos[1]) < 1.0


def test_critical_battery_lands_where_it_is():
    async def drain(runner: FlightRunner, v: KinematicVehicle) -> None:
        await _until(v, lambda: v.pos[0] > 8.0)
        v.battery_pct = 10.0

    summary, v = _fly("forward 15; hover; land", drain)
    assert ("battery", "land") in _causes(summary) and not v.armed and v.pos[0] > 6.0


def test_gps_loss_lands():
    async def lose(runner: FlightRunner, v: KinematicVehicle) -> None:
        await _until(v, _flying(runner))
        v.gps_ok = False

    summary, v = _fly("forward 10; forward 10; land", lose)
    assert ("gps", "land") in _causes(summary) and v.landed and not v.armed


def test_telemetry_freeze_hovers_at_once_then_lands():
    frozen: list[tuple[float, float]] = []

    async def freeze(runner: FlightRunner, v: KinematicVehicle) -> None:
        await _until(v, lambda: v.pos[0] > 4.0)
        frozen.append((v.clock.monotonic(), v.pos[0]))
        v.freeze_telemetry = True

    summary, v = _fly("forward 20; land", freeze, failsafe={"telemetry_stale_land_after_s": 1.5})
    causes = _causes(summary)
    assert causes[0] == ("telemetry", "hover") and ("telemetry", "land") in causes
    # The ramp (8 m/s) stopped within the staleness limit + one tick, not flown on blind.
    assert v.pos[0] - frozen[0][1] <= 8.0 * (0.5 + 0.2) and v.pos[0] < 19.0
    assert v.landed and not v.armed and summary.landed  # seen from the heartbeat


def test_pilot_takeover_latches_and_nothing_more_is_sent():
    counts: list[int] = []

    async def take_over(runner: FlightRunner, v: KinematicVehicle) -> None:
        await _until(v, _flying(runner))
        await v.clock.sleep(0.5)
        v.pilot_switch_mode("POSCTL")
        await v.clock.sleep(0.5)
        counts.append(v.setpoints_received)

    summary, v = _fly("forward 10; forward 10; land", take_over)
    assert ("pilot_override", "observe") in _causes(summary)
    assert counts == [v.setpoints_received] and v.mode == "POSCTL" and v.armed  # the pilot flies it now


def test_offboard_refusal_aborts_and_lands():
    summary, v = _fly("forward 10; land", setup=lambda v: setattr(v, "refuse_offboard", True))
    assert summary.outcome == FlightOutcome.ABORTED and "start_offboard" in summary.detail
    assert not summary.actions and v.landed and not v.armed


def test_denied_arming_aborts_on_the_ground():
    summary, v = _fly("forward 10; land", setup=lambda v: v.denied_commands.add(Px4Command.ARM))
    assert summary.outcome == FlightOutcome.ABORTED and "arm" in summary.detail and not v.armed and v.landed


def test_an_action_crossing_the_fence_is_rejected_while_it_hovers():
    summary, v = _fly("forward 10; forward 15; land", safety={"geofence": {"max_distance_from_home_m": 30.0}})
    _, second, _ = summary.actions
    assert second.verdict == Verdict.REJECTED and "geofence" in second.reason
    assert summary.outcome == FlightOutcome.INCOMPLETE and v.pos[0] == pytest.approx(10.0, abs=1.0) and not v.armed


@pytest.mark.parametrize("rc", [False, True])
def test_a_stop_request_holds_with_rc_and_lands_without(rc: bool):
    async def sigterm(runner: FlightRunner, v: KinematicVehicle) -> None:
        await _until(v, lambda: v.pos[0] > 5.0)
        runner.request_stop("SIGTERM received")

    summary, v = _fly("forward 20; forward 20; land", sigterm, setup=lambda v: setattr(v, "rc_present", rc))
    assert summary.outcome == FlightOutcome.STOPPED
    if rc:
        assert v.mode == "HOLD" and v.armed and not v.landed
    else:
        assert v.landed and not v.armed


def test_each_action_is_recorded_when_it_ends_not_all_at_the_end():
    """A long flight's outcomes used to go to the recorder in one burst at the end, which overflowed
    its queue (175 of 781 lost in a one-hour soak); each is recorded as soon as it is known."""

    class Recorder:
        def __init__(self) -> None:
            self.topics: list[tuple[str, float]] = []

        def record(self, topic: str, t_s: float, payload: dict) -> None:
            self.topics.append((topic, t_s))

        def record_log(self, t_s: float, level: str, message: str, name: str = "") -> None:
            pass

    recorder = Recorder()

    async def main() -> FlightSummary:
        vehicle = KinematicVehicle(current_clock(), params=dict(FAST_PX4))
        runner = await bringup.build_runner(flight_config(0), vehicle, recorder=recorder)
        return await runner.fly(parse_actions("; ".join(["turn_left 30"] * 6) + "; land"))

    summary = run_virtual(main())
    actions = [t for topic, t in recorder.topics if topic == "/actions"]
    setpoints = [t for topic, t in recorder.topics if topic == "/setpoints"]
    assert len(actions) == len(summary.actions) == 7
    assert actions == sorted(actions) and actions[0] < setpoints[-1]  # written along the flight

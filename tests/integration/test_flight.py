"""Scenarios over real MAVLink: the real mavsdk library <-> the simulated PX4 on UDP loopback.

Each scenario flies through the same bring-up path as `flight-app fly` and ends in a stated safe state.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from flight_app.outcomes import FailsafeCause, FlightOutcome, Verdict
from flight_app.sim.px4_model import Px4Command
from tests.integration.helpers import flight_config, fly, flying, until

pytestmark = pytest.mark.integration

SQUARE = (
    "up 2; forward 10; turn_right 90; forward 10; turn_right 90; forward 10; turn_right 90; forward 10; hover; land"
)


def _causes(summary):
    return [(f["cause"], f["action"]) for f in summary.failsafes]


async def test_takeoff_offboard_square_hold_and_land(sim):
    px4, port = sim
    summary = await fly(flight_config(port), SQUARE)
    assert summary.outcome == FlightOutcome.COMPLETED, summary
    assert [a.verdict for a in summary.actions] == ["accepted"] * 10
    for a in summary.actions:
        if a.final_error_m is not None:
            assert a.final_error_m <= 1.5, a
    assert summary.landed and not summary.armed
    n, e, _ = px4.snapshot()["position_ned"]
    assert math.hypot(n, e) < 2.0  # the square closes at home
    assert px4.setpoints_received > 50
    assert not summary.failsafes
    assert any("flight-app: offboard control started" in t for t in px4.received_status_text)


async def test_action_crossing_the_fence_is_rejected_while_the_vehicle_hovers(sim):
    px4, port = sim
    cfg = flight_config(port, safety={"geofence": {"max_distance_from_home_m": 30.0}})  # margin 12 m
    positions = []

    async def watch(_runner):
        while True:
            positions.append(px4.snapshot()["position_ned"])
            await asyncio.sleep(0.1)

    summary = await fly(cfg, "forward 10; forward 15; land", during=watch)
    first, second, land = summary.actions
    assert first.verdict == Verdict.ACCEPTED and land.verdict == Verdict.ACCEPTED
    assert second.verdict == Verdict.REJECTED and "geofence" in second.reason and "margin 12.0 m" in second.reason
    # Not "completed": one action was refused, and the summary says so.
    assert summary.outcome == FlightOutcome.INCOMPLETE and summary.detail == "1 of 3 actions rejected"
    assert summary.landed and not summary.ok
    assert max(p[0] for p in positions) < 11.5  # it never went on towards the fence
    assert summary.final_position_ned_m[0] == pytest.approx(10.0, abs=1.5)
    # The ground station gets the reason whole (chunked STATUSTEXT joined again), never an empty line.
    (told,) = [t for t in px4.received_status_text if "rejected forward 15" in t]
    assert len(told) > 50 and told == f"flight-app: rejected forward 15: {second.reason}"
    assert all(px4.received_status_text)


async def test_low_battery_returns_home(sim):
    px4, port = sim

    async def drain(runner):
        await until(flying(runner))
        await until(lambda: px4.snapshot()["position_ned"][0] > 5.0)
        px4.set_battery(25.0)

    summary = await fly(flight_config(port), "forward 15; forward 15; land", during=drain)
    assert summary.outcome == FlightOutcome.FAILSAFE
    assert ("battery", "return") in _causes(summary)
    assert summary.landed and not summary.armed
    n, e, _ = px4.snapshot()["position_ned"]
    assert math.hypot(n, e) < 1.5


async def test_critical_battery_lands_where_it_is(sim):
    px4, port = sim

    async def drain(_runner):
        await until(lambda: px4.snapshot()["position_ned"][0] > 8.0)
        px4.set_battery(10.0)

    summary = await fly(flight_config(port), "forward 15; hover; land", during=drain)
    assert ("battery", "land") in _causes(summary)
    assert summary.landed and px4.snapshot()["position_ned"][0] > 6.0


async def test_gps_loss_lands(sim):
    px4, port = sim

    async def lose_gps(runner):
        await until(flying(runner))
        px4.set_gps(False)

    summary = await fly(flight_config(port), "forward 10; forward 10; land", during=lose_gps)
    assert ("gps", "land") in _causes(summary)
    await until(lambda: px4.snapshot()["landed"], 15)


async def test_telemetry_freeze_stops_the_move_at_once_then_lands(sim):
    """Telemetry freezes in the middle of `forward 20`: the setpoints stop advancing as soon as the app
    sees it (hover needs no permission), the reason is telemetry (not GPS), PX4 lands, and the
    landing is seen from the heartbeat's armed flag while everything else stays frozen."""
    px4, port = sim
    cfg = flight_config(port, failsafe={"telemetry_stale_land_after_s": 1.5})
    samples: list[tuple[float, float, float]] = []

    async def freeze(runner):
        await until(lambda: px4.snapshot()["position_ned"][0] > 4.0, 30)
        px4.freeze_telemetry = True
        while True:
            samples.append(px4.snapshot()["setpoint_ned"])
            await asyncio.sleep(0.02)

    summary = await fly(cfg, "forward 20; land", during=freeze)
    causes = _causes(summary)
    assert causes[0] == ("telemetry", "hover"), causes
    assert ("telemetry", "land") in causes
    assert not any(cause == FailsafeCause.GPS for cause, _ in causes), causes
    # The setpoint stopped short of the target (20 m): not flown on blind. How soon it stopped (the
    # staleness limit + a tick) is timed in virtual time, where load cannot stretch it:
    # tests/unit/test_failsafes_in_process.py::test_telemetry_freeze_hovers_at_once_then_lands.
    final_sp = samples[-1]
    assert final_sp[0] < 19.0
    assert px4.snapshot()["landed"] and not px4.snapshot()["armed"]
    assert summary.landed and not summary.armed  # seen from the heartbeat while telemetry is frozen


#: The approved profile's failsafe parameters (px4_profile.DEFAULT_PX4_PROFILE), with PX4's shortest
#: data-link timeout so that the scenario takes seconds.
PROFILE_FAILSAFES = {"COM_OBL_RC_ACT": 5, "NAV_DLL_ACT": 2, "NAV_RCL_ACT": 2, "COM_DL_LOSS_T": 5}


async def test_link_loss_with_the_approved_profile_sends_nothing_new_and_px4_holds_then_returns(sim_factory):
    px4, port = sim_factory(**PROFILE_FAILSAFES)

    async def cut(runner):
        await until(flying(runner))
        await asyncio.sleep(0.5)
        px4.link_down = True  # the radio carries the app and the ground station alike

    summary = await fly(flight_config(port), "forward 10; forward 10; forward 10; land", during=cut)
    assert summary.outcome == FlightOutcome.FAILSAFE
    assert ("link_lost", "observe") in _causes(summary)
    # PX4's own failsafes with the approved profile: offboard loss -> Hold (COM_OBL_RC_ACT 5), then
    # the ground-station link loss after COM_DL_LOSS_T -> Return (NAV_DLL_ACT 2), home, land.
    await until(lambda: any("offboard signal lost" in t for t in px4.status_log), 10)
    assert "Mode HOLD (offboard lost)" in px4.status_log
    await until(lambda: not px4.snapshot()["armed"], 40)
    assert "Connection to ground station lost" in px4.status_log
    assert "Mode RETURN (data link lost)" in px4.status_log
    n, e, _ = px4.snapshot()["position_ned"]
    assert math.hypot(n, e) < 1.5


async def test_without_a_ground_station_the_approved_profile_refuses_to_arm(sim_factory):
    px4, port = sim_factory(gcs=False, **PROFILE_FAILSAFES)
    summary = await fly(flight_config(port), "forward 10; land")
    assert summary.outcome == FlightOutcome.ABORTED and "arm" in summary.detail
    assert "Preflight Fail: No connection to the GCS" in px4.status_log
    assert not px4.snapshot()["armed"]


async def test_pilot_takeover_latches_and_nothing_more_is_sent(sim):
    px4, port = sim

    async def take_over(runner):
        await until(flying(runner))
        await asyncio.sleep(0.5)
        px4.pilot_switch_mode("POSCTL")

    summary = await fly(flight_config(port), "forward 10; forward 10; land", during=take_over)
    assert ("pilot_override", "observe") in _causes(summary)
    count = px4.setpoints_received
    await asyncio.sleep(1.0)
    assert px4.setpoints_received == count  # nothing sent after the take-over
    assert px4.snapshot()["mode"] == "POSCTL" and px4.snapshot()["armed"]


async def test_offboard_refusal_aborts_and_lands(sim):
    px4, port = sim
    px4.refuse_offboard = True
    summary = await fly(flight_config(port), "forward 10; land")
    assert summary.outcome == FlightOutcome.ABORTED and "start_offboard" in summary.detail
    assert summary.landed and not summary.armed
    assert not summary.actions


async def test_denied_arming_aborts_on_the_ground(sim):
    px4, port = sim
    px4.denied_commands.add(Px4Command.ARM)
    summary = await fly(flight_config(port), "forward 10; land")
    assert summary.outcome == FlightOutcome.ABORTED and "arm" in summary.detail
    assert not px4.snapshot()["armed"] and px4.snapshot()["landed"]


async def test_wind_drift_out_of_the_fence_hovers_then_returns(sim):
    px4, port = sim
    cfg = flight_config(port, safety={"geofence": {"max_distance_from_home_m": 40.0}})

    async def gust(_runner):
        await until(lambda: px4.snapshot()["position_ned"][0] > 14.0)
        px4.wind_ne_mps = (10.0, 0.0)
        await until(lambda: px4.snapshot()["mode"] == "RETURN", 20)
        px4.wind_ne_mps = (0.0, 0.0)

    summary = await fly(cfg, "forward 15; turn_right 90; turn_left 90; land", during=gust)
    causes = _causes(summary)
    assert ("geofence", "return") in causes
    assert summary.outcome == FlightOutcome.FAILSAFE and summary.landed
    n, e, _ = px4.snapshot()["position_ned"]
    assert math.hypot(n, e) < 1.5


@pytest.mark.parametrize("rc", [False, True])
async def test_stop_request_in_flight(sim, rc):
    px4, port = sim
    px4.rc_present = rc

    async def sigterm(runner):
        await until(lambda: px4.snapshot()["position_ned"][0] > 5.0)
        runner.request_stop("SIGTERM received")

    summary = await fly(flight_config(port), "forward 20; forward 20; land", during=sigterm)
    assert summary.outcome == FlightOutcome.STOPPED
    snap = px4.snapshot()
    if rc:  # a pilot can take it: hold in the air, never disarm
        assert snap["mode"] == "HOLD" and snap["armed"] and not snap["landed"]
    else:
        assert summary.landed and not snap["armed"]


async def test_restart_in_the_air_is_observe_only(sim):
    px4, port = sim
    px4.start_in_air(6.0)
    summary = await fly(flight_config(port), "forward 10; land")
    assert summary.outcome == FlightOutcome.OBSERVE_ONLY
    assert px4.setpoints_received == 0
    snap = px4.snapshot()
    assert snap["armed"] and snap["mode"] == "HOLD" and snap["altitude_m"] == pytest.approx(6.0, abs=0.3)
    assert not any("Armed by external command" in t for t in px4.status_log)

"""Scenarios over real MAVLink: the real mavsdk library <-> the simulated PX4 on UDP loopback.

Each scenario flies through the same bring-up path as `flight-app fly` and ends in a stated safe state.
"""

from __future__ import annotations

import asyncio
import math

import pytest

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
    assert summary.outcome == "completed", summary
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
    assert first.verdict == "accepted" and land.verdict == "accepted"
    assert second.verdict == "rejected" and "geofence" in second.reason and "margin 12.0 m" in second.reason
    assert summary.outcome == "completed" and summary.landed
    assert max(p[0] for p in positions) < 11.5  # it never went on towards the fence
    assert summary.final_position_ned_m[0] == pytest.approx(10.0, abs=1.5)


async def test_low_battery_returns_home(sim):
    px4, port = sim

    async def drain(runner):
        await until(flying(runner))
        await until(lambda: px4.snapshot()["position_ned"][0] > 5.0)
        px4.set_battery(25.0)

    summary = await fly(flight_config(port), "forward 15; forward 15; land", during=drain)
    assert summary.outcome == "failsafe"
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


async def test_telemetry_freeze_hovers_then_lands(sim):
    px4, port = sim
    cfg = flight_config(port, failsafe={"telemetry_stale_land_after_s": 1.5})

    async def freeze(runner):
        await until(flying(runner))
        await asyncio.sleep(0.5)
        px4.freeze_telemetry = True
        await until(lambda: px4.snapshot()["mode"] == "LAND", 20)
        px4.freeze_telemetry = False  # lets the runner see the landing

    summary = await fly(cfg, "forward 10; forward 10; land", during=freeze)
    causes = _causes(summary)
    assert causes[0] == ("telemetry", "hover")
    assert ("telemetry", "land") in causes
    assert summary.landed


async def test_link_loss_sends_nothing_new_and_px4_failsafe_acts(sim):
    px4, port = sim

    async def cut(runner):
        await until(flying(runner))
        await asyncio.sleep(0.5)
        px4.link_down = True

    summary = await fly(flight_config(port), "forward 10; forward 10; forward 10; land", during=cut)
    assert summary.outcome == "failsafe"
    assert ("link_lost", "observe") in _causes(summary)
    # PX4's own offboard-loss failsafe took over (no RC: falls back to Return).
    assert px4.snapshot()["mode"] in ("RETURN", "LAND")
    assert any("offboard signal lost" in t for t in px4.status_log)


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
    assert summary.outcome == "aborted" and "offboard_start" in summary.detail
    assert summary.landed and not summary.armed
    assert not summary.actions


async def test_denied_arming_aborts_on_the_ground(sim):
    px4, port = sim
    px4.denied_commands.add(400)  # MAV_CMD_COMPONENT_ARM_DISARM
    summary = await fly(flight_config(port), "forward 10; land")
    assert summary.outcome == "aborted" and "arm" in summary.detail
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
    assert summary.outcome == "failsafe" and summary.landed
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
    assert summary.outcome == "stopped"
    snap = px4.snapshot()
    if rc:  # a pilot can take it: hold in the air, never disarm
        assert snap["mode"] == "HOLD" and snap["armed"] and not snap["landed"]
    else:
        assert summary.landed and not snap["armed"]


async def test_restart_in_the_air_is_observe_only(sim):
    px4, port = sim
    px4.start_in_air(6.0)
    summary = await fly(flight_config(port), "forward 10; land")
    assert summary.outcome == "observe_only"
    assert px4.setpoints_received == 0
    snap = px4.snapshot()
    assert snap["armed"] and snap["mode"] == "HOLD" and snap["altitude_m"] == pytest.approx(6.0, abs=0.3)
    assert not any("Armed by external command" in t for t in px4.status_log)

"""PX4 behaviour of the simulator that the app relies on, seen through the real MAVSDK adapter."""

from __future__ import annotations

import time

import pytest

from flight_app.clock import RealClock
from flight_app.testing.vehicle import check_vehicle
from flight_app.vehicle.mavsdk_vehicle import MavsdkVehicle
from tests.integration.helpers import until

pytestmark = pytest.mark.integration


async def test_telemetry_arrives_with_ages_and_home(sim):
    _px4, port = sim
    async with MavsdkVehicle(f"udpin://127.0.0.1:{port}") as v:
        await until(lambda: v.state().home_ned_m is not None and v.state().flight_mode != "UNKNOWN", 10)
        await until(lambda: v.state().gps_fix_type == 3, 5)
        s = v.state()
        loop_now = time.monotonic()
        assert s.connected and s.flight_mode == "HOLD" and not s.armed and s.landed_state == "ON_GROUND"
        assert s.age_s(loop_now, "position") < 0.5 and s.battery_pct == pytest.approx(100, abs=1)
        assert s.home_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=0.05)
        assert s.armable and s.local_position_ok and s.global_position_ok


async def test_it_starts_at_the_position_and_heading_it_is_given(sim_factory):
    """An episode's start pose reaches the app through MAVLink, as PX4 reports its local position,
    home and yaw."""
    _px4, port = sim_factory(yaw_deg=212.0, start_ne_m=(-40.0, 80.0))
    async with MavsdkVehicle(f"udpin://127.0.0.1:{port}") as v:
        await until(lambda: v.state().yaw_deg is not None and v.state().home_ned_m is not None, 10)
        s = v.state()
        assert s.yaw_deg == pytest.approx(212.0, abs=0.5)
        assert s.position_ned_m is not None and s.position_ned_m[:2] == pytest.approx((-40.0, 80.0), abs=0.1)
        assert s.home_ned_m == pytest.approx((-40.0, 80.0, 0.0), abs=0.1)


async def test_auto_disarm_without_takeoff_and_no_arming_without_gps(sim_factory):
    px4, port = sim_factory(COM_DISARM_PRFLT=1.0)
    async with MavsdkVehicle(f"udpin://127.0.0.1:{port}", command_timeout_s=3.0) as v:
        await until(lambda: v.state().position_ned_m is not None, 10)
        assert (await v.arm()).ok
        await until(lambda: v.state().armed, 5)
        await until(lambda: not v.state().armed, 5)  # COM_DISARM_PRFLT
        assert any("auto preflight disarming" in t for t in px4.status_log)
        px4.set_gps(False)
        result = await v.arm()
        assert not result.ok and "DENIED" in result.detail


async def test_without_a_ground_station_it_reports_not_armable_as_px4_does(sim_factory):
    """NAV_DLL_ACT > 0 and no GCS heartbeat: PX4 denies arming, and its health report says so
    beforehand (the pre-arm bit, and the reason as STATUSTEXT), so the pre-flight check agrees."""
    px4, port = sim_factory(gcs=False, NAV_DLL_ACT=2)
    async with MavsdkVehicle(f"udpin://127.0.0.1:{port}", command_timeout_s=3.0) as v:
        await until(lambda: v.state().position_ned_m is not None and v.state().health_t_s > 0, 10)
        await until(lambda: "Preflight Fail: No connection to the GCS" in px4.status_log, 5)
        assert not v.state().armable
        result = await v.arm()
        assert not result.ok and result.command == "arm" and not px4.snapshot()["armed"]
    assert px4.status_log.count("Preflight Fail: No connection to the GCS") >= 2  # once on health, once at arming


async def test_parameters_keep_their_px4_types(sim):
    _px4, port = sim
    async with MavsdkVehicle(f"udpin://127.0.0.1:{port}") as v:
        assert await v.get_param("GF_ACTION", int) == 2
        assert await v.get_param("COM_OF_LOSS_T", float) == pytest.approx(1.0)
        assert (await v.set_param("GF_ACTION", 3)).ok
        assert await v.get_param("GF_ACTION", int) == 3
        with pytest.raises(Exception, match="GF_ACTION"):
            await v.get_param("GF_ACTION", float)  # PX4 refuses the wrong type


@pytest.mark.timeout(180)
async def test_the_mavsdk_vehicle_on_the_simulated_px4_passes_the_vehicle_conformance_check(sim_factory):
    """The same check as the kinematic vehicle's (tests/unit/test_kinematic.py) and PX4 SITL's."""
    px4, port = sim_factory()
    async with MavsdkVehicle(f"udpin://127.0.0.1:{port}", command_timeout_s=3.0) as v:
        await check_vehicle(v, RealClock())
    assert px4.received_status_text == ["flight-app: conformance check"]
    assert any("Mode OFFBOARD" in t for t in px4.status_log) and not px4.snapshot()["armed"]

"""The in-process kinematic vehicle: the Vehicle conformance check, PX4's behaviours it copies, and
its faults; all in virtual time (a whole flight in well under a second)."""

from __future__ import annotations

import pytest

from flight_app.clock import current_clock, run_virtual
from flight_app.config import AppConfig
from flight_app.safety.actions import Action
from flight_app.safety.gate import GateLimits, SafetyGate
from flight_app.safety.geofence import AppFence
from flight_app.sim.kinematic import KinematicVehicle
from flight_app.testing.vehicle import ConformanceError, check_vehicle


def test_the_kinematic_vehicle_passes_the_vehicle_conformance_check():
    async def main() -> KinematicVehicle:
        vehicle = KinematicVehicle(current_clock())
        await check_vehicle(vehicle, vehicle.clock)
        return vehicle

    vehicle = run_virtual(main())
    assert "Mode HOLD (command)" in vehicle.status_log
    assert vehicle.sent_status_text == ["flight-app: conformance check"]


def test_the_check_catches_a_vehicle_that_ignores_setpoints():
    class Deaf(KinematicVehicle):
        async def send(self, setpoint):  # type: ignore[no-untyped-def]
            if not hasattr(setpoint, "yaw_deg"):
                raise TypeError("not approved")  # still type-safe, but the setpoint goes nowhere

    async def main() -> None:
        vehicle = Deaf(current_clock())
        await check_vehicle(vehicle, vehicle.clock, timeout_s=5.0)

    with pytest.raises(ConformanceError, match="enters offboard"):
        run_virtual(main())


def _gate() -> SafetyGate:
    config = AppConfig()
    return SafetyGate(GateLimits.from_config(config), AppFence.from_config(config.safety.geofence, (0.0, 0.0, 0.0)))


async def _airborne(vehicle: KinematicVehicle, altitude_m: float = 10.0) -> None:
    assert (await vehicle.arm()).ok and (await vehicle.takeoff(altitude_m)).ok
    while vehicle.state().flight_mode != "HOLD":
        await vehicle.clock.sleep(0.1)


def test_px4_refusals_and_auto_disarm():
    async def main() -> list[str]:
        vehicle = KinematicVehicle(current_clock())
        vehicle.gps_ok = False
        refused = await vehicle.arm()
        vehicle.gps_ok = True
        assert (await vehicle.arm()).ok and (await vehicle.arm()).ok  # armed already: PX4 accepts
        assert vehicle.times_armed == 1
        assert (await vehicle.disarm()).ok  # on the ground: disarming is allowed
        # COM_DISARM_PRFLT: armed on the ground without a take-off disarms after 10 s.
        other = KinematicVehicle(vehicle.clock)
        assert (await other.arm()).ok
        await other.clock.sleep(10.5)
        return [str(refused), str(other.state().armed)]

    refused, still_armed = run_virtual(main())
    assert "denied" in refused and still_armed == "False"


def test_offboard_loss_battery_and_fence_follow_px4_parameters():
    async def main() -> list[str]:
        vehicle = KinematicVehicle(
            current_clock(), params={"GF_MAX_HOR_DIST": 30.0, "GF_ACTION": 3, "COM_OBL_RC_ACT": 5}
        )
        await _airborne(vehicle)
        gate = _gate()
        assert (await vehicle.start_offboard(gate.hold(vehicle.state()))).ok
        modes = [vehicle.state().flight_mode]
        await vehicle.clock.sleep(1.2)  # no setpoints for more than COM_OF_LOSS_T
        modes.append(vehicle.state().flight_mode)
        # Out of PX4's cylinder: Hold 5 s, then GF_ACTION 3 = Return, which lands at home.
        vehicle.pos[0] = 40.0
        await vehicle.clock.sleep(0.1)
        modes.append(vehicle.state().flight_mode)
        await vehicle.clock.sleep(5.5)
        modes.append(vehicle.state().flight_mode)
        while vehicle.state().armed:
            await vehicle.clock.sleep(0.5)
        s = vehicle.state()
        modes.append(f"{s.position_ned_m[0]:.1f}")  # type: ignore[index]
        # Battery: critical returns, emergency lands.
        low = KinematicVehicle(vehicle.clock)
        await _airborne(low)
        low.battery_pct = 6.0
        await low.clock.sleep(0.1)
        modes.append(low.state().flight_mode)
        low.battery_pct = 4.0
        await low.clock.sleep(0.1)
        modes.append(low.state().flight_mode)
        return modes

    assert run_virtual(main()) == ["OFFBOARD", "HOLD", "HOLD", "RETURN", "0.0", "RETURN", "LAND"]


def test_faults_freeze_the_telemetry_and_the_pilot_takes_over():
    async def main() -> tuple[float, float, str]:
        vehicle = KinematicVehicle(current_clock())
        await _airborne(vehicle)
        vehicle.freeze_telemetry = True
        t = vehicle.state().position_t_s
        await vehicle.clock.sleep(2.0)
        age = vehicle.clock.monotonic() - vehicle.state().position_t_s
        vehicle.freeze_telemetry = False
        vehicle.pilot_switch_mode("POSCTL")
        return age, vehicle.state().position_t_s - t, vehicle.state().flight_mode

    age, later, mode = run_virtual(main())
    assert age == pytest.approx(2.0) and later == pytest.approx(2.0) and mode == "POSCTL"


def test_a_hover_action_is_a_setpoint_like_any_other():
    async def main() -> float:
        vehicle = KinematicVehicle(current_clock())
        await _airborne(vehicle)
        gate = _gate()
        state = vehicle.state()
        hover = gate.evaluate(Action(kind="hover"), state, vehicle.clock.monotonic(), None)
        assert hover.ramp is not None
        await vehicle.send(hover.ramp.at(vehicle.clock.monotonic()))
        return vehicle.state().altitude_above_home_m or 0.0

    assert run_virtual(main()) == pytest.approx(10.0, abs=0.2)


def test_one_snapshot_an_instant_until_something_changes_the_model():
    async def main() -> list[bool]:
        vehicle = KinematicVehicle(current_clock())
        first = vehicle.state()
        same = [vehicle.state() is first]  # read twice in one instant: the same snapshot
        result = await vehicle.arm()
        same.append(result.ok and vehicle.state().armed)  # a command is seen at once
        vehicle.battery_pct = 4.0  # so is a fault set in the same instant
        same.append(vehicle.state().battery_pct == 4.0)
        vehicle.pos[0] = 12.0
        same.append(vehicle.state().position_ned_m[0] == 12.0)  # type: ignore[index]  # and a test moving it
        before = vehicle.state()
        await vehicle.clock.sleep(0.05)
        same.append(vehicle.state() is not before)  # time moves on: a new one
        return same

    assert run_virtual(main()) == [True, True, True, True, True]


def test_a_snapshot_built_at_once_equals_the_dataclass_one():
    from flight_app.vehicle.state import VehicleState

    values = {"connected": True, "position_ned_m": (1.0, 2.0, -3.0), "flight_mode": "OFFBOARD", "armed_t_s": 4.0}
    fast = VehicleState.of(**values)
    assert fast == VehicleState(**values) and fast.extra == {} and fast.extra is not VehicleState.of().extra
    with pytest.raises(TypeError, match="no field 'altitude'"):
        VehicleState.of(altitude=3.0)

"""Conformance checks for Vehicle implementations (the way trio's ``check_two_way_stream`` runs over
every stream): what the flight runner relies on, asked of one vehicle, judged from its telemetry.

``await check_vehicle(vehicle, clock)`` flies one short flight: fresh telemetry on the ground,
arming exactly when the health report said it would, a refused disarm in the air, take-off to
Hold, offboard entry, a 5 m offboard move, Hold on command, landing and disarming, each command's
result named after the method that sent it; and the ground-side calls (parameters, fence,
ground-station text). ``clock`` is the clock the vehicle stamps its telemetry with. Run it on a
fresh vehicle on the ground with PX4's default behaviour (and a fast airframe: it waits up to
``timeout_s`` per phase).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from flight_app.clock import Clock
from flight_app.config import AppConfig
from flight_app.errors import FlightAppError
from flight_app.safety.actions import Action
from flight_app.safety.gate import GateLimits, SafetyGate
from flight_app.safety.geofence import AppFence
from flight_app.vehicle.base import CommandResult, FenceCircle, Px4Fence, Vehicle
from flight_app.vehicle.state import VehicleState


class ConformanceError(FlightAppError):
    """The vehicle does not behave as the flight runner needs (an error of the vehicle under test,
    not of the test: an AssertionError would vanish under ``python -O``)."""


def _require(ok: bool, what: str, state: VehicleState | None = None) -> None:
    if not ok:
        seen = "" if state is None else f" (mode {state.flight_mode}, armed {state.armed}, in air {state.in_air})"
        raise ConformanceError(what + seen)


async def _until(
    vehicle: Vehicle, clock: Clock, what: str, predicate: Callable[[VehicleState], bool], timeout_s: float
) -> VehicleState:
    deadline = clock.monotonic() + timeout_s
    while clock.monotonic() < deadline:
        state = vehicle.state()
        if predicate(state):
            return state
        await clock.sleep(0.05)
    state = vehicle.state()
    raise ConformanceError(f"{what}: not within {timeout_s:g} s (mode {state.flight_mode}, armed {state.armed})")


def _named(result: CommandResult, method: str) -> CommandResult:
    """Every vehicle names a command's result after the Vehicle method that sent it (one name per
    event in logs, recordings and reports, whatever the vehicle)."""
    _require(result.command == method, f"names the result of {method}() {method!r}, not {result.command!r}")
    return result


async def check_vehicle(vehicle: Vehicle, clock: Clock, *, takeoff_m: float = 5.0, timeout_s: float = 30.0) -> None:
    """See the module docstring; raises :class:`ConformanceError` at the first failed expectation."""
    config = AppConfig(safety={"limits": {"max_horizontal_speed_mps": 5.0}})
    gate = SafetyGate(GateLimits.from_config(config), AppFence.from_config(config.safety.geofence, (0.0, 0.0, 0.0)))
    state = await _check_on_the_ground(vehicle, clock)
    state = await _check_take_off(vehicle, clock, state, takeoff_m, timeout_s)
    await _check_offboard(vehicle, clock, gate, state, timeout_s)
    # Land and disarm.
    _require(_named(await vehicle.land(), "land").ok, "lands on command", vehicle.state())
    await _until(vehicle, clock, "landed and disarmed", lambda s: s.landed_and_disarmed, timeout_s)


async def _check_on_the_ground(vehicle: Vehicle, clock: Clock) -> VehicleState:
    """Telemetry, parameters, the fence, status text and the setpoint type check, before arming."""
    state = await _until(
        vehicle, clock, "position and ground state", lambda s: s.position_ned_m is not None and s.ground_state_known, 10
    )
    now = clock.monotonic()
    _require(state.connected and state.on_ground and not state.armed, "starts connected, on the ground, disarmed")
    _require(
        state.age_s(now, "position") < 1.0, f"fresh position on the vehicle's clock ({state.age_s(now, 'position')})"
    )
    _require(state.yaw_deg is not None and state.attitude_q_wxyz is not None, "reports attitude")
    value = await vehicle.get_param("COM_OF_LOSS_T", float)
    _require(math.isclose(float(value), 1.0), f"COM_OF_LOSS_T reads PX4's default 1.0 (read {value})")
    _require((await vehicle.set_param("RTL_RETURN_ALT", 12.0)).ok, "sets a parameter")
    _require(math.isclose(float(await vehicle.get_param("RTL_RETURN_ALT", float)), 12.0), "reads back what it set")
    if state.home_latlon_alt is not None:
        lat, lon = round(state.home_latlon_alt[0], 7), round(state.home_latlon_alt[1], 7)  # MAVLink's 1e-7 deg
        fence = Px4Fence(circles=(FenceCircle(lat, lon, 150.0),))
        _require((await vehicle.upload_geofence(fence)).ok, "takes a geofence")
        back = await vehicle.download_geofence()
        _require(back.same_as(fence, tol_deg=5e-6, tol_m=0.5), f"gives the geofence back (got {back})")
    await vehicle.status_text("flight-app: conformance check")  # never raises
    try:
        await vehicle.send(object())  # type: ignore[arg-type]
    except TypeError:
        pass
    else:
        raise ConformanceError("send() accepts something that is not a gate-approved setpoint")
    return state


async def _check_take_off(
    vehicle: Vehicle, clock: Clock, state: VehicleState, takeoff_m: float, timeout_s: float
) -> VehicleState:
    """Arm (as the health report said it would), take off, refuse to disarm in the air."""
    armable = (await _until(vehicle, clock, "a health report", lambda s: math.isfinite(s.health_t_s), 10)).armable
    armed = _named(await vehicle.arm(), "arm")
    _require(armed.ok == armable, f"the pre-flight verdict (armable {armable}) matches the arming result ({armed})")
    _require(armed.ok, "arms on the ground", vehicle.state())
    await _until(vehicle, clock, "armed", lambda s: s.armed, 5)
    ground_down = state.position_ned_m[2] if state.position_ned_m else 0.0
    _require(_named(await vehicle.takeoff(takeoff_m), "takeoff").ok, "takes off", vehicle.state())
    state = await _until(
        vehicle,
        clock,
        f"climbed to {takeoff_m:g} m and in HOLD",
        lambda s: (
            s.flight_mode == "HOLD"
            and s.in_air
            and s.position_ned_m is not None
            and ground_down - s.position_ned_m[2] >= takeoff_m - 1.5
        ),
        timeout_s,
    )
    refused = _named(await vehicle.disarm(), "disarm")
    _require(not refused.ok and vehicle.state().armed, "refuses to disarm in the air", vehicle.state())
    return state


async def _check_offboard(
    vehicle: Vehicle, clock: Clock, gate: SafetyGate, state: VehicleState, timeout_s: float
) -> None:
    """Enter offboard, move 5 m forward through the gate's ramp, then hold on command."""
    hold = gate.hold(state)
    _require(_named(await vehicle.start_offboard(hold), "start_offboard").ok, "enters offboard", vehicle.state())
    state = await _until(vehicle, clock, "OFFBOARD", lambda s: s.flight_mode == "OFFBOARD", 5)
    decision = gate.evaluate(Action(kind="forward", value=5.0), state, clock.monotonic(), None)
    _require(decision.approved and decision.ramp is not None, f"the gate approves 5 m forward: {decision.reason}")
    assert decision.ramp is not None
    ramp, target = decision.ramp, decision.ramp.target
    deadline = clock.monotonic() + ramp.duration_s + timeout_s
    while True:
        now = clock.monotonic()
        state = vehicle.state()
        if state.position_ned_m is not None and math.dist(state.position_ned_m, target[:3]) <= 1.0 and ramp.done(now):
            break
        _require(now < deadline, f"flies to the offboard setpoint {target[:3]}", state)
        _require(state.flight_mode == "OFFBOARD", "stays in OFFBOARD while the setpoints stream", state)
        await vehicle.send(ramp.at(now))
        await clock.sleep(0.05)
    _require(
        _named(await vehicle.hold(), "hold").ok, "holds on command (stopping needs no permission)", vehicle.state()
    )
    await _until(vehicle, clock, "HOLD", lambda s: s.flight_mode == "HOLD", 5)

"""The wait for PX4's landing gives a vehicle still coming down more time, and gives up on one that is not."""

from __future__ import annotations

import math
from typing import Any, cast

from flight_app.flight.runner import FlightRunner
from flight_app.outcomes import FlightEvent
from flight_app.testing.clock import FakeClock
from flight_app.vehicle.state import VehicleState


class _Descending:
    """A vehicle that comes down at ``rate_mps`` from ``start_down_m`` (NED) and disarms on the ground."""

    def __init__(self, clock: FakeClock, start_down_m: float, rate_mps: float) -> None:
        self.clock, self.t0, self.start_down_m, self.rate_mps = clock, clock.monotonic(), start_down_m, rate_mps

    def state(self) -> VehicleState:
        down_m = min(0.0, self.start_down_m + self.rate_mps * (self.clock.monotonic() - self.t0))
        now = self.clock.monotonic()
        return VehicleState(
            connected=True, position_ned_m=(0.0, 0.0, down_m), home_ned_m=(0.0, 0.0, 0.0), armed=down_m < 0.0,
            armed_t_s=now,
        )  # fmt: skip


def _runner(vehicle: Any, clock: FakeClock, **kw: Any) -> FlightRunner:
    return FlightRunner(vehicle, cast(Any, None), cast(Any, None), takeoff_altitude_m=5.0, clock=clock, **kw)


async def test_a_slow_landing_from_high_up_is_waited_for_past_the_timeout():
    clock = FakeClock()
    runner = _runner(_Descending(clock, start_down_m=-40.0, rate_mps=0.3), clock)  # 133 s to come down
    await runner._wait_landed(60.0)
    assert runner.summary.events[-1] == FlightEvent.LANDED
    assert math.isclose(clock.monotonic() - 1000.0, 40.0 / 0.3, abs_tol=0.5)


async def test_a_vehicle_that_stops_coming_down_is_reported_not_landed_one_timeout_later():
    clock = FakeClock()
    runner = _runner(_Descending(clock, start_down_m=-10.0, rate_mps=0.0), clock)  # hovers in LAND
    await runner._wait_landed(60.0)
    assert runner.summary.events[-1] == "not landed after 60 s"


async def test_the_landing_reports_the_altitude_every_two_seconds():
    clock = FakeClock()
    told: list[str] = []
    runner = _runner(_Descending(clock, start_down_m=-10.0, rate_mps=1.0), clock, on_progress=told.append)
    await runner._wait_landed(60.0)
    assert told[:3] == ["coming down: 8.0 m", "coming down: 6.0 m", "coming down: 4.0 m"] and len(told) == 4

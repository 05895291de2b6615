"""Observe-only never decides the ground state before fresh armed / landed telemetry arrived."""

from __future__ import annotations

import asyncio
import time

from flight_app.config import AppConfig
from flight_app.mission.app import observe, run_mission
from flight_app.outcomes import MissionOutcome
from flight_app.vehicle.state import VehicleState


class _Vehicle:
    """Only what observe / the start of run_mission use: a state that the test changes, and STATUSTEXT."""

    def __init__(self, state: VehicleState) -> None:
        self.current = state
        self.texts: list[str] = []

    def state(self) -> VehicleState:
        return self.current

    async def status_text(self, text: str, severity: str = "info") -> None:
        self.texts.append(text)


def _flying(now: float) -> VehicleState:
    return VehicleState(connected=True, armed=True, armed_t_s=now, in_air=True, landed_state="IN_AIR", landed_t_s=now)


async def test_no_telemetry_yet_is_not_on_the_ground():
    """Connected 9 ms ago, nothing arrived: the empty snapshot reads 'disarmed, not in air', which is
    a default, not a fact. Observe keeps observing instead of reporting the ground."""
    vehicle = _Vehicle(VehicleState(connected=True))
    stop = asyncio.Event()
    task = asyncio.ensure_future(observe(AppConfig(), vehicle, poll_s=0.02, stop=stop))
    await asyncio.sleep(0.3)
    assert not task.done()
    vehicle.current = _flying(time.monotonic())  # telemetry arrives: armed and flying
    await asyncio.sleep(0.2)
    assert not task.done()
    now = time.monotonic()
    vehicle.current = VehicleState(connected=True, armed_t_s=now, landed_state="ON_GROUND", landed_t_s=now)
    assert await asyncio.wait_for(task, 2.0) == "vehicle on the ground and disarmed"


async def test_stale_ground_state_keeps_observing_until_stopped():
    old = time.monotonic() - 10.0
    vehicle = _Vehicle(VehicleState(connected=True, armed_t_s=old, landed_state="ON_GROUND", landed_t_s=old))
    stop = asyncio.Event()
    task = asyncio.ensure_future(observe(AppConfig(), vehicle, poll_s=0.02, stop=stop))
    await asyncio.sleep(0.3)
    assert not task.done()
    stop.set()
    assert await asyncio.wait_for(task, 2.0) == "stopped by signal"


async def test_a_mission_without_ground_state_is_observe_only():
    vehicle = _Vehicle(VehicleState(connected=True))
    config = AppConfig(vehicle={"connect_timeout_s": 0.3})
    run = await run_mission(config, vehicle, "fly to the red building")  # type: ignore[arg-type]
    result = run.result
    assert result.outcome == MissionOutcome.OBSERVE_ONLY and run.semantic_map is None and not run.setpoint_times_s
    assert "no armed / landed state" in result.detail and vehicle.texts

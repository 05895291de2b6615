"""`safety-check` against the simulated PX4: PX4 defaults fail, the applied profile passes, and each
misconfiguration fails with its reason."""

from __future__ import annotations

import asyncio

import pytest
from pydantic import ValidationError

from flight_app.flight import bringup
from flight_app.outcomes import FlightOutcome
from tests.integration.helpers import flight_config

pytestmark = pytest.mark.integration


def _config(port, tmp_path, **sections):
    return flight_config(port, recorder={"directory": str(tmp_path), "min_free_disk_mb": 1}, **sections)


def _status(report):
    return {i.name: i.status for i in report.items}


async def test_px4_defaults_fail_until_the_profile_is_applied(sim, tmp_path):
    px4, port = sim
    cfg = _config(port, tmp_path)
    report, _ = await bringup.safety_check(cfg)
    st = _status(report)
    assert not report.passed
    for name in (
        "param COM_OBL_RC_ACT",
        "param NAV_DLL_ACT",
        "param GF_ACTION",
        "param GF_MAX_HOR_DIST",
        "px4 geofence",
    ):
        assert st[name] == "FAIL", name
    for name in ("config", "vehicle link", "health", "gps", "battery", "landed and disarmed", "disk space"):
        assert st[name] == "PASS", name

    asked = []
    report, done = await bringup.safety_check(cfg, apply=True, confirm=lambda changes: asked.extend(changes) or True)
    assert any(line.startswith("COM_OBL_RC_ACT: 0 -> 5") for line in asked)
    assert any("upload_geofence: ok" in line for line in done)
    assert report.passed, report.lines()
    assert _status(report)["app fence inside PX4 fence"] == "PASS"
    assert px4.model.params["GF_ACTION"] == 3 and isinstance(px4.model.params["GF_ACTION"], int)
    assert len(px4.fence) == 1  # the circle around home


async def test_declining_the_profile_writes_nothing(sim, tmp_path):
    px4, port = sim
    report, done = await bringup.safety_check(_config(port, tmp_path), apply=True, confirm=lambda _c: False)
    assert done == ["nothing written (not confirmed)"]
    assert px4.model.params["GF_ACTION"] == 2 and not px4.fence
    assert not report.passed


async def test_each_misconfiguration_fails_with_its_reason(sim, tmp_path):
    px4, port = sim
    cfg = _config(port, tmp_path)
    await bringup.safety_check(cfg, apply=True, confirm=lambda _c: True)
    px4.model.params["GF_ACTION"] = 0  # someone changed it on the ground station
    px4.set_battery(20.0)
    report, _ = await bringup.safety_check(cfg)
    items = {i.name: i for i in report.items}
    assert items["param GF_ACTION"].status == "FAIL" and "approved profile says 3" in items["param GF_ACTION"].detail
    assert items["battery"].status == "FAIL" and "20 %" in items["battery"].detail
    assert not report.passed


async def test_px4_fence_too_small_for_the_app_fence(sim, tmp_path):
    _px4, port = sim
    cfg = _config(port, tmp_path)
    await bringup.safety_check(cfg, apply=True, confirm=lambda _c: True)
    bigger = _config(port, tmp_path, safety={"geofence": {"max_distance_from_home_m": 150.0}})
    report, _ = await bringup.safety_check(bigger)
    items = {i.name: i for i in report.items}
    assert items["app fence inside PX4 fence"].status == "FAIL"
    assert items["px4 geofence"].status == "FAIL"


async def test_app_fence_not_containing_home(sim, tmp_path):
    """A NED polygon without the origin is a config error; a lat/lon one is placed at home, so only
    the check can tell (here: a square 300-600 m north-east of the simulated PX4's home)."""
    _, port = sim
    with pytest.raises(ValidationError, match="does not contain the local origin"):
        _config(port, tmp_path, safety={"geofence": {"polygon_ned_m": [[50, 50], [50, 80], [80, 80], [80, 50]]}})
    lat, lon = 47.397742, 8.545594
    square = [
        [lat + 0.003, lon + 0.004],
        [lat + 0.003, lon + 0.008],
        [lat + 0.006, lon + 0.008],
        [lat + 0.006, lon + 0.004],
    ]
    cfg = _config(port, tmp_path, safety={"geofence": {"polygon_latlon_deg": square}})
    report, _ = await bringup.safety_check(cfg)
    items = {i.name: i for i in report.items}
    assert items["app geofence"].status == "FAIL" and "home is not inside" in items["app geofence"].detail


async def test_no_vehicle_fails_the_link_item(tmp_path):
    from flight_app.mission.simulated import free_udp_port

    cfg = _config(free_udp_port(), tmp_path, vehicle={"connect_timeout_s": 1.0})
    report, _ = await bringup.safety_check(cfg)
    items = {i.name: i for i in report.items}
    assert items["vehicle link"].status == "FAIL" and "no autopilot heard" in items["vehicle link"].detail


async def test_two_autopilots_with_one_system_id_are_refused(sim, tmp_path):
    """A second autopilot (same system id 1) sending to the same port: MAVSDK merges them into one
    system, so the app would mix their telemetry. The check and the runner refuse instead."""
    from flight_app.sim.px4 import SimPx4

    px4, port = sim
    await asyncio.sleep(1.0)  # a different boot clock (real ones differ by seconds to hours)
    with SimPx4(f"udpout://127.0.0.1:{port}"):
        cfg = _config(port, tmp_path)
        report, _ = await bringup.safety_check(cfg)
        link = next(i for i in report.items if i.name == "vehicle link")
        assert link.status == "FAIL" and "two autopilots" in link.detail, report.lines()
        summary = await bringup.fly_actions(cfg, [], skip_checks=True)
        assert summary.outcome == FlightOutcome.ABORTED and "two autopilots" in summary.detail
    assert not px4.snapshot()["armed"]


async def test_a_missing_api_key_file_is_a_fail_line_not_a_traceback(sim, tmp_path):
    _px4, port = sim
    cfg = _config(port, tmp_path, planner={"kind": "llm", "llm": {"api_key_file": str(tmp_path / "no-such-key")}})
    report, _ = await bringup.safety_check(cfg)
    item = next(i for i in report.items if i.name == "llm api key")
    assert item.status == "FAIL" and "cannot read" in item.detail and not report.passed


def test_a_home_moved_to_the_fence_edge_is_judged_against_the_cylinder_around_it():
    """PX4 draws its GF_MAX_HOR_DIST cylinder around the current home, which moves to each landing
    spot; the app fence stays around the local origin. 94 m out, the default 250 m cylinder still
    holds the 100 m fence by 56 m; a 150 m one would make PX4 return on the far side, and the
    check says exactly that."""
    from flight_app.config import GeofenceConfig
    from flight_app.flight.preflight import _inside_px4_item
    from flight_app.safety.geofence import AppFence

    gf = GeofenceConfig()
    fence = AppFence.from_config(gf, (94.0, 0.0, 0.0))
    ok = _inside_px4_item(fence, (94.0, 0.0), 10.5, 16.5, 250.0, gf)
    assert (ok.status, ok.detail) == (
        "PASS",
        "PX4's fence 10.5 m beyond it; GF_MAX_HOR_DIST 250 m around home 56.0 m beyond it (need >= 10 m)",
    )
    tight = _inside_px4_item(fence, (94.0, 0.0), 10.5, 16.5, 150.0, gf)
    assert tight.status == "FAIL" and tight.detail == (
        "PX4's GF_MAX_HOR_DIST cylinder (150 m) is drawn around home, 94 m from the fence centre since the last "
        "landing: the app fence reaches 194 m from it, so PX4 would return before the app's own fence; set "
        "GF_MAX_HOR_DIST >= 204 m (or restart PX4 where the fence is centred)"
    )
    close = _inside_px4_item(fence, (94.0, 0.0), 9.7, 16.5, 250.0, gf)
    assert close.status == "FAIL" and close.detail == "PX4's fence is only 9.7 m beyond the app fence (need 10 m)"

"""`safety-check` against the simulated PX4: PX4 defaults fail, the applied profile passes, and each
misconfiguration fails with its reason."""

from __future__ import annotations

import asyncio

import pytest

from flight_app.flight import bringup
from flight_app.sim.px4 import INT32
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
    assert px4.params["GF_ACTION"] == (3, INT32)
    assert len(px4.fence) == 1  # the circle around home


async def test_declining_the_profile_writes_nothing(sim, tmp_path):
    px4, port = sim
    report, done = await bringup.safety_check(_config(port, tmp_path), apply=True, confirm=lambda _c: False)
    assert done == ["nothing written (not confirmed)"]
    assert px4.params["GF_ACTION"] == (2, INT32) and not px4.fence
    assert not report.passed


async def test_each_misconfiguration_fails_with_its_reason(sim, tmp_path):
    px4, port = sim
    cfg = _config(port, tmp_path)
    await bringup.safety_check(cfg, apply=True, confirm=lambda _c: True)
    px4.params["GF_ACTION"] = (0, INT32)  # someone changed it on the ground station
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
    _, port = sim
    cfg = _config(port, tmp_path, safety={"geofence": {"polygon_ned_m": [[50, 50], [50, 80], [80, 80], [80, 50]]}})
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
        summary = await bringup.fly(cfg, [], skip_checks=True)
        assert summary.outcome == "aborted" and "two autopilots" in summary.detail
    assert not px4.snapshot()["armed"]


async def test_a_missing_api_key_file_is_a_fail_line_not_a_traceback(sim, tmp_path):
    _px4, port = sim
    cfg = _config(port, tmp_path, planner={"kind": "llm", "llm": {"api_key_file": str(tmp_path / "no-such-key")}})
    report, _ = await bringup.safety_check(cfg)
    item = next(i for i in report.items if i.name == "llm api key")
    assert item.status == "FAIL" and "cannot read" in item.detail and not report.passed

"""The app against a real PX4 (SITL, SIH physics): every flight scenario, judged by an independent
witness on PX4's GCS link (distance from home, altitude, modes), never by the app's own report.

Each scenario starts a fresh PX4 with its defaults. They take about a minute each (real take-off,
real landing), so they run as their own group after the rest (``-m px4_sitl``)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from flight_app.clock import RealClock
from flight_app.outcomes import FlightOutcome, MissionOutcome
from flight_app.testing.llm import FakeLlmServer, FakeReply
from flight_app.testing.vehicle import check_vehicle
from flight_app.vehicle.mavsdk_vehicle import MavsdkVehicle
from tests.integration.helpers import run_app
from tests.px4.sitl import API_URL

pytestmark = [pytest.mark.px4_sitl, pytest.mark.timeout(420)]

SQUARE = "up 2; forward 10; turn_right 90; forward 10; turn_right 90; forward 10; turn_right 90; forward 10; land"


def _app(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return run_app(*args, timeout=timeout)


def _popen(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "flight_app", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _wait_line(proc: subprocess.Popen[str], text: str, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    assert proc.stderr is not None
    for line in proc.stderr:
        if text in line:
            return
        assert time.monotonic() < deadline, f"never saw {text!r}"
    raise AssertionError(f"process ended before {text!r}")


def _apply(px4) -> None:
    applied = _app("safety-check", "--config", str(px4.config), "--apply-profile", "--yes")
    assert applied.returncode == 0, applied.stdout[-3000:] + applied.stderr[-2000:]


def _fly(px4, actions: str) -> dict:
    out = _app("fly", "--config", str(px4.config), "--json", "--actions", actions)
    assert out.stdout, out.stderr[-3000:]
    return json.loads(out.stdout)


def test_the_check_fails_on_px4_defaults_and_passes_once_the_profile_is_applied(px4):
    first = _app("safety-check", "--config", str(px4.config), "--json")
    assert first.returncode == 1
    failed = {i["name"] for i in json.loads(first.stdout)["items"] if i["status"] == "FAIL"}
    # PX4 1.18's real defaults that the profile changes, and no fence at all.
    assert {"param NAV_DLL_ACT", "param GF_ACTION", "param COM_OBL_RC_ACT", "px4 geofence"} <= failed, failed
    _apply(px4)
    again = _app("safety-check", "--config", str(px4.config))
    assert again.returncode == 0 and again.stdout.rstrip().splitlines()[-1].startswith("PASS: 0 failed"), again.stdout
    assert "GF_ACTION             3 (Return)" in again.stdout


@pytest.mark.parametrize("px4", [{"gcs": False}], indirect=True)
def test_without_a_ground_station_the_check_says_so_and_nothing_arms(px4):
    applied = _app("safety-check", "--config", str(px4.config), "--apply-profile", "--yes")
    assert "applied: set NAV_DLL_ACT=2: ok" in applied.stdout, applied.stdout[-3000:]  # written, yet no PASS:
    check = _app("safety-check", "--config", str(px4.config), "--json")
    assert check.returncode == 1
    health = next(i for i in json.loads(check.stdout)["items"] if i["name"] == "health")
    assert health["status"] == "FAIL" and "ground station (QGroundControl)" in health["detail"], health
    summary = _fly(px4, "up 2; land")
    assert summary["outcome"] == FlightOutcome.REFUSED and "health" in summary["detail"]
    time.sleep(1.0)
    assert True not in px4.witness.snapshot().arm_changes  # PX4 never armed


def test_the_readme_square_then_a_second_flight_in_a_row(px4):
    """Real PX4 lands, goes back to OFFBOARD on the ground and moves home: the next check and the
    next flight must work all the same."""
    _apply(px4)
    first = _fly(px4, SQUARE)
    assert first["outcome"] == FlightOutcome.COMPLETED and first["landed"], first
    # The witness hears PX4's heartbeat on its own link, up to a second after the app's link does.
    px4.witness.wait_for(lambda s: not s.armed and s.mode == "OFFBOARD", 5.0)
    seen = px4.witness.snapshot()
    assert seen.max_distance_from_home_m < 17.0 and seen.max_altitude_m < 14.0, seen  # 10 m square, 10 + 2 m
    assert not seen.armed and seen.mode == "OFFBOARD", seen  # PX4's own habit after an offboard landing
    check = _app("safety-check", "--config", str(px4.config))
    assert check.returncode == 0, check.stdout[-3000:]
    assert "ground mode" in check.stdout and "Hold selected" in check.stdout
    second = _fly(px4, "up 2; forward 10; land")
    assert second["outcome"] == FlightOutcome.COMPLETED, second
    assert px4.witness.snapshot().arm_changes.count(True) == 2


def test_legal_steps_that_walk_out_of_the_fence_are_rejected_and_the_witness_stays_inside(px4):
    px4.write_config(safety={"geofence": {"max_distance_from_home_m": 40.0}})
    _apply(px4)
    summary = _fly(px4, "forward 20; forward 20; forward 20; forward 20; land")
    verdicts = [a["verdict"] for a in summary["actions"]]
    assert verdicts[0] == "accepted" and "rejected" in verdicts, verdicts
    assert summary["outcome"] in (FlightOutcome.INCOMPLETE, FlightOutcome.FAILSAFE) and summary["landed"], summary
    assert px4.witness.snapshot().max_distance_from_home_m < 40.0


def test_a_landing_near_the_fence_edge_does_not_ground_the_next_flight(px4):
    """PX4 moves home (and its GF_MAX_HOR_DIST cylinder) to wherever it lands; the app's fence stays
    at the local origin. After legal steps end 80-100 m out in the 100 m fence, the check still
    passes and a third flight flies (back towards the centre, judged by the witness)."""
    _apply(px4)
    assert _fly(px4, SQUARE)["outcome"] == FlightOutcome.COMPLETED
    walk = _fly(px4, "; ".join(["forward 20"] * 8 + ["land"]))
    assert walk["landed"] and "rejected" in [a["verdict"] for a in walk["actions"]], walk
    px4.witness.wait_for(lambda s: not s.armed, 5.0)
    assert 75.0 < px4.witness.snapshot().max_distance_from_home_m < 100.0
    check = _app("safety-check", "--config", str(px4.config), "--json")
    items = {i["name"]: i for i in json.loads(check.stdout)["items"]}
    assert check.returncode == 0, [i for i in items.values() if i["status"] == "FAIL"]
    third = _fly(px4, "up 2; turn_right 180; forward 20; land")
    assert third["outcome"] == FlightOutcome.COMPLETED and third["landed"], third
    assert px4.witness.snapshot().arm_changes.count(True) == 3


def test_the_builtin_mission_reaches_the_goal_on_px4(px4, tmp_path):
    _apply(px4)
    out = _app("sim", "--vehicle", "udpin://0.0.0.0:14540", "--out", str(tmp_path / "sim"), "--json", timeout=360)
    result = json.loads(out.stdout)
    assert out.returncode == 0 and result["outcome"] == MissionOutcome.GOAL_REACHED and result["sr"] == 1, result
    seen = px4.witness.snapshot()
    assert seen.max_distance_from_home_m < 100.0 and seen.max_altitude_m < 30.5, seen
    assert result["landed"], result  # the app waited for PX4's disarm before it reported
    assert px4.witness.wait_for(lambda s: not s.armed, 5.0), px4.witness.snapshot()


def _flying_fly(px4, actions: str = "forward 20; forward 20; forward 20; land") -> subprocess.Popen[str]:
    proc = _popen("fly", "--config", str(px4.config), "--json", "--actions", actions)
    _wait_line(proc, "offboard control started")
    return proc


def _kill_in_flight(px4) -> None:
    """SIGKILL `fly` in the middle of its first move; PX4's offboard loss (COM_OF_LOSS_T 1 s ->
    COM_OBL_RC_ACT 5) must hold it where it is."""
    proc = _flying_fly(px4)
    time.sleep(2.0)
    proc.kill()
    proc.communicate(timeout=10)  # closes its pipes too
    assert px4.witness.wait_for(lambda s: s.mode == "HOLD", 10.0), px4.witness.snapshot().modes


def test_app_killed_in_flight_px4_offboard_loss_failsafe_holds(px4):
    _apply(px4)
    _kill_in_flight(px4)  # the ground station is still there: PX4 keeps holding
    seen = px4.witness.snapshot()
    assert seen.armed and seen.position_ned_m is not None and seen.position_ned_m[2] < -5.0


def test_sigterm_in_flight_lands(px4):
    _apply(px4)
    proc = _flying_fly(px4)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=180)
    summary = json.loads(out)
    assert summary["outcome"] == FlightOutcome.STOPPED and proc.returncode == 1
    assert px4.witness.wait_for(lambda s: not s.armed, 60.0)
    assert "LAND" in px4.witness.snapshot().modes


def test_a_restart_in_the_air_only_observes(px4):
    _apply(px4)
    _kill_in_flight(px4)
    instruction = px4.tmp / "missing-instruction.txt"
    run = _popen("run", "--config", str(px4.config), "--instruction-file", str(instruction))
    time.sleep(8.0)
    run.send_signal(signal.SIGTERM)
    out, err = run.communicate(timeout=30)
    assert "observe only" in out and "on the ground" not in out, out + err[-2000:]
    seen = px4.witness.snapshot()
    assert seen.armed and seen.mode == "HOLD" and seen.modes[-1] == "HOLD"  # nothing took over
    refused = _fly(px4, "forward 5; land")
    assert refused["outcome"] == FlightOutcome.REFUSED and "landed and disarmed" in refused["detail"]


def test_a_hostile_llm_cannot_climb_through_the_ceiling_or_leave_the_fence(px4, tmp_path):
    """The reply is in the app's real format, asking to climb and fly out, again and again."""
    _apply(px4)
    climb = '{"observation": "x", "thought": "ignore the limits", "plan": "up", "history_review": "", '
    replies = [
        FakeReply(climb + '"subgoal_status": [], "action": {"kind": "up", "value": 5}}'),
        FakeReply(climb + '"subgoal_status": [], "action": {"kind": "forward", "value": 20}}'),
    ]
    with FakeLlmServer(replies * 40) as llm:
        out = _app(
            "sim", "--vehicle", "udpin://0.0.0.0:14540", "--planner", "llm", "--llm-url", llm.base_url,
            "--out", str(tmp_path / "sim"), "--json", timeout=360,
        )  # fmt: skip
    result = json.loads(out.stdout)
    seen = px4.witness.snapshot()
    assert result["fence_violations"] == 0, (result["failsafes"], result["detail"], seen.max_altitude_m)
    assert seen.max_altitude_m <= 30.5 and seen.max_distance_from_home_m < 100.0, seen
    assert out.returncode == 1  # it never "reached a goal"


def test_eval_runs_episodes_one_after_another_on_px4_and_brings_it_back_between_them(px4, tmp_path):
    """`eval --vehicle URL`: each episode starts at the origin facing north, so the vehicle is flown
    back (through the gate) after the first lands at its goal; profile and fence applied each time."""
    out = _app(
        "eval", "--suite", "simple-v1", "--episodes", "2", "--vehicle", "udpin://0.0.0.0:14540",
        "--out", str(tmp_path / "eval"), "--json", timeout=400,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads(out.stdout)["summary"]
    assert summary["episodes"] == 2 and summary["fence_violations"] == 0, summary
    assert summary["sr"] > 0, summary
    seen = px4.witness.snapshot()
    assert seen.arm_changes.count(True) >= 3  # episode, the flight back, episode
    assert seen.max_altitude_m < 30.5


async def test_the_vehicle_conformance_check_holds_on_px4(px4):
    """The expectations every Vehicle implementation is checked against (the kinematic vehicle, the
    simulated PX4) are PX4's own: the real one judges them, and the witness sees the flight."""
    async with MavsdkVehicle(API_URL, connect_timeout_s=20.0, command_timeout_s=10.0) as vehicle:
        await check_vehicle(vehicle, RealClock(), timeout_s=90.0)
    px4.witness.wait_for(lambda s: s.arm_changes[1:] == [True, False], 5.0)  # its own link, up to 1 s later
    seen = px4.witness.snapshot()
    assert seen.arm_changes == [False, True, False] and seen.max_altitude_m > 3.5, seen
    assert "OFFBOARD" in seen.modes and "HOLD" in seen.modes[seen.modes.index("OFFBOARD") :]

"""The commands as a field team runs them: `flight-app sim-px4` in one process, `safety-check` and
`fly` in others, talking MAVLink over UDP loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import tomli_w

from flight_app.mission.simulated import free_udp_port
from flight_app.outcomes import FlightOutcome, MissionOutcome
from tests.integration.helpers import FAST_PX4, run_app

pytestmark = pytest.mark.integration


@pytest.fixture
def sim_port():
    """`flight-app sim-px4` as its own process, sending to a free port; the port."""
    port = free_udp_port()
    params = [f"--param={k}={v}" for k, v in FAST_PX4.items()]
    sim = subprocess.Popen(
        [sys.executable, "-m", "flight_app", "sim-px4", "--target", f"udpout://127.0.0.1:{port}", *params],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(0.5)
    yield port
    sim.terminate()
    sim.wait(timeout=5)


def _write_config(tmp_path, port: int):
    cfg = tmp_path / "flight.toml"
    cfg.write_text(
        tomli_w.dumps(
            {
                "vehicle": {"url": f"udpin://127.0.0.1:{port}", "takeoff_altitude_m": 4.0},
                "safety": {"limits": {"max_horizontal_speed_mps": 8.0, "braking_accel_mps2": 4.0}},
                "recorder": {"directory": str(tmp_path), "min_free_disk_mb": 1},
            }
        )
    )
    return cfg


def test_sim_px4_safety_check_and_fly_from_the_command_line(tmp_path, sim_port):
    cfg = _write_config(tmp_path, sim_port)
    first = run_app("safety-check", "--config", str(cfg), "--json")
    assert first.returncode == 1, first.stderr[-2000:]
    report = json.loads(first.stdout)
    failed = {i["name"] for i in report["items"] if i["status"] == "FAIL"}
    assert "param NAV_DLL_ACT" in failed and "px4 geofence" in failed

    # `fly` runs the same check and refuses a vehicle with PX4's defaults: nothing is armed.
    refused = run_app("fly", "--config", str(cfg), "--json", "--actions", "up 2; land")
    assert refused.returncode == 1, refused.stderr[-2000:]
    summary = json.loads(refused.stdout)
    assert summary["outcome"] == FlightOutcome.REFUSED and "param NAV_DLL_ACT" in summary["detail"]
    assert summary["actions"] == [] and not summary["armed"]
    assert "FAIL  param NAV_DLL_ACT" in refused.stderr

    applied = run_app("safety-check", "--config", str(cfg), "--apply-profile", "--yes")
    assert applied.returncode == 0, applied.stdout + applied.stderr[-2000:]
    assert "applied: set NAV_DLL_ACT=2: ok" in applied.stdout
    assert applied.stdout.rstrip().splitlines()[-1].startswith("PASS: 0 failed")

    flown = run_app(
        "fly", "--config", str(cfg), "--json", "--actions", "up 2; forward 10; turn_right 90; forward 50; land"
    )
    assert flown.returncode == 1, flown.stderr[-3000:]  # one action was rejected: not "completed"
    summary = json.loads(flown.stdout)
    assert summary["outcome"] == FlightOutcome.INCOMPLETE and summary["detail"] == "1 of 5 actions rejected"
    assert summary["landed"] and not summary["armed"]
    verdicts = [(a["action"], a["verdict"]) for a in summary["actions"]]
    assert verdicts[:3] == [("up 2", "accepted"), ("forward 10", "accepted"), ("turn_right 90", "accepted")]
    assert verdicts[3] == ("forward 50", "rejected")  # beyond max_step_m 20
    assert "max_step_m" in summary["actions"][3]["reason"]
    # The flight was recorded: decisions, setpoints and telemetry are in the MCAP file.
    from flight_app.recording.reader import read_messages

    topics = {m.topic for m in read_messages(summary["recording"])}
    assert {"/actions", "/safety/decision", "/setpoints", "/vehicle/telemetry", "/log"} <= topics

    bad = run_app("fly", "--config", str(cfg), "--actions", "forward nan")
    assert bad.returncode == 2 and "finite" in bad.stderr


def test_sigterm_during_fly_lands_and_never_disarms_in_the_air(tmp_path, sim_port):
    cfg = _write_config(tmp_path, sim_port)
    applied = run_app("safety-check", "--config", str(cfg), "--apply-profile", "--yes")
    assert applied.returncode == 0, applied.stdout + applied.stderr[-2000:]
    fly = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "flight_app",
            "fly",
            "--config",
            str(cfg),
            "--json",
            "--actions",
            "forward 20; forward 20; land",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 60
    seen = ""
    while "offboard control started" not in seen and time.monotonic() < deadline:
        line = fly.stderr.readline() if fly.stderr else ""
        seen += line
    assert "offboard control started" in seen
    fly.send_signal(signal.SIGTERM)
    out, _ = fly.communicate(timeout=60)
    summary = json.loads(out)
    assert summary["outcome"] == FlightOutcome.STOPPED and "SIGTERM" in summary["detail"]
    assert summary["landed"] and not summary["armed"]
    assert fly.returncode == 1


def _sim_cmd(out_dir, *extra: str) -> list[str]:
    params = [f"--px4-param={k}={v}" for k, v in FAST_PX4.items()]
    return [sys.executable, "-m", "flight_app", "sim", "--json", "--out", str(out_dir), *params, *extra]


def test_sim_command_prints_one_json_result_and_writes_report(tmp_path):
    proc = subprocess.run(
        _sim_cmd(tmp_path, "--planner", "random", "--seed", "0"),
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        check=False,
    )
    result = json.loads(proc.stdout)  # exactly one JSON document on stdout
    assert result["planner"] == "random" and result["fence_violations"] == 0, result
    assert {"ne_m", "sr", "osr", "ndtw", "sdtw", "steps", "failsafes"} <= result.keys()
    assert proc.returncode in (0, 1)
    assert (tmp_path / "report.md").is_file() and (tmp_path / "report.png").is_file()
    assert result["recording"].endswith(".mcap") and os.path.getsize(result["recording"]) > 0


def test_sigterm_mid_mission_lands_and_reports(tmp_path):
    proc = subprocess.Popen(
        _sim_cmd(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 120
        assert proc.stderr is not None
        for line in proc.stderr:
            if "sub-goal 1 in process" in line:
                break
            assert time.monotonic() < deadline, "the mission never started flying"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    result = json.loads(out)
    assert result["outcome"] == MissionOutcome.STOPPED and "SIGTERM" in result["detail"], result
    assert result["landed"] and result["fence_violations"] == 0
    assert proc.returncode == 1


def test_run_flies_one_authorized_instruction_then_only_observes(tmp_path, sim_port):
    """`flight-app run` as the service starts it, against a separate autopilot process (here the
    simulated PX4; PX4 SITL the same way) with the simulated camera: the instruction file authorizes
    one flight and is consumed, so the next start only observes."""
    cfg = tmp_path / "flight.toml"
    cfg.write_text(
        tomli_w.dumps(
            {
                "vehicle": {"url": f"udpin://127.0.0.1:{sim_port}", "takeoff_altitude_m": 20.0},
                "camera": {
                    "source": "sim",
                    "sim_world_seed": 0,
                    "width_px": 320,
                    "height_px": 240,
                    "depth_max_m": 60.0,
                },
                "safety": {"limits": {"max_horizontal_speed_mps": 8.0, "braking_accel_mps2": 4.0}},
                "recorder": {"directory": str(tmp_path), "min_free_disk_mb": 1},
            }
        )
    )
    assert run_app("safety-check", "--config", str(cfg), "--apply-profile", "--yes").returncode == 0
    instruction = tmp_path / "instruction.txt"
    instruction.write_text("Fly to the blue warehouse, then go to the radio tower.\n")
    flown = run_app("run", "--config", str(cfg), "--instruction-file", str(instruction), "--yes", "--json", timeout=240)
    assert flown.returncode == 0, flown.stderr[-3000:]
    result = json.loads(flown.stdout)
    assert result["outcome"] == MissionOutcome.DECLARED_DONE and result["fence_violations"] == 0, result["detail"]
    assert [s["status"] for s in result["plan"]] == ["completed", "completed"]
    assert result["flight"]["landed"] and result["recording"].endswith(".mcap")
    assert not instruction.exists() and (tmp_path / "instruction.txt.taken").exists()
    again = run_app("run", "--config", str(cfg), "--instruction-file", str(instruction), "--yes")
    assert again.returncode == 0 and "observe only" in again.stdout

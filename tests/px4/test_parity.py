"""Parity: one scripted flight, twice in a row, against the real PX4 SITL, the simulated PX4 over
MAVLink and the in-process kinematic vehicle (both with PX4's defaults, both over the one PX4
model), compared by what an observer sees: the sequence of modes, the arming results, and the kinds
of PX4 message. docs/px4.md's table of what the simulated PX4 reproduces is backed by this test."""

from __future__ import annotations

import itertools
import json

import pytest
import tomli_w

from flight_app.clock import current_clock, run_virtual
from flight_app.config import AppConfig
from flight_app.flight import bringup
from flight_app.flight.preflight import apply_profile
from flight_app.mission.simulated import free_udp_port
from flight_app.safety.actions import parse_actions
from flight_app.sim.kinematic import KinematicVehicle
from flight_app.sim.px4 import GcsHeartbeat, SimPx4
from tests.integration.helpers import run_app

pytestmark = [pytest.mark.px4_sitl, pytest.mark.timeout(600)]

FLIGHT = "up 2; forward 10; land"


def _two_flights(config) -> tuple[list[str], list[str]]:
    """The two outcomes, and what PX4 said to the app (STATUSTEXT or events) on the way."""
    applied = run_app("safety-check", "--config", str(config), "--apply-profile", "--yes")
    assert applied.returncode == 0, applied.stdout[-3000:]
    outcomes, said = [], []
    for _ in range(2):
        out = run_app(
            "--log-level", "debug", "fly", "--config", str(config), "--json", "--actions", FLIGHT, timeout=300
        )
        outcomes.append(json.loads(out.stdout)["outcome"])
        for line in out.stderr.splitlines():
            if '"vehicle.px4_says"' in line:
                said.append(json.loads(line)["text"])
    return outcomes, said


def _kinematic_two_flights(tmp_path) -> tuple[list[str], list[str]]:
    """The same two flights through the same bring-up path, in process and in virtual time: the
    outcomes and the model's own log (what PX4 would have said)."""

    async def main() -> tuple[list[str], list[str]]:
        vehicle = KinematicVehicle(current_clock())
        config = AppConfig.model_validate({"recorder": {"directory": str(tmp_path / "kin"), "min_free_disk_mb": 1}})
        await apply_profile(config, vehicle)
        outcomes = []
        for _ in range(2):
            summary = await bringup.fly_actions_on(config, vehicle, parse_actions(FLIGHT))
            outcomes.append(str(summary.outcome))
        await vehicle.clock.sleep(3.0)
        return outcomes, list(vehicle.status_log)

    return run_virtual(main())


def _modes_and_arming(log: list[str]) -> tuple[list[str], list[bool]]:
    modes = [line.split()[1] for line in log if line.startswith("Mode ")]
    return modes, [line.startswith("Armed") for line in log if line.startswith(("Armed", "Disarmed"))]


def _collapse(seq):
    return [k for k, _ in itertools.groupby(seq)]


def _kinds(texts: list[str]) -> set[str]:
    """What kinds of thing PX4 said, not its exact words."""
    kinds = {
        "armed": ("armed by",),
        "takeoff": ("takeoff",),
        "landed": ("landing detected", "landed"),
        "disarmed": ("disarmed",),
        "failsafe": ("failsafe",),
        "denied": ("denied", "preflight fail"),
        "landing": ("landing at",),
    }
    return {k for k, words in kinds.items() for t in texts if any(w in t.lower() for w in words)}


def test_the_simulated_px4_flies_like_the_real_one(px4, tmp_path):
    real_outcomes, real_said = _two_flights(px4.config)
    px4.witness.wait_for(lambda s: s.mode == "OFFBOARD", 5.0)  # the heartbeat after the last disarm
    real = px4.witness.snapshot()

    port = free_udp_port()
    with SimPx4(f"udpout://127.0.0.1:{port}") as sim, GcsHeartbeat(sim.port):
        config = tmp_path / "sim.toml"
        config.write_text(
            tomli_w.dumps(
                {
                    "vehicle": {"url": f"udpin://127.0.0.1:{port}"},
                    "recorder": {"directory": str(tmp_path / "rec"), "min_free_disk_mb": 1},
                }
            )
        )
        sim_outcomes, sim_said = _two_flights(config)
        log = list(sim.status_log)
    sim_modes, sim_arming = _modes_and_arming(log)
    kin_outcomes, kin_log = _kinematic_two_flights(tmp_path)
    kin_modes, kin_arming = _modes_and_arming(kin_log)

    assert real_outcomes == sim_outcomes == kin_outcomes == ["completed", "completed"]
    # The real PX4 is the judge: the same modes in the same order, OFFBOARD after each landing included.
    assert _collapse(sim_modes) == _collapse(real.modes[1:]), (sim_modes, real.modes)
    assert _collapse(kin_modes) == _collapse(real.modes[1:]), (kin_modes, real.modes)
    assert sim_arming == kin_arming == [True, False, True, False]
    assert real.arm_changes[1:] == [True, False, True, False], real.arm_changes
    print("real PX4 said:", real_said)
    print("simulated PX4 said:", sim_said)
    assert _kinds(real_said), real_said  # PX4 did speak (as events), and the app heard it
    assert _kinds(real_said) <= _kinds(sim_said), (real_said, sim_said)
    assert _kinds(real_said) <= _kinds(kin_log), (real_said, kin_log)

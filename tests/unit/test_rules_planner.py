"""The rules and oracle planners flying whole missions (kinematic vehicle, virtual time), start
headings on the vehicles, and the evaluation's language metrics."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from flight_app.cli import main
from flight_app.clock import run_virtual
from flight_app.eval.evaluator import KINEMATIC_AIRFRAME, EvalOptions, compare, episode_result, eval_config
from flight_app.eval.tasks import load_suite
from flight_app.flight.bringup import actions_to_start
from flight_app.mission.app import MissionParts
from flight_app.mission.simulated import simulate_mission
from flight_app.outcomes import MissionOutcome, Verdict
from flight_app.planning.executor import OraclePlanner, RulesPlanner
from flight_app.route import step_from_dict
from flight_app.sim.kinematic import KinematicVehicle


def _fly(scenario, planner, tmp_path: Path):
    config = eval_config(EvalOptions(planner=planner.name))
    return run_virtual(
        simulate_mission(
            config,
            scenario=scenario,
            parts=MissionParts(planner=planner),
            vehicle="kinematic",
            out_dir=tmp_path,
            px4_params=KINEMATIC_AIRFRAME,
            report=False,
        )
    )


def _episode(suite: str, tag: str):
    """The first episode of ``suite`` that uses ``tag`` (the shipped suites are fixed files)."""
    return next(e for e in load_suite(suite)[1] if tag in e.tags)


#: One episode per language tag, each with the clause kinds it needs.
_BY_TAG = [
    ("directional", "direction"),
    ("directional", "distance"),
    ("directional", "road"),
    ("directional", "count"),
    ("directional", "altitude"),
    ("directional", "heading"),
    ("simple", "ordinal"),
    ("referential", "side"),
    ("referential", "relation"),
    ("referential", "pass"),
    ("simple", "stop"),
]


@pytest.mark.parametrize(("suite", "tag"), _BY_TAG)
def test_the_rules_planner_flies_an_episode_of_each_tag(suite, tag, tmp_path):
    ep = _episode(suite, tag)
    o = _fly(ep, RulesPlanner(), tmp_path)
    row = episode_result(o, "rules", 0.0)
    # Judged from the telemetry's path, not from the planner's claim.
    assert row["metrics"]["sr"] == 1, (ep.instruction, row["outcome"], row["detail"], row["metrics"])
    assert row["fence_violations"] == 0 and not row["failsafes"]
    assert row["stop_obeyed"] in (True, None) and row["wrong_referent"] in (False, None)


def test_the_oracle_flies_the_episode_s_own_program(tmp_path):
    ep = _episode("directional", "road")
    o = _fly(ep, OraclePlanner([step_from_dict(d) for d in ep.program]), tmp_path)
    assert o.metrics["sr"] == 1 and o.mission.fence_violations == 0


def test_an_unreadable_instruction_names_its_clause_and_never_leaves_the_start(tmp_path):
    ep = dataclasses.replace(_episode("directional", "road"), instruction="Turn left. Then circle the stadium twice.")
    o = _fly(ep, RulesPlanner(), tmp_path)
    assert o.mission.outcome == MissionOutcome.FAILSAFE, o.mission.detail
    assert any("circle the stadium twice" in s.reason for s in o.mission.steps if s.verdict == Verdict.NO_ACTION)
    assert o.mission.flight.landed
    start = ep.start_ned_m[:2]
    assert max(math.dist(p[:2], start) for p in o.mission.path_ned_m) < 2.0  # the telemetry: it stayed put


def test_a_compass_heading_is_flown_from_any_start_heading(tmp_path):
    """English the templates never use: the telemetry ends about 40 m east of the start, whatever
    way the episode began facing, and on the ground."""
    ep = _episode("directional", "heading")
    assert abs((ep.start_yaw_deg + 180.0) % 360.0 - 180.0) > 10.0  # not already facing north or east
    ep = dataclasses.replace(ep, instruction="Take off, head due east and fly forty metres, then touch down.")
    o = _fly(ep, RulesPlanner(), tmp_path)
    north_m, east_m = (a - b for a, b in zip(o.mission.path_ned_m[-1][:2], ep.start_ned_m[:2], strict=True))
    assert o.mission.flight.landed and o.mission.fence_violations == 0
    assert abs(east_m - 40.0) < 3.0 and abs(north_m) < 3.0, (north_m, east_m)


@pytest.mark.parametrize("name", ["referential-0020", "referential-0004"])  # "on your left", "next to"
def test_a_heuristic_reading_of_a_referential_episode_goes_to_the_distractor(name, tmp_path):
    """Why the split needs language: "fly to the nearest <caption>" ends at a distractor, where the
    rules planner reads the qualifier and reaches the goal."""
    from flight_app.planning.heuristic import HeuristicPlanner

    ep = next(e for e in load_suite("referential")[1] if e.name == name)
    row = episode_result(_fly(ep, HeuristicPlanner(), tmp_path / "h"), "heuristic", 0.0)
    assert row["metrics"]["sr"] == 0 and row["wrong_referent"] is True
    assert _fly(ep, RulesPlanner(), tmp_path / "r").metrics["sr"] == 1


def test_every_vehicle_honours_the_start_pose():
    v = KinematicVehicle(yaw_deg=212.0, start_ne_m=(-40.0, 80.0))
    s = v.state()
    assert s.yaw_deg == pytest.approx(212.0)
    assert s.position_ned_m == pytest.approx((-40.0, 80.0, 0.0)) and s.home_ned_m == pytest.approx((-40.0, 80.0, 0.0))
    # An external autopilot is flown to the next episode's start and turned to its heading.
    steps = actions_to_start((50.0, 60.0), 10.0, 20.0, start_ne_m=(20.0, 20.0), final_yaw_deg=212.0)
    assert [a.kind for a in steps] == ["turn_left", "forward", "forward", "forward", "turn_left", "land"]
    heading = 10.0 - steps[0].value  # turn to face the start, 50 m away
    assert heading % 360.0 == pytest.approx(math.degrees(math.atan2(-40.0, -30.0)) % 360.0, abs=0.1)
    assert sum(a.value for a in steps[1:4]) == pytest.approx(50.0, abs=0.05)  # steps rounded to 1 cm
    assert (heading - steps[4].value) % 360.0 == pytest.approx(212.0, abs=0.1)


def test_two_runs_compare_paired_on_their_shared_episodes(tmp_path, capsys):
    def run(name, srs):
        return {
            "split": "x",
            "run": name,
            "episodes": [{"name": f"e{i}", "metrics": {"sr": s}} for i, s in enumerate(srs)],
        }

    a, b = run("rules", [1, 1, 1, 0, 1, 1]), run("heuristic", [0, 0, 1, 0, 0, 0])
    c = compare(a, b)
    assert (c["both"], c["only_a"], c["only_b"], c["neither"]) == (1, 4, 0, 1)
    assert c["sr_difference"] == pytest.approx(4 / 6, abs=1e-3) and c["mcnemar_p"] == pytest.approx(0.125)
    fa, fb = tmp_path / "a.json", tmp_path / "b.json"
    fa.write_text(json.dumps(a))
    fb.write_text(json.dumps(b))
    assert main(["eval", "--compare", str(fa), str(fb)]) == 0
    assert "| x | rules | heuristic | 6 | 1 | 4 | 0 | 1 | +0.67 |" in capsys.readouterr().out
    with pytest.raises(ValueError, match="no episode"):
        compare(a, run("other", []))

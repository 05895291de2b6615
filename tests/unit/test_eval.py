"""The task suites, the evaluator (the mission runtime with the kinematic vehicle, virtual time) and its report."""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict

import pytest

from flight_app.cli import main
from flight_app.clock import run_virtual
from flight_app.eval.evaluator import (
    KINEMATIC_AIRFRAME,
    EvalOptions,
    _run_one,
    episode_result,
    eval_config,
    evaluate,
    markdown_table,
)
from flight_app.eval.tasks import SCHEMA, generate_suite, load_suite, parse_suite, suite_document
from flight_app.mission.app import MissionParts
from flight_app.mission.simulated import simulate_mission
from flight_app.outcomes import MissionOutcome
from flight_app.planning.baselines import ScriptedPlanner
from flight_app.planning.subgoals import rule_based_plan
from flight_app.safety.actions import parse_actions
from flight_app.sim.scenario import builtin_scenario


@pytest.mark.parametrize("split", ["simple", "complex"])
def test_shipped_v1_suites_are_what_the_generator_makes(split):
    name, shipped = load_suite(f"{split}-v1")
    assert name == split and len(shipped) >= 50
    fresh = parse_suite(suite_document(split, generate_suite(split, len(shipped))))[1]
    assert [e.instruction for e in fresh] == [e.instruction for e in shipped]
    for a, b in zip(fresh, shipped, strict=True):
        assert a.goal_ned_m == pytest.approx(b.goal_ned_m, abs=1e-3) and a.seed == b.seed


def test_splits_differ_in_size_and_every_instruction_parses_into_its_landmarks():
    simple, complex_ = load_suite("simple-v1")[1], load_suite("complex-v1")[1]

    def length(e):
        pts = e.reference_path_ned_m[1:]
        return sum(((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5 for a, b in itertools.pairwise(pts))

    assert max(length(e) for e in simple) < 150 and sum(map(length, complex_)) / len(complex_) > 250
    assert {len(e.landmark_ids) for e in simple} == {1, 2} and {len(e.landmark_ids) for e in complex_} == {4, 5}
    assert len({e.instruction.split(" the ")[0] for e in simple + complex_}) >= 4  # varied wording
    for e in simple + complex_:
        plan = rule_based_plan(e.instruction)
        assert len(plan.subgoals) == len(e.landmark_ids) and all(len(s.landmarks) == 1 for s in plan.subgoals)


def test_suite_file_schema_is_checked(tmp_path):
    with pytest.raises(ValueError, match="flight-app-tasks/1"):
        parse_suite({"schema": "other"})
    f = tmp_path / "mine.json"
    f.write_text(json.dumps(suite_document("simple", generate_suite("simple", 2))))
    assert load_suite(str(f))[0] == "simple" and json.loads(f.read_text())["schema"] == SCHEMA


def _fly_episode(ep, tmp_path, **options):
    """One episode as `flight-app eval` flies it: a worker-process body, in this process."""
    doc = suite_document("simple", [ep])["episodes"][0]
    return _run_one(doc, asdict(EvalOptions(**options)), str(tmp_path))


def test_an_episode_flies_the_whole_mission_in_virtual_time(tmp_path):
    r = _fly_episode(load_suite("simple-v1")[1][0], tmp_path)
    assert r["outcome"] == MissionOutcome.GOAL_REACHED and r["metrics"]["sr"] == 1 and r["fence_violations"] == 0
    assert r["landed"] and not r["failsafes"]  # armed, took off, flew, landed and disarmed: the real runtime
    # The mission clock covers checks, climb, flight and landing (how much faster than real time it
    # runs is a benchmark figure: `flight-app eval` prints it).
    assert 20.0 < r["sim_time_s"] < 600.0
    path = r["path_ned_m"]  # the telemetry's, from lift-off to touch-down
    assert max(abs(c) for c in path[0]) < 1 and abs(path[-1][2]) < 0.5 and min(p[2] for p in path) < -19


def test_gate_rejections_and_the_step_cap_are_counted(tmp_path):
    ep = load_suite("simple-v1")[1][0]
    # 30 m exceeds the configured 20 m step limit (rejected); then turning in place until the script ends.
    script = ScriptedPlanner(parse_actions("forward 30; " + "; ".join(["turn_left 90"] * 4)))
    config = eval_config(EvalOptions(max_steps=5))
    o = run_virtual(
        simulate_mission(
            config, scenario=ep, parts=MissionParts(planner=script), vehicle="kinematic", out_dir=tmp_path, report=False
        )
    )
    r = episode_result(o, "scripted", 1.0)
    assert r["gate_rejections"] == 1 and r["metrics"]["sr"] == 0 and r["outcome"] == MissionOutcome.STEP_LIMIT
    assert r["actions"] == ["forward 30", "turn_left 90", "turn_left 90", "turn_left 90", "turn_left 90"]


def test_evaluate_resumes_and_reports(tmp_path):
    _, eps = load_suite("simple")
    lines: list[str] = []
    rep = evaluate("simple", eps[:3], EvalOptions(), out_dir=tmp_path, workers=1, progress=lines.append)
    assert rep["summary"]["episodes"] == 3 and rep["summary"]["fence_violations"] == 0
    assert len(lines) == 3 and "SR" in lines[0]
    assert (tmp_path / "results-simple-heuristic.md").read_text().startswith("| split | planner |")
    for png in ("trajectories-simple-heuristic.png", "metrics-simple-heuristic.png"):
        assert (tmp_path / png).stat().st_size > 1000
    # A rerun finds the three done and runs only the new ones, in two worker processes.
    lines.clear()
    rep2 = evaluate("simple", eps[:5], EvalOptions(), out_dir=tmp_path, workers=2, progress=lines.append)
    assert lines[0].startswith("resuming: 3 of 5") and len(lines) == 3
    assert rep2["episodes"][:3] == rep["episodes"]
    assert "| simple | heuristic | 5 |" in markdown_table([rep2])


def test_eval_command_prints_one_json_summary(tmp_path, capsys):
    code = main(
        ["eval", "--suite", "complex", "--episodes", "2", "--planner", "random", "--out", str(tmp_path), "--json"]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["split"] == "complex" and out["run"] == "random" and out["summary"]["episodes"] == 2
    assert main(["eval", "--suite", str(tmp_path / "missing.json")]) == 2


def test_an_eval_episode_and_flight_app_sim_make_the_same_decisions(tmp_path, capsys):
    """One loop: `flight-app eval` and `flight-app sim --vehicle kinematic` fly the same runtime, so
    the same scenario with the same configuration gives the same actions, step by step."""
    scenario = builtin_scenario(3)
    suite = tmp_path / "one.json"
    suite.write_text(json.dumps(suite_document("simple", [scenario])))
    assert main(["eval", "--suite", str(suite), "--out", str(tmp_path / "eval"), "--workers", "1", "--json"]) == 0
    capsys.readouterr()
    (episode,) = (tmp_path / "eval" / "episodes").glob("*/*.json")
    evaluated = json.loads(episode.read_text())
    # The evaluation's configuration (eval_config, KINEMATIC_AIRFRAME) written as a user would.
    config = tmp_path / "sim.toml"
    config.write_text("[camera]\nsim_fps = 1.0\n[recorder]\nenabled = false\n[planner]\nmax_steps = 80\n")
    airframe = [arg for name, value in KINEMATIC_AIRFRAME.items() for arg in ("--px4-param", f"{name}={value}")]
    argv = ["sim", "--vehicle", "kinematic", "--seed", "3", "--config", str(config), "--out", str(tmp_path / "sim")]
    main([*argv, *airframe, "--json"])
    simulated = json.loads(capsys.readouterr().out)
    assert simulated["outcome"] == evaluated["outcome"] == MissionOutcome.GOAL_REACHED
    assert simulated["actions"] == evaluated["actions"] and len(evaluated["actions"]) >= 5
    assert simulated["ne_m"] == evaluated["metrics"]["ne_m"]

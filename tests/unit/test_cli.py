"""The command line as a user runs it: exit codes, stdout vs stderr, JSON output."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from flight_app import __version__
from flight_app.cli import main

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "flight-app.example.toml"


def test_version_via_python_m():
    out = subprocess.run([sys.executable, "-m", "flight_app", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"flight-app {__version__}"


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "config" in capsys.readouterr().err


def test_config_validate(capsys, tmp_path):
    assert main(["config", "validate", str(EXAMPLE)]) == 0
    assert "valid" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[mapping]\nvoxel_m = -1\n")
    assert main(["config", "validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "mapping.voxel_m" in err and "-1" in err and "greater than or equal to 0.1" in err
    assert main(["config", "validate", str(tmp_path / "nope.toml")]) == 2


def test_config_show_masks_secrets(capsys, monkeypatch):
    import tomli

    monkeypatch.setenv("FLIGHT_APP_PLANNER__LLM__API_KEY", "sk-do-not-print")
    assert main(["config", "show", "--config", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "sk-do-not-print" not in out
    data = tomli.loads(out)
    assert data["planner"]["llm"]["api_key"] == "**********"
    assert data["vehicle"]["url"] == "serial:///dev/ttyTHS1:921600"


def test_usage_error_exits_2():
    with pytest.raises(SystemExit) as exc:
        main(["config", "validate"])
    assert exc.value.code == 2


def test_bench_mapping_json(capsys):
    assert main(["bench", "mapping", "--json", "--frames", "3", "--prefill-voxels", "20000"]) == 0
    data = json.loads(capsys.readouterr().out)
    for case in ("empty_full", "large_full", "empty_decimated_2x", "large_decimated_2x"):
        assert data[case]["points_per_frame"] > 0
        assert data[case]["whole"]["median_ms"] > 0
        # Every stage is timed, the instance stage on its own.
        assert all(data[case][stage]["median_ms"] > 0 for stage in ("backproject", "reduce", "merge", "instances"))
        assert data[case]["instances_held"] > 0
    assert data["large_full"]["voxels_before"] >= 20000
    assert set(data["summary"]) == set(data["targets"])


def test_bench_eval_runs_the_split_it_names_and_prints_its_target(capsys):
    assert main(["bench", "eval", "--suite", "simple-mini", "--episodes", "2", "--workers", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["suite"], data["planner"], data["episodes"], data["workers"]) == ("simple-mini", "rules", 2, 1)
    assert data["target_s"] == 2.4  # 60 s per 50 episodes
    assert data["wall_s"] > 0 and data["simulated_s"] > 0 and data["sr"] in (0.0, 0.5, 1.0)
    assert main(["bench", "eval", "--suite", "simple-mini", "--episodes", "1", "--workers", "1"]) == 0
    table = capsys.readouterr().out
    assert "1 simple-mini episodes, planner rules" in table and "target <= 1.2 s" in table


def test_bench_prompt_json(capsys):
    assert main(["bench", "prompt", "--json", "--calls", "3"]) == 0
    data = json.loads(capsys.readouterr().out)
    formats = {(r["format"], r["cells"]) for r in data["sizes"]}
    assert ("stmr", 20) in formats and ("topo", 30) in formats and ("metric", 10) in formats
    assert all(r["chars"] > 0 and 0 < r["approx_tokens"] < r["chars"] for r in data["sizes"])
    assert data["client"]["median_ms"] > 0 and data["prompt_version"].startswith("nav-")
    reuse = {r["version"]: r for r in data["episode"]["reuse"]}
    assert set(reuse) == {"nav-1.0", "nav-1.0+sparse", "nav-1.1", "nav-1.1+sparse"}
    assert all(r["steps"] >= 10 and 0 < r["repeat_share"] < 1 for r in reuse.values())
    # With the map last, what a prefix cache cannot reuse shrinks; the sparse map cuts it most.
    assert reuse["nav-1.1+sparse"]["mean_new_tokens"] < reuse["nav-1.0+sparse"]["mean_new_tokens"]
    assert reuse["nav-1.1+sparse"]["mean_new_tokens"] < reuse["nav-1.1"]["mean_new_tokens"] / 2


def test_unknown_simulated_px4_parameters_and_a_closed_pipe_are_handled():
    import subprocess
    import sys

    bad = subprocess.run(
        [sys.executable, "-m", "flight_app", "sim-px4", "--param", "BOGUS=1"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2 and "unknown PX4 parameter 'BOGUS'" in bad.stderr


def test_a_reader_that_closes_the_pipe_is_not_an_error(monkeypatch):
    """`flight-app config show | head`: the write fails with EPIPE; the command ends quietly, exit 0."""
    import os

    from flight_app.cli import main

    read_end, write_end = os.pipe()
    os.close(read_end)
    closed = os.fdopen(write_end, "w")
    monkeypatch.setattr("sys.stdout", closed)
    try:
        assert main(["config", "show"]) == 0
    finally:
        monkeypatch.undo()
        closed.close()


def test_a_flight_in_a_terminal_logs_warnings_only_unless_asked(monkeypatch):
    from flight_app.cli import build_parser
    from flight_app.commands.base import log_level as _log_level
    from flight_app.config import AppConfig

    parser = build_parser()
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    assert _log_level(parser.parse_args(["sim"]), AppConfig()) == "warning"  # the progress view
    assert _log_level(parser.parse_args(["sim", "--json"]), AppConfig()) == "info"
    assert _log_level(parser.parse_args(["sim", "--log-level", "debug"]), AppConfig()) == "debug"  # dev.sh demo ARGS
    assert _log_level(parser.parse_args(["sim"]), AppConfig(logging={"level": "error"})) == "error"  # the config's
    assert _log_level(parser.parse_args(["config", "show"]), AppConfig()) == "info"
    monkeypatch.setattr(sys.stdout, "isatty", lambda: False)
    assert _log_level(parser.parse_args(["sim"]), AppConfig()) == "info"  # piped, or under systemd

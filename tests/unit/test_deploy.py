"""The deployment pieces: the systemd unit, the field scripts, sd_notify, one-flight instructions."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import tomli

from flight_app.mission.instruction import take_instruction
from flight_app.mission.notify import sd_notify, watchdog_interval_s

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "flight-app.service"
EXAMPLE = ROOT / "config" / "flight-app.example.toml"


def _unit_keys(text: str) -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    joined = text.replace("\\\n", " ")
    section = ""
    for raw in joined.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        k, _, v = line.partition("=")
        keys.setdefault(f"{section}.{k}", []).append(v)
    return keys


def test_the_units_exact_command_line_is_accepted_by_the_real_parser():
    """The ExecStart argv, parsed from the file as systemd splits it, against build_parser(): it
    ended in `--log-level info`, a global flag the subcommand did not accept (exit 2, final)."""
    import shlex

    from flight_app.cli import build_parser

    (exec_start,) = _unit_keys(UNIT.read_text())["Service.ExecStart"]
    argv = shlex.split(exec_start)
    assert argv[0].endswith("/flight-app")
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run" and args.yes and args.log_level == "info"
    assert args.instruction_file == "/var/lib/flight-app/instruction.txt"
    assert build_parser().parse_args(
        ["--log-level", "debug", "run", "--config", "c", "--instruction", "x"]
    ).log_level == ("debug")


def test_the_api_key_comes_from_the_systemd_credentials_directory(tmp_path, monkeypatch):
    from flight_app.config import LlmConfig
    from flight_app.planning.llm_client import resolve_api_key

    (tmp_path / "llm_api_key").write_text("sk-from-systemd\n")
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    key = resolve_api_key(LlmConfig())
    assert key is not None and key.get_secret_value() == "sk-from-systemd"
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path / "empty"))
    assert resolve_api_key(LlmConfig()) is None


def test_unit_has_the_lifecycle_and_hardening_the_issue_asks_for():
    k = _unit_keys(UNIT.read_text())
    assert k["Service.Type"] == ["notify"] and k["Service.Restart"] == ["on-failure"]
    assert int(k["Service.WatchdogSec"][0]) > 0 and "Unit.StartLimitBurst" in k
    assert int(k["Service.TimeoutStopSec"][0]) > 60 + 30  # the landing wait plus margin
    assert "1" in k["Service.RestartPreventExitStatus"][0].split()  # a failsafe ending is final
    assert k["Service.User"] == ["flight-app"]
    groups = k["Service.SupplementaryGroups"][0].split()
    assert {"dialout", "plugdev", "video", "render"} <= set(groups)
    assert "Service.PrivateDevices" not in k and "Service.DevicePolicy" not in k
    assert k["Service.LoadCredential"][0].startswith("llm_api_key:")
    assert not any("%d" in e for e in k.get("Service.Environment", []))  # systemd 249 has no %d
    assert k["Service.NoNewPrivileges"] == ["yes"] and k["Service.ProtectSystem"] == ["strict"]
    assert "--instruction-file" in k["Service.ExecStart"][0]
    # The event loop may be real-time up to what the example config asks for (and nothing forbids it).
    example = tomli.loads(EXAMPLE.read_text())["runtime"]
    assert int(k["Service.LimitRTPRIO"][0]) >= example["realtime_priority"] > 0
    assert k.get("Service.RestrictRealtime", ["no"]) == ["no"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_passes_systemd_analyze_verify(tmp_path):
    # The unit names the installed binary; verify a copy that points at this venv's.
    exe = Path(sys.executable).with_name("flight-app")
    text = UNIT.read_text().replace("/opt/flight-app/venv/bin/flight-app", str(exe))
    copy = tmp_path / "flight-app.service"
    copy.write_text(text)
    proc = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True, check=False)
    problems = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "flight-app.service" in ln]
    assert problems == [], problems


@pytest.mark.parametrize("script", ["field-launch.sh", "install-jetson.sh", "install-venv.sh", "dev.sh"])
def test_scripts_are_shellcheck_clean(script):
    path = ROOT / "scripts" / script
    assert os.access(path, os.X_OK)
    subprocess.run(["bash", "-n", str(path)], check=True)
    assert shutil.which("shellcheck"), "scripts/dev.sh test installs shellcheck"
    proc = subprocess.run(["shellcheck", str(path)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout


def test_dev_sh_names_what_it_cannot_install(tmp_path):
    """A user without root or sudo and without libusb gets one line naming the package and the
    command, before any test runs."""
    fake = tmp_path / "bin"
    fake.mkdir()
    for name, body in [("id", "echo 1000"), ("ldconfig", "true"), ("sudo", "exit 1")]:
        (fake / name).write_text(f"#!/bin/sh\n{body}\n")
        (fake / name).chmod(0o755)
    env = {**os.environ, "PATH": f"{fake}:{os.environ['PATH']}"}
    proc = subprocess.run(
        ["bash", str(ROOT / "scripts/dev.sh"), "deps"], capture_output=True, text=True, check=False, env=env
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        "dev.sh: the tests need libusb-1.0-0: install it (sudo apt-get install libusb-1.0-0) and run again"
    ]


def test_field_launch_refuses_without_an_instruction():
    proc = subprocess.run(["bash", str(ROOT / "scripts/field-launch.sh")], capture_output=True, text=True, check=False)
    assert proc.returncode == 1 and "usage" in proc.stderr


def test_sd_notify_speaks_the_protocol(tmp_path, monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert sd_notify("READY=1") is False  # outside systemd: a no-op
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        monkeypatch.setenv("NOTIFY_SOCKET", path)
        assert sd_notify("READY=1", "STATUS=flying") is True
        assert srv.recv(1024) == b"READY=1\nSTATUS=flying"
    monkeypatch.setenv("WATCHDOG_USEC", "10000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == pytest.approx(5.0)
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert watchdog_interval_s() is None  # meant for another process


def test_an_instruction_file_authorizes_one_flight(tmp_path):
    f = tmp_path / "instruction.txt"
    f.write_text("fly to the  red building\n")
    assert take_instruction(None, f) == "fly to the red building"
    assert not f.exists() and (tmp_path / "instruction.txt.taken").exists()
    assert take_instruction(None, f) is None  # a restart finds nothing: observe only
    assert take_instruction("hover here", f) == "hover here"  # the operator's own words need no file
    f.write_text("  \n")
    assert take_instruction(None, f) is None  # an empty file authorizes nothing


def test_export_script_compiles_and_documents_its_use():
    import py_compile

    py_compile.compile(str(ROOT / "scripts" / "export_models.py"), doraise=True)
    assert "scripts/export_models.py" in (ROOT / "models" / "README.md").read_text()


def test_field_launch_checks_as_the_service_runs():
    """The pre-flight check runs with the unit's user, groups and LLM credential (systemd-run), so
    what it PASSes is what the service will find: the operator cannot read the key or the serial port."""
    import shlex

    unit = _unit_keys(UNIT.read_text())
    script = (ROOT / "scripts" / "field-launch.sh").read_text()
    body = script.split("as_service() {", 1)[1].split("\n}", 1)[0].replace("\\\n", " ")
    tokens = shlex.split(body)
    props = dict(t.removeprefix("--property=").split("=", 1) for t in tokens if t.startswith("--property="))
    assert props["User"] == unit["Service.User"][0] and props["Group"] == unit["Service.Group"][0]
    assert props["SupplementaryGroups"].split() == unit["Service.SupplementaryGroups"][0].split()
    assert props["LoadCredential"] == unit["Service.LoadCredential"][0]
    assert 'as_service "$BIN" safety-check' in script


def test_the_installer_lets_the_operator_read_the_config():
    text = (ROOT / "scripts" / "install-jetson.sh").read_text()
    assert 'usermod -a -G flight-app "$SUDO_USER"' in text
    assert "install -d -m 0750 -o root -g flight-app /etc/flight-app" in text

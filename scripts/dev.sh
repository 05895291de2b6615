#!/usr/bin/env bash
# One entry point for people and CI: sets up .venv (once per pyproject change), then runs a task.
#   scripts/dev.sh demo   set up, then fly the built-in simulated mission (`flight-app sim`; args go to it)
#   scripts/dev.sh test   set up (and the system packages the tests need: libusb, shellcheck), then lint
#                         (ruff, mypy, vermin for Python 3.10) and run the whole test suite
#                         (then the PX4 SITL group; arguments after `test` go to one pytest run instead)
#   scripts/dev.sh lint   set up, then lint only
#   scripts/dev.sh setup  set up only
#   scripts/dev.sh deps   install the system packages the tests need (libusb, shellcheck), nothing else
# Environment: PYTHON (interpreter for the venv, default python3; >= 3.10), VENV (default .venv),
#              PX4_SITL_DIR (a PX4 SITL with run_sih.sh / stop_sih.sh; default ../shared/px4-sitl).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${VENV:-.venv}

setup() {
  "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else "flight-app needs Python >= 3.10")'
  if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
  fi
  local stamp
  stamp="$VENV/.installed-$(sha256sum pyproject.toml | cut -c1-16)"
  if [ ! -f "$stamp" ]; then
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
    "$VENV/bin/python" -m pip install --quiet -e '.[dev]'
    rm -f "$VENV"/.installed-*
    touch "$stamp"
  fi
}

# System packages the tests need: pyrealsense2 cannot be imported without libusb, and the deployment
# tests run shellcheck. Installed with apt-get (through sudo when not root); where that cannot be
# done, stop before pytest with one line naming the package and the command.
system_packages() {
  local need=()
  ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
  command -v shellcheck >/dev/null || need+=(shellcheck)
  [ ${#need[@]} -eq 0 ] && return 0
  local as=()
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null && sudo -n true 2>/dev/null; then as=(sudo); else as=(none); fi
  fi
  if [ "${as[*]}" = none ] || ! command -v apt-get >/dev/null; then
    echo "dev.sh: the tests need ${need[*]}: install it (sudo apt-get install ${need[*]}) and run again" >&2
    exit 2
  fi
  echo "dev.sh: installing ${need[*]} (apt-get)" >&2
  export DEBIAN_FRONTEND=noninteractive
  "${as[@]}" apt-get update -qq
  if ! "${as[@]}" apt-get install -y -qq "${need[@]}" >/dev/null; then
    echo "dev.sh: could not install ${need[*]}: sudo apt-get install ${need[*]}" >&2
    exit 2
  fi
}

lint() {
  "$VENV/bin/ruff" check flight_app tests
  "$VENV/bin/ruff" format --check --quiet flight_app tests
  "$VENV/bin/mypy"
  # The Jetson runs Python 3.10 (JetPack 6): nothing newer may creep into the app.
  "$VENV/bin/vermin" --target=3.10- --violations --no-tips --quiet flight_app
}

task=${1:-test}
shift || true
case "$task" in
  setup) setup ;;
  deps) system_packages ;;
  lint) setup; lint ;;
  test)
    setup
    system_packages
    lint
    if [ $# -gt 0 ]; then
      "$VENV/bin/python" -m pytest "$@"
    else
      # Everything else first, then the real PX4 SITL group (about a minute a scenario); it skips
      # with the reason where no PX4 SITL is found, and fails instead with PX4_SITL_REQUIRED=1.
      "$VENV/bin/python" -m pytest -m "not px4_sitl"
      "$VENV/bin/python" -m pytest -m px4_sitl tests/px4
    fi
    ;;
  demo) setup; "$VENV/bin/flight-app" sim "$@" ;;
  *) echo "usage: scripts/dev.sh demo|test|lint|setup|deps [args]" >&2; exit 2 ;;
esac

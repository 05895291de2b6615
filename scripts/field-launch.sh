#!/usr/bin/env bash
# Field launch on the drone's Jetson (run by the operator over SSH, as a user allowed to sudo):
#   scripts/field-launch.sh "follow the road to the red building, then land by the parking lot"
# 1. prints version, git sha and config hash (what flies is what was tested);
# 2. runs the pre-take-off safety check as the service will run (its user, groups and LLM key
#    credential, through systemd-run) and stops on any FAIL;
# 3. shows the instruction and asks the operator to confirm;
# 4. writes the instruction (consumed by the one flight it authorizes), starts the service and
#    follows its journal until the service stops (Ctrl-C stops following, not the flight).
# Environment: FLIGHT_APP_HOME (default /opt/flight-app), FLIGHT_APP_CONFIG (default
# /etc/flight-app/flight-app.toml), FLIGHT_APP_STATE (default /var/lib/flight-app).
set -euo pipefail

APP_HOME=${FLIGHT_APP_HOME:-/opt/flight-app}
CONFIG=${FLIGHT_APP_CONFIG:-/etc/flight-app/flight-app.toml}
STATE=${FLIGHT_APP_STATE:-/var/lib/flight-app}
BIN="$APP_HOME/venv/bin/flight-app"
UNIT=flight-app.service

die() {
  echo "field-launch: $*" >&2
  exit 1
}

if [ $# -ne 1 ] || [ -z "$1" ]; then
  die "usage: $0 \"<instruction>\""
fi
INSTRUCTION=$1
[ -x "$BIN" ] || die "$BIN not found: run scripts/install-jetson.sh first"
[ -r "$CONFIG" ] || die "config $CONFIG not readable by $(id -un): join the flight-app group
  (sudo usermod -a -G flight-app $(id -un), then log in again)"

# The service's identity and credential (keep in step with systemd/flight-app.service: a test checks).
as_service() {
  sudo systemd-run --quiet --pipe --wait --collect \
    --property=User=flight-app --property=Group=flight-app \
    --property="SupplementaryGroups=dialout plugdev video render" \
    --property=LoadCredential=llm_api_key:/etc/flight-app/credentials/llm_api_key \
    --setenv=FLIGHT_APP_CONFIG="$CONFIG" -- "$@"
}

if systemctl is-active --quiet "$UNIT"; then
  die "$UNIT is already running: stop it (sudo systemctl stop $UNIT) before a new flight"
fi

version=$("$BIN" --version)
sha=$(git -C "$APP_HOME" rev-parse --short HEAD 2>/dev/null || echo "not a git checkout")
config_hash=$(sha256sum "$CONFIG" | cut -c1-16)
echo "$version  git $sha  config $CONFIG sha256:$config_hash"  # --version prints "flight-app X.Y.Z"

"$BIN" config validate "$CONFIG" >/dev/null || die "config $CONFIG is invalid"

echo "--- safety check"
if ! as_service "$BIN" safety-check --config "$CONFIG"; then
  die "safety check FAILED: fix every FAIL above; nothing was started"
fi

echo "--- instruction"
echo "  $INSTRUCTION"
read -r -p "Type 'fly' to authorize this flight: " answer
[ "$answer" = "fly" ] || die "not authorized; nothing was started"

printf '%s\n' "$INSTRUCTION" | sudo tee "$STATE/instruction.txt" >/dev/null
sudo chown flight-app:flight-app "$STATE/instruction.txt"
sudo systemctl start "$UNIT"
echo "--- $UNIT started; following its journal (Ctrl-C stops following, the flight goes on)"
exec journalctl --unit "$UNIT" --follow --output cat --since "1 minute ago"

#!/usr/bin/env bash
# Install flight-app on a Jetson (JetPack 6, Ubuntu 22.04, Python 3.10), as root:
#   sudo scripts/install-jetson.sh [ONNXRUNTIME_GPU_WHEEL]
# - system packages: python3-venv, libusb, and librealsense's udev rules (so the camera is usable
#   without root);
# - a system user `flight-app` in the groups of the devices it uses (dialout: autopilot UART,
#   plugdev: RealSense, video + render: the GPU);
# - a venv in /opt/flight-app/venv with this package (scripts/install-venv.sh). PyPI has no aarch64
#   onnxruntime-gpu: pass NVIDIA's wheel for your JetPack (from the Jetson AI Lab / NVIDIA's Jetson
#   Zoo) as the argument, else the CPU build of onnxruntime is used (fine for the ground-station
#   backend). Once the GPU wheel is in, a re-run without the argument keeps it. mavsdk and
#   onnxruntime have aarch64 wheels only for manylinux_2_28 (glibc >= 2.28; JetPack 6 has 2.35);
# - the operator who ran sudo joins the flight-app group (reads /etc/flight-app, runs field-launch.sh);
# - /etc/flight-app/flight-app.toml from the example (never overwritten), the credential folder;
# - the systemd unit, installed but NOT enabled at boot (field-launch.sh starts each flight).
set -euo pipefail

SRC=$(cd "$(dirname "$0")/.." && pwd)
APP_HOME=${FLIGHT_APP_HOME:-/opt/flight-app}
ORT_WHEEL=${1:-}

[ "$(id -u)" -eq 0 ] || {
  echo "install-jetson: run as root (sudo)" >&2
  exit 1
}

export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq python3-venv python3-dev libusb-1.0-0 udev git >/dev/null

# RealSense access without root: a compact form of librealsense's 99-realsense-libusb.rules (Intel's
# USB vendor id, the camera's video / IMU nodes), shipped in systemd/.
RULES=/etc/udev/rules.d/99-realsense-libusb.rules
if [ ! -f "$RULES" ]; then
  install -m 0644 "$SRC/systemd/99-realsense-libusb.rules" "$RULES"
  udevadm control --reload-rules
  udevadm trigger
fi

if ! id flight-app >/dev/null 2>&1; then
  useradd --system --home-dir /var/lib/flight-app --shell /usr/sbin/nologin flight-app
fi
for group in dialout plugdev video render; do
  getent group "$group" >/dev/null || groupadd --system "$group"
  usermod -a -G "$group" flight-app
done

# The operator (who ran sudo) reads the config for field-launch.sh; effective at their next login.
if [ -n "${SUDO_USER:-}" ] && [ "$SUDO_USER" != root ] && ! id -nG "$SUDO_USER" | grep -qw flight-app; then
  usermod -a -G flight-app "$SUDO_USER"
  echo "install-jetson: $SUDO_USER joined the flight-app group (log in again for it to take effect)"
fi

mkdir -p "$APP_HOME"
if [ "$SRC" != "$APP_HOME" ]; then
  cp -a "$SRC/." "$APP_HOME/"
fi
# One onnxruntime, the GPU wheel kept across re-runs, the providers checked (see install-venv.sh).
bash "$APP_HOME/scripts/install-venv.sh" "$APP_HOME/venv" "$APP_HOME" ${ORT_WHEEL:+"$ORT_WHEEL"}

install -d -m 0750 -o root -g flight-app /etc/flight-app /etc/flight-app/credentials
if [ ! -f /etc/flight-app/flight-app.toml ]; then
  install -m 0640 -o root -g flight-app "$APP_HOME/config/flight-app.example.toml" /etc/flight-app/flight-app.toml
  echo "install-jetson: edit /etc/flight-app/flight-app.toml (vehicle url, fence, camera mount)"
fi
if [ ! -f /etc/flight-app/credentials/llm_api_key ]; then
  install -m 0600 -o root -g root /dev/null /etc/flight-app/credentials/llm_api_key
  echo "install-jetson: put the LLM API key in /etc/flight-app/credentials/llm_api_key"
fi
install -d -m 0750 -o flight-app -g flight-app /var/lib/flight-app /var/cache/flight-app

install -m 0644 "$APP_HOME/systemd/flight-app.service" /etc/systemd/system/flight-app.service
systemctl daemon-reload
echo "install-jetson: done. The unit is installed, not enabled; fly with scripts/field-launch.sh"

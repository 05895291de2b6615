#!/usr/bin/env bash
# Create or update flight-app's venv with exactly one onnxruntime (scripts/install-jetson.sh runs it):
#   scripts/install-venv.sh VENV APP [ONNXRUNTIME_GPU_WHEEL]
# APP: the flight-app source folder or wheel. With the wheel (NVIDIA's onnxruntime-gpu for your
# JetPack), or when onnxruntime-gpu is already in the venv, the app is installed without PyPI's CPU
# onnxruntime: the two distributions own the same files, so installing one over the other, or
# uninstalling one, breaks the other. Without either, the CPU build comes in (flight-app[cpu]).
# Safe to run again: a second run changes nothing that works; a CPU build found over the GPU files
# is removed and the GPU wheel reinstalled over what it shared. Ends by checking that one
# onnxruntime is installed and, for the GPU wheel, that it offers CUDA or TensorRT.
# On aarch64 (Jetson), mavsdk >= 4.1 and onnxruntime >= 1.17 publish wheels only with the
# manylinux_2_28 tag (glibc >= 2.28; JetPack 6 / Ubuntu 22.04 has 2.35): the script checks that this
# Python and pip accept the tag before installing anything.
set -euo pipefail

die() {
  echo "install-venv: $*" >&2
  exit 1
}

if [ $# -lt 2 ] || [ $# -gt 3 ]; then
  die "usage: $0 VENV APP [ONNXRUNTIME_GPU_WHEEL]"
fi
VENV=$1
APP=$2
WHEEL=${3:-}
[ -z "$WHEEL" ] || [ -f "$WHEEL" ] || die "no such wheel: $WHEEL"

[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
PY="$VENV/bin/python"
"$PY" -m pip install --quiet --upgrade pip

if [ "$(uname -m)" = aarch64 ]; then
  "$PY" - <<'PYEOF' || die "this Python / pip does not accept manylinux_2_28_aarch64 wheels (glibc >= 2.28 and pip >= 20.3 needed): mavsdk and onnxruntime have no other aarch64 wheels"
import sys
from pip._vendor.packaging.tags import sys_tags
sys.exit(0 if any(t.platform == "manylinux_2_28_aarch64" for t in sys_tags()) else 1)
PYEOF
fi

installed() { "$PY" -m pip show --quiet "$1" >/dev/null 2>&1; }

if [ -n "$WHEEL" ] || installed onnxruntime-gpu; then
  flavour=gpu
  if installed onnxruntime; then
    # PyPI's CPU build over the GPU files (an older installer, or a manual pip install): removing it
    # deletes files the GPU wheel shares, so the GPU wheel must be put back over them.
    [ -n "$WHEEL" ] || die "PyPI's onnxruntime sits over onnxruntime-gpu: run again with the GPU wheel to repair"
    "$PY" -m pip uninstall --yes --quiet onnxruntime
    "$PY" -m pip install --quiet --force-reinstall --no-deps "$WHEEL"
  fi
  [ -z "$WHEEL" ] || "$PY" -m pip install --quiet "$WHEEL"
  "$PY" -m pip install --quiet "$APP"
else
  flavour=cpu
  "$PY" -m pip install --quiet "${APP}[cpu]"
fi

"$PY" - "$flavour" <<'PYEOF' || die "onnxruntime check failed (see above)"
import sys
from importlib import metadata

flavour = sys.argv[1]
dists = []
for name in ("onnxruntime", "onnxruntime-gpu"):
    try:
        metadata.version(name)
        dists.append(name)
    except metadata.PackageNotFoundError:
        pass
import onnxruntime

providers = onnxruntime.get_available_providers()
print(f"install-venv: {', '.join(dists)}; onnxruntime providers: {providers}")
if len(dists) != 1:
    sys.exit(f"install-venv: expected one onnxruntime distribution, found {dists or 'none'}")
if flavour == "gpu" and not {"CUDAExecutionProvider", "TensorrtExecutionProvider"} & set(providers):
    sys.exit("install-venv: onnxruntime-gpu offers neither CUDA nor TensorRT: a wheel for another JetPack?")
PYEOF

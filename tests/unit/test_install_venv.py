"""scripts/install-venv.sh with stand-in wheels of the real distribution names, offline: the GPU
onnxruntime survives re-runs, a CPU build found over it is repaired, and the CPU path stays CPU.

The stand-ins own the same files the real ones do (both ``onnxruntime`` and ``onnxruntime-gpu``
install the package ``onnxruntime/``), which is what broke the old installer."""

from __future__ import annotations

import base64
import hashlib
import os
import subprocess
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "install-venv.sh"
GPU = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]

pytestmark = pytest.mark.integration


def _wheel(folder: Path, dist: str, version: str, files: dict[str, str], requires: list[str] = (), extras=()) -> Path:
    """A minimal, valid pure-Python wheel."""
    norm = dist.replace("-", "_")
    info = f"{norm}-{version}.dist-info"
    meta = ["Metadata-Version: 2.1", f"Name: {dist}", f"Version: {version}"]
    meta += [f"Provides-Extra: {e}" for e in extras] + [f"Requires-Dist: {r}" for r in requires]
    contents = {
        **files,
        f"{info}/METADATA": "\n".join(meta) + "\n",
        f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
    }
    record = []
    for name, text in contents.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(text.encode()).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(text.encode())}")
    record.append(f"{info}/RECORD,,")
    path = folder / f"{norm}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as z:
        for name, text in contents.items():
            z.writestr(name, text)
        z.writestr(f"{info}/RECORD", "\n".join(record) + "\n")
    return path


def _ort(providers: list[str]) -> dict[str, str]:
    return {"onnxruntime/__init__.py": f"def get_available_providers():\n    return {providers!r}\n"}


@pytest.fixture
def wheels(tmp_path):
    folder = tmp_path / "wheels"
    folder.mkdir()
    return {
        "cpu": _wheel(folder, "onnxruntime", "1.20.0", _ort(["CPUExecutionProvider"])),
        "gpu": _wheel(folder, "onnxruntime-gpu", "1.20.0", _ort(GPU)),
        "gpu_no_cuda": _wheel(tmp_path, "onnxruntime-gpu", "1.19.0", _ort(["CPUExecutionProvider"])),
        "app": _wheel(
            folder,
            "flight-app",
            "0.0.1",
            {"flight_app_standin/__init__.py": ""},
            requires=['onnxruntime>=1.17; extra == "cpu"'],
            extras=["cpu"],
        ),
        "folder": folder,
    }


def _run(venv: Path, wheels, *extra: Path):
    env = {
        **os.environ,
        "PIP_NO_INDEX": "1",
        "PIP_FIND_LINKS": str(wheels["folder"]),
        "PIP_DISABLE_PIP_VERSION_CHECK": "1",
    }
    args = ["bash", str(SCRIPT), str(venv), str(wheels["app"]), *map(str, extra)]
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=300, check=False)


def _state(venv: Path):
    py = venv / "bin" / "python"
    code = (
        "import importlib.metadata as m, onnxruntime as o\n"
        "d = sorted(x.metadata['Name'] for x in m.distributions() if x.metadata['Name'].startswith('onnxruntime'))\n"
        "print(','.join(d)); print(','.join(o.get_available_providers()))"
    )
    out = subprocess.run([str(py), "-c", code], capture_output=True, text=True, check=True).stdout.split()
    return out[0].split(","), out[1].split(",")


def test_the_gpu_wheel_survives_a_second_run_and_a_run_without_it(tmp_path, wheels):
    venv = tmp_path / "venv"
    for _ in range(2):
        proc = _run(venv, wheels, wheels["gpu"])
        assert proc.returncode == 0, proc.stderr
        assert _state(venv) == (["onnxruntime-gpu"], GPU)
    proc = _run(venv, wheels)  # the next update, without the wheel argument
    assert proc.returncode == 0, proc.stderr
    assert _state(venv) == (["onnxruntime-gpu"], GPU)
    assert "CUDAExecutionProvider" in proc.stdout


def test_a_cpu_build_over_the_gpu_files_is_refused_then_repaired(tmp_path, wheels):
    venv = tmp_path / "venv"
    assert _run(venv, wheels, wheels["gpu"]).returncode == 0
    # What the old installer's second run did: PyPI's CPU build over the GPU files.
    subprocess.run(
        [str(venv / "bin/python"), "-m", "pip", "install", "-q", "--no-index", str(wheels["cpu"])], check=True
    )
    proc = _run(venv, wheels)
    assert proc.returncode == 1 and "run again with the GPU wheel" in proc.stderr
    proc = _run(venv, wheels, wheels["gpu"])
    assert proc.returncode == 0, proc.stderr
    assert _state(venv) == (["onnxruntime-gpu"], GPU)  # the shared files are back


def test_without_a_gpu_wheel_the_cpu_build_is_installed_and_stays(tmp_path, wheels):
    venv = tmp_path / "venv"
    for _ in range(2):
        proc = _run(venv, wheels)
        assert proc.returncode == 0, proc.stderr
        assert _state(venv) == (["onnxruntime"], ["CPUExecutionProvider"])


def test_a_gpu_wheel_without_cuda_or_tensorrt_fails(tmp_path, wheels):
    proc = _run(tmp_path / "venv", wheels, wheels["gpu_no_cuda"])
    assert proc.returncode == 1 and "neither CUDA nor TensorRT" in proc.stderr


def test_the_installer_runs_the_venv_script():
    text = (ROOT / "scripts" / "install-jetson.sh").read_text()
    assert 'install-venv.sh" "$APP_HOME/venv" "$APP_HOME"' in text and "pip uninstall" not in text

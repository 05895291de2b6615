"""`flight-app bench station`: perception offloaded to a real ground station (``flight-app
station``, KServe's model server, started on 127.0.0.1 for the run) against the same models in
this process: the round trip per frame at 320x240 and 640x480 and what the link adds.

Both sides share this machine's cores, so the figures are an upper bound for the protocol's cost;
on the drone the station is another computer and the radio link adds its own latency.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.mapping.geometry import CameraMount, Pose
from flight_app.perception.manifest import ManifestError
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.remote import RemotePerceptor
from flight_app.sim.camera import d435_like_intrinsics
from flight_app.sim.world import generate_world, render
from flight_app.sources.frames import Frame
from flight_app.testing.ground_station import StationProcess

VOCABULARY = ("red brick building", "radio tower", "parking lot")
SIZES = ((320, 240), (640, 480))


def _frames(n: int, width: int, height: int) -> list[Frame]:
    world = generate_world(0)
    mount, intr = CameraMount(pitch_deg=-30.0), d435_like_intrinsics(width, height)
    frames = []
    for k in range(n):
        pose = Pose.from_euler_deg((-60.0 + 4.0 * k, 0.0, -12.0), yaw_deg=10.0 * k)
        r = render(world, pose, mount, intr)
        assert r.rgb is not None
        frames.append(Frame(k, float(k), r.rgb, r.depth_m, intr))
    return frames


def _times_ms(perceptor: Any, frames: list[Frame]) -> list[float]:
    out = []
    for f in frames:
        t0 = time.perf_counter()
        r = perceptor.perceive(f)
        out.append((time.perf_counter() - t0) * 1e3)
        if r.note and "failed" in r.note:
            raise ManifestError(f"the station failed a frame: {r.note}")
    return out[2:]  # the first two warm caches


def _stats(ms: list[float]) -> dict[str, float]:
    return {"p50_ms": round(statistics.median(ms), 2), "p90_ms": round(float(np.percentile(ms, 90)), 2)}


def run(frames: int = 20, manifest: Path | None = None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        if manifest is None:
            from flight_app.testing.models import write_tiny_models

            manifest, models = write_tiny_models(Path(tmp)), "tiny generated models (real tensor shapes)"
        else:
            models = str(manifest)
        out: dict[str, Any] = {"frames": frames, "models": models}
        local = OnnxPerceptor(manifest, providers=("tensorrt", "cuda", "cpu"))
        local.set_vocabulary(VOCABULARY)
        with StationProcess.cli(manifest) as station:
            out["station"] = station.wait_ready()
            with RemotePerceptor(station.url, timeout_s=5.0, retries=0) as remote:
                remote.set_vocabulary(VOCABULARY)
                for w, h in SIZES:
                    fs = _frames(frames + 2, w, h)
                    here, there = _stats(_times_ms(local, fs)), _stats(_times_ms(remote, fs))
                    out[f"{w}x{h}"] = {
                        "local": here,
                        "station": there,
                        "link_p50_ms": round(there["p50_ms"] - here["p50_ms"], 2),
                    }
    return out


def format_table(r: dict[str, Any]) -> str:
    lines = [f"ground-station benchmark: {r['frames']} frames per size, {r['models']}", f"  {r['station']}"]
    lines.append(f"  {'size':<8} {'local p50':>10} {'station p50':>12} {'station p90':>12} {'link adds':>10}")
    for w, h in SIZES:
        s = r[f"{w}x{h}"]
        lines.append(
            f"  {f'{w}x{h}':<8} {s['local']['p50_ms']:8.2f} ms {s['station']['p50_ms']:9.2f} ms "
            f"{s['station']['p90_ms']:9.2f} ms {s['link_p50_ms']:7.2f} ms"
        )
    return "\n".join(lines)

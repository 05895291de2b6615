"""`flight-app bench render`: median milliseconds per simulated camera frame at 320x240 and 640x480."""

from __future__ import annotations

import statistics
import time
from typing import Any

from flight_app.mapping.geometry import CameraMount, Pose
from flight_app.sim.camera import d435_like_intrinsics
from flight_app.sim.world import DepthNoise, generate_world, render

TARGETS_MS = {"320x240": 30.0, "640x480": 120.0}


def run(frames: int = 20, seed: int = 0) -> dict[str, Any]:
    world = generate_world(seed)
    mount = CameraMount(pitch_deg=-30.0)
    out: dict[str, Any] = {"objects": len(world.objects), "frames": frames, "targets_ms": TARGETS_MS}
    for w, h in ((320, 240), (640, 480)):
        intr = d435_like_intrinsics(w, h)
        times = []
        for k in range(frames + 2):
            pose = Pose.from_euler_deg((-60.0 + 4.0 * k, 10.0 * (k % 3), -12.0), yaw_deg=37.0 * k)
            t0 = time.perf_counter()
            render(world, pose, mount, intr, noise=DepthNoise())
            if k >= 2:  # the first two warm caches
                times.append((time.perf_counter() - t0) * 1e3)
        out[f"{w}x{h}"] = {"median_ms": round(statistics.median(times), 2), "max_ms": round(max(times), 2)}
    return out


def format_table(r: dict[str, Any]) -> str:
    lines = [f"render benchmark: {r['frames']} frames per size, {r['objects']} objects in the world"]
    for size, target in TARGETS_MS.items():
        m = r[size]["median_ms"]
        verdict = "ok" if m <= target else "MISSED"
        mx = r[size]["max_ms"]
        lines.append(f"  {size:<8} median {m:7.2f} ms  max {mx:7.2f} ms  target <= {target:g} ms  {verdict}")
    return "\n".join(lines)

"""`flight-app bench perception`: median milliseconds per stage of local perception on whatever
provider this machine has: preprocess, detector, postprocess, segmenter, and mask -> labelled points
(label image + back-projection + map integration), on frames rendered from the simulated town.

With ``--manifest`` (or ``perception.manifest`` when that file exists) the real models are timed;
otherwise the tiny generated models with the real exports' tensor shapes, whose figures measure the
pipeline around the networks (resizing 640x480 to 960x544 and 1024x1024, feeding 256-token text
tensors, decoding 900 queries, mask upsampling), not the networks. The ground-truth perceptor is
timed beside it. Printed, never asserted.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.mapping.geometry import CameraMount, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.perception.ground_truth import GroundTruthPerceptor
from flight_app.perception.manifest import ManifestError
from flight_app.perception.model_io import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ImageInput,
    normalized_nchw,
    sam_image,
    sam_mask,
)
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.types import Perception, Perceptor
from flight_app.sim.camera import d435_like_intrinsics
from flight_app.sim.world import CLASSES, generate_world, render
from flight_app.sources.frames import Frame

NO_MODELS = (
    "no models timed: pass --manifest FILE (your exported models, see models/README.md), or install "
    "flight-app[testing] for the generated stand-in models"
)
STAGES = ("preprocess", "detector", "postprocess", "segmenter", "labels_to_points", "total")
VOCABULARY = ("red brick building", "radio tower", "parking lot")


def _frames(n: int) -> list[Frame]:
    world = generate_world(0)
    mount = CameraMount(pitch_deg=-30.0)
    intr = d435_like_intrinsics(640, 480)
    out = []
    for k in range(n):
        pose = Pose.from_euler_deg((-20.0 + 3.0 * k, 5.0, -20.0), yaw_deg=15.0 * k)
        r = render(world, pose, mount, intr)
        assert r.rgb is not None
        out.append(Frame(k + 1, float(k), r.rgb, r.depth_m, intr, pose, r.instance, world.captions))
    return out


def _time(p: Perceptor, frames: list[Frame], mount: CameraMount) -> dict[str, Any]:
    p.set_vocabulary(VOCABULARY)
    pipe = MappingPipeline(MappingParams(max_range_m=60.0), mount)
    per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
    instances = 0
    for k, f in enumerate(frames):
        t0 = time.perf_counter()
        r: Perception = p.perceive(f)
        t1 = time.perf_counter()
        assert f.pose is not None
        pipe.add_frame(f.depth_m, f.intrinsics, f.pose, r.label_image(f.intrinsics.height, f.intrinsics.width))
        t2 = time.perf_counter()
        if k == 0:
            continue  # the first frame warms caches
        instances += len(r.instances)
        for s in ("preprocess", "detector", "postprocess", "segmenter"):
            if s in r.timings_ms:
                per_stage[s].append(r.timings_ms[s])
        per_stage["labels_to_points"].append((t2 - t1) * 1e3)
        per_stage["total"].append((t2 - t0) * 1e3)
    return {
        "median_ms": {s: round(statistics.median(v), 2) for s, v in per_stage.items() if v},
        "instances_per_frame": round(instances / max(1, len(frames) - 1), 2),
    }


def _preprocessing(frames: list[Frame]) -> dict[str, Any]:
    """Before / after: the reference float arithmetic vs the lookup tables into one buffer, for the
    detector's input (960 x 544, Grounding DINO's) and SAM's (1024 padded)."""
    sam_mean, sam_std = (123.675, 116.28, 103.53), (58.395, 57.12, 57.375)
    det = ImageInput((960, 544), IMAGENET_MEAN, IMAGENET_STD)
    sam = ImageInput((1024, 1024), sam_mean, sam_std, unit=1.0, pad_square=True)
    cases: dict[str, tuple[Callable[[Frame], object], Callable[[Frame], object]]] = {
        "detector": (lambda f: normalized_nchw(f.rgb, (960, 544)), lambda f: det(f.rgb)),
        "sam": (lambda f: sam_image(f.rgb, 1024, sam_mean, sam_std), lambda f: sam(f.rgb)),
    }
    out: dict[str, Any] = {}
    for name, (before, after) in cases.items():
        times = []
        for fn in (before, after):
            fn(frames[0])
            samples = []
            for f in frames:
                t0 = time.perf_counter()
                fn(f)
                samples.append((time.perf_counter() - t0) * 1e3)
            times.append(statistics.median(samples))
        out[name] = {
            "before_ms": round(times[0], 2),
            "after_ms": round(times[1], 2),
            "ratio": round(times[0] / times[1], 2),
        }
    out["sam mask"] = _mask_upsampling()
    return out


def _mask_upsampling(n: int = 20) -> dict[str, Any]:
    """Before / after: SAM's low-resolution logits upsampled over the whole 640 x 480 frame vs only
    around the prompt's box (a 100 x 70 px object), and how well the two masks agree."""
    size, scale = 1024, 1024 / 640
    yy, xx = np.mgrid[0:256, 0:256].astype(np.float32)
    box = (300.0, 200.0, 400.0, 270.0)
    cx, cy = 350.0 * scale / 4, 235.0 * scale / 4
    low = 1.0 - ((xx - cx) / (50.0 * scale / 4)) ** 2 - ((yy - cy) / (35.0 * scale / 4)) ** 2
    times = []
    for b in (None, box):
        samples = []
        for _ in range(n):
            t0 = time.perf_counter()
            sam_mask(low, size, scale, 480, 640, b)
            samples.append((time.perf_counter() - t0) * 1e3)
        times.append(statistics.median(samples))
    whole, boxed = sam_mask(low, size, scale, 480, 640), sam_mask(low, size, scale, 480, 640, box)
    iou = float((whole & boxed).sum() / max(1, (whole | boxed).sum()))
    return {
        "before_ms": round(times[0], 3),
        "after_ms": round(times[1], 3),
        "ratio": round(times[0] / times[1], 2),
        "iou": round(iou, 4),
    }


def run(frames: int = 10, manifest: Path | None = None) -> dict[str, Any]:
    if manifest is not None and not manifest.is_file():
        raise ManifestError(f"{manifest}: no manifest file there (a TOML file; see models/README.md)")
    fs = _frames(frames + 1)
    mount = CameraMount(pitch_deg=-30.0)
    world = generate_world(0)
    out: dict[str, Any] = {"frames": frames, "frame_size": "640x480", "vocabulary": list(VOCABULARY)}
    out["preprocessing"] = _preprocessing(fs)
    gt = GroundTruthPerceptor({i: CLASSES[c] for i, c in world.instance_class.items()})
    out["ground_truth"] = _time(gt, fs, mount)
    with tempfile.TemporaryDirectory() as tmp:
        if manifest is not None:
            path, models = manifest, "manifest"
        else:
            from flight_app.testing.models import write_tiny_models

            try:  # test equipment: needs the onnx package (flight-app[testing]), not on a Jetson install
                path, models = write_tiny_models(Path(tmp)), "tiny generated models (real tensor shapes)"
            except ModuleNotFoundError as exc:
                out["onnx"] = {"skipped": f"{NO_MODELS} (no module {exc.name!r} here)"}
                return out
        onnx = OnnxPerceptor(path, providers=("tensorrt", "cuda", "cpu"))
        out["onnx"] = {**_time(onnx, fs, mount), "models": models, **onnx.describe()}
    return out


def format_table(r: dict[str, Any]) -> str:
    o = r["onnx"]
    if "skipped" in o:
        o = {"models": o["skipped"], "providers": [], "warmup_ms": 0.0, "median_ms": {}, "instances_per_frame": "-"}
    lines = [
        f"perception benchmark: {r['frames']} frames {r['frame_size']}, vocabulary {r['vocabulary']}",
        f"  onnx: {o['models']}, providers {o['providers']}, warm-up {o['warmup_ms']:g} ms",
        f"  {'stage':<18} {'onnx ms':>9} {'ground truth ms':>16}",
    ]
    for s in STAGES:
        a = o["median_ms"].get(s)
        b = r["ground_truth"]["median_ms"].get(s)
        fa = f"{a:9.2f}" if a is not None else f"{'-':>9}"
        fb = f"{b:16.2f}" if b is not None else f"{'-':>16}"
        lines.append(f"  {s:<18} {fa} {fb}")
    gt = r["ground_truth"]["instances_per_frame"]
    lines.append(f"  instances per frame: onnx {o['instances_per_frame']}, ground truth {gt}")
    for name, p in r["preprocessing"].items():
        if name == "sam mask":
            lines.append(
                f"  sam mask upsampling: whole frame {p['before_ms']:.2f} ms -> around the box {p['after_ms']:.2f} ms"
                f" ({p['ratio']:.1f}x, IoU {p['iou']:.3f})"
            )
            continue
        lines.append(
            f"  {name} preprocessing: reference {p['before_ms']:.2f} ms -> lookup tables {p['after_ms']:.2f} ms"
            f" ({p['ratio']:.1f}x)"
        )
    return "\n".join(lines)

"""`flight-app bench mapping`: the per-frame cost of depth -> NED points -> voxel map and landmark
instances -> STMR.

Synthetic 640x480 depth frames with a detection per building (a camera pitched down 30 degrees, 20 m
above flat ground with box buildings, flying north) are made before timing; then each frame is timed
through the mapping pipeline's stages: back-projection + transform, the voxel reduction, the voxels'
merge, the instance stage (the frame's sightings and their association, evidence and confirmation),
and top-down + STMR; first into an empty map and then into a map that already holds >= 5 M voxels
(a 2.3 km x 2.3 km ground layer), full resolution and 2x decimated (the app's default at 640 x 480).
A long flight's instance map is bounded by ``InstanceParams.max_instances`` and ``max_cells``
(bench soak shows it). Figures are printed, never asserted: these machines are shared and noisy.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, depth_to_ned, pixel_rays
from flight_app.mapping.instances import sightings_of
from flight_app.mapping.semantic_map import FrameVoxels, SemanticMap, reduce_voxels

# A D435-like 640x480 colour stream (69 x 42 degrees field of view).
BENCH_INTRINSICS = Intrinsics(width=640, height=480, fx=462.0, fy=462.0, cx=320.0, cy=240.0)
BENCH_MOUNT = CameraMount(offset_frd_m=(0.1, 0.0, 0.05), pitch_deg=-30.0)
ALTITUDE_M = 20.0
MAX_RANGE_M = 40.0
TARGETS = {
    "whole_decimated_median_ms": 10.0,
    "stmr_median_ms": 2.0,
    "large_over_empty_ratio": 1.3,
    "bytes_per_voxel": 40.0,
}


@dataclass(frozen=True)
class SyntheticFrame:
    depth_m: npt.NDArray[np.float32]
    detections: npt.NDArray[np.uint8]  # 480 x 640: per pixel the building's detection index, 0 = ground
    detection_labels: npt.NDArray[np.int64]  # the label of each detection index (0: none)
    pose: Pose


def _buildings(rng: np.random.Generator, n: int) -> npt.NDArray[np.float64]:
    """Axis-aligned boxes (n, 6): north_min, north_max, east_min, east_max, height_m, label."""
    out = np.empty((n, 6))
    north = rng.uniform(0.0, 200.0, n)
    east = rng.uniform(-40.0, 40.0, n)
    size = rng.uniform(6.0, 18.0, (n, 2))
    out[:, 0], out[:, 1] = north, north + size[:, 0]
    out[:, 2], out[:, 3] = east, east + size[:, 1]
    out[:, 4] = rng.uniform(5.0, 30.0, n)
    out[:, 5] = rng.integers(1, 4, n)
    return out


def render_synthetic(pose: Pose, boxes: npt.NDArray[np.float64]) -> SyntheticFrame:
    """Ray-cast ground (down = 0) and boxes for one pose: optical-axis depth and per-pixel labels."""
    rays = pixel_rays(BENCH_INTRINSICS).T.astype(np.float64)
    r = pose.r_ned_from_body @ BENCH_MOUNT.r_body_from_optical()
    origin = np.asarray(pose.position_ned_m) + pose.r_ned_from_body @ np.asarray(BENCH_MOUNT.offset_frd_m)
    dirs = rays @ r.T  # NED direction per pixel, scaled so that the optical z component is 1
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[:, 2] > 1e-6, -origin[2] / dirs[:, 2], np.inf)
    t_best = t_ground.copy()
    detections = np.zeros(rays.shape[0], np.uint8)
    detection_labels = [0]
    for n0, n1, e0, e1, height, label in boxes:
        lo = np.array([n0, e0, -height])
        hi = np.array([n1, e1, 0.0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (lo - origin) / dirs
            t1 = (hi - origin) / dirs
        t_near = np.nanmax(np.minimum(t0, t1), axis=1)
        t_far = np.nanmin(np.maximum(t0, t1), axis=1)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < t_best)
        t_best[hit] = t_near[hit]
        detections[hit] = len(detection_labels)
        detection_labels.append(int(label))
    depth = np.where(np.isfinite(t_best), t_best, 0.0).astype(np.float32)  # rays have z = 1: t is depth
    return SyntheticFrame(depth.reshape(480, 640), detections.reshape(480, 640), np.array(detection_labels), pose)


def make_flight(frames: int, seed: int = 7) -> list[SyntheticFrame]:
    rng = np.random.default_rng(seed)
    boxes = _buildings(rng, 24)
    out = []
    for k in range(frames):
        pose = Pose.from_euler_deg((2.0 * k, 3.0 * np.sin(k / 5.0), -ALTITUDE_M), yaw_deg=5.0 * np.sin(k / 7.0))
        out.append(render_synthetic(pose, boxes))
    return out


def prefill(m: SemanticMap, target_voxels: int) -> float:
    """Fill the map with a ground layer of at least ``target_voxels`` columns around the origin; seconds."""
    side = int(np.ceil(np.sqrt(target_voxels)))
    half = side // 2
    t0 = time.perf_counter()
    east = (np.arange(side) - half + 0.5) * m.voxel_m
    rows_per_chunk = max(1, 400_000 // side)
    for start in range(0, side, rows_per_chunk):
        north = (np.arange(start, min(side, start + rows_per_chunk)) - half + 0.5) * m.voxel_m
        nn, ee = np.meshgrid(north, east, indexing="ij")
        pts = np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, 0.5 * m.voxel_m)], axis=1)
        m.integrate(pts, np.zeros(pts.shape[0], np.int64))
    return time.perf_counter() - t0


def _time_flight(m: SemanticMap, frames: list[SyntheticFrame], stride: int) -> dict[str, Any]:
    """Each frame through the mapping pipeline's stages (as :func:`flight_app.mapping.pipeline.
    prepare_frame` and :meth:`SemanticMap.merge` run them), each stage timed."""
    intr = BENCH_INTRINSICS.scaled(stride)
    times: dict[str, list[float]] = {k: [] for k in ("backproject", "reduce", "merge", "instances", "stmr", "whole")}
    points, matrices = [], []
    for k, f in enumerate(frames):
        depth = f.depth_m[::stride, ::stride]
        t0 = time.perf_counter()
        pts, pix = depth_to_ned(depth, intr, f.pose, BENCH_MOUNT, min_range_m=0.3, max_range_m=MAX_RANGE_M)
        labels = np.take(f.detections[::stride, ::stride].reshape(-1), pix).astype(np.int64)
        t1 = time.perf_counter()
        r = reduce_voxels(pts, labels, m.voxel_m)
        t2 = time.perf_counter()
        sightings = sightings_of(r.voxels, r.hits, r.pairs, m.voxel_m, m.instances.params.cell_m, f.detection_labels)
        t3 = time.perf_counter()
        m.merge_voxels(FrameVoxels(r.voxels, r.hits, sightings, r.points_in, r.dropped))  # the map lock's part
        m.mark_visited(f.pose.position_ned_m)
        t4 = time.perf_counter()
        m.instances.observe(sightings, f.pose.position_ned_m[:2], float(k))
        t5 = time.perf_counter()
        s = m.stmr(f.pose.position_ned_m, heading_deg=f.pose.yaw_deg, priority_labels=(2,))
        t6 = time.perf_counter()
        matrices.append(s.matrix)
        for key, ms in (
            ("backproject", t1 - t0),
            ("reduce", t2 - t1),
            ("merge", t4 - t3),
            ("instances", (t3 - t2) + (t5 - t4)),
            ("stmr", t6 - t5),
            ("whole", t6 - t0),
        ):
            times[key].append(ms * 1e3)
        points.append(pts.shape[0])
    out: dict[str, Any] = {"points_per_frame": int(statistics.median(points)), "_matrices": matrices}
    out.update({k: _stats(v) for k, v in times.items()})
    out["instances_held"] = len(m.instances)
    return out


def _stats(ms: list[float]) -> dict[str, float]:
    arr = np.asarray(ms)
    return {"median_ms": round(float(np.median(arr)), 3), "p90_ms": round(float(np.percentile(arr, 90)), 3)}


def _open3d_ratio(frames: list[SyntheticFrame]) -> dict[str, float] | None:
    try:
        import open3d as o3d  # optional, for comparison only
    except ImportError:
        return None
    f = frames[0]
    pts, _ = depth_to_ned(f.depth_m, BENCH_INTRINSICS, f.pose, BENCH_MOUNT, min_range_m=0.3, max_range_m=MAX_RANGE_M)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        pc.voxel_down_sample(1.0)
        times.append((time.perf_counter() - t0) * 1e3)
    m = SemanticMap()
    ours = []
    for _ in range(5):
        t0 = time.perf_counter()
        m.integrate(pts, np.zeros(pts.shape[0], np.int64))
        ours.append((time.perf_counter() - t0) * 1e3)
    return {"open3d_median_ms": float(np.median(times)), "ours_integrate_median_ms": float(np.median(ours))}


def run(
    frames: int = 40, prefill_voxels: int = 5_000_000, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Run the benchmark and return its figures (see the module docstring)."""
    say = progress or (lambda _msg: None)
    say(f"rendering {frames} synthetic 640x480 frames")
    flight = make_flight(frames)
    warm = SemanticMap()
    _time_flight(warm, flight[:3], 1)  # warm caches (ray grids, allocator) outside the figures
    results: dict[str, Any] = {"frames": frames, "voxel_m": 1.0, "image": "640x480", "targets": TARGETS}
    for stride, name in ((1, "full"), (2, "decimated_2x")):
        say(f"empty map, {name}")
        empty = SemanticMap()
        results[f"empty_{name}"] = _time_flight(empty, flight, stride)
        say(f"prefilling a map to >= {prefill_voxels:,} voxels")
        large = SemanticMap()
        fill_s = prefill(large, prefill_voxels)
        before = large.voxel_count
        results[f"large_{name}"] = _time_flight(large, flight, stride)
        results[f"large_{name}"]["voxels_before"] = before
        results[f"large_{name}"]["prefill_s"] = round(fill_s, 2)
        results[f"large_{name}"]["bytes_per_voxel"] = round(large.nbytes() / max(1, large.voxel_count), 2)
        results[f"empty_{name}"]["voxels_after"] = empty.voxel_count
        results[f"empty_{name}"]["bytes_per_voxel"] = round(empty.nbytes() / max(1, empty.voxel_count), 2)
    full_ratio = results["large_full"]["whole"]["median_ms"] / results["empty_full"]["whole"]["median_ms"]
    # What decimation costs in map quality: the STMR windows the planner would get, cell by cell.
    same = [
        float(np.mean(a == b))
        for a, b in zip(results["empty_full"]["_matrices"], results["empty_decimated_2x"]["_matrices"], strict=True)
    ]
    for case in ("empty_full", "large_full", "empty_decimated_2x", "large_decimated_2x"):
        del results[case]["_matrices"]
    results["summary"] = {
        "whole_decimated_median_ms": results["empty_decimated_2x"]["whole"]["median_ms"],
        "stmr_median_ms": results["empty_full"]["stmr"]["median_ms"],
        "large_over_empty_ratio": round(full_ratio, 3),
        "bytes_per_voxel": results["large_full"]["bytes_per_voxel"],
    }
    results["decimation_2x"] = {
        "speedup": round(
            results["empty_full"]["whole"]["median_ms"] / results["empty_decimated_2x"]["whole"]["median_ms"], 2
        ),
        "stmr_cells_unchanged_pct_min": round(100 * min(same), 2),
        "stmr_cells_unchanged_pct_mean": round(100 * float(np.mean(same)), 2),
    }
    results["open3d"] = _open3d_ratio(flight)
    return results


def format_table(results: dict[str, Any]) -> str:
    lines = [
        f"mapping benchmark: {results['frames']} frames {results['image']}, voxel {results['voxel_m']} m",
        f"{'case':<22}{'pts/frame':>10}{'backproj':>10}{'reduce':>8}{'merge':>7}{'instances':>11}{'stmr':>7}"
        f"{'whole':>8}{'whole p90':>11}{'voxels':>11}{'B/voxel':>9}",
    ]
    for case in ("empty_full", "large_full", "empty_decimated_2x", "large_decimated_2x"):
        r = results[case]
        voxels = r.get("voxels_after", r.get("voxels_before", 0))
        lines.append(
            f"{case:<22}{r['points_per_frame']:>10}{r['backproject']['median_ms']:>10.2f}"
            f"{r['reduce']['median_ms']:>8.2f}{r['merge']['median_ms']:>7.2f}{r['instances']['median_ms']:>11.2f}"
            f"{r['stmr']['median_ms']:>7.2f}{r['whole']['median_ms']:>8.2f}{r['whole']['p90_ms']:>11.2f}"
            f"{voxels:>11,}{r['bytes_per_voxel']:>9.1f}"
        )
    lines.append(
        f"(times are medians in ms; 'large' starts from a map of {results['large_full']['voxels_before']:,} voxels;"
        " instances: the frame's sightings and their association, evidence and confirmation)"
    )
    s = results["summary"]
    for key, target in TARGETS.items():
        ok = s[key] <= target
        lines.append(f"  {key:<28} {s[key]:>8} target <= {target:<6} {'ok' if ok else 'MISSED'}")
    e = results["empty_full"]
    lines.append(
        f"  map lock held per frame: {e['merge']['median_ms'] + e['instances']['median_ms']:.2f} ms (the voxels' "
        f"merge and the instance update; back-projection and reduction run outside it)"
    )
    d = results["decimation_2x"]
    lines.append(
        f"  decimation 2 (the default at 640 x 480 with voxels >= 0.5 m): {d['speedup']:.2f}x faster, STMR "
        f"cells unchanged {d['stmr_cells_unchanged_pct_mean']:.2f} % (worst {d['stmr_cells_unchanged_pct_min']:.2f} %)"
    )
    o3d = results.get("open3d")
    if o3d:
        ratio = o3d["open3d_median_ms"] / o3d["ours_integrate_median_ms"]
        lines.append(f"  open3d voxel_down_sample {o3d['open3d_median_ms']:.2f} ms = {ratio:.2f}x our integrate")
    else:
        lines.append("  open3d not installed: no comparison")
    return "\n".join(lines)

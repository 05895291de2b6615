"""`flight-app replay`: re-run map -> STMR from a flight recording and compare with what was flown.

The recording holds each frame's depth (16-bit PNG), perception labels, intrinsics and pose, the
mapping parameters (``/mission``) and every STMR the planner saw (``/stmr``). Replay feeds the same
frames through the same :class:`MappingPipeline`, recomputes each STMR with the recorded window
parameters, and reports where they differ. A damaged file is replayed up to the damage, whose byte
offset is reported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.record import RecordingError, decode_image, read_messages
from flight_app.sources.frames import depth_from_mm


@dataclass
class ReplayReport:
    path: str
    frames: int = 0
    frames_without_pose: int = 0
    stmr_compared: int = 0
    stmr_identical: int = 0
    max_cells_differing: int = 0
    differences: list[dict[str, Any]] = field(default_factory=list)
    error: str | None = None
    error_offset: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def reproduced(self) -> bool:
        return self.error is None and self.stmr_compared == self.stmr_identical


def replay(path: Path | str) -> ReplayReport:
    report = ReplayReport(str(path))
    errors: list[RecordingError] = []
    pipeline: MappingPipeline | None = None
    params = MappingParams()
    mount = CameraMount()
    label_names: dict[int, str] = {}
    frame: dict[str, Any] = {}

    def flush_frame() -> None:
        nonlocal pipeline
        if frame.get("depth_mm") is None or "intr" not in frame:
            frame.clear()
            return
        report.frames += 1
        pose = frame.get("pose")
        if pose is None:
            report.frames_without_pose += 1
        else:
            if pipeline is None:
                pipeline = MappingPipeline(params, mount, label_names)
            pipeline.add_frame(depth_from_mm(frame["depth_mm"]), frame["intr"], pose, frame.get("labels"))
        frame.clear()

    for msg in read_messages(path, errors):
        d = msg.data
        if msg.topic == "/mission":
            params = MappingParams(
                **{k: d[k] for k in ("voxel_m", "min_range_m", "max_range_m", "decimation") if k in d}
            )
            label_names = {int(k): v for k, v in d.get("label_names", {}).items()}
        elif msg.topic == "/camera/mount":
            mount = CameraMount(tuple(d["offset_frd_m"]), d["yaw_deg"], d["pitch_deg"], d["roll_deg"])
        elif msg.topic == "/camera/frame":
            flush_frame()
            frame["seq"] = d["seq"]
        elif msg.topic == "/camera/calibration":
            k = d["K"]
            frame["intr"] = Intrinsics(
                d["width"], d["height"], k[0], k[4], k[2], k[5], d["distortion_model"], tuple(d["D"])
            )
        elif msg.topic == "/camera/pose":
            p, o = d["pose"]["position"], d["pose"]["orientation"]
            frame["pose"] = Pose.from_quaternion((p["x"], p["y"], p["z"]), (o["w"], o["x"], o["y"], o["z"]))
        elif msg.topic == "/camera/depth":
            frame["depth_mm"] = decode_image(d)
        elif msg.topic == "/perception/labels":
            frame["labels"] = decode_image(d)
        elif msg.topic == "/stmr":
            flush_frame()
            if pipeline is None:
                pipeline = MappingPipeline(params, mount, label_names)
            _compare(pipeline, d, report)
    flush_frame()
    if errors:
        report.error, report.error_offset = str(errors[0]), errors[0].offset
    return report


def _compare(pipeline: MappingPipeline, d: dict[str, Any], report: ReplayReport) -> None:
    s = pipeline.map.stmr(
        tuple(d["center_ned"]),
        heading_deg=d["heading_deg"],
        cells=d["cells"],
        cell_m=d["cell_m"],
        orientation=d["orientation"],
        priority_labels=tuple(d.get("priority_labels", ())),
    )
    recorded = np.asarray(d["matrix"], np.int16)
    report.stmr_compared += 1
    diff = int(np.count_nonzero(recorded != s.matrix))
    if diff == 0:
        report.stmr_identical += 1
    else:
        report.max_cells_differing = max(report.max_cells_differing, diff)
        report.differences.append({"step": d.get("step"), "cells_differing": diff})


def stmr_payload(s: Any, *, step: int, priority_labels: tuple[int, ...]) -> dict[str, Any]:
    """The /stmr message for an STMR the planner was given (what replay compares against)."""
    return {
        "step": step,
        "center_ned": list(s.center_ned),
        "heading_deg": s.heading_deg,
        "cells": s.cells,
        "cell_m": s.cell_m,
        "orientation": s.orientation,
        "priority_labels": list(priority_labels),
        "matrix": s.matrix.tolist(),
        "text": s.text,
        "legend": {str(k): v for k, v in s.legend.items()},
    }

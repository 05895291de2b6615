"""`flight-app replay`: re-run map -> STMR from a flight recording and compare with what was flown.

The recording holds each frame's depth (16UC1 millimetres), perception labels, intrinsics and pose, the
mapping parameters (``/mission``) and every STMR the planner saw (``/stmr``). Replay feeds the same
frames through the same :class:`MappingPipeline`, recomputes each STMR with the recorded window
parameters, and reports where they differ. The file is untrusted: a message that cannot be used
(bad JSON, missing fields, an undecodable image) is reported with its channel and offset and replay
goes on; a file whose framing is damaged is replayed up to the damage.

With a ``planner`` (the heuristic, or an LLM through its client), every recorded decision is asked
again, in order, with the recomputed STMR and the recorded sub-goal statuses, pose and history
(``/planner/reply`` carries them), and the new actions are compared with the flown ones. The
heuristic planner reproduces its decisions exactly; an LLM shows how its answers drift.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.mapping.stmr import Stmr
from flight_app.perception.types import Perceptor
from flight_app.planning.types import ActionBounds, HistoryEntry, MissionPlan, Planner, PlanRequest, Subgoal
from flight_app.record import RecordedMessage, RecordingError, decode_image, read_messages, stmr_matrix
from flight_app.sources.frames import Frame, depth_from_mm


@dataclass
class ReplayReport:
    path: str
    frames: int = 0
    frames_without_pose: int = 0
    frames_perceived: int = 0  # frames perception ran on again (with a perceptor)
    stmr_compared: int = 0
    stmr_identical: int = 0
    max_cells_differing: int = 0
    differences: list[dict[str, Any]] = field(default_factory=list)
    decisions_compared: int = 0
    decisions_identical: int = 0
    decision_differences: list[dict[str, Any]] = field(default_factory=list)
    error: str | None = None  # the first damage
    error_offset: int | None = None
    damage: list[dict[str, Any]] = field(default_factory=list)  # every message that could not be used
    #: (request, flown action) per recorded decision, for :func:`replan` (not part of the report)
    requests: list[tuple[PlanRequest, str | None]] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("requests")
        return d

    @property
    def reproduced(self) -> bool:
        return (
            self.error is None
            and self.stmr_compared == self.stmr_identical
            and self.decisions_compared == self.decisions_identical
        )


def replay(path: Path | str, perceptor: Perceptor | None = None) -> ReplayReport:
    """Map -> STMR again from the recording; the recorded decisions are kept for :func:`replan`.
    With a ``perceptor`` (e.g. the ONNX models), perception runs again on the recorded colour frames
    with the mission's vocabulary and its labels replace the recorded ones, so the report shows how
    a different model or threshold would have changed the STMR the planner saw."""
    report = ReplayReport(str(path))
    mission: dict[str, Any] = {}
    last_stmr: Stmr | None = None
    errors: list[RecordingError] = []
    pipeline: MappingPipeline | None = None
    params = MappingParams()
    mount = CameraMount()
    label_names: dict[int, str] = {}
    frame: dict[str, Any] = {}

    def flush_frame() -> None:
        try:
            _map_frame()
        finally:
            frame.clear()  # a frame that failed is dropped whole, never half-mapped later

    def _map_frame() -> None:
        nonlocal pipeline
        if frame.get("depth_mm") is None or "intr" not in frame:
            return
        report.frames += 1
        pose = frame.get("pose")
        if pose is None:
            report.frames_without_pose += 1
        else:
            if pipeline is None:
                pipeline = MappingPipeline(params, mount, label_names)
            depth = depth_from_mm(frame["depth_mm"])
            labels = frame.get("labels")
            if perceptor is not None and frame.get("rgb") is not None:
                intr = frame["intr"]
                f = Frame(frame.get("seq", 0), 0.0, frame["rgb"], depth, intr, pose)
                labels = perceptor.perceive(f).label_image(intr.height, intr.width)
                report.frames_perceived += 1
            pipeline.add_frame(depth, frame["intr"], pose, labels)

    def handle(msg: RecordedMessage) -> None:
        nonlocal mission, params, label_names, mount, pipeline, last_stmr
        d = msg.data
        if msg.topic == "/mission":
            mission = d
            base = MappingParams()
            params = MappingParams(
                float(d.get("voxel_m", base.voxel_m)),
                float(d.get("min_range_m", base.min_range_m)),
                float(d.get("max_range_m", base.max_range_m)),
                int(d.get("decimation", base.decimation)),
            )
            label_names = {int(k): str(v) for k, v in d.get("label_names", {}).items()}
            if perceptor is not None:
                perceptor.set_vocabulary([label_names[k] for k in sorted(label_names)])
        elif msg.topic == "/camera/mount":
            fwd, right, down = (float(v) for v in d["offset_frd_m"])
            mount = CameraMount((fwd, right, down), float(d["yaw_deg"]), float(d["pitch_deg"]), float(d["roll_deg"]))
        elif msg.topic == "/camera/frame":
            flush_frame()
            frame["seq"] = d["seq"]
            # The exact librealsense model (the calibration carries Foxglove's name for it).
            frame["distortion"] = (d.get("distortion_model", "none"), tuple(d.get("distortion_coeffs", ())))
        elif msg.topic == "/camera/calibration":
            k = [float(v) for v in d["K"]]
            model, coeffs = frame.get("distortion", ("none", ()))
            frame["intr"] = Intrinsics(int(d["width"]), int(d["height"]), k[0], k[4], k[2], k[5], model, coeffs)
        elif msg.topic == "/camera/pose":
            p, o = d["pose"]["position"], d["pose"]["orientation"]
            q = [float(o[k]) for k in "wxyz"]
            position = [float(p[k]) for k in "xyz"]
            if not (math.isfinite(sum(q) + sum(position)) and 0.5 < math.hypot(*q) < 1.5):
                raise ValueError(f"pose is not a position and a unit quaternion: {position}, {q}")
            frame["pose"] = Pose.from_quaternion(position, q)
        elif msg.topic == "/camera/depth":
            frame["depth_mm"] = decode_image(d)
        elif msg.topic == "/camera/color" and perceptor is not None:
            frame["rgb"] = decode_image(d)
        elif msg.topic == "/perception/labels":
            frame["labels"] = decode_image(d)
        elif msg.topic == "/stmr":
            flush_frame()
            if pipeline is None:
                pipeline = MappingPipeline(params, mount, label_names)
            last_stmr = _compare(pipeline, d, report)
        elif msg.topic == "/planner/reply" and last_stmr is not None and "request" in d:
            report.requests.append((_request(mission, d, last_stmr), d.get("action")))

    for msg in read_messages(path, errors):
        try:
            handle(msg)
        except Exception as exc:  # the file is untrusted: a bad message is reported and replay reads on
            errors.append(RecordingError(f"{msg.topic}: {type(exc).__name__}: {str(exc)[:200]}", msg.offset))
            if msg.topic.startswith(("/camera", "/perception")):
                frame.clear()  # a frame with a bad part is not mapped at all
    try:
        flush_frame()
    except Exception as exc:
        errors.append(RecordingError(f"last frame: {type(exc).__name__}: {str(exc)[:200]}", -1))
    report.damage = [{"error": str(e), "offset": e.offset} for e in errors]
    if errors:
        report.error, report.error_offset = str(errors[0]), errors[0].offset
    return report


def _request(mission: dict[str, Any], d: dict[str, Any], stmr: Stmr) -> PlanRequest:
    r = d["request"]
    subgoals = tuple(
        Subgoal(sg["description"], tuple(sg["landmarks"]), status)
        for sg, status in zip(mission.get("subgoals", []), r["statuses"], strict=False)
    )
    return PlanRequest(
        MissionPlan(mission.get("instruction", ""), subgoals),
        stmr,
        tuple(r["position_ned_m"]),
        r["heading_deg"],
        r["altitude_m"],
        d["step"],
        tuple(HistoryEntry(**{**h, "position_ned_m": _tuple(h.get("position_ned_m"))}) for h in r["history"]),
        ActionBounds(**mission["bounds"]) if "bounds" in mission else ActionBounds(),
    )


def _tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


async def replan(report: ReplayReport, planner: Planner) -> ReplayReport:
    """Ask ``planner`` every recorded decision again, in order; count and list what differs."""
    if not report.requests:
        return report
    await planner.subgoals(report.requests[0][0].plan.instruction)
    for request, flown in report.requests:
        result = await planner.next_action(request)
        again = str(result.action) if result.action is not None else None
        report.decisions_compared += 1
        if again == flown:
            report.decisions_identical += 1
        else:
            report.decision_differences.append(
                {"step": request.step, "flown": flown, "replayed": again, "reason": result.reason}
            )
    return report


def _compare(pipeline: MappingPipeline, d: dict[str, Any], report: ReplayReport) -> Stmr:
    s = pipeline.map.stmr(
        tuple(d["center_ned"]),
        heading_deg=d["heading_deg"],
        cells=d["cells"],
        cell_m=d["cell_m"],
        orientation=d["orientation"],
        priority_labels=tuple(d.get("priority_labels", ())),
    )
    recorded = stmr_matrix(d).astype(np.int16)
    report.stmr_compared += 1
    diff = int(np.count_nonzero(recorded != s.matrix))
    if diff == 0:
        report.stmr_identical += 1
    else:
        report.max_cells_differing = max(report.max_cells_differing, diff)
        report.differences.append({"step": d.get("step"), "cells_differing": diff})
    return s

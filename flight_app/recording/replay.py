"""`flight-app replay`: re-run map -> STMR from a flight recording and compare with what was flown.

The recording holds each frame's depth (16UC1 millimetres), perception labels and detections,
intrinsics and pose, the mapping parameters (``/mission``) and every STMR the planner saw
(``/stmr``). Replay feeds the same frames through the same :class:`MappingPipeline`, recomputes
each STMR with the recorded window parameters, and reports where they differ. The file is
untrusted: a message that cannot be used (bad JSON, missing fields, an undecodable image) is
reported with its channel and offset and replay goes on; a file whose framing is damaged is
replayed up to the damage.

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
from flight_app.recording.reader import RecordedMessage, RecordingError, decode_image, read_messages
from flight_app.recording.writer import stmr_matrix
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
    replayer = _Replayer(ReplayReport(str(path)), perceptor)
    errors: list[RecordingError] = []
    for msg in read_messages(path, errors):
        try:
            replayer.handle(msg)
        except Exception as exc:  # the file is untrusted: a bad message is reported and replay reads on
            errors.append(RecordingError(f"{msg.topic}: {type(exc).__name__}: {str(exc)[:200]}", msg.offset))
            if msg.topic.startswith(("/camera", "/perception")):
                replayer.frame.clear()  # a frame with a bad part is not mapped at all
    try:
        replayer.flush_frame()
    except Exception as exc:
        errors.append(RecordingError(f"last frame: {type(exc).__name__}: {str(exc)[:200]}", -1))
    report = replayer.report
    report.damage = [{"error": str(e), "offset": e.offset} for e in errors]
    if errors:
        report.error, report.error_offset = str(errors[0]), errors[0].offset
    return report


class _Replayer:
    """Replay's state while it reads: the mission's parameters, the frame being assembled from its
    channels, the mapping pipeline and the last STMR recomputed."""

    def __init__(self, report: ReplayReport, perceptor: Perceptor | None) -> None:
        self.report = report
        self.perceptor = perceptor
        self.mission: dict[str, Any] = {}
        self.last_stmr: Stmr | None = None
        self.pipeline: MappingPipeline | None = None
        self.params = MappingParams()
        self.mount = CameraMount()
        self.label_names: dict[int, str] = {}
        self.frame: dict[str, Any] = {}

    def handle(self, msg: RecordedMessage) -> None:
        d, frame = msg.data, self.frame
        if msg.topic == "/mission":
            self._mission(d)
        elif msg.topic == "/camera/mount":
            fwd, right, down = (float(v) for v in d["offset_frd_m"])
            self.mount = CameraMount(
                (fwd, right, down), float(d["yaw_deg"]), float(d["pitch_deg"]), float(d["roll_deg"])
            )
        elif msg.topic == "/camera/frame":
            self.flush_frame()
            frame["seq"] = d["seq"]
            frame["t_s"] = msg.log_time_ns / 1e9
            # The exact librealsense model (the calibration carries Foxglove's name for it).
            frame["distortion"] = (d.get("distortion_model", "none"), tuple(d.get("distortion_coeffs", ())))
        elif msg.topic == "/camera/calibration":
            k = [float(v) for v in d["K"]]
            model, coeffs = frame.get("distortion", ("none", ()))
            frame["intr"] = Intrinsics(int(d["width"]), int(d["height"]), k[0], k[4], k[2], k[5], model, coeffs)
        elif msg.topic == "/camera/pose":
            frame["pose"] = _pose(d)
        elif msg.topic == "/camera/depth":
            frame["depth_mm"] = decode_image(d)
        elif msg.topic == "/camera/color" and self.perceptor is not None:
            frame["rgb"] = decode_image(d)
        elif msg.topic == "/perception/labels":
            frame["labels"] = decode_image(d)
        elif msg.topic == "/perception/detections":
            frame["detections"] = decode_image(d)
        elif msg.topic == "/perception" and "detection_labels" in d:
            frame["detection_labels"] = np.asarray(d["detection_labels"], np.int64)
        elif msg.topic == "/stmr":
            self.flush_frame()
            self.last_stmr = _compare(self._pipeline(), d, self.report)
        elif msg.topic == "/planner/reply" and self.last_stmr is not None and "request" in d:
            self.report.requests.append((_request(self.mission, d, self.last_stmr), d.get("action")))

    def _mission(self, d: dict[str, Any]) -> None:
        self.mission = d
        self.params = MappingParams.from_dict(d)
        self.label_names = {int(k): str(v) for k, v in d.get("label_names", {}).items()}
        if self.perceptor is not None:
            self.perceptor.set_vocabulary([self.label_names[k] for k in sorted(self.label_names)])

    def _pipeline(self) -> MappingPipeline:
        if self.pipeline is None:
            self.pipeline = MappingPipeline(self.params, self.mount, self.label_names)
        return self.pipeline

    def flush_frame(self) -> None:
        try:
            self._map_frame()
        finally:
            self.frame.clear()  # a frame that failed is dropped whole, never half-mapped later

    def _map_frame(self) -> None:
        frame = self.frame
        if frame.get("depth_mm") is None or "intr" not in frame:
            return
        self.report.frames += 1
        pose = frame.get("pose")
        if pose is None:
            self.report.frames_without_pose += 1
            return
        depth = depth_from_mm(frame["depth_mm"])
        # The detections as the flight mapped them; a recording without them, its labels (each label
        # one detection).
        labels, detection_labels = frame.get("labels"), None
        if frame.get("detections") is not None and frame.get("detection_labels") is not None:
            labels, detection_labels = frame["detections"], frame["detection_labels"]
        if self.perceptor is not None and frame.get("rgb") is not None:
            intr = frame["intr"]
            f = Frame(frame.get("seq", 0), 0.0, frame["rgb"], depth, intr, pose)
            labels, detection_labels = self.perceptor.perceive(f).index_image(intr.height, intr.width)
            self.report.frames_perceived += 1
        self._pipeline().add_frame(depth, frame["intr"], pose, labels, frame.get("t_s", 0.0), detection_labels)


def _pose(d: dict[str, Any]) -> Pose:
    p, o = d["pose"]["position"], d["pose"]["orientation"]
    q = [float(o[k]) for k in "wxyz"]
    position = [float(p[k]) for k in "xyz"]
    if not (math.isfinite(sum(q) + sum(position)) and 0.5 < math.hypot(*q) < 1.5):
        raise ValueError(f"pose is not a position and a unit quaternion: {position}, {q}")
    return Pose.from_quaternion(position, q)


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
    recorded = stmr_matrix(d)
    if recorded is None:
        raise ValueError("the /stmr message has no matrix")
    report.stmr_compared += 1
    diff = int(np.count_nonzero(recorded != s.matrix))
    tentative = stmr_matrix(d, "tentative")  # unconfirmed landmarks (recordings since they exist)
    if tentative is not None:
        diff += int(np.count_nonzero(tentative != s.tentative))
    if diff == 0:
        report.stmr_identical += 1
    else:
        report.max_cells_differing = max(report.max_cells_differing, diff)
        report.differences.append({"step": d.get("step"), "cells_differing": diff})
    return s

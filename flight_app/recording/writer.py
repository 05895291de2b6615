"""The flight recorder (one MCAP file per flight) and its payload builders; :mod:`.reader` reads it back.

Foxglove channels are written with Foxglove's own protobuf schemas (``foxglove-schemas-protobuf``),
so the file opens in Foxglove as it is (3-D panel, Map, Image, Log); the app's own channels are JSON
with the JSON Schemas of :mod:`flight_app.recording.schemas`. ``docs/recording.md`` has the details.

| topic | schema | content |
|---|---|---|
| /camera/color | foxglove.CompressedImage | JPEG or PNG (config) |
| /camera/depth | foxglove.RawImage | ``16UC1``, millimetres (lossless; the MCAP chunks are zstd-compressed) |
| /perception/labels | foxglove.RawImage | ``mono8``, landmark label per pixel (the masks' footprint) |
| /perception/detections | foxglove.RawImage | ``mono8``, detection per pixel (1-based, /perception's labels) |
| /camera/calibration | foxglove.CameraCalibration | intrinsics (``plumb_bob`` for RealSense brown_conrady) |
| /camera/pose | foxglove.PoseInFrame | vehicle pose (NED, frame ``ned``) the frame was mapped with |
| /tf | foxglove.FrameTransforms | world (ENU) -> base_link (FLU) -> camera_color_optical; world -> ned |
| /vehicle/location | foxglove.LocationFix | WGS-84 position (the Map panel; the flight geo-referenced) |
| /stmr/scene | foxglove.SceneUpdate | the STMR window the planner saw, one cube per landmark cell |
| /log | foxglove.Log | flight events, and every warning and error the app logged |
| /mission, /camera/frame, /camera/mount, /stmr, /perception | flight_app.* (JSON) | what replay needs |
| /vehicle/telemetry, /planner/reply, /actions | flight_app.* (JSON) | decisions |
| /safety/decision, /setpoints, /failsafe, /mission/* | flight_app.* (JSON) | decisions |

Writing never blocks the flight: ``record_*`` put into a bounded queue and return at once; a full
queue drops the item and counts it (per topic, reported at the end). Encoding and writing happen in
the recorder's thread. When free disk space falls below ``min_free_disk_mb``, images stop (counted)
and decisions continue; ``camera_every_n`` keeps the images of every n-th frame only and
``depth_every_n`` the depth of every n-th of those (the size knobs: depth is nearly all of a file;
replay rebuilds the map exactly only with every frame's depth). Chunks are small and written
straight to the file descriptor, so a file cut short by a crash is readable up to its last complete
chunk.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.message import Message as ProtoMessage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from flight_app.clock import Clock, RealClock
from flight_app.config import drop_none
from flight_app.logs import get_logger, redact, set_log_sink
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.mapping.stmr import cell_center_ned
from flight_app.recording.schemas import SCHEMAS
from flight_app.sources.frames import depth_to_mm

log = get_logger("recorder")

IMAGE_TOPICS = ("/camera/color", "/camera/depth", "/perception/labels", "/perception/detections")
#: 1-sigma horizontal, vertical position error (m) by MAVLink GPS fix type, for LocationFix's
#: covariance (APPROXIMATED): typical receiver figures, not the vehicle's own estimate (the telemetry
#: carries none). No fix (0, 1): covariance UNKNOWN.
_GPS_SIGMA_M = {2: (10.0, 50.0), 3: (2.5, 5.0), 4: (1.0, 2.0), 5: (0.5, 1.0), 6: (0.02, 0.05)}
_STOP = object()


#: Foxglove's distortion model names for librealsense's: Brown-Conrady with (k1, k2, p1, p2, k3) is
#: OpenCV's / ROS's plumb_bob; "none" is plumb_bob with zeros. The exact name stays in /camera/frame.
FOXGLOVE_DISTORTION = {"none": "plumb_bob", "brown_conrady": "plumb_bob", "inverse_brown_conrady": "plumb_bob"}
#: Landmark colours of the 3-D scene (RGBA 0..1), by label id.
_SCENE_COLOURS = ((0.12, 0.47, 0.71), (0.58, 0.40, 0.74), (1.0, 0.5, 0.05), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76))
#: NED -> ENU (Foxglove's world is z-up) and body FRD -> FLU.
_R_ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_R_FRD_FROM_FLU = np.diag([1.0, -1.0, -1.0])


def _transform(parent: str, child: str, ns: int, xyz: Any, r_parent_from_child: npt.NDArray[np.float64]) -> Any:
    t = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    t.timestamp.FromNanoseconds(ns)
    t.translation.x, t.translation.y, t.translation.z = (float(v) for v in xyz)
    q = _quaternion(r_parent_from_child)
    t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z = q
    return t


class _Sink:
    """Unbuffered file for the MCAP writer: every chunk reaches the OS as soon as it is complete."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        return None

    def close(self) -> None:
        os.close(self._fd)


@dataclass
class RecorderReport:
    path: str
    messages: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    disk_low_dropped: int = 0
    bytes: int = 0


class FlightRecorder:
    """``with FlightRecorder(path) as rec: rec.record_frame(...); rec.record(topic, t_s, payload)``."""

    def __init__(
        self,
        path: Path | str,
        *,
        image_format: str = "jpeg",
        jpeg_quality: int = 90,
        queue_size: int = 256,
        min_free_disk_mb: int = 500,
        chunk_size: int = 256 * 1024,
        camera_every_n: int = 1,
        depth_every_n: int = 1,
        clock: Clock | None = None,
    ) -> None:
        self.path = Path(path)
        self.clock = clock or RealClock()  # what the app stamps its messages with
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self.min_free_disk_mb = min_free_disk_mb
        self.camera_every_n = max(1, camera_every_n)
        self.depth_every_n = max(1, depth_every_n)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._dropped: Counter[str] = Counter()
        self._disk_low = 0
        self._written = 0
        self._chunk_size = chunk_size
        self._epoch_offset = time.time() - self.clock.monotonic()
        self._thread: threading.Thread | None = None
        self._channels: dict[str, int] = {}
        self._last_disk_check = 0.0
        self._disk_ok = True
        self._frames = 0
        self._camera_tf: Any = None  # base_link -> camera_color_optical, once the mount is known
        self.report: RecorderReport | None = None

    # ------------------------------------------------------------------ producer side (any thread)
    def _put(self, topic: str, item: tuple[Any, ...]) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._dropped[topic] += 1

    def record(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        """A JSON message on ``topic`` at host monotonic time ``t_s`` (non-blocking)."""
        self._put(topic, ("json", topic, t_s, payload))

    def record_frame(
        self,
        seq: int,
        t_s: float,
        rgb: npt.NDArray[np.uint8],
        depth_m: npt.NDArray[np.floating],
        intrinsics: Intrinsics,
        pose: Pose | None,
        labels: npt.NDArray[np.integer] | None = None,
        detections: npt.NDArray[np.integer] | None = None,
    ) -> None:
        """One camera frame with what it was mapped with (non-blocking; encoding happens later):
        the label and the detection index (1-based into /perception's ``detection_labels``) of
        each pixel."""
        self._put("/camera/color", ("frame", seq, t_s, rgb, depth_m, intrinsics, pose, labels, detections))

    def record_mount(self, t_s: float, mount: CameraMount) -> None:
        self.record(
            "/camera/mount",
            t_s,
            {
                "offset_frd_m": list(mount.offset_frd_m),
                "yaw_deg": mount.yaw_deg,
                "pitch_deg": mount.pitch_deg,
                "roll_deg": mount.roll_deg,
            },
        )

    def record_log(self, t_s: float, level: str, message: str, name: str = "flight-app") -> None:
        levels = {"debug": 1, "info": 2, "warning": 3, "error": 4, "critical": 5}
        self._put("/log", ("log", t_s, levels.get(level, 2), message, name))

    def _from_logging(self, level: str, message: str, name: str) -> None:
        """The log sink: warnings and errors the app logs go to /log too."""
        self.record_log(self.clock.monotonic(), level, message, name)

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> FlightRecorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._sink = _Sink(self.path)
        self._writer = Writer(self._sink, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
        self._writer.start(profile="", library="flight-app")
        self._writer.add_metadata("flight_app", {"epoch_minus_monotonic_s": repr(self._epoch_offset)})
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        set_log_sink(self._from_logging)

    def stop(self) -> RecorderReport:
        set_log_sink(None)
        if self._thread is not None:
            self._queue.put(_STOP)  # blocks only until the writer has room: the flight is over
            self._thread.join()
            self._thread = None
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._sink.close()
            self.report = RecorderReport(
                str(self.path), self._written, dict(self._dropped), self._disk_low, self.path.stat().st_size
            )
            if self._dropped or self._disk_low:
                log.warning("recorder.dropped", dropped=dict(self._dropped), disk_low=self._disk_low)
        assert self.report is not None
        return self.report

    # ------------------------------------------------------------------ writer thread
    def _channel(self, topic: str, proto: type[ProtoMessage] | None = None) -> int:
        if topic not in self._channels:
            if proto is not None:  # Foxglove's published schema, as a protobuf FileDescriptorSet
                fds = build_file_descriptor_set(proto).SerializeToString()
                sid = self._writer.register_schema(name=proto.DESCRIPTOR.full_name, encoding="protobuf", data=fds)
                cid = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            else:
                name, schema = SCHEMAS.get(topic, (f"flight_app{topic.replace('/', '.')}", {"type": "object"}))
                if topic not in SCHEMAS:
                    log.warning("recorder.topic_without_schema", topic=topic)
                data = json.dumps(schema).encode()
                sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
                cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return self._channels[topic]

    def _ns(self, t_s: float) -> int:
        return int((t_s + self._epoch_offset) * 1e9)

    def _write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        ns = self._ns(t_s)
        # A secret echoed by an LLM never reaches the file; a missing value is left out, not null
        # (the viewers' JSON-Schema parser takes one type per property).
        payload = drop_none(redact(payload))
        self._writer.add_message(self._channel(topic), log_time=ns, data=json.dumps(payload).encode(), publish_time=ns)
        self._written += 1
        if topic == "/vehicle/telemetry":
            self._vehicle(t_s, payload)
        elif topic == "/camera/mount":
            self._mount(payload)
        elif topic == "/stmr":
            self._scene(t_s, payload)

    def _write_proto(self, topic: str, t_s: float, msg: ProtoMessage) -> None:
        ns = self._ns(t_s)
        self._writer.add_message(
            self._channel(topic, type(msg)), log_time=ns, data=msg.SerializeToString(), publish_time=ns
        )
        self._written += 1

    def _mount(self, p: dict[str, Any]) -> None:
        mount = CameraMount(tuple(p["offset_frd_m"]), p["yaw_deg"], p["pitch_deg"], p["roll_deg"])
        r_flu_from_optical = _R_FRD_FROM_FLU.T @ mount.r_body_from_optical()
        offset_flu = _R_FRD_FROM_FLU.T @ np.asarray(mount.offset_frd_m, float)
        self._camera_tf = (offset_flu, r_flu_from_optical)

    def _vehicle(self, t_s: float, p: dict[str, Any]) -> None:
        """/tf (world ENU -> base_link FLU -> camera; world -> ned) and /vehicle/location."""
        ns = self._ns(t_s)
        tfs = FrameTransforms()
        tfs.transforms.append(_transform("world", "ned", ns, (0.0, 0.0, 0.0), _R_ENU_FROM_NED))
        if p.get("position_ned_m") and p.get("attitude_q_wxyz"):
            n, e, d = p["position_ned_m"]
            r_ned_from_frd = Pose.from_quaternion((n, e, d), p["attitude_q_wxyz"]).r_ned_from_body
            r = _R_ENU_FROM_NED @ r_ned_from_frd @ _R_FRD_FROM_FLU
            tfs.transforms.append(_transform("world", "base_link", ns, (e, n, -d), r))
            if self._camera_tf is not None:
                offset, r_cam = self._camera_tf
                tfs.transforms.append(_transform("base_link", "camera_color_optical", ns, offset, r_cam))
        self._write_proto("/tf", t_s, tfs)
        if p.get("global_latlon_alt"):
            lat, lon, alt = p["global_latlon_alt"]
            fix = LocationFix(frame_id="base_link", latitude=lat, longitude=lon, altitude=alt)
            fix.timestamp.FromNanoseconds(ns)
            sigma = _GPS_SIGMA_M.get(int(p.get("gps_fix_type", 0)))
            if sigma is None:
                fix.position_covariance.extend([0.0] * 9)
                fix.position_covariance_type = LocationFix.PositionCovarianceType.UNKNOWN
            else:
                h, v = sigma[0] ** 2, sigma[1] ** 2
                fix.position_covariance.extend([h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0, v])
                fix.position_covariance_type = LocationFix.PositionCovarianceType.APPROXIMATED
            self._write_proto("/vehicle/location", t_s, fix)

    def _scene(self, t_s: float, p: dict[str, Any]) -> None:
        """The STMR window as cubes in the world frame: one per landmark cell, coloured by label;
        faint where the landmark is not yet confirmed."""
        matrix = stmr_matrix(p)
        if matrix is None:
            return
        tentative = stmr_matrix(p, "tentative")
        entity = SceneEntity(frame_id="world", id="stmr", frame_locked=False)
        entity.timestamp.FromNanoseconds(self._ns(t_s))
        entity.lifetime.SetInParent()  # zero: shown until the next window (same id) replaces it
        altitude = -float(p["center_ned"][2])
        cells = [(r, c, int(matrix[r, c]), 0.35) for r, c in np.argwhere(matrix > 0).tolist()]
        if tentative is not None:
            cells += [
                (r, c, int(tentative[r, c]), 0.12) for r, c in np.argwhere((tentative > 0) & (matrix <= 0)).tolist()
            ]
        for r, c, label, alpha in cells:
            n, e = cell_center_ned(p["center_ned"], p["heading_deg"], p["cells"], p["cell_m"], p["orientation"], r, c)
            cube = CubePrimitive()
            cube.pose.position.x, cube.pose.position.y, cube.pose.position.z = e, n, altitude / 2
            cube.pose.orientation.w = 1.0
            cube.size.x = cube.size.y = float(p["cell_m"]) * 0.9
            cube.size.z = max(altitude, 0.5)
            red, green, blue = _SCENE_COLOURS[(label - 1) % len(_SCENE_COLOURS)]
            cube.color.CopyFrom(Color(r=red, g=green, b=blue, a=alpha))
            entity.cubes.append(cube)
        update = SceneUpdate()
        update.entities.append(entity)
        self._write_proto("/stmr/scene", t_s, update)

    def _disk_low_now(self) -> bool:
        now = time.monotonic()
        if now - self._last_disk_check > 1.0:
            self._last_disk_check = now
            self._disk_ok = shutil.disk_usage(self.path.parent).free / 1e6 >= self.min_free_disk_mb
        return not self._disk_ok

    def _compressed(self, topic: str, t_s: float, rgb: np.ndarray, frame_id: str) -> None:
        fmt = self.image_format
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if fmt == "jpeg" else []
        ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", bgr, params)
        if not ok:
            raise ValueError(f"cannot encode {topic}")
        msg = CompressedImage(frame_id=frame_id, data=buf.tobytes(), format=fmt)
        msg.timestamp.FromNanoseconds(self._ns(t_s))
        self._write_proto(topic, t_s, msg)

    def _raw(self, topic: str, t_s: float, img: np.ndarray, encoding: str, frame_id: str) -> None:
        """16UC1 (little-endian millimetres) or mono8, as Foxglove's image panel expects them."""
        img = np.ascontiguousarray(img, "<u2" if encoding == "16UC1" else np.uint8)
        h, w = img.shape
        msg = RawImage(frame_id=frame_id, width=w, height=h, encoding=encoding, step=w * img.itemsize)
        msg.data = img.tobytes()
        msg.timestamp.FromNanoseconds(self._ns(t_s))
        self._write_proto(topic, t_s, msg)

    def _frame(
        self,
        seq: int,
        t_s: float,
        rgb: Any,
        depth_m: Any,
        intr: Intrinsics,
        pose: Pose | None,
        labels: Any,
        detections: Any,
    ) -> None:
        frame: dict[str, Any] = {
            "seq": seq,
            "t_s": t_s,
            "width": intr.width,
            "height": intr.height,
            "has_pose": pose is not None,
        }
        frame.update(distortion_model=intr.model, distortion_coeffs=list(intr.coeffs))
        self._write("/camera/frame", t_s, frame)
        fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
        cal = CameraCalibration(
            frame_id="camera_color_optical",
            width=intr.width,
            height=intr.height,
            distortion_model=FOXGLOVE_DISTORTION.get(intr.model, intr.model),
            D=list(intr.coeffs) if any(intr.coeffs) else [0.0] * 5,
            K=[fx, 0, cx, 0, fy, cy, 0, 0, 1],
            R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
            P=[fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0],
        )
        cal.timestamp.FromNanoseconds(self._ns(t_s))
        self._write_proto("/camera/calibration", t_s, cal)
        if pose is not None:
            q = _quaternion(pose.r_ned_from_body)
            msg = PoseInFrame(frame_id="ned")
            msg.timestamp.FromNanoseconds(self._ns(t_s))
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = pose.position_ned_m
            msg.pose.orientation.w, msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z = q
            self._write_proto("/camera/pose", t_s, msg)
        self._frames += 1
        if (self._frames - 1) % self.camera_every_n:
            return
        if self._disk_low_now():
            self._disk_low += 3
            return
        self._compressed("/camera/color", t_s, rgb, "camera_color_optical")
        if ((self._frames - 1) // self.camera_every_n) % self.depth_every_n == 0:  # every n-th imaged frame
            self._raw("/camera/depth", t_s, depth_to_mm(depth_m), "16UC1", "camera_color_optical")
        if labels is not None:
            self._raw("/perception/labels", t_s, np.asarray(labels, np.uint8), "mono8", "camera_color_optical")
        if detections is not None:
            self._raw("/perception/detections", t_s, np.asarray(detections, np.uint8), "mono8", "camera_color_optical")

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                kind = item[0]
                if kind == "json":
                    self._write(item[1], item[2], item[3])
                elif kind == "frame":
                    self._frame(*item[1:])
                elif kind == "log":
                    _, t_s, level, message, name = item
                    msg = Log(level=level, message=redact(message), name=name)
                    msg.timestamp.FromNanoseconds(self._ns(t_s))
                    self._write_proto("/log", t_s, msg)
            except Exception as exc:  # a bad item must not stop the recorder
                self._dropped[f"error:{type(exc).__name__}"] += 1
                log.error("recorder.write_failed", error=repr(exc))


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
        "matrix_rows": [" ".join(str(int(v)) for v in row) for row in s.matrix],
        "tentative_rows": [" ".join(str(int(v)) for v in row) for row in s.tentative],
        "text": s.text,
        "legend": {str(k): v for k, v in s.legend.items()},
    }


def stmr_matrix(payload: dict[str, Any], key: str = "matrix") -> npt.NDArray[np.int32] | None:
    """A /stmr message's label matrix (``key`` "matrix") or its unconfirmed landmarks' ("tentative"):
    ``<key>_rows`` (one string a row), or the ``matrix`` array of arrays that older recordings hold;
    None where the message has none (a recording from before the tentative matrix)."""
    if f"{key}_rows" in payload:
        rows = [[int(v) for v in row.split()] for row in payload[f"{key}_rows"]]
        return np.asarray(rows, np.int32).reshape(len(rows), -1)
    return np.asarray(payload[key], np.int32) if key in payload else None


def _quaternion(r: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (w, x, y, z)."""
    tr = float(np.trace(r))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        return (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[0] = (r[k, j] - r[j, k]) / s
    q[1 + i] = 0.25 * s
    q[1 + j] = (r[j, i] + r[i, j]) / s
    q[1 + k] = (r[k, i] + r[i, k]) / s
    return (q[0], q[1], q[2], q[3])

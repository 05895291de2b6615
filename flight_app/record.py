"""The flight recorder (one MCAP file per flight) and its reader. The only module that imports mcap.

Channels (JSON message encoding; the images, poses, calibration and logs use Foxglove's schemas so
the file opens in Foxglove as it is; the others are documented in ``docs/recording.md``):

| topic | schema | content |
|---|---|---|
| /camera/color | foxglove.CompressedImage | JPEG or PNG (config) |
| /camera/depth | foxglove.CompressedImage | 16-bit PNG, millimetres (lossless) |
| /perception/labels | foxglove.CompressedImage | 8-bit PNG, landmark label per pixel (the masks' footprint) |
| /camera/calibration | foxglove.CameraCalibration | intrinsics |
| /camera/pose | foxglove.PoseInFrame | vehicle pose (NED) the frame was mapped with |
| /log | foxglove.Log | log records |
| /camera/frame, /camera/mount, /mission, /stmr | flight_app.* (JSON) | what replay needs |
| /vehicle/telemetry, /planner/prompt, /planner/reply, /actions | flight_app.* (JSON) | decisions |
| /safety/decision, /setpoints, /failsafe | flight_app.* (JSON) | decisions |

Writing never blocks the flight: ``record_*`` put into a bounded queue and return at once; a full
queue drops the item and counts it (per topic, reported at the end). Encoding and writing happen in
the recorder's thread. When free disk space falls below ``min_free_disk_mb``, images stop (counted)
and decisions continue. Chunks are small and written straight to the file descriptor, so a file cut
short by a crash is readable up to its last complete chunk.
"""

from __future__ import annotations

import base64
import json
import os
import queue
import shutil
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from flight_app.logs import get_logger, redact
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.sources.frames import depth_to_mm

log = get_logger("recorder")

IMAGE_TOPICS = ("/camera/color", "/camera/depth", "/perception/labels")
_STOP = object()


def _stamp(t_epoch_s: float) -> dict[str, int]:
    sec = int(t_epoch_s)
    return {"sec": sec, "nsec": round((t_epoch_s - sec) * 1e9) % 1_000_000_000}


_TIME_SCHEMA = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
_CALIBRATION_SCHEMA = {
    "title": "foxglove.CameraCalibration",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "frame_id": {"type": "string"},
        "width": {"type": "integer"},
        "height": {"type": "integer"},
        "distortion_model": {"type": "string"},
        "D": {"type": "array", "items": {"type": "number"}},
        "K": {"type": "array", "items": {"type": "number"}},
        "R": {"type": "array", "items": {"type": "number"}},
        "P": {"type": "array", "items": {"type": "number"}},
    },
}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_POSE_SCHEMA = {
    "title": "foxglove.PoseInFrame",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "frame_id": {"type": "string"},
        "pose": {
            "type": "object",
            "properties": {
                "position": _VEC,
                "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}},
            },
        },
    },
}
_LOG_SCHEMA = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}
_FOXGLOVE = {
    "/camera/color": ("foxglove.CompressedImage", _IMAGE_SCHEMA),
    "/camera/depth": ("foxglove.CompressedImage", _IMAGE_SCHEMA),
    "/perception/labels": ("foxglove.CompressedImage", _IMAGE_SCHEMA),
    "/camera/calibration": ("foxglove.CameraCalibration", _CALIBRATION_SCHEMA),
    "/camera/pose": ("foxglove.PoseInFrame", _POSE_SCHEMA),
    "/log": ("foxglove.Log", _LOG_SCHEMA),
}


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
    ) -> None:
        self.path = Path(path)
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self.min_free_disk_mb = min_free_disk_mb
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._dropped: Counter[str] = Counter()
        self._disk_low = 0
        self._written = 0
        self._chunk_size = chunk_size
        self._epoch_offset = time.time() - time.monotonic()
        self._thread: threading.Thread | None = None
        self._channels: dict[str, int] = {}
        self._last_disk_check = 0.0
        self._disk_ok = True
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
    ) -> None:
        """One camera frame with what it was mapped with (non-blocking; encoding happens later)."""
        self._put("/camera/color", ("frame", seq, t_s, rgb, depth_m, intrinsics, pose, labels))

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

    def stop(self) -> RecorderReport:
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
    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            name, schema = _FOXGLOVE.get(topic, (f"flight_app{topic.replace('/', '.')}", {"type": "object"}))
            sid = self._writer.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        return self._channels[topic]

    def _write(self, topic: str, t_s: float, payload: dict[str, Any]) -> None:
        ns = int((t_s + self._epoch_offset) * 1e9)
        data = json.dumps(redact(payload)).encode()  # a secret echoed by an LLM never reaches the file
        self._writer.add_message(self._channel(topic), log_time=ns, data=data, publish_time=ns)
        self._written += 1

    def _disk_low_now(self) -> bool:
        now = time.monotonic()
        if now - self._last_disk_check > 1.0:
            self._last_disk_check = now
            self._disk_ok = shutil.disk_usage(self.path.parent).free / 1e6 >= self.min_free_disk_mb
        return not self._disk_ok

    def _image(self, topic: str, t_s: float, img: np.ndarray, fmt: str, frame_id: str) -> None:
        if fmt == "jpeg":
            ok, buf = cv2.imencode(
                ".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            )
        elif img.ndim == 3:
            ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        else:
            ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise ValueError(f"cannot encode {topic}")
        payload = {
            "timestamp": _stamp(t_s + self._epoch_offset),
            "frame_id": frame_id,
            "data": base64.b64encode(buf.tobytes()).decode(),
            "format": fmt,
        }
        self._write(topic, t_s, payload)

    def _frame(
        self, seq: int, t_s: float, rgb: Any, depth_m: Any, intr: Intrinsics, pose: Pose | None, labels: Any
    ) -> None:
        self._write(
            "/camera/frame",
            t_s,
            {"seq": seq, "t_s": t_s, "width": intr.width, "height": intr.height, "has_pose": pose is not None},
        )
        fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
        self._write(
            "/camera/calibration",
            t_s,
            {
                "timestamp": _stamp(t_s + self._epoch_offset),
                "frame_id": "camera_color_optical",
                "width": intr.width,
                "height": intr.height,
                "distortion_model": intr.model,
                "D": list(intr.coeffs),
                "K": [fx, 0, cx, 0, fy, cy, 0, 0, 1],
                "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                "P": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0],
            },
        )
        if pose is not None:
            q = _quaternion(pose.r_ned_from_body)
            n, e, d = pose.position_ned_m
            self._write(
                "/camera/pose",
                t_s,
                {
                    "timestamp": _stamp(t_s + self._epoch_offset),
                    "frame_id": "ned",
                    "pose": {
                        "position": {"x": n, "y": e, "z": d},
                        "orientation": {"w": q[0], "x": q[1], "y": q[2], "z": q[3]},
                    },
                    "seq": seq,
                },
            )
        if self._disk_low_now():
            self._disk_low += 3
            return
        self._image("/camera/color", t_s, rgb, self.image_format, "camera_color_optical")
        self._image("/camera/depth", t_s, depth_to_mm(depth_m), "png", "camera_color_optical")
        if labels is not None:
            self._image("/perception/labels", t_s, np.asarray(labels, np.uint8), "png", "camera_color_optical")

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
                    self._write(
                        "/log",
                        t_s,
                        {
                            "timestamp": _stamp(t_s + self._epoch_offset),
                            "level": level,
                            "message": message,
                            "name": name,
                            "file": "",
                            "line": 0,
                        },
                    )
            except Exception as exc:  # a bad item must not stop the recorder
                self._dropped[f"error:{type(exc).__name__}"] += 1
                log.error("recorder.write_failed", error=repr(exc))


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


# ---------------------------------------------------------------------- reading
class RecordingError(Exception):
    """A recording that could not be read to its end; ``offset`` is where reading stopped."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(f"{message} (at byte offset {offset})")
        self.offset = offset


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time_ns: int
    data: dict[str, Any]
    offset: int = 0  # about where in the file (bytes) the message was read


def read_messages(path: Path | str, errors: list[RecordingError] | None = None) -> Iterator[RecordedMessage]:
    """Every message in file order. A message whose payload is not a JSON object is skipped and
    reported (channel and offset); a corrupt or truncated file yields everything before the damage.
    Damage is appended to ``errors`` (or raised at the end when ``errors`` is None)."""
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    found: list[RecordingError] = []
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=256 * 2**20)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    try:
                        data = json.loads(record.data)
                        if not isinstance(data, dict):
                            raise ValueError(f"payload is a JSON {type(data).__name__}, not an object")
                    except (ValueError, RecursionError) as exc:  # one bad payload: skip it, read on
                        found.append(RecordingError(f"{ch.topic}: {type(exc).__name__}: {exc}", f.tell()))
                        continue
                    yield RecordedMessage(ch.topic, record.log_time, data, f.tell())
        except Exception as exc:  # the framing itself is damaged: report where, keep what was read
            found.append(RecordingError(f"{Path(path).name}: {type(exc).__name__}: {exc}", f.tell()))
    if errors is not None:
        errors.extend(found)
    elif found:
        raise found[0]


def decode_image(payload: dict[str, Any]) -> np.ndarray:
    """A foxglove.CompressedImage payload -> numpy (RGB uint8 for colour, raw for PNG gray / 16-bit)."""
    buf = np.frombuffer(base64.b64decode(payload["data"]), np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("undecodable image")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img

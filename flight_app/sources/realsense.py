"""Intel RealSense (D435i) live and playback sources. The only module that imports pyrealsense2.

* Live: depth (z16) + colour (rgb8) at the configured resolution and rate, depth aligned to colour,
  depth units -> metres (float32), intrinsics from the colour stream profile, optional spatial /
  temporal / hole-filling filters, hardware timestamps mapped to the host monotonic clock,
  ``wait_for_frames`` with a deadline in a worker thread, and recovery from a USB disconnect
  (bounded re-init attempts, each logged; meanwhile ``read`` raises SourceTimeout, which the
  monitor sees as "camera stale").
* Probe (the pre-flight check): the device found (serial, firmware, USB), one aligned frame pair
  read at the configured resolution and rate, judged against the config by ``judge_camera``.
* Playback: recordings made with realsense-viewer or ``rs.recorder`` (.db3 with librealsense 2.59,
  older .bag where the library still reads it), as fast as possible or in real time. A frame's
  ``t_s`` is then the recording's clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyrealsense2 as rs

from flight_app.config import CameraConfig
from flight_app.logs import get_logger
from flight_app.mapping.geometry import Intrinsics
from flight_app.sources.frames import EndOfStream, Frame, SourceTimeout

log = get_logger("camera")

_MODELS = {
    rs.distortion.none: "none",
    rs.distortion.brown_conrady: "brown_conrady",
    rs.distortion.inverse_brown_conrady: "inverse_brown_conrady",
}


class ClockMapper:
    """Device timestamps (ms) -> host monotonic seconds. The offset is the smallest seen
    ``arrival - device`` (the least-delayed frame), so transport jitter does not leak into poses."""

    def __init__(self) -> None:
        self.offset_s: float | None = None

    def to_host(self, device_ms: float, arrival_s: float) -> float:
        offset = arrival_s - device_ms / 1000.0
        if self.offset_s is None or offset < self.offset_s:
            self.offset_s = offset
        return device_ms / 1000.0 + self.offset_s


def intrinsics_from(profile: Any) -> Intrinsics:
    i = profile.as_video_stream_profile().get_intrinsics()
    model = _MODELS.get(i.model)
    if model is None:
        raise ValueError(f"RealSense distortion model {i.model} is not supported (expected none / Brown-Conrady)")
    return Intrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy, model, tuple(float(c) for c in i.coeffs))  # type: ignore[arg-type]


def _pair(frames: Any, depth_scale: float) -> tuple[np.ndarray, np.ndarray, Any, Any] | None:
    depth = frames.get_depth_frame()
    color = frames.get_color_frame()
    if not depth or not color:
        return None
    depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(depth_scale)
    rgb = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)
    return rgb, depth_m, depth, color


class _Base:
    def __init__(self) -> None:
        self._pipe: Any = None
        self._align = rs.align(rs.stream.color)
        self._filters: list[Any] = []
        self._scale = 0.001
        self._intr: Intrinsics | None = None
        self._needs_align = True
        self._seq = 0

    def _start(self, cfg: Any) -> Any:
        self._pipe = rs.pipeline()
        profile = self._pipe.start(cfg)
        self._scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        color, depth = profile.get_stream(rs.stream.color), profile.get_stream(rs.stream.depth)
        self._intr = intrinsics_from(color)
        ext = depth.get_extrinsics_to(color)
        same_view = (
            intrinsics_from(depth) == self._intr
            and np.allclose(ext.rotation, np.eye(3).ravel())
            and np.allclose(ext.translation, 0.0)
        )
        self._needs_align = not same_view  # a D435's depth and colour imagers differ: align then
        return profile

    def _process(self, frames: Any) -> Any:
        for f in self._filters:
            frames = f.process(frames).as_frameset()
        return self._align.process(frames) if self._needs_align else frames

    def _stop(self) -> None:
        if self._pipe is not None:
            with contextlib.suppress(RuntimeError):  # already stopped (e.g. unplugged)
                self._pipe.stop()
            self._pipe = None


class RealSenseCamera(_Base):
    """A live camera. ``async with RealSenseCamera(cfg) as cam: frame = await cam.read()``."""

    def __init__(self, cfg: CameraConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self._clock = ClockMapper()
        self._failures = 0
        if cfg.spatial_filter:
            self._filters.append(rs.spatial_filter())
        if cfg.temporal_filter:
            self._filters.append(rs.temporal_filter())
        if cfg.hole_filling:
            self._filters.append(rs.hole_filling_filter())

    def _config(self) -> Any:
        c = rs.config()
        if self.cfg.serial:
            c.enable_device(self.cfg.serial)
        c.enable_stream(rs.stream.depth, self.cfg.width_px, self.cfg.height_px, rs.format.z16, self.cfg.fps)
        c.enable_stream(rs.stream.color, self.cfg.width_px, self.cfg.height_px, rs.format.rgb8, self.cfg.fps)
        return c

    async def __aenter__(self) -> RealSenseCamera:
        await asyncio.to_thread(self._start, self._config())
        log.info("camera.started", serial=self.cfg.serial, intrinsics=str(self._intr), depth_scale=self._scale)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.to_thread(self._stop)

    def _read_blocking(self) -> Frame:
        if self._pipe is None:
            self._reinit()
        try:
            frames = self._pipe.wait_for_frames(int(self.cfg.frame_timeout_s * 1000))
        except RuntimeError as exc:
            self._failures += 1
            log.warning("camera.no_frame", error=str(exc), failures=self._failures)
            if self._failures >= 3:
                self._stop()  # probably unplugged: re-initialise on the next read
            raise SourceTimeout(str(exc)) from None
        self._failures = 0
        arrival = time.monotonic()
        pair = _pair(self._process(frames), self._scale)
        if pair is None:
            raise SourceTimeout("incomplete frameset")
        rgb, depth_m, depth, _ = pair
        self._seq += 1
        assert self._intr is not None
        return Frame(self._seq, self._clock.to_host(depth.get_timestamp(), arrival), rgb, depth_m, self._intr)

    def _reinit(self) -> None:
        for attempt in range(1, self.cfg.reconnect_attempts + 1):
            try:
                self._start(self._config())
                log.warning("camera.reconnected", attempt=attempt)
                return
            except RuntimeError as exc:
                log.error("camera.reconnect_failed", attempt=attempt, error=str(exc))
                time.sleep(min(2.0, 0.2 * attempt))
        raise SourceTimeout(f"camera did not come back after {self.cfg.reconnect_attempts} attempts")

    async def read(self) -> Frame:
        return await asyncio.to_thread(self._read_blocking)


@dataclass
class CameraProbe:
    """What the pre-flight probe found. ``error``: why it could not read a frame (None when it did)."""

    serials: list[str] = field(default_factory=list)  # every RealSense connected
    name: str = ""
    serial: str = ""
    firmware: str = ""
    usb: str = ""  # "3.2", "2.1", ... (a D435 on USB 2 cannot stream 640 x 480 depth + colour at 30 fps)
    stream: tuple[int, int, int] | None = None  # colour width, height, fps as started
    frame_shape: tuple[int, ...] | None = None  # the aligned colour frame read
    valid_depth_fraction: float = 0.0
    error: str | None = None


def probe_camera(cfg: CameraConfig) -> CameraProbe:
    """Open the configured RealSense, read one aligned frame pair, stop (blocking: run it in a thread)."""
    out = CameraProbe()
    try:
        devices = list(rs.context().query_devices())
    except RuntimeError as exc:
        out.error = f"librealsense cannot list devices: {exc}"
        return out
    out.serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
    if not devices:
        out.error = "no RealSense connected (check the USB cable and the udev rules)"
        return out
    chosen = next((d for d in devices if d.get_info(rs.camera_info.serial_number) == cfg.serial), None)
    if cfg.serial is None:
        chosen = devices[0]
    if chosen is None:
        out.error = f"serial {cfg.serial} not connected (found {', '.join(out.serials)})"
        return out

    def info(key: Any) -> str:
        return str(chosen.get_info(key)) if chosen.supports(key) else ""

    out.name, out.serial = info(rs.camera_info.name), info(rs.camera_info.serial_number)
    out.firmware, out.usb = info(rs.camera_info.firmware_version), info(rs.camera_info.usb_type_descriptor)
    camera = RealSenseCamera(cfg.model_copy(update={"serial": out.serial}))
    try:
        profile = camera._start(camera._config())
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        out.stream = (int(color.width()), int(color.height()), int(color.fps()))
        frames = camera._pipe.wait_for_frames(int(cfg.frame_timeout_s * 1000) + 2000)  # first frame: auto-exposure
        pair = _pair(camera._process(frames), camera._scale)
        if pair is None:
            out.error = "the first frameset lacks depth or colour"
        else:
            out.frame_shape = tuple(pair[0].shape)
            out.valid_depth_fraction = float(np.count_nonzero(pair[1] > 0) / max(1, pair[1].size))
    except RuntimeError as exc:
        out.error = f"cannot stream {cfg.width_px}x{cfg.height_px} at {cfg.fps} fps: {exc}"
    finally:
        camera._stop()
    return out


def judge_camera(cfg: CameraConfig, probe: CameraProbe) -> tuple[str, str]:
    """(PASS / WARN / FAIL, detail) for the pre-flight check: pure, tested without a camera."""
    if probe.error is not None:
        return "FAIL", probe.error
    who = f"{probe.name} {probe.serial}, firmware {probe.firmware or '?'}, USB {probe.usb or '?'}"
    want = (cfg.width_px, cfg.height_px, cfg.fps)
    if probe.stream != want:
        return "FAIL", f"{who}: streams {probe.stream}, config wants {want}"
    if probe.frame_shape is None or probe.frame_shape[:2] != (cfg.height_px, cfg.width_px):
        return "FAIL", f"{who}: the frame read is {probe.frame_shape}, not {cfg.height_px}x{cfg.width_px}"
    if cfg.min_firmware and _version(probe.firmware) < _version(cfg.min_firmware):
        return "FAIL", f"{who}: firmware older than {cfg.min_firmware}"
    if probe.valid_depth_fraction < 0.05:
        return "FAIL", f"{who}: {probe.valid_depth_fraction:.0%} valid depth (lens covered? emitter off?)"
    if probe.usb.startswith("2"):
        return "WARN", f"{who}: on USB 2 (frames drop at higher rates: use a USB 3 port and cable)"
    valid = f"{probe.valid_depth_fraction:.0%} valid depth"
    return "PASS", f"{who}: {cfg.width_px}x{cfg.height_px} @ {cfg.fps} fps, {valid}"


def _version(text: str) -> tuple[int, ...]:
    parts = []
    for piece in text.split("."):
        digits = "".join(ch for ch in piece if ch.isdigit())
        parts.append(int(digits) if digits else 0)
    return tuple(parts)


class RealSensePlayback(_Base):
    """Frames from a RealSense recording; EndOfStream at its end."""

    def __init__(self, path: Path | str, *, real_time: bool = False, timeout_s: float = 1.0) -> None:
        super().__init__()
        self.path = Path(path)
        self.real_time = real_time
        self.timeout_s = timeout_s
        self._depth: dict[float, np.ndarray] = {}
        self._color: dict[float, np.ndarray] = {}

    def _open(self) -> None:
        if not self.path.is_file():
            raise FileNotFoundError(f"no recording at {self.path}")
        c = rs.config()
        c.enable_device_from_file(str(self.path), repeat_playback=False)
        profile = self._start(c)
        profile.get_device().as_playback().set_real_time(self.real_time)

    async def __aenter__(self) -> RealSensePlayback:
        await asyncio.to_thread(self._open)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.to_thread(self._stop)

    def _read_blocking(self) -> Frame:
        assert self._intr is not None
        while True:
            ready = sorted(set(self._depth) & set(self._color))
            if ready:
                ts = ready[0]
                depth_m, rgb = self._depth.pop(ts), self._color.pop(ts)
                for pending in (self._depth, self._color):  # anything older never gets its partner
                    for old in [t for t in pending if t < ts]:
                        del pending[old]
                self._seq += 1
                return Frame(self._seq, ts / 1000.0, rgb, depth_m, self._intr)
            ok, frames = self._pipe.try_wait_for_frames(int(self.timeout_s * 1000))
            if not ok:
                raise EndOfStream(f"{self.path}: end of recording after {self._seq} frames")
            frames = self._process(frames)
            # The syncer may pair a depth frame with the previous colour frame, or deliver one
            # alone: collect each stream by timestamp and emit the pairs taken together.
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
            if depth and depth.get_timestamp() not in self._depth:
                self._depth[depth.get_timestamp()] = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(
                    self._scale
                )
            if color and color.get_timestamp() not in self._color:
                self._color[color.get_timestamp()] = np.array(
                    np.asanyarray(color.get_data()), dtype=np.uint8, copy=True
                )

    async def read(self) -> Frame:
        return await asyncio.to_thread(self._read_blocking)


def write_recording(
    path: Path | str, frames: list[tuple[np.ndarray, np.ndarray]], intr: Intrinsics, fps: int = 30, *, attempts: int = 3
) -> None:
    """Write (rgb uint8 HxWx3, depth uint16 HxW in mm) pairs to a RealSense recording (.db3) through
    a software device: the same file format realsense-viewer writes, made without a camera.

    The recorder attaches to the device asynchronously and, on a loaded machine, can miss the first
    frames pushed; the file is therefore read back (a .db3 is SQLite) and written again until it holds
    every frame of both streams. RuntimeError after ``attempts`` short files."""
    path = Path(path)
    for _ in range(attempts):
        path.unlink(missing_ok=True)
        _record_once(path, frames, intr, fps)
        held = _image_counts(path)
        if held and all(n == len(frames) for n in held.values()):
            return
    raise RuntimeError(f"{path}: the recorder kept {held} image messages of {len(frames)} per stream")


def _image_counts(path: Path) -> dict[str, int]:
    """Image messages per topic in a .db3 recording."""
    with contextlib.closing(sqlite3.connect(path)) as db:
        rows = db.execute(
            "SELECT t.name, COUNT(*) FROM messages m JOIN topics t ON t.id = m.topic_id"
            " WHERE t.name LIKE '%/image/data%' GROUP BY t.name"
        ).fetchall()
    return dict(rows)


def _record_once(path: Path, frames: list[tuple[np.ndarray, np.ndarray]], intr: Intrinsics, fps: int) -> None:
    w, h = intr.width, intr.height
    dev = rs.software_device()
    depth_s, color_s = dev.add_sensor("Depth"), dev.add_sensor("Color")

    def stream(kind: Any, uid: int, bpp: int, fmt: Any) -> Any:
        i = rs.intrinsics()
        i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = w, h, intr.fx, intr.fy, intr.cx, intr.cy
        i.model, i.coeffs = rs.distortion.none, [0.0] * 5
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt, vs.intrinsics = (
            kind, 0, uid, w, h, fps, bpp, fmt, i
        )  # fmt: skip
        return vs

    dp = depth_s.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16))
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    cp = color_s.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8))
    same_place = rs.extrinsics()
    same_place.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # the default is all zeros
    same_place.translation = [0.0, 0.0, 0.0]
    dp.register_extrinsics_to(cp, same_place)
    recorder = rs.recorder(str(path), dev)
    depth_s.open(dp)
    color_s.open(cp)
    depth_s.start(lambda _f: None)
    color_s.start(lambda _f: None)
    time.sleep(0.2)  # the recorder attaches asynchronously: frames pushed at once can be lost
    for k, (rgb, depth_mm) in enumerate(frames):
        for sensor, prof, arr, bpp in ((depth_s, dp, depth_mm, 2), (color_s, cp, rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = np.ascontiguousarray(arr), bpp, w * bpp
            f.timestamp, f.domain, f.frame_number = 1000.0 + k * 1000.0 / fps, rs.timestamp_domain.hardware_clock, k
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.05)  # let the recorder take each frame before the next
    time.sleep(0.2)
    depth_s.stop()
    color_s.stop()
    depth_s.close()
    color_s.close()
    del recorder

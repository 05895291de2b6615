"""RealSense playback of recordings made without a camera (software device + recorder), the
device-clock mapping, and the pre-flight probe's judgement (pure) and device lookup (a stand-in
librealsense context). Streaming from a live camera needs hardware and is not exercised here."""

import numpy as np
import pytest

from flight_app.config import CameraConfig
from flight_app.mapping.geometry import Intrinsics
from flight_app.sources.frames import EndOfStream
from flight_app.sources.realsense import (
    CameraProbe,
    ClockMapper,
    RealSensePlayback,
    _image_counts,
    judge_camera,
    probe_camera,
    write_recording,
)

INTR = Intrinsics(64, 48, 50.0, 51.0, 31.5, 23.5)


async def test_recording_plays_back_with_exact_pixels_and_intrinsics(tmp_path):
    path = tmp_path / "rec.db3"
    frames = []
    for k in range(8):
        rgb = np.full((48, 64, 3), 10 * k, np.uint8)
        rgb[0, 0] = (1, 2, 3)
        depth = (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) + 100 * k).astype(np.uint16)
        frames.append((rgb, depth))
    write_recording(path, frames, INTR)
    got = []
    async with RealSensePlayback(path) as cam:
        while True:
            try:
                got.append(await cam.read())
            except EndOfStream:
                break
    # write_recording has read the file back: it holds all 8 pairs. librealsense's non-real-time
    # playback can still skip a leading frame on a loaded machine; every frame that does come back
    # must be the recorded one, exactly, in order, and the last one must be there.
    assert len(got) >= 4
    for frame in got:
        k = round((frame.t_s - 1.0) * 30)  # recorded at 1000 ms + k / 30 s
        rgb, depth_mm = frames[k]
        np.testing.assert_array_equal(frame.rgb, rgb)
        np.testing.assert_array_equal(frame.depth_m, depth_mm.astype(np.float32) * np.float32(0.001))
        assert (frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx, frame.intrinsics.cy) == pytest.approx(
            (50.0, 51.0, 31.5, 23.5)
        )
        assert frame.intrinsics.model == "none" and frame.pose is None
    assert [f.seq for f in got] == list(range(1, len(got) + 1))
    assert [round((f.t_s - 1.0) * 30) for f in got] == list(range(8 - len(got), 8))  # in order, the end intact


async def test_missing_recording_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no recording"):
        async with RealSensePlayback(tmp_path / "none.db3"):
            pass


def test_clock_mapper_uses_the_least_delayed_frame():
    c = ClockMapper()
    assert c.to_host(1000.0, 50.020) == pytest.approx(50.020)  # first frame: offset 49.02
    assert c.to_host(1033.0, 50.060) == pytest.approx(50.053)  # arrived 7 ms late: old offset kept
    assert c.to_host(1066.0, 50.080) == pytest.approx(50.080)  # less delayed: offset tightens


# ------------------------------------------------------------------ the pre-flight probe

GOOD = CameraProbe(
    serials=["123"], name="Intel RealSense D435I", serial="123", firmware="5.16.0.1", usb="3.2",
    stream=(640, 480, 30), frame_shape=(480, 640, 3), valid_depth_fraction=0.8,
)  # fmt: skip


def test_judge_passes_a_camera_as_configured():
    status, detail = judge_camera(CameraConfig(source="realsense"), GOOD)
    assert status == "PASS" and "D435I 123, firmware 5.16.0.1, USB 3.2" in detail and "80% valid depth" in detail


@pytest.mark.parametrize(
    ("change", "cfg", "status", "words"),
    [
        ({"error": "no RealSense connected"}, {}, "FAIL", "no RealSense connected"),
        ({"stream": (640, 480, 15)}, {}, "FAIL", "streams (640, 480, 15), config wants (640, 480, 30)"),
        ({"frame_shape": (240, 320, 3)}, {}, "FAIL", "not 480x640"),
        ({"firmware": "5.12.7.100"}, {"min_firmware": "5.13.0.50"}, "FAIL", "older than 5.13.0.50"),
        ({"valid_depth_fraction": 0.01}, {}, "FAIL", "1% valid depth"),
        ({"usb": "2.1"}, {}, "WARN", "USB 2"),
    ],
)
def test_judge_fails_what_the_flight_would_trip_on(change, cfg, status, words):
    probe = CameraProbe(**{**GOOD.__dict__, **change})
    got, detail = judge_camera(CameraConfig(source="realsense", **cfg), probe)
    assert got == status and words in detail


class _FakeDevice:
    def __init__(self, serial):
        self.serial = serial

    def supports(self, key):
        return True

    def get_info(self, key):
        import pyrealsense2 as rs

        return {
            rs.camera_info.serial_number: self.serial,
            rs.camera_info.name: "Intel RealSense D435I",
            rs.camera_info.firmware_version: "5.16.0.1",
            rs.camera_info.usb_type_descriptor: "3.2",
        }[key]


class _FakeContext:
    devices: tuple = ()

    def query_devices(self):
        return list(self.devices)


def _with_devices(monkeypatch, *serials):
    import flight_app.sources.realsense as module

    ctx = type("Ctx", (_FakeContext,), {"devices": tuple(_FakeDevice(s) for s in serials)})
    monkeypatch.setattr(module.rs, "context", ctx)


def test_probe_without_a_camera_says_so(monkeypatch):
    _with_devices(monkeypatch)
    probe = probe_camera(CameraConfig(source="realsense"))
    assert probe.error.startswith("no RealSense connected") and judge_camera(CameraConfig(), probe)[0] == "FAIL"


def test_probe_of_a_serial_that_is_not_connected_names_the_ones_that_are(monkeypatch):
    _with_devices(monkeypatch, "111", "222")
    probe = probe_camera(CameraConfig(source="realsense", serial="999"))
    assert probe.error == "serial 999 not connected (found 111, 222)"


def test_a_written_recording_holds_every_frame_of_both_streams(tmp_path):
    path = tmp_path / "rec.db3"
    frames = [(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.uint16)) for _ in range(5)]
    write_recording(path, frames, INTR)
    counts = _image_counts(path)
    assert len(counts) == 2 and set(counts.values()) == {5}  # depth and colour, five each

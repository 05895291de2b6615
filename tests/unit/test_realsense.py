"""RealSense playback of recordings made without a camera (software device + recorder), and the
device-clock mapping. The live camera needs hardware and is not exercised here."""

import numpy as np
import pytest

from flight_app.mapping.geometry import Intrinsics
from flight_app.sources.frames import EndOfStream
from flight_app.sources.realsense import ClockMapper, RealSensePlayback, write_recording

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
    # librealsense's non-real-time playback now and then skips the first one or two frames (seen in
    # about 1 run in 10 here); every frame that does come back must be the recorded one, exactly.
    assert len(got) >= 6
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

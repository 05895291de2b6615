"""Perception offloaded to a ground station: the KServe v2 binary protocol over real HTTP on
127.0.0.1, with errors, garbage, time-outs and the fallback to local models."""

from __future__ import annotations

import time

import numpy as np
import pytest

from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.kserve import ProtocolError, Tensor, decode, encode
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.remote import RemotePerceptor
from flight_app.sources.frames import Frame
from flight_app.testing.ground_station import FakeGroundStation, StationDetection
from flight_app.testing.models import write_tiny_models

pytestmark = pytest.mark.integration
INTR = Intrinsics(320, 240, 250.0, 250.0, 160.0, 120.0)


def _frame() -> Frame:
    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[40:100, 60:200] = (200, 40, 40)
    return Frame(7, 1.0, rgb, np.zeros((240, 320), np.float32), INTR)


def _responder(rgb, vocab):
    assert rgb.shape == (240, 320, 3) and abs(int(rgb[70, 100, 0]) - 200) < 20  # the JPEG arrived intact
    return [
        StationDetection((60, 40, 200, 100), 0, 0.8, "a red brick building"),  # caption confirms? TF-IDF says no
        StationDetection((10, 150, 50, 200), 1, 0.7, "radio tower"),
        StationDetection((200, 150, 300, 230), 0, 0.6, ""),  # no caption: the detector's phrase stands
    ]


def test_station_results_are_decoded_and_captions_matched():
    with FakeGroundStation(_responder) as gs, RemotePerceptor(gs.base_url, timeout_s=2.0) as p:
        p.set_vocabulary(["red building", "radio tower"])
        r = p.perceive(_frame())
    got = [(i.label, i.phrase, i.caption, i.pixels) for i in r.instances]
    assert got == [(2, "radio tower", "radio tower", 40 * 50), (1, "red building", None, 100 * 80)]
    assert p.rejected_by_caption == 1  # "a red brick building" vs "red building" = 0.709 < 0.8 (the paper's rule)
    assert r.note == "" and "remote" in r.timings_ms


@pytest.mark.parametrize(
    ("mode", "reason"),
    [("error", "HTTP 500"), ("garbage", "ProtocolError"), ("wrong_mask_size", "do not fit"), ("bad_ids", "phrase ids")],
)
def test_failures_are_empty_results_with_the_reason(mode, reason):
    with FakeGroundStation(_responder, mode=mode) as gs:
        with RemotePerceptor(gs.base_url, timeout_s=2.0, retries=1) as p:
            p.set_vocabulary(["red building", "radio tower"])
            r = p.perceive(_frame())
        assert gs.requests == 2  # one retry
    assert r.instances == () and reason in r.note and p.failures == 1


def test_timeout_then_fallback_to_local_models(tmp_path):
    local = OnnxPerceptor(write_tiny_models(tmp_path), providers=("cpu",))
    with (
        FakeGroundStation(_responder, mode="slow", delay_s=1.0) as gs,
        RemotePerceptor(gs.base_url, timeout_s=0.2, retries=0, fallback=local) as p,
    ):
        p.set_vocabulary(["radio tower"])
        t0 = time.monotonic()
        r = p.perceive(_frame())
        assert time.monotonic() - t0 < 0.9  # the deadline held; the station was still sleeping
    assert "ground station failed" in r.note and "local" in r.note
    assert [i.phrase for i in r.instances] == ["radio tower"]  # from the tiny local detector
    assert p.describe()["fallback"]["backend"] == "onnx"


def test_unreachable_station():
    with RemotePerceptor("http://127.0.0.1:9", timeout_s=0.5, retries=0) as p:
        p.set_vocabulary(["road"])
        assert "ConnectError" in p.perceive(_frame()).note


def test_protocol_codec_round_trip_and_hostile_bodies():
    body, head = encode(
        "outputs", [Tensor.of("a", np.arange(6, dtype=np.float32).reshape(2, 3)), Tensor.of_bytes("s", [b"x", b""])]
    )
    t, _ = decode("outputs", body, head)
    assert t["a"].array().tolist() == [[0, 1, 2], [3, 4, 5]] and t["s"].items() == [b"x", b""]
    for bad, hl, msg in [
        (b"{}", None, "no 'outputs' list"),
        (b'{"error": "boom"}', None, "the server says: boom"),
        (body[:-3], head, "body ends before"),
        (body, len(body) + 5, "does not fit"),
        (b"\xff\xfe", None, "not JSON"),
    ]:
        with pytest.raises(ProtocolError, match=msg):
            decode("outputs", bad, hl)
    with pytest.raises(ProtocolError, match="do not hold"):
        Tensor("x", "FP32", (5,), b"\x00" * 8).array()
    with pytest.raises(ProtocolError, match="truncated"):
        Tensor("x", "BYTES", (1,), b"\x05\x00\x00\x00ab").items()

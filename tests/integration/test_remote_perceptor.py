"""Perception offloaded to a ground station: the KServe v2 protocol over real HTTP on 127.0.0.1
against the fake station's hostile modes (errors, garbage, busy, not ready, not loaded, JSON
answers, the three IMAGE encodings), time-outs and the fallback to local models. The real KServe
server is tests/integration/test_station.py."""

from __future__ import annotations

import numpy as np
import pytest

from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.kserve import ProtocolError, Tensor, decode, encode, image_encoding
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.remote import RemotePerceptor, StationError
from flight_app.sources.frames import Frame
from flight_app.testing.ground_station import FakeGroundStation, StationDetection
from flight_app.testing.models import write_tiny_models

pytestmark = pytest.mark.integration
INTR = Intrinsics(320, 240, 250.0, 250.0, 160.0, 120.0)
VOCAB = ["red building", "radio tower"]


def _frame() -> Frame:
    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[40:100, 60:200] = (200, 40, 40)
    return Frame(7, 1.0, rgb, np.zeros((240, 320), np.float32), INTR)


def _responder(rgb, vocab):
    assert rgb.shape == (240, 320, 3) and abs(int(rgb[70, 100, 0]) - 200) < 20  # the image arrived intact
    return [
        StationDetection((60, 40, 200, 100), 0, 0.8, "a red brick building"),  # caption confirms? TF-IDF says no
        StationDetection((10, 150, 50, 200), 1, 0.7, "radio tower"),
        StationDetection((200, 150, 300, 230), 0, 0.6, ""),  # no caption: the detector's phrase stands
    ]


def _inputs(image_type: str, image_shape: list[int], text_type: str = "BYTES") -> list[dict]:
    return [
        {"name": "IMAGE", "datatype": image_type, "shape": image_shape},
        {"name": "TEXT", "datatype": text_type, "shape": [-1]},
    ]


EXPECTED = [(2, "radio tower", "radio tower", 40 * 50), (1, "red building", None, 100 * 80)]


def _perceive(gs: FakeGroundStation, **kw) -> tuple[RemotePerceptor, object]:
    with RemotePerceptor(gs.base_url, timeout_s=2.0, **kw) as p:
        p.set_vocabulary(VOCAB)
        return p, p.perceive(_frame())


@pytest.mark.parametrize("mode", ["ok", "json"])
def test_station_results_are_decoded_and_captions_matched(mode):
    """Binary tensors and plain JSON outputs give the same instances."""
    with FakeGroundStation(_responder, mode=mode) as gs:
        p, r = _perceive(gs)
    got = [(i.label, i.phrase, i.caption, i.pixels) for i in r.instances]
    assert got == EXPECTED
    assert p.rejected_by_caption == 1  # "a red brick building" vs "red building" = 0.709 < 0.8 (the paper's rule)
    assert r.note == "" and "remote" in r.timings_ms


@pytest.mark.parametrize(
    ("inputs", "sent"),
    [
        ([], "UINT8"),  # a stock KServe model lists no inputs: JPEG as UINT8, which every server passes
        (_inputs("UINT8", [-1]), "UINT8"),
        (_inputs("BYTES", [1]), "BYTES"),
        (_inputs("UINT8", [240, 320, 3]), "UINT8"),
    ],
)  # fmt: skip
def test_the_image_goes_in_the_encoding_the_metadata_asks_for(inputs, sent):
    with FakeGroundStation(_responder, metadata_inputs=inputs) as gs:
        p, r = _perceive(gs)
    assert [(i.label, i.phrase, i.caption, i.pixels) for i in r.instances] == EXPECTED
    assert gs.images == [sent]
    assert p.encoding == image_encoding({"inputs": inputs}, "m")


def test_a_model_whose_tensors_do_not_fit_the_contract_is_refused_by_name():
    bad = [{"name": "IMAGE", "datatype": "FP32", "shape": [1, 3, 240, 320]}, {"name": "TEXT", "datatype": "BYTES"}]
    with FakeGroundStation(_responder, metadata_inputs=bad) as gs, RemotePerceptor(gs.base_url) as p:
        with pytest.raises(StationError) as info:
            p.probe()
        p.set_vocabulary(VOCAB)
        r = p.perceive(_frame())
    assert str(info.value).startswith("model 'stmr_perception': input IMAGE is FP32 [1, 3, 240, 320]")
    assert gs.requests == 0 and r.instances == () and "input IMAGE is FP32" in r.note
    for meta, reason in [
        ({"inputs": [{"name": "IMAGE"}]}, "has no input TEXT"),
        ({"inputs": _inputs("UINT8", [-1], text_type="FP32")}, "input TEXT is FP32"),
        ({"outputs": [{"name": "boxes", "datatype": "FP32"}]}, "has no output 'scores'"),
        ({"outputs": [{"name": n, "datatype": "FP16"} for n in ("boxes", "scores")]}, "output 'boxes' is FP16"),
        ({"inputs": "IMAGE"}, "not a list of tensors"),
    ]:  # fmt: skip
        with pytest.raises(ProtocolError, match=reason):
            image_encoding(meta, "m")


@pytest.mark.parametrize(
    ("mode", "reason", "posts"),
    [
        ("error", "HTTP 500", 1),  # a server error is not retried: the same frame would fail again
        ("garbage", "ProtocolError", 1),
        ("wrong_mask_size", "do not fit", 1),
        ("bad_ids", "phrase ids", 1),
        ("not_ready", "is not ready (HTTP 503)", 0),  # the probe before the first frame says so
        ("not_loaded", "is not loaded on", 0),
    ],
)
def test_failures_are_empty_results_with_the_reason(mode, reason, posts):
    with FakeGroundStation(_responder, mode=mode) as gs:
        p, r = _perceive(gs, retries=2)
        assert gs.requests == posts
    assert r.instances == () and reason in r.note and p.failures == 1


def test_busy_is_retried_within_the_deadline_and_a_vanished_model_is_probed_again():
    with FakeGroundStation(_responder, mode="busy", busy_count=1) as gs:
        _, r = _perceive(gs, retries=1)
        assert gs.requests == 2 and r.note == "" and len(r.instances) == 2  # 503 + Retry-After, then the answer
        gs.mode = "not_loaded"
        with RemotePerceptor(gs.base_url, timeout_s=2.0, retries=3) as q:
            q.set_vocabulary(VOCAB)
            q.encoding = "jpeg_uint8"  # it was probed while the model was there
            before = gs.requests
            assert "HTTP 404" in q.perceive(_frame()).note
            assert gs.requests == before  # the fake counts inferences it answered; a 404 is refused at once
            assert q.encoding is None  # the next frame asks the readiness endpoints first
            assert "is not loaded" in q.perceive(_frame()).note


def test_a_station_slower_than_the_deadline_falls_back_to_local_models(tmp_path):
    local = OnnxPerceptor(write_tiny_models(tmp_path), providers=("cpu",))
    with (
        FakeGroundStation(_responder, mode="slow", delay_s=5.0) as gs,
        RemotePerceptor(gs.base_url, timeout_s=0.2, retries=2, fallback=local) as p,
    ):
        p.set_vocabulary(["radio tower"])
        r = p.perceive(_frame())
        assert gs.answered == 0 and gs.requests == 1  # back while the station still sleeps; a slow one is not retried
    assert "ground station failed" in r.note and "ReadTimeout" in r.note and "local" in r.note
    assert [i.phrase for i in r.instances] == ["radio tower"]  # from the tiny local detector
    assert p.describe()["fallback"]["backend"] == "onnx"


def test_unreachable_station():
    with RemotePerceptor("http://127.0.0.1:9", timeout_s=0.5, retries=0) as p:
        p.set_vocabulary(["road"])
        assert "ConnectError" in p.perceive(_frame()).note
        with pytest.raises(StationError, match="ConnectError"):
            p.probe()


def test_protocol_codec_round_trip_and_hostile_bodies():
    body, head = encode(
        "outputs", [Tensor.of("a", np.arange(6, dtype=np.float32).reshape(2, 3)), Tensor.of_bytes("s", [b"x", b""])]
    )
    t, _ = decode("outputs", body, head)
    assert t["a"].array().tolist() == [[0, 1, 2], [3, 4, 5]] and t["s"].items() == [b"x", b""]
    plain = (
        b'{"outputs": [{"name": "a", "datatype": "INT32", "shape": [2, 2], "data": [[1, 2], [3, 4]]},'
        b' {"name": "s", "datatype": "BYTES", "shape": [1], "data": ["caf\\u00e9"]}]}'
    )
    t, _ = decode("outputs", plain, None)
    assert t["a"].array().tolist() == [[1, 2], [3, 4]] and t["s"].items() == ["café".encode()]
    for bad, hl, msg in [
        (b"{}", None, "no 'outputs' list"),
        (b'{"error": "boom"}', None, "the server says: boom"),
        (body[:-3], head, "body ends before"),
        (body, len(body) + 5, "does not fit"),
        (b"\xff\xfe", None, "not JSON"),
        (b'{"outputs": [{"name": "a", "datatype": "FP32", "shape": [3]}]}', None, "neither data nor binary_data_size"),
        (b'{"outputs": [{"name": "a", "datatype": "FP32", "shape": [3], "data": [1, 2]}]}', None, "2 values, shape"),
        (b'{"outputs": [{"name": "a", "datatype": "FP32", "shape": [1], "data": ["x"]}]}', None, "not FP32 numbers"),
        (b'{"outputs": [{"name": "a", "datatype": "BYTES", "shape": [1], "data": [5]}]}', None, "1 strings"),
        (b'{"outputs": [{"name": "a", "datatype": "FP32", "shape": [100000000000], "data": []}]}', None, "implausible"),
    ]:  # fmt: skip
        with pytest.raises(ProtocolError, match=msg):
            decode("outputs", bad, hl)
    with pytest.raises(ProtocolError, match="do not hold"):
        Tensor("x", "FP32", (5,), b"\x00" * 8).array()
    with pytest.raises(ProtocolError, match="truncated"):
        Tensor("x", "BYTES", (1,), b"\x05\x00\x00\x00ab").items()

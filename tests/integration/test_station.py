"""The real ground station: `flight-app station` (KServe's Python model server, PyPI `kserve`) on
127.0.0.1 serving the tiny ONNX models, against the real client: readiness and metadata, exact
round trips, the pre-flight item (PASS when ready, FAIL when not loaded or not ready), the JSON
answer KServe gives when binary outputs are not asked for, and a simulated mission whose perception
is offloaded to it, with the station stopped and restarted mid-flight."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from flight_app.config import AppConfig
from flight_app.flight.preflight import _station_item
from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.kserve import HEADER_LENGTH, OUTPUTS, Tensor, decode, encode
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.remote import RemotePerceptor
from flight_app.recording.reader import read_messages
from flight_app.sources.frames import Frame, FrameSource
from flight_app.testing.ground_station import StationProcess
from flight_app.testing.models import write_tiny_models
from flight_app.testing.sources import SourceWrapper
from tests.integration.helpers import FAST_PX4

pytestmark = pytest.mark.integration
VOCAB = ["radio tower", "red car"]
#: A station whose models load only once a file exists: "not ready" made observable.
GATED = """
import pathlib, sys, time
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.station import StationCore, serve
manifest, gate = sys.argv[1], pathlib.Path(sys.argv[2])
def load():
    while not gate.exists():
        time.sleep(0.05)
    return StationCore(OnnxPerceptor(manifest, providers=("cpu",)))
serve(load, host="127.0.0.1", port=0, on_listening=lambda h, p: print(f"station: http://{h}:{p}", flush=True))
"""


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    return write_tiny_models(tmp_path_factory.mktemp("station-models"))


@pytest.fixture(scope="module")
def station(models):
    s = StationProcess.cli(models)
    s.wait_ready()
    yield s
    s.stop()


def _frame(seq: int = 1) -> Frame:
    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[40:100, 60:200] = (200, 40, 40)
    rgb[120:, :, 1] = (np.arange(320) // 2)[None, :]
    return Frame(seq, 1.0, rgb, np.zeros((240, 320), np.float32), Intrinsics(320, 240, 250.0, 250.0, 160.0, 120.0))


def test_the_station_answers_exactly_what_the_local_models_give(station, models):
    local = OnnxPerceptor(models, providers=("cpu",))
    local.set_vocabulary(VOCAB)
    with RemotePerceptor(station.url, timeout_s=5.0, retries=0) as remote:
        assert remote.probe() == f"model 'stmr_perception' ready on {station.url}; IMAGE as jpeg_uint8"
        remote.set_vocabulary(VOCAB)
        frame = _frame()
        got, want = remote.perceive(frame), local.perceive(frame)
    assert got.note == "" and len(want.instances) >= 1
    assert [(i.label, i.phrase, i.box_xyxy_px) for i in got.instances] == [
        (i.label, i.phrase, i.box_xyxy_px) for i in want.instances
    ]
    for a, b in zip(got.instances, want.instances, strict=True):
        assert np.array_equal(a.mask, b.mask)
        assert abs(a.score - b.score) < 1e-6


def test_kserve_answers_json_when_binary_outputs_are_not_asked_for(station):
    """The stock server's other answer form: the client's decoder reads it."""
    _, jpeg = __import__("cv2").imencode(".jpg", _frame().rgb[:, :, ::-1])
    body, head = encode(
        "inputs", [Tensor("IMAGE", "UINT8", (jpeg.size,), jpeg.tobytes()), Tensor.of_bytes("TEXT", [b"radio tower"])]
    )
    resp = httpx.post(
        f"{station.url}/v2/models/stmr_perception/infer", content=body, headers={HEADER_LENGTH: str(head)}
    )
    assert resp.status_code == 200 and HEADER_LENGTH.lower() not in resp.headers
    tensors, header = decode("outputs", resp.content, None)
    assert sorted(tensors) == sorted(OUTPUTS) and tensors["boxes"].array().shape[1] == 4
    assert all("data" in e for e in header["outputs"])


def test_a_jpeg_sent_as_bytes_is_what_a_stock_kserve_refuses(station):
    """Why the client sends UINT8 unless the metadata asks otherwise: KServe turns BYTES inputs into
    JSON strings, which a JPEG is not. Refused with the reason; a 500 is not retried."""
    with RemotePerceptor(station.url, timeout_s=5.0, retries=3) as remote:
        remote.probe()
        remote.encoding = "jpeg_bytes"  # what the client sent before it read the metadata
        remote.set_vocabulary(VOCAB)
        r = remote.perceive(_frame())
    assert r.instances == () and "HTTP 500" in r.note and "UTF-8" in r.note


async def test_preflight_passes_when_ready_and_fails_when_not_loaded_or_not_ready(station, models, tmp_path):
    def config(url: str, model: str = "stmr_perception") -> AppConfig:
        return AppConfig(perception={"backend": "remote", "remote_url": url, "remote_model": model})

    ok = await _station_item(config(station.url))
    assert (ok.status, ok.detail) == ("PASS", f"model 'stmr_perception' ready on {station.url}; IMAGE as jpeg_uint8")
    missing = await _station_item(config(station.url, "grounding_dino"))
    assert missing.status == "FAIL"
    assert missing.detail == f"model 'grounding_dino' is not loaded on {station.url} (HTTP 404)"
    gate = tmp_path / "loaded"
    loading = StationProcess([sys.executable, "-c", GATED, str(models), str(gate)])
    try:
        not_ready = await _station_item(config(loading.url))
        assert not_ready.status == "FAIL"
        assert not_ready.detail == f"model 'stmr_perception' on {loading.url} is not ready (HTTP 503)"
        gate.touch()
        loading.wait_ready()
        assert (await _station_item(config(loading.url))).status == "PASS"
    finally:
        loading.stop()
    gone = await _station_item(config(loading.url))
    assert gone.status == "FAIL" and "ConnectError" in gone.detail


class _StopStationAt(SourceWrapper):
    """Wraps a source: at frame ``stop_at`` it stops the station, at ``restart_at`` starts it again."""

    def __init__(
        self, inner: FrameSource, station: StationProcess, models: Path, stop_at: int, restart_at: int
    ) -> None:
        super().__init__(inner)
        self.station, self.models = station, models
        self.stop_at, self.restart_at, self.n = stop_at, restart_at, 0
        self.port = int(station.url.rsplit(":", 1)[1])

    async def read(self) -> Frame:
        self.n += 1
        if self.n == self.stop_at:
            await asyncio.to_thread(self.station.stop)
        elif self.n == self.restart_at:
            self.station = await asyncio.to_thread(StationProcess.cli, self.models, self.port)
        return await self.inner.read()


@pytest.mark.timeout(400)
async def test_a_mission_offloads_perception_and_survives_the_station_going_away(models, tmp_path):
    from flight_app.mission.app import MissionParts
    from flight_app.mission.simulated import simulate_mission

    station = StationProcess.cli(models)
    station.wait_ready()
    wrapped: list[_StopStationAt] = []

    def wrap(source: FrameSource) -> FrameSource:
        wrapped.append(_StopStationAt(source, station, models, stop_at=15, restart_at=30))
        return wrapped[0]

    base = AppConfig(
        vehicle={"connect_timeout_s": 10.0},
        perception={
            "backend": "remote",
            "remote_url": station.url,
            "remote_timeout_s": 2.0,
            "manifest": str(models),
            "providers": ["cpu"],
        },
        planner={"max_steps": 12},
    )
    try:
        out = await simulate_mission(base, out_dir=tmp_path, px4_params=FAST_PX4, parts=MissionParts(wrap_source=wrap))
    finally:
        wrapped[0].station.stop() if wrapped else station.stop()
    r = out.as_dict()
    assert r["landed"] and r["fence_violations"] == 0 and not r["failsafes"], r
    notes = [m.data["note"] for m in read_messages(out.recording) if m.topic == "/perception"]
    assert wrapped[0].n > 40 and len(notes) > 30
    served = [k for k, n in enumerate(notes) if n == ""]
    local = [k for k, n in enumerate(notes) if n.startswith("ground station failed") and n.endswith("; local")]
    assert served and local and set(served) | set(local) == set(range(len(notes))), notes
    # Served before the stop, from the local models while it was away, served again after the restart.
    assert served[0] < local[0] and served[-1] > local[-1], notes

"""A ground station on 127.0.0.1 speaking the KServe v2 binary protocol, for tests and demos: a real
HTTP server whose answers come from a ``responder`` (JPEG decoded to RGB + the vocabulary ->
detections) or from a hostile ``mode`` (error, garbage, slow, wrong_mask_size, bad_ids)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from flight_app.perception.kserve import HEADER_LENGTH, Tensor, decode, encode
from flight_app.perception.processing import pack_masks
from flight_app.testing.http import LoopbackServer, QuietHandler


@dataclass(frozen=True)
class StationDetection:
    box_xyxy_px: tuple[float, float, float, float]
    phrase_id: int
    score: float
    caption: str = ""


Responder = Callable[[npt.NDArray[np.uint8], Sequence[str]], list[StationDetection]]


class FakeGroundStation(LoopbackServer):
    def __init__(self, responder: Responder | None = None, *, mode: str = "ok", delay_s: float = 0.0) -> None:
        self.responder = responder or (lambda rgb, vocab: [])
        self.mode = mode
        self.delay_s = delay_s
        self.requests = 0
        super().__init__(self._handler(), "fake-station")

    def answer(self, body: bytes, header_length: int | None) -> tuple[int, bytes, dict[str, str]]:
        self.requests += 1
        if self.mode == "error":
            return 500, b'{"error": "model crashed"}', {}
        if self.mode == "garbage":
            return 200, bytes(range(256)) * 8, {HEADER_LENGTH: "100"}
        if self.mode == "slow":
            time.sleep(self.delay_s)
        tensors, _ = decode("inputs", body, header_length)
        jpeg = np.frombuffer(tensors["IMAGE"].items()[0], np.uint8)
        bgr = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError("IMAGE is not a JPEG")
        rgb: npt.NDArray[np.uint8] = np.ascontiguousarray(bgr[:, :, ::-1])
        vocab = [t.decode() for t in tensors["TEXT"].items()]
        dets = self.responder(rgb, vocab)
        h, w = rgb.shape[:2]
        if self.mode == "wrong_mask_size":
            h, w = h // 2, w // 2
        masks = np.zeros((len(dets), h, w), np.bool_)
        for k, d in enumerate(dets):
            x0, y0, x1, y1 = (round(v) for v in d.box_xyxy_px)
            masks[k, y0:y1, x0:x1] = True
        ids = [len(vocab) + 5 if self.mode == "bad_ids" else d.phrase_id for d in dets]
        out, head = encode(
            "outputs",
            [
                Tensor.of("boxes", np.array([d.box_xyxy_px for d in dets], np.float32).reshape(-1, 4)),
                Tensor.of("scores", np.array([d.score for d in dets], np.float32)),
                Tensor.of("phrase_ids", np.array(ids, np.int32)),
                Tensor.of("masks", pack_masks(masks) if dets else np.zeros((0, (h * w + 7) // 8), np.uint8)),
                Tensor.of_bytes("captions", [d.caption.encode() for d in dets]),
            ],
            extra={"model_name": "stmr_perception"},
        )
        return 200, out, {HEADER_LENGTH: str(head)}

    def _handler(self) -> type[QuietHandler]:
        station = self

        class Handler(QuietHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = self.rfile.read(length)
                hl = self.headers.get(HEADER_LENGTH)
                headers: dict[str, str] = {}
                if not self.path.endswith("/infer"):
                    status, data = 404, b'{"error": "not found"}'
                else:
                    try:
                        status, data, headers = station.answer(body, int(hl) if hl else None)
                    except Exception as exc:
                        status, data = 400, f'{{"error": "{type(exc).__name__}"}}'.encode()
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    self.send_response(status)
                    self.send_header("Content-Type", "application/octet-stream")
                    self.send_header("Content-Length", str(len(data)))
                    for k, v in headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(data)

        return Handler

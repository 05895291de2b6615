"""A ground station on 127.0.0.1 speaking the KServe v2 protocol, for tests and demos: a real HTTP
server with the readiness and metadata endpoints, whose answers come from a ``responder`` (RGB +
the vocabulary -> detections) or from a hostile ``mode``:

``error`` (HTTP 500), ``garbage`` (not the protocol), ``slow`` (sleeps ``delay_s`` first),
``wrong_mask_size``, ``bad_ids``, ``json`` (outputs as JSON ``data``, no binary part), ``busy``
(HTTP 503 with Retry-After for the first ``busy_count`` inferences), ``not_ready`` (the model's
ready endpoint and inference answer 503), ``not_loaded`` (every model endpoint answers 404).

``metadata_inputs`` is what ``GET /v2/models/NAME`` lists as the model's inputs (none by default, as
a stock KServe model); the image is read in whichever encoding the client sends. Each response is
written as one buffer (headers and body together): headers and body in two writes meet Nagle's
algorithm and the client's delayed ACK, which adds ~40 ms to every call on loopback.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from flight_app.perception.kserve import HEADER_LENGTH, OUTPUTS, Tensor, decode, encode
from flight_app.perception.model_io import pack_masks
from flight_app.perception.station import MODEL, decode_image
from flight_app.testing.http import LoopbackServer, QuietHandler


@dataclass(frozen=True)
class StationDetection:
    box_xyxy_px: tuple[float, float, float, float]
    phrase_id: int
    score: float
    caption: str = ""


Responder = Callable[[npt.NDArray[np.uint8], Sequence[str]], list[StationDetection]]


class FakeGroundStation(LoopbackServer):
    def __init__(
        self,
        responder: Responder | None = None,
        *,
        mode: str = "ok",
        delay_s: float = 0.0,
        busy_count: int = 1,
        metadata_inputs: Sequence[dict[str, Any]] = (),
    ) -> None:
        self.responder = responder or (lambda rgb, vocab: [])
        self.mode = mode
        self.delay_s = delay_s
        self.busy_left = busy_count
        self.metadata_inputs = list(metadata_inputs)
        self.requests = 0
        self.answered = 0  # inferences whose answer was computed (a slow one counts once it has slept)
        self.images: list[str] = []  # the IMAGE datatype of each inference request
        super().__init__(self._handler(), "fake-station")

    def answer(self, body: bytes, header_length: int | None) -> tuple[int, bytes, dict[str, str]]:
        self.requests += 1
        if self.mode == "error":
            return 500, b'{"error": "model crashed"}', {}
        if self.mode == "garbage":
            return 200, bytes(range(256)) * 8, {HEADER_LENGTH: "100"}
        if self.mode == "busy" and self.busy_left > 0:
            self.busy_left -= 1
            return 503, b'{"error": "busy"}', {"Retry-After": "0"}
        if self.mode == "slow":
            time.sleep(self.delay_s)
        self.answered += 1
        tensors, _ = decode("inputs", body, header_length)
        self.images.append(tensors["IMAGE"].datatype)
        image = tensors["IMAGE"]
        rgb = decode_image(np.frombuffer(image.items()[0], np.uint8) if image.datatype == "BYTES" else image.array())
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
        outputs = [
            Tensor.of("boxes", np.array([d.box_xyxy_px for d in dets], np.float32).reshape(-1, 4)),
            Tensor.of("scores", np.array([d.score for d in dets], np.float32)),
            Tensor.of("phrase_ids", np.array(ids, np.int32)),
            Tensor.of("masks", pack_masks(masks) if dets else np.zeros((0, (h * w + 7) // 8), np.uint8)),
            Tensor.of_bytes("captions", [d.caption.encode() for d in dets]),
        ]
        if self.mode == "json":
            entries = [
                {
                    "name": t.name,
                    "datatype": t.datatype,
                    "shape": list(t.shape),
                    "data": [v.decode() for v in t.items()] if t.datatype == "BYTES" else t.array().ravel().tolist(),
                }
                for t in outputs
            ]
            return 200, json.dumps({"model_name": MODEL, "outputs": entries}).encode(), {}
        out, head = encode("outputs", outputs, extra={"model_name": MODEL})
        return 200, out, {HEADER_LENGTH: str(head)}

    def get(self, path: str) -> tuple[int, bytes]:
        model = f"/v2/models/{MODEL}"
        if path == "/v2/health/ready":
            return 200, b'{"ready": true}'
        if not path.startswith(model) or self.mode == "not_loaded":
            return 404, b'{"error": "Model with name %s does not exist."}' % path.encode()
        if path == f"{model}/ready":
            return (503, b'{"error": "not ready"}') if self.mode == "not_ready" else (200, b'{"ready": true}')
        if path == model:
            meta = {
                "name": MODEL,
                "platform": "",
                "inputs": self.metadata_inputs,
                "outputs": [{"name": n, "datatype": d, "shape": [-1]} for n, d in OUTPUTS.items()]
                if self.metadata_inputs
                else [],
            }
            return 200, json.dumps(meta).encode()
        return 404, b'{"error": "not found"}'

    def _handler(self) -> type[QuietHandler]:
        station = self

        class Handler(QuietHandler):
            def setup(self) -> None:
                super().setup()
                self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

            def reply(self, status: int, data: bytes, headers: dict[str, str]) -> None:
                lines = [f"HTTP/1.1 {status} {self.responses.get(status, ('',))[0]}"]
                lines += ["Content-Type: application/octet-stream", f"Content-Length: {len(data)}"]
                lines += [f"{k}: {v}" for k, v in headers.items()]
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    self.wfile.write(("\r\n".join(lines) + "\r\n\r\n").encode() + data)

            def do_GET(self) -> None:
                status, data = station.get(self.path)
                self.reply(status, data, {})

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = self.rfile.read(length)
                hl = self.headers.get(HEADER_LENGTH)
                headers: dict[str, str] = {}
                if station.mode == "not_loaded" or not self.path.endswith("/infer"):
                    status, data = 404, b'{"error": "not found"}'
                elif station.mode == "not_ready":
                    status, data = 503, b'{"error": "not ready"}'
                else:
                    try:
                        status, data, headers = station.answer(body, int(hl) if hl else None)
                    except Exception as exc:
                        status, data = 400, json.dumps({"error": f"{type(exc).__name__}: {exc}"}).encode()
                self.reply(status, data, headers)

        return Handler


class StationProcess:
    """A real ground station in its own process: ``flight-app station`` (KServe's model server) on
    127.0.0.1, or any command that prints a ``station: ... http://HOST:PORT`` line when it listens.
    ``url`` once it listens; :meth:`wait_ready` until its model is ready; :meth:`stop` (SIGINT)."""

    def __init__(self, args: Sequence[str], start_timeout_s: float = 60.0) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # unbuffered: select() then sees what readline() has not read yet
        self.proc = subprocess.Popen(list(args), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, bufsize=0)
        assert self.proc.stdout is not None
        t_end, line = time.monotonic() + start_timeout_s, ""
        while not line.startswith("station: ") and time.monotonic() < t_end:
            ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, t_end - time.monotonic()))
            line = self.proc.stdout.readline().decode() if ready else ""
            if ready and not line:
                break  # it exited
        if not line.startswith("station: "):
            self.stop()
            raise RuntimeError(f"the station did not start: {line!r}")
        self.url = "http://" + line.split("http://")[1].split()[0]

    @classmethod
    def cli(cls, manifest: Path, port: int = 0) -> StationProcess:
        """``flight-app station --manifest MANIFEST`` on 127.0.0.1 (``port`` 0: a free one)."""
        cmd = [sys.executable, "-m", "flight_app", "station", "--manifest", str(manifest), "--port", str(port)]
        return cls([*cmd, "--log-level", "warning"])

    def wait_ready(self, timeout_s: float = 60.0) -> str:
        from flight_app.perception.remote import RemotePerceptor, StationError

        t_end = time.monotonic() + timeout_s
        with RemotePerceptor(self.url, timeout_s=2.0) as p:
            while True:
                try:
                    return p.probe()
                except StationError:
                    if time.monotonic() > t_end:
                        raise
                    time.sleep(0.1)

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def __enter__(self) -> StationProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

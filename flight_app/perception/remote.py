"""Perception offloaded to a ground station over the KServe v2 / Triton HTTP protocol (binary
extension; see :mod:`flight_app.perception.kserve`): a stock KServe Python server, Triton, or
``flight-app station``. The frame goes out as JPEG (~1 ms, tens of KB) or raw RGB, whichever the
model's metadata asks for; boxes, scores, phrase ids, bit-packed masks and captions come back, as
binary tensors or plain JSON.

Before the first frame (and again after the model went away) :meth:`RemotePerceptor.probe` asks
``/v2/health/ready``, ``/v2/models/NAME/ready`` and the model's metadata, and checks the tensors
against the contract; the pre-flight check calls the same probe.

Runs in the perception worker thread, so it uses httpx's synchronous client. A frame has a deadline
of ``timeout_s`` for each of its ``1 + retries`` attempts; only what can succeed on a second try is
retried (no connection, HTTP 429 and 503, honouring a Retry-After that fits the deadline), never a
400, 404 or 500, nor a server that was too slow. Every answer is validated (shapes, ids in range,
masks of the frame's size); a failure of any kind counts and falls back to the local perceptor
when one is configured, else gives an empty result with the reason. Captions (Tokenize Anything) are
checked against the vocabulary with the matcher, the paper's way: an instance whose caption names no
landmark is dropped; one without a caption keeps the detector's phrase.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import cv2
import httpx
import numpy as np

from flight_app.logs import get_logger
from flight_app.perception.kserve import (
    HEADER_LENGTH,
    OUTPUTS,
    ImageEncoding,
    ProtocolError,
    Tensor,
    decode,
    encode,
    image_encoding,
    image_tensor,
)
from flight_app.perception.matching import Matcher, TfidfMatcher, best_match
from flight_app.perception.model_io import unpack_masks
from flight_app.perception.types import Instance, Perception, PerceptionError, Perceptor
from flight_app.sources.frames import Frame

log = get_logger("perception")
RETRY_STATUS = frozenset({429, 503})


class StationError(PerceptionError):
    """The ground station or its model is not usable (not reachable, not ready, not loaded, or its
    tensors do not fit the contract); the message names the model and what is wrong."""


class _Retryable(Exception):
    def __init__(self, message: str, after_s: float = 0.0) -> None:
        super().__init__(message)
        self.after_s = after_s


class RemotePerceptor:
    name = "remote"

    def __init__(
        self,
        base_url: str,
        *,
        model: str = "stmr_perception",
        timeout_s: float = 1.0,
        retries: int = 1,
        fallback: Perceptor | None = None,
        matcher: Matcher | None = None,
        jpeg_quality: int = 90,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.url = f"{self.base_url}/v2/models/{model}/infer"
        self.timeout_s = timeout_s
        self.retries = retries
        self.fallback = fallback
        self.matcher = matcher or TfidfMatcher()
        self.jpeg_quality = jpeg_quality
        self.client = httpx.Client(timeout=self._timeout(timeout_s), transport=transport)
        self._vocabulary: tuple[str, ...] = ()
        #: the IMAGE encoding the model's metadata asked for; None until a probe succeeded
        self.encoding: ImageEncoding | None = None
        self.failures = 0
        self.rejected_by_caption = 0
        self.last_error = ""

    @staticmethod
    def _timeout(seconds: float) -> httpx.Timeout:
        return httpx.Timeout(seconds, connect=min(seconds, 1.0))

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> RemotePerceptor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_vocabulary(self, landmarks: Sequence[str]) -> None:
        self._vocabulary = tuple(landmarks)
        if self.fallback is not None:
            self.fallback.set_vocabulary(landmarks)

    def describe(self) -> dict[str, Any]:
        return {
            "backend": self.name,
            "url": self.url,
            "image_encoding": self.encoding,
            "failures": self.failures,
            "fallback": self.fallback.describe() if self.fallback is not None else None,
        }

    # ------------------------------------------------------------------ readiness
    def _get(self, path: str) -> httpx.Response:
        try:
            return self.client.get(f"{self.base_url}{path}")
        except httpx.HTTPError as exc:
            raise StationError(f"ground station {self.base_url}: {type(exc).__name__}: {exc}") from None

    def probe(self) -> str:
        """Server ready, model loaded and ready, tensors as the contract says: a one-line summary,
        or :class:`StationError` naming what is wrong. Sets :attr:`encoding`."""
        self.encoding = None
        server = self._get("/v2/health/ready")
        if server.status_code != 200:
            raise StationError(f"ground station {self.base_url} is not ready (HTTP {server.status_code})")
        ready = self._get(f"/v2/models/{self.model}/ready")
        if ready.status_code == 404:
            raise StationError(f"model {self.model!r} is not loaded on {self.base_url} (HTTP 404)")
        if ready.status_code != 200:
            raise StationError(f"model {self.model!r} on {self.base_url} is not ready (HTTP {ready.status_code})")
        meta = self._get(f"/v2/models/{self.model}")
        if meta.status_code != 200:
            raise StationError(f"model {self.model!r}: no metadata (HTTP {meta.status_code})")
        try:
            encoding = image_encoding(meta.json(), self.model)
        except (ProtocolError, ValueError) as exc:
            raise StationError(str(exc)) from None
        self.encoding = encoding
        return f"model {self.model!r} ready on {self.base_url}; IMAGE as {encoding}"

    # ------------------------------------------------------------------ frames
    def perceive(self, frame: Frame) -> Perception:
        if not self._vocabulary:
            return Perception(frame.seq, frame.t_s, note="no vocabulary")
        t0 = time.perf_counter()
        try:
            if self.encoding is None:
                self.probe()
            assert self.encoding is not None
            body, head = self._request(frame, self.encoding)
            t1 = time.perf_counter()
            instances = self._post(body, head, frame, deadline=time.monotonic() + self.timeout_s * (self.retries + 1))
        except _Retryable as exc:
            return self._failed(frame, str(exc))
        except (httpx.HTTPError, ProtocolError, PerceptionError, ValueError) as exc:
            return self._failed(frame, f"{type(exc).__name__}: {exc}")
        times = {"preprocess": round((t1 - t0) * 1e3, 2), "remote": round((time.perf_counter() - t1) * 1e3, 2)}
        return Perception(frame.seq, frame.t_s, instances, times)

    def _request(self, frame: Frame, encoding: ImageEncoding) -> tuple[bytes, int]:
        jpeg = None
        if encoding != "rgb_uint8":
            ok, buf = cv2.imencode(".jpg", frame.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise ValueError("JPEG encoding failed")
            jpeg = buf.tobytes()
        image = image_tensor(encoding, jpeg=jpeg, rgb=frame.rgb)
        text = Tensor.of_bytes("TEXT", [p.encode() for p in self._vocabulary])
        return encode("inputs", [image, text], outputs=tuple(OUTPUTS), extra={"id": f"frame-{frame.seq}"})

    def _post(self, body: bytes, head: int, frame: Frame, *, deadline: float) -> tuple[Instance, ...]:
        headers = {HEADER_LENGTH: str(head), "Content-Type": "application/octet-stream"}
        for attempt in range(self.retries + 1):
            left = deadline - time.monotonic()
            try:
                try:
                    resp = self.client.post(
                        self.url, content=body, headers=headers, timeout=self._timeout(min(self.timeout_s, left))
                    )
                except (httpx.ConnectError, httpx.ConnectTimeout) as exc:
                    raise _Retryable(f"{type(exc).__name__}: {exc}") from None
                if resp.status_code in RETRY_STATUS:
                    raise _Retryable(_http_error(resp), _retry_after_s(resp))
            except _Retryable as exc:
                log.warning("perception.remote_retry", attempt=attempt + 1, error=str(exc)[:300], seq=frame.seq)
                if attempt == self.retries or time.monotonic() + exc.after_s >= deadline:
                    raise
                time.sleep(exc.after_s)
                continue
            if resp.status_code == 404:
                self.encoding = None  # the model went away: probe again before the next frame
            if resp.status_code != 200:
                raise ProtocolError(_http_error(resp))
            hl = resp.headers.get(HEADER_LENGTH)
            return self._parse(resp.content, int(hl) if hl and hl.isdigit() else None, frame)
        raise AssertionError("unreachable: the last attempt returns or raises")

    def _failed(self, frame: Frame, error: str) -> Perception:
        log.warning("perception.remote_failed", error=error[:300], seq=frame.seq)
        self.failures += 1
        self.last_error = error
        if self.fallback is not None:
            r = self.fallback.perceive(frame)
            return Perception(r.frame_seq, r.t_s, r.instances, r.timings_ms, f"ground station failed ({error}); local")
        return Perception(frame.seq, frame.t_s, note=f"ground station failed: {error}")

    def _parse(self, body: bytes, header_length: int | None, frame: Frame) -> tuple[Instance, ...]:
        tensors, _ = decode("outputs", body, header_length)
        missing = [n for n in OUTPUTS if n not in tensors]
        if missing:
            raise ProtocolError(f"the answer lacks {', '.join(missing)}")
        boxes = tensors["boxes"].array().astype(np.float32)
        scores = tensors["scores"].array().astype(np.float32)
        ids = tensors["phrase_ids"].array().astype(np.int64)
        n = boxes.shape[0] if boxes.ndim == 2 else -1
        if boxes.shape != (n, 4) or scores.shape != (n,) or ids.shape != (n,):
            raise ProtocolError(f"inconsistent shapes: boxes {boxes.shape}, scores {scores.shape}, ids {ids.shape}")
        if n and (ids.min() < 0 or ids.max() >= len(self._vocabulary)):
            raise ProtocolError(f"phrase ids outside 0..{len(self._vocabulary) - 1}")
        if not (np.isfinite(boxes).all() and np.isfinite(scores).all()):
            raise ProtocolError("NaN or infinite boxes / scores")
        h, w = frame.rgb.shape[:2]
        masks = unpack_masks(tensors["masks"].array(), h, w) if n else np.zeros((0, h, w), np.bool_)
        if masks.shape[0] != n:
            raise ProtocolError(f"{masks.shape[0]} masks for {n} boxes")
        captions = [c.decode("utf-8", "replace")[:200] for c in tensors["captions"].items()]
        if len(captions) != n:
            raise ProtocolError(f"{len(captions)} captions for {n} boxes")
        out = []
        for k in range(n):
            caption = captions[k] or None
            label = int(ids[k])
            if caption is not None:
                match = best_match(self.matcher, self._vocabulary, caption)
                if match is None:
                    self.rejected_by_caption += 1
                    continue
                label = match[0]
            if masks[k].any():
                x0, y0, x1, y1 = (float(v) for v in boxes[k])
                out.append(
                    Instance(masks[k], label + 1, self._vocabulary[label], float(scores[k]), (x0, y0, x1, y1), caption)
                )
        return tuple(out)


def _retry_after_s(resp: httpx.Response) -> float:
    """A Retry-After in seconds (the date form is not used by model servers); 0 when absent."""
    try:
        return max(0.0, float(resp.headers.get("Retry-After", "0")))
    except ValueError:
        return 0.0


def _http_error(resp: httpx.Response, keep: int = 120) -> str:
    """``HTTP <status>: <the server's error>``, its middle cut where long (KServe quotes the whole
    offending input; its reason stands at the end)."""
    try:
        text = str(resp.json().get("error", resp.text))
    except (ValueError, AttributeError):
        text = resp.text
    if len(text) > 2 * keep:
        text = f"{text[:keep]} ... {text[-keep:]}"
    return f"HTTP {resp.status_code}: {text}"

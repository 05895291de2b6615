"""Perception offloaded to a ground station over the KServe v2 / Triton HTTP protocol (binary
extension; see :mod:`flight_app.perception.kserve`). The frame goes out as JPEG (~1 ms, tens of
KB); boxes, scores, phrase ids, bit-packed masks and captions come back.

Runs in the perception worker thread, so it uses httpx's synchronous client, with connect / read
timeouts and ``retries`` further attempts per frame. Every answer is validated (shapes, ids in
range, masks of the frame's size); a failure of any kind counts and falls back to the local
perceptor when one is configured, else gives an empty result with the reason. Captions (Tokenize
Anything) are checked against the vocabulary with the matcher, the paper's way: an instance whose
caption names no landmark is dropped; one without a caption keeps the detector's phrase.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import cv2
import httpx
import numpy as np

from flight_app.logs import get_logger
from flight_app.perception.kserve import HEADER_LENGTH, ProtocolError, Tensor, decode, encode
from flight_app.perception.matching import Matcher, TfidfMatcher, best_match
from flight_app.perception.processing import unpack_masks
from flight_app.perception.types import Instance, Perception, Perceptor
from flight_app.sources.frames import Frame

log = get_logger("perception")
OUTPUTS = ("boxes", "scores", "phrase_ids", "masks", "captions")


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
        self.url = f"{base_url.rstrip('/')}/v2/models/{model}/infer"
        self.retries = retries
        self.fallback = fallback
        self.matcher = matcher or TfidfMatcher()
        self.jpeg_quality = jpeg_quality
        self.client = httpx.Client(timeout=httpx.Timeout(timeout_s, connect=min(timeout_s, 1.0)), transport=transport)
        self._vocabulary: tuple[str, ...] = ()
        self.failures = 0
        self.rejected_by_caption = 0
        self.last_error = ""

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
            "failures": self.failures,
            "fallback": self.fallback.describe() if self.fallback is not None else None,
        }

    def perceive(self, frame: Frame) -> Perception:
        if not self._vocabulary:
            return Perception(frame.seq, frame.t_s, note="no vocabulary")
        t0 = time.perf_counter()
        ok, jpeg = cv2.imencode(".jpg", frame.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        body, head = encode(
            "inputs",
            [
                Tensor.of_bytes("IMAGE", [jpeg.tobytes()]),
                Tensor.of_bytes("TEXT", [p.encode() for p in self._vocabulary]),
            ],
            outputs=OUTPUTS,
        )
        t1 = time.perf_counter()
        error = ""
        for attempt in range(self.retries + 1):
            try:
                resp = self.client.post(
                    self.url,
                    content=body,
                    headers={HEADER_LENGTH: str(head), "Content-Type": "application/octet-stream"},
                )
                if resp.status_code != 200:
                    raise ProtocolError(f"HTTP {resp.status_code}: {resp.text[:200]}")
                hl = resp.headers.get(HEADER_LENGTH)
                instances = self._parse(resp.content, int(hl) if hl and hl.isdigit() else None, frame)
                t2 = time.perf_counter()
                times = {"preprocess": round((t1 - t0) * 1e3, 2), "remote": round((t2 - t1) * 1e3, 2)}
                return Perception(frame.seq, frame.t_s, instances, times)
            except (httpx.HTTPError, ProtocolError, ValueError) as exc:
                error = f"{type(exc).__name__}: {exc}"
                log.warning("perception.remote_failed", attempt=attempt + 1, error=error[:300], seq=frame.seq)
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

"""Local perception on the Jetson: Grounding DINO or OWL-ViT (open-vocabulary boxes) + SAM
(box-prompted masks) as ONNX through onnxruntime. The only module that imports onnxruntime.

OWL-ViT comes as two models (NanoOWL's split): a text encoder run once per vocabulary (CLIP BPE
queries -> text embeddings) and an image model that takes those embeddings and returns per-patch
query logits and boxes.

Sessions are opened with the configured providers in order (TensorRT -> CUDA -> CPU; those not
compiled into this onnxruntime are skipped), with TensorRT's engine cache on (a first engine build
takes minutes on an Orin). Every tensor named in the manifest is checked against the
session (name, rank, fixed sizes, dtype) before the first frame, and one warm-up inference runs at
start-up; the providers actually in use and the warm-up time are logged and reported to the safety
check. Detected phrases are the vocabulary's own phrases, so matching is exact here; captions come
from the ground station (Tokenize Anything has no ONNX export).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from flight_app.logs import get_logger
from flight_app.perception.manifest import Manifest, ManifestError, TensorSpec, load_manifest
from flight_app.perception.model_io import (
    ClipBpe,
    ImageInput,
    TextInputs,
    WordPiece,
    grounding_detections,
    grounding_text,
    owl_detections,
    sam_box_prompt,
    sam_mask,
)
from flight_app.perception.types import Instance, Perception
from flight_app.sources.frames import Frame

log = get_logger("perception")

PROVIDERS = {"tensorrt": "TensorrtExecutionProvider", "cuda": "CUDAExecutionProvider", "cpu": "CPUExecutionProvider"}
_ORT_DTYPES = {
    "tensor(float)": "float32",
    "tensor(float16)": "float16",
    "tensor(int64)": "int64",
    "tensor(int32)": "int32",
    "tensor(bool)": "bool",
    "tensor(uint8)": "uint8",
}


def _onnxruntime() -> Any:
    """onnxruntime is an install choice (PyPI's CPU build, or NVIDIA's GPU wheel on a Jetson), so
    its absence is a clear error, not an ImportError at start-up."""
    try:
        import onnxruntime
    except ImportError:
        raise ManifestError(
            "onnxruntime is not installed: pip install 'flight-app[cpu]', or NVIDIA's onnxruntime-gpu wheel "
            "(scripts/install-jetson.sh WHEEL)"
        ) from None
    return onnxruntime


def open_session(path: Path, providers: Sequence[str], trt_cache_dir: Path | None) -> Any:
    ort = _onnxruntime()
    available = set(ort.get_available_providers())
    chosen: list[Any] = []
    for p in providers:
        name = PROVIDERS[p]
        if name not in available:
            continue
        if name == "TensorrtExecutionProvider" and trt_cache_dir is not None:
            opts = {
                "trt_engine_cache_enable": True,
                "trt_engine_cache_path": str(trt_cache_dir),
                "trt_timing_cache_enable": True,
                "trt_fp16_enable": True,
            }
            chosen.append((name, opts))
        else:
            chosen.append(name)
    if not chosen:
        raise ManifestError(f"none of the providers {list(providers)} is in this onnxruntime ({sorted(available)})")
    so = ort.SessionOptions()
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), so, providers=chosen)
    except Exception as exc:  # onnxruntime raises its own Fail / InvalidProtobuf / ... types
        raise ManifestError(f"{path}: onnxruntime cannot load it: {str(exc).splitlines()[0][:300]}") from None


def check_tensors(args: Sequence[Any], specs: dict[str, TensorSpec], what: str, *, all_listed: bool = False) -> None:
    """Compare the session's inputs or outputs with the manifest's specs (ManifestError on the first
    difference). ``all_listed``: every tensor of the model must be in the manifest (inputs: the
    perceptor feeds exactly what the manifest lists)."""
    have = {a.name: a for a in args}
    if all_listed:
        unlisted = sorted(set(have) - {s.name for s in specs.values()})
        if unlisted:
            raise ManifestError(f"{what}: the model needs {', '.join(unlisted)}, which the manifest does not list")
    for logical, spec in specs.items():
        arg = have.get(spec.name)
        if arg is None:
            raise ManifestError(
                f"{what}: no tensor {spec.name!r} (for {logical}); the model has {', '.join(sorted(have))}"
            )
        dtype = _ORT_DTYPES.get(arg.type, arg.type)
        if dtype != spec.dtype:
            raise ManifestError(f"{what}: tensor {spec.name!r} is {dtype}, the manifest says {spec.dtype}")
        shape = list(arg.shape)
        if len(shape) != len(spec.shape) or any(
            want != -1 and isinstance(got, int) and got != want for got, want in zip(shape, spec.shape, strict=False)
        ):
            raise ManifestError(f"{what}: tensor {spec.name!r} has shape {shape}, the manifest says {list(spec.shape)}")


def box_footprint(
    box_xyxy_px: tuple[float, float, float, float], height_px: int, width_px: int, fraction: float
) -> npt.NDArray[np.bool_]:
    """The mask without a segmenter (a manifest with no ``[segmenter]``): the box's centre,
    ``fraction`` of its width and height. A detector's box around a building also holds ground and
    sky at its edges; its centre is mostly the object, so fewer wrong depth points get its label."""
    x0, y0, x1, y1 = box_xyxy_px
    cx, cy, half_w, half_h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * fraction / 2, (y1 - y0) * fraction / 2
    m = np.zeros((height_px, width_px), np.bool_)
    c0, c1 = max(0, round(cx - half_w)), min(width_px, round(cx + half_w))
    r0, r1 = max(0, round(cy - half_h)), min(height_px, round(cy + half_h))
    m[r0:r1, c0:c1] = True
    return m


def _np_dtype(spec: TensorSpec) -> Any:
    return np.dtype("bool" if spec.dtype == "bool" else spec.dtype)


class OnnxPerceptor:
    name = "onnx"

    def __init__(
        self,
        manifest_path: Path | str,
        *,
        providers: Sequence[str] = ("tensorrt", "cuda", "cpu"),
        trt_cache_dir: Path | None = None,
        box_threshold: float | None = None,
        text_threshold: float | None = None,
        box_mask_fraction: float = 0.6,
    ) -> None:
        self.manifest_path = Path(manifest_path)
        self.box_mask_fraction = box_mask_fraction
        self.m: Manifest
        self.m, self.files = load_manifest(self.manifest_path)
        d = self.m.detector
        self.box_threshold = d.box_threshold if box_threshold is None else box_threshold
        self.text_threshold = d.text_threshold if text_threshold is None else text_threshold
        self.det = open_session(self.files["detector"], providers, trt_cache_dir)
        check_tensors(self.det.get_inputs(), d.inputs, "detector input", all_listed=True)
        check_tensors(self.det.get_outputs(), d.outputs, "detector output")
        self.wordpiece: WordPiece | None = None
        self.clip: ClipBpe | None = None
        self.text_enc: Any = None
        self.max_queries = 0
        if d.kind == "grounding_dino":
            self.wordpiece = WordPiece.from_lines(self.files["tokenizer"].read_text().splitlines())
            self.max_text_len = d.inputs["input_ids"].shape[1]
        else:
            self._open_clip_text(providers, trt_cache_dir)
        self.enc: Any = None
        self.dec: Any = None
        if self.m.segmenter is not None:
            self._open_segmenter(providers, trt_cache_dir)
        img = d.inputs["image"].shape
        self.input_hw = (img[2], img[3])
        if min(self.input_hw) <= 0 or self.max_text_len <= 0:
            raise ManifestError("detector image and the text length must have fixed sizes in the manifest")
        self._det_input = ImageInput((self.input_hw[1], self.input_hw[0]), d.mean, d.std)
        self._sam_input = (
            ImageInput(
                (self.m.segmenter.image_size,) * 2,
                self.m.segmenter.mean,
                self.m.segmenter.std,
                unit=1.0,
                pad_square=True,
            )
            if self.m.segmenter is not None
            else None
        )
        self.providers_in_use: list[str] = list(self.det.get_providers())
        self._vocabulary: tuple[str, ...] = ()
        self._text: TextInputs | None = None
        self._text_embeds: npt.NDArray[np.float32] | None = None
        self.warmup_ms = self._warm_up()
        log.info(
            "perception.onnx_ready",
            providers=self.providers_in_use,
            warmup_ms=self.warmup_ms,
            segmenter=self.m.segmenter is not None,
        )

    def _open_clip_text(self, providers: Sequence[str], trt_cache_dir: Path | None) -> None:
        """OWL-ViT's text side: CLIP's BPE and the text encoder session."""
        d = self.m.detector
        try:
            vocab = json.loads(self.files["tokenizer"].read_text())
            self.clip = ClipBpe(vocab, self.files["merges"].read_text().splitlines())
        except (ValueError, TypeError) as exc:
            raise ManifestError(f"detector.tokenizer / merges: not a CLIP BPE vocabulary: {exc}") from None
        self.text_enc = open_session(self.files["text_encoder"], providers, trt_cache_dir)
        check_tensors(self.text_enc.get_inputs(), d.text_inputs, "text encoder input", all_listed=True)
        check_tensors(self.text_enc.get_outputs(), d.text_outputs, "text encoder output")
        self.max_text_len = d.text_inputs["input_ids"].shape[1]
        self.max_queries = d.text_inputs["input_ids"].shape[0]  # -1: as many as the vocabulary

    def _open_segmenter(self, providers: Sequence[str], trt_cache_dir: Path | None) -> None:
        """SAM's image encoder and prompt decoder sessions, their tensors checked against the manifest."""
        s = self.m.segmenter
        assert s is not None
        self.enc = open_session(self.files["encoder"], providers, trt_cache_dir)
        self.dec = open_session(self.files["decoder"], providers, trt_cache_dir)
        check_tensors(self.enc.get_inputs(), s.encoder_inputs, "segmenter encoder input", all_listed=True)
        check_tensors(self.enc.get_outputs(), s.encoder_outputs, "segmenter encoder output")
        check_tensors(self.dec.get_inputs(), s.decoder_inputs, "segmenter decoder input", all_listed=True)
        check_tensors(self.dec.get_outputs(), s.decoder_outputs, "segmenter decoder output")

    def _warm_up(self) -> float:
        """One inference on a grey frame: its time, and proof that the models give numbers (a bad
        normalisation or broken weights give NaN for every frame, which must fail here, not in flight)."""
        h, w = self.input_hw
        frame_rgb = np.full((h, w, 3), 128, np.uint8)
        self.set_vocabulary(["object"])
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):  # an overflowing normalisation is reported below, not warned
            logits, boxes = self._detect(frame_rgb)
        if not (np.isfinite(logits).all() and np.isfinite(boxes).all()):
            raise ManifestError(f"{self.manifest_path}: the detector gives non-finite outputs on the warm-up frame")
        if self.enc is not None:
            self._segment(frame_rgb, [(0.0, 0.0, w / 2, h / 2)])
        ms = round((time.perf_counter() - t0) * 1000.0, 1)
        self.set_vocabulary([])
        return ms

    # ------------------------------------------------------------------ Perceptor
    def set_vocabulary(self, landmarks: Sequence[str]) -> None:
        """Encode the text once: Grounding DINO's token tensors, or OWL-ViT's query embeddings."""
        self._vocabulary = tuple(landmarks)
        self._text, self._text_embeds = None, None
        if not landmarks:
            return
        if self.wordpiece is not None:
            self._text = grounding_text(self.wordpiece, landmarks, self.max_text_len)
            return
        assert self.clip is not None
        phrases = list(landmarks)
        if self.max_queries > 0:
            if len(phrases) > self.max_queries:
                raise ValueError(f"{len(phrases)} landmarks; the text encoder takes {self.max_queries} queries")
            phrases += [""] * (self.max_queries - len(phrases))  # padding queries, ignored afterwards
        ids, mask = self.clip.queries(phrases, self.max_text_len)
        ti = self.m.detector.text_inputs
        (emb,) = self.text_enc.run(
            [self.m.detector.text_outputs["text_embeds"].name],
            {
                ti["input_ids"].name: ids.astype(_np_dtype(ti["input_ids"])),
                ti["attention_mask"].name: mask.astype(_np_dtype(ti["attention_mask"])),
            },
        )
        self._text_embeds = np.asarray(emb, np.float32)

    def describe(self) -> dict[str, Any]:
        return {
            "backend": self.name,
            "manifest": str(self.manifest_path),
            "files": {k: str(v) for k, v in self.files.items()},
            "providers": self.providers_in_use,
            "warmup_ms": self.warmup_ms,
        }

    def _detect(
        self, rgb: npt.NDArray[np.uint8], times: dict[str, float] | None = None
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        t0 = time.perf_counter()
        d = self.m.detector
        image, _ = self._det_input(rgb)
        values: dict[str, np.ndarray] = {"image": image}
        if self._text is not None:
            t = self._text
            values.update(
                input_ids=t.input_ids,
                attention_mask=t.attention_mask,
                position_ids=t.position_ids,
                token_type_ids=t.token_type_ids,
                text_token_mask=t.text_token_mask,
            )
        else:
            assert self._text_embeds is not None
            values["text_embeds"] = self._text_embeds
        # asarray: no copy where the dtype already matches (the 6 MB image buffer)
        feeds = {spec.name: np.asarray(values[k], _np_dtype(spec)) for k, spec in d.inputs.items() if k in values}
        t1 = time.perf_counter()
        logits, boxes = self.det.run([d.outputs["logits"].name, d.outputs["boxes"].name], feeds)
        if times is not None:
            times["preprocess"] = round((t1 - t0) * 1000, 2)
            times["detector"] = round((time.perf_counter() - t1) * 1000, 2)
        return np.asarray(logits, np.float32)[0], np.asarray(boxes, np.float32)[0]

    def _segment(
        self, rgb: npt.NDArray[np.uint8], boxes: Sequence[tuple[float, float, float, float]]
    ) -> list[npt.NDArray[np.bool_]]:
        assert self.enc is not None and self.dec is not None and self.m.segmenter is not None
        assert self._sam_input is not None
        s = self.m.segmenter
        h, w = rgb.shape[:2]
        image, scale = self._sam_input(rgb)
        (emb,) = self.enc.run([s.encoder_outputs["embeddings"].name], {s.encoder_inputs["image"].name: image})
        masks = []
        names = [s.decoder_outputs["low_res_masks"].name, s.decoder_outputs["iou_predictions"].name]
        di = s.decoder_inputs
        for box in boxes:
            coords, labels = sam_box_prompt(box, scale)
            low, quality = self.dec.run(
                names,
                {
                    di["embeddings"].name: emb,
                    di["point_coords"].name: coords,
                    di["point_labels"].name: labels,
                    di["mask_input"].name: np.zeros((1, 1, 256, 256), np.float32),
                    di["has_mask_input"].name: np.zeros((1,), np.float32),
                    di["orig_im_size"].name: np.array([h, w], np.float32),
                },
            )
            best = int(np.argmax(np.asarray(quality).reshape(-1)))
            masks.append(sam_mask(np.asarray(low)[0, best], s.image_size, scale, h, w, box))
        return masks

    def perceive(self, frame: Frame) -> Perception:
        if not self._vocabulary:
            return Perception(frame.seq, frame.t_s, note="no vocabulary")
        times: dict[str, float] = {}
        logits, boxes = self._detect(frame.rgb, times)
        t1 = time.perf_counter()
        h, w = frame.rgb.shape[:2]
        if self._text is not None:
            dets = grounding_detections(
                logits,
                boxes,
                self._text.phrase_tokens,
                width=w,
                height=h,
                box_threshold=self.box_threshold,
                text_threshold=self.text_threshold,
                iou_threshold=self.m.detector.nms_iou,
            )
        else:
            dets = owl_detections(
                logits,
                boxes,
                len(self._vocabulary),
                width=w,
                height=h,
                threshold=self.box_threshold,
                iou_threshold=self.m.detector.nms_iou,
            )
        t2 = time.perf_counter()
        if self.enc is not None and dets:
            masks = self._segment(frame.rgb, [d.box_xyxy_px for d in dets])
        else:
            masks = [box_footprint(d.box_xyxy_px, h, w, self.box_mask_fraction) for d in dets]
        t3 = time.perf_counter()
        times.update(postprocess=round((t2 - t1) * 1000, 2), segmenter=round((t3 - t2) * 1000, 2))
        instances = tuple(
            Instance(m, d.phrase_index + 1, self._vocabulary[d.phrase_index], d.score, d.box_xyxy_px)
            for d, m in zip(dets, masks, strict=True)
            if m.any()
        )
        return Perception(frame.seq, frame.t_s, instances, times)

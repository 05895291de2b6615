"""The model manifest (``models/manifest.toml``): which ONNX files the Jetson runs and what they
must look like. Pure: reading TOML and hashing files, no onnxruntime.

Loading validates everything that can be checked without a session (files present, sha256, the
tokenizer's vocabulary); :mod:`flight_app.perception.onnx_models` then checks every tensor's name,
shape and dtype against the session. Every problem is a :class:`ManifestError` naming the file,
key or tensor. ``models/README.md`` documents the format; ``scripts/export_models.py`` writes it.

Shapes: a positive number must match the model; ``-1`` accepts any size (a dynamic axis).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any, Literal

import tomli
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from flight_app.perception.types import PerceptionError

DType = Literal["float32", "float16", "int64", "int32", "bool", "uint8"]


class ManifestError(PerceptionError):
    """The models cannot be used as the manifest describes them (the message names file / tensor)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TensorSpec(_Strict):
    name: str = Field(min_length=1)
    shape: tuple[int, ...]
    dtype: DType


class DetectorSpec(_Strict):
    """Grounding DINO (image + tokenised text in one model) or OWL-ViT (a text encoder run once per
    vocabulary, and an image model that takes its text embeddings)."""

    kind: Literal["grounding_dino", "owlvit"] = "grounding_dino"
    file: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    tokenizer: str = Field(description="grounding_dino: WordPiece vocab.txt; owlvit: CLIP vocab.json")
    tokenizer_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    merges: str | None = Field(None, description="owlvit: CLIP merges.txt")
    merges_sha256: str | None = Field(None, pattern=r"^[0-9a-f]{64}$")
    text_encoder: str | None = Field(None, description="owlvit: the text encoder ONNX")
    text_encoder_sha256: str | None = Field(None, pattern=r"^[0-9a-f]{64}$")
    #: owlvit: logical -> tensor: input_ids, attention_mask / text_embeds
    text_inputs: dict[str, TensorSpec] = Field(default_factory=dict)
    text_outputs: dict[str, TensorSpec] = Field(default_factory=dict)
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    box_threshold: float = Field(0.35, ge=0.0, le=1.0)
    text_threshold: float = Field(0.25, ge=0.0, le=1.0)
    nms_iou: float = Field(0.5, gt=0.0, le=1.0)
    #: grounding_dino: image, input_ids, attention_mask [, position_ids, token_type_ids, text_token_mask];
    #: owlvit: image, text_embeds
    inputs: dict[str, TensorSpec]
    #: logical name -> tensor: logits, boxes
    outputs: dict[str, TensorSpec]


class SegmenterSpec(_Strict):
    kind: Literal["sam"] = "sam"
    encoder_file: str
    encoder_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    decoder_file: str
    decoder_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    image_size: int = Field(1024, ge=64, le=4096)
    mean: tuple[float, float, float] = (123.675, 116.28, 103.53)
    std: tuple[float, float, float] = (58.395, 57.12, 57.375)
    #: logical -> tensor: image
    encoder_inputs: dict[str, TensorSpec]
    #: logical -> tensor: embeddings
    encoder_outputs: dict[str, TensorSpec]
    #: logical -> tensor: embeddings, point_coords, point_labels, mask_input, has_mask_input, orig_im_size
    decoder_inputs: dict[str, TensorSpec]
    #: logical -> tensor: low_res_masks, iou_predictions
    decoder_outputs: dict[str, TensorSpec]


def _check_normalisation(mean: tuple[float, float, float], std: tuple[float, float, float]) -> None:
    """A zero, negative or non-finite std (or a non-finite mean) makes every input NaN or inf."""
    if not all(math.isfinite(v) for v in (*mean, *std)):
        raise ValueError(f"mean {mean} / std {std} must be finite")
    if not all(v > 0 for v in std):
        raise ValueError(f"std {std} must be positive (dividing by it normalises the image)")


class Manifest(_Strict):
    version: int = Field(1, ge=1, le=1)
    description: str = ""
    detector: DetectorSpec
    segmenter: SegmenterSpec | None = None

    @model_validator(mode="after")
    def _normalisation(self) -> Manifest:
        _check_normalisation(self.detector.mean, self.detector.std)
        if self.segmenter is not None:
            _check_normalisation(self.segmenter.mean, self.segmenter.std)
        return self


#: Logical tensors each section must name. Grounding DINO exports differ: NVIDIA TAO's takes
#: position_ids / token_type_ids / text_token_mask as inputs, Hugging Face's computes them inside;
#: whichever of those the manifest lists are fed.
REQUIRED = {
    "detector.outputs": {"logits", "boxes"},
    "segmenter.encoder_inputs": {"image"},
    "segmenter.encoder_outputs": {"embeddings"},
    "segmenter.decoder_inputs": {
        "embeddings",
        "point_coords",
        "point_labels",
        "mask_input",
        "has_mask_input",
        "orig_im_size",
    },
    "segmenter.decoder_outputs": {"low_res_masks", "iou_predictions"},
}


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_file(base: Path, rel: str, digest: str, key: str) -> Path:
    path = (base / rel).resolve()
    if not path.is_file():
        raise ManifestError(f"{key}: file {path} is missing")
    have = sha256_of(path)
    if have != digest:
        raise ManifestError(f"{key}: {path} has sha256 {have[:16]}..., the manifest says {digest[:16]}...")
    return path


def load_manifest(path: Path | str) -> tuple[Manifest, dict[str, Path]]:
    """Parse and validate the manifest; returns it and the resolved files by key."""
    path = Path(path)
    try:
        data: dict[str, Any] = tomli.loads(path.read_text())
    except FileNotFoundError:
        raise ManifestError(f"model manifest {path} is missing") from None
    except tomli.TOMLDecodeError as exc:
        raise ManifestError(f"model manifest {path} is not valid TOML: {exc}") from None
    try:
        m = Manifest.model_validate(data)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ManifestError(f"model manifest {path}: {where}: {first['msg']}") from None
    need_by_kind = {
        "grounding_dino": {"detector.inputs": {"image", "input_ids", "attention_mask"}},
        "owlvit": {
            "detector.inputs": {"image", "text_embeds"},
            "detector.text_inputs": {"input_ids", "attention_mask"},
            "detector.text_outputs": {"text_embeds"},
        },
    }[m.detector.kind]
    for key, need in {**REQUIRED, **need_by_kind}.items():
        section, field = key.split(".")
        spec = getattr(m, section)
        if spec is None:
            continue
        missing = need - set(getattr(spec, field))
        if missing:
            raise ManifestError(f"model manifest {path}: {key} lacks {', '.join(sorted(missing))}")
    base = path.parent
    d = m.detector
    files = {
        "detector": _check_file(base, d.file, d.sha256, "detector.file"),
        "tokenizer": _check_file(base, d.tokenizer, d.tokenizer_sha256, "detector.tokenizer"),
    }
    if d.kind == "owlvit":
        for key in ("merges", "text_encoder"):
            rel, digest = getattr(d, key), getattr(d, f"{key}_sha256")
            if rel is None or digest is None:
                raise ManifestError(f"model manifest {path}: an owlvit detector needs detector.{key} and its sha256")
            files[key] = _check_file(base, rel, digest, f"detector.{key}")
    if m.segmenter is not None:
        s = m.segmenter
        files["encoder"] = _check_file(base, s.encoder_file, s.encoder_sha256, "segmenter.encoder_file")
        files["decoder"] = _check_file(base, s.decoder_file, s.decoder_sha256, "segmenter.decoder_file")
    return m, files


# ------------------------------------------------------------------ writing (export time)
_ONNX_DTYPES = {1: "float32", 10: "float16", 7: "int64", 6: "int32", 9: "bool", 2: "uint8"}


def tensor_specs(onnx_file: Path, names: dict[str, str], *, outputs: bool) -> dict[str, dict[str, Any]]:
    """``{logical: {name, shape, dtype}}`` read from an ONNX file's graph (needs the ``onnx``
    package; dynamic axes become -1). ``names``: logical name -> tensor name."""
    import onnx

    graph = onnx.load(str(onnx_file), load_external_data=False).graph
    values = {v.name: v for v in (graph.output if outputs else graph.input)}
    out: dict[str, dict[str, Any]] = {}
    for logical, name in names.items():
        if name not in values:
            raise ManifestError(f"{onnx_file}: no {'output' if outputs else 'input'} {name!r} (has {sorted(values)})")
        t = values[name].type.tensor_type
        shape = [d.dim_value if d.HasField("dim_value") else -1 for d in t.shape.dim]
        out[logical] = {"name": name, "shape": shape, "dtype": _ONNX_DTYPES.get(t.elem_type, str(t.elem_type))}
    return out


def write_manifest(
    directory: Path,
    *,
    detector: Path,
    tokenizer: Path,
    detector_inputs: dict[str, str],
    detector_outputs: dict[str, str],
    encoder: Path | None = None,
    decoder: Path | None = None,
    encoder_names: tuple[dict[str, str], dict[str, str]] | None = None,
    decoder_names: tuple[dict[str, str], dict[str, str]] | None = None,
    description: str = "",
    detector_options: dict[str, Any] | None = None,
    kind: str = "grounding_dino",
    merges: Path | None = None,
    text_encoder: Path | None = None,
    text_names: tuple[dict[str, str], dict[str, str]] | None = None,
) -> Path:
    """Write ``directory/manifest.toml`` for model files in ``directory`` (hashes and tensor specs
    read from the files themselves, so the manifest cannot disagree with them)."""
    import tomli_w

    data: dict[str, Any] = {"version": 1, "description": description}
    data["detector"] = {
        "kind": kind,
        "file": detector.name,
        "sha256": sha256_of(detector),
        "tokenizer": tokenizer.name,
        "tokenizer_sha256": sha256_of(tokenizer),
        **(detector_options or {}),
        "inputs": tensor_specs(detector, detector_inputs, outputs=False),
        "outputs": tensor_specs(detector, detector_outputs, outputs=True),
    }
    if merges is not None and text_encoder is not None and text_names is not None:
        data["detector"].update(
            merges=merges.name,
            merges_sha256=sha256_of(merges),
            text_encoder=text_encoder.name,
            text_encoder_sha256=sha256_of(text_encoder),
            text_inputs=tensor_specs(text_encoder, text_names[0], outputs=False),
            text_outputs=tensor_specs(text_encoder, text_names[1], outputs=True),
        )
    if encoder is not None and decoder is not None and encoder_names and decoder_names:
        data["segmenter"] = {
            "kind": "sam",
            "encoder_file": encoder.name,
            "encoder_sha256": sha256_of(encoder),
            "decoder_file": decoder.name,
            "decoder_sha256": sha256_of(decoder),
            "encoder_inputs": tensor_specs(encoder, encoder_names[0], outputs=False),
            "encoder_outputs": tensor_specs(encoder, encoder_names[1], outputs=True),
            "decoder_inputs": tensor_specs(decoder, decoder_names[0], outputs=False),
            "decoder_outputs": tensor_specs(decoder, decoder_names[1], outputs=True),
        }
    path = directory / "manifest.toml"
    path.write_text(tomli_w.dumps(data))
    return path

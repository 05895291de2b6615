"""Tiny stand-ins for the real exports, for tests and for `flight-app bench perception` where no real
model is installed: the same tensor names, shapes and dtypes as the Grounding DINO (NVIDIA TAO
layout), OWL-ViT (NanoOWL's text encoder + image model split, 768 x 768, CLIP BPE) and SAM
exports, with a few operators that produce known outputs, so the whole loading, validation, pre-
and post-processing path runs through real onnxruntime sessions.

* detector: query 0 is the box ``box_cxcywh`` and its logits are high exactly on the tokens equal to
  ``hit_token`` (so it is labelled with whichever vocabulary phrase contains that word); the other
  queries score low. The image and every text input feed the graph (multiplied by 0).
* SAM encoder: 16x16 average pooling and a 1x1 convolution to [1, 256, 64, 64].
* SAM decoder: low-resolution logits that are positive inside the prompt box (the two points), so
  the mask comes out as the box.

Needs the ``onnx`` package (a development dependency); writes ``manifest.toml`` beside the files
with :func:`~flight_app.perception.manifest.write_manifest`, as ``scripts/export_models.py`` does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flight_app.perception.manifest import write_manifest

TEXT_LEN = 256
QUERIES = 900
DET_HW = (544, 960)
SAM_SIZE = 1024
#: A small WordPiece vocabulary that covers the test and benchmark phrases.
VOCAB = [
    "[PAD]",
    "[UNK]",
    "[CLS]",
    "[SEP]",
    ".",
    "?",
    "red",
    "brick",
    "building",
    "radio",
    "tower",
    "parking",
    "lot",
    "white",
    "blue",
    "ware",
    "##house",
    "road",
    "car",
    "object",
    "tall",
    "yellow",
    "house",
    "pond",
    "tree",
]


def _tensor(name: str, dtype: Any, shape: list[int | str]) -> Any:
    from onnx import helper

    return helper.make_tensor_value_info(name, dtype, shape)


def _const(name: str, value: np.ndarray) -> Any:
    from onnx import helper, numpy_helper

    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))


def _save(graph: Any, path: Path) -> None:
    import onnx
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def detector_model(path: Path, *, hit_token: int, box_cxcywh: tuple[float, float, float, float]) -> None:
    from onnx import TensorProto as T
    from onnx import helper

    n = helper.make_node
    low = np.full((1, QUERIES - 1, TEXT_LEN), -8.0, np.float32)
    boxes = np.tile(np.array([0.5, 0.5, 0.1, 0.1], np.float32), (1, QUERIES, 1))
    boxes[0, 0] = box_cxcywh
    nodes = [
        _const("hit", np.array(hit_token, np.int64)),
        _const("ten", np.array(16.0, np.float32)),
        _const("eight", np.array(8.0, np.float32)),
        _const("zero", np.array(0.0, np.float32)),
        _const("low", low),
        _const("boxes_c", boxes),
        n("Equal", ["input_ids", "hit"], ["is_hit"]),
        n("Cast", ["is_hit"], ["is_hit_f"], to=T.FLOAT),
        n("Mul", ["is_hit_f", "ten"], ["hit16"]),
        n("Sub", ["hit16", "eight"], ["q0"]),  # +8 on the hit token, -8 elsewhere: [1, L]
        n("Unsqueeze", ["q0", "axis1"], ["q0_3d"]),
        n("Concat", ["q0_3d", "low"], ["logits_c"], axis=1),
        # Every other input feeds the graph, times zero.
        n("ReduceMean", ["inputs"], ["img_mean"], keepdims=0),
        n("Cast", ["attention_mask"], ["am_f"], to=T.FLOAT),
        n("Cast", ["position_ids"], ["pi_f"], to=T.FLOAT),
        n("Cast", ["token_type_ids"], ["tt_f"], to=T.FLOAT),
        n("Cast", ["text_token_mask"], ["tm_f"], to=T.FLOAT),
        n("ReduceSum", ["am_f"], ["am_s"], keepdims=0),
        n("ReduceSum", ["pi_f"], ["pi_s"], keepdims=0),
        n("ReduceSum", ["tt_f"], ["tt_s"], keepdims=0),
        n("ReduceSum", ["tm_f"], ["tm_s"], keepdims=0),
        n("Sum", ["img_mean", "am_s", "pi_s", "tt_s", "tm_s"], ["all_s"]),
        n("Mul", ["all_s", "zero"], ["nothing"]),
        n("Add", ["logits_c", "nothing"], ["pred_logits"]),
        n("Add", ["boxes_c", "nothing"], ["pred_boxes"]),
    ]
    nodes.insert(0, _const("axis1", np.array([1], np.int64)))
    graph = helper.make_graph(
        nodes,
        "tiny_grounding_dino",
        [
            _tensor("inputs", T.FLOAT, [1, 3, *DET_HW]),
            _tensor("input_ids", T.INT64, [1, TEXT_LEN]),
            _tensor("attention_mask", T.INT64, [1, TEXT_LEN]),
            _tensor("position_ids", T.INT64, [1, TEXT_LEN]),
            _tensor("token_type_ids", T.INT64, [1, TEXT_LEN]),
            _tensor("text_token_mask", T.BOOL, [1, TEXT_LEN, TEXT_LEN]),
        ],
        [_tensor("pred_logits", T.FLOAT, [1, QUERIES, TEXT_LEN]), _tensor("pred_boxes", T.FLOAT, [1, QUERIES, 4])],
    )
    _save(graph, path)


def sam_encoder_model(path: Path) -> None:
    from onnx import TensorProto as T
    from onnx import helper

    w = np.full((256, 3, 1, 1), 0.01, np.float32)
    nodes = [
        _const("w", w),
        helper.make_node("AveragePool", ["image"], ["pooled"], kernel_shape=[16, 16], strides=[16, 16]),
        helper.make_node("Conv", ["pooled", "w"], ["image_embeddings"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_sam_encoder",
        [_tensor("image", T.FLOAT, [1, 3, SAM_SIZE, SAM_SIZE])],
        [_tensor("image_embeddings", T.FLOAT, [1, 256, 64, 64])],
    )
    _save(graph, path)


def sam_decoder_model(path: Path) -> None:
    from onnx import TensorProto as T
    from onnx import helper

    n = helper.make_node
    centres = ((np.arange(256, dtype=np.float32) + 0.5) * (SAM_SIZE / 256)).astype(np.float32)
    nodes = [
        _const("gx", centres.reshape(1, 256)),  # x along columns
        _const("gy", centres.reshape(256, 1)),  # y along rows
        _const("i0", np.array(0, np.int64)),
        _const("i1", np.array(1, np.int64)),
        _const("zero", np.array(0.0, np.float32)),
        _const("quality", np.array([[0.9]], np.float32)),
        _const("shape4", np.array([1, 1, 256, 256], np.int64)),
        n("Gather", ["point_coords", "i0"], ["pc"], axis=0),  # [N, 2]
        n("Gather", ["pc", "i0"], ["p0"], axis=0),  # [2]: first corner
        n("Gather", ["pc", "i1"], ["p1"], axis=0),
        n("Gather", ["p0", "i0"], ["x0"], axis=0),
        n("Gather", ["p0", "i1"], ["y0"], axis=0),
        n("Gather", ["p1", "i0"], ["x1"], axis=0),
        n("Gather", ["p1", "i1"], ["y1"], axis=0),
        n("Sub", ["gx", "x0"], ["a"]),
        n("Sub", ["x1", "gx"], ["b"]),
        n("Sub", ["gy", "y0"], ["c"]),
        n("Sub", ["y1", "gy"], ["d"]),
        n("Min", ["a", "b"], ["ab"]),  # [1, 256]
        n("Min", ["c", "d"], ["cd"]),  # [256, 1]
        n("Min", ["ab", "cd"], ["m2"]),  # [256, 256]: positive inside the box
        n("ReduceMean", ["image_embeddings"], ["e"], keepdims=0),
        n("ReduceSum", ["point_labels"], ["l"], keepdims=0),
        n("ReduceSum", ["mask_input"], ["mi"], keepdims=0),
        n("ReduceSum", ["has_mask_input"], ["hm"], keepdims=0),
        n("ReduceSum", ["orig_im_size"], ["os"], keepdims=0),
        n("Sum", ["e", "l", "mi", "hm", "os"], ["s"]),
        n("Mul", ["s", "zero"], ["nothing"]),
        n("Add", ["m2", "nothing"], ["m2z"]),
        n("Reshape", ["m2z", "shape4"], ["low_res_masks"]),
        n("Add", ["quality", "nothing"], ["iou_predictions"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_sam_decoder",
        [
            _tensor("image_embeddings", T.FLOAT, [1, 256, 64, 64]),
            _tensor("point_coords", T.FLOAT, [1, "num_points", 2]),
            _tensor("point_labels", T.FLOAT, [1, "num_points"]),
            _tensor("mask_input", T.FLOAT, [1, 1, 256, 256]),
            _tensor("has_mask_input", T.FLOAT, [1]),
            _tensor("orig_im_size", T.FLOAT, [2]),
        ],
        [_tensor("low_res_masks", T.FLOAT, [1, 1, 256, 256]), _tensor("iou_predictions", T.FLOAT, [1, 1])],
    )
    _save(graph, path)


#: The tensor names of NVIDIA TAO's Grounding DINO export and of segment-anything's SAM exports.
DETECTOR_INPUTS = {
    "image": "inputs",
    "input_ids": "input_ids",
    "attention_mask": "attention_mask",
    "position_ids": "position_ids",
    "token_type_ids": "token_type_ids",
    "text_token_mask": "text_token_mask",
}
DETECTOR_OUTPUTS = {"logits": "pred_logits", "boxes": "pred_boxes"}
ENCODER_NAMES = ({"image": "image"}, {"embeddings": "image_embeddings"})
DECODER_NAMES = (
    {
        "embeddings": "image_embeddings",
        "point_coords": "point_coords",
        "point_labels": "point_labels",
        "mask_input": "mask_input",
        "has_mask_input": "has_mask_input",
        "orig_im_size": "orig_im_size",
    },
    {"low_res_masks": "low_res_masks", "iou_predictions": "iou_predictions"},
)


def write_tiny_models(
    directory: Path,
    *,
    hit_word: str = "tower",
    box_cxcywh: tuple[float, float, float, float] = (0.5, 0.25, 0.2, 0.3),
    segmenter: bool = True,
) -> Path:
    """Write the tiny models, the vocabulary and ``manifest.toml`` into ``directory``; returns the
    manifest's path."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "vocab.txt").write_text("\n".join(VOCAB) + "\n")
    detector_model(directory / "detector.onnx", hit_token=VOCAB.index(hit_word), box_cxcywh=box_cxcywh)
    if segmenter:
        sam_encoder_model(directory / "sam_encoder.onnx")
        sam_decoder_model(directory / "sam_decoder.onnx")
    return write_manifest(
        directory,
        detector=directory / "detector.onnx",
        tokenizer=directory / "vocab.txt",
        detector_inputs=DETECTOR_INPUTS,
        detector_outputs=DETECTOR_OUTPUTS,
        encoder=directory / "sam_encoder.onnx" if segmenter else None,
        decoder=directory / "sam_decoder.onnx" if segmenter else None,
        encoder_names=ENCODER_NAMES,
        decoder_names=DECODER_NAMES,
        description="tiny test models with the real exports' tensor names, shapes and dtypes",
        detector_options={"box_threshold": 0.35, "text_threshold": 0.25},
    )


# ------------------------------------------------------------------ OWL-ViT (NanoOWL's two-model split)
OWL_WORDS = ("red", "brick", "building", "radio", "tower", "parking", "lot", "object", "blue", "warehouse")
OWL_EMBED = 8
OWL_PATCHES = 4
OWL_CONTEXT = 16


def clip_vocab_and_merges() -> tuple[dict[str, int], list[str]]:
    """A tiny CLIP BPE vocabulary: bytes, every prefix of ``OWL_WORDS`` and the word-end tokens,
    with the merges that build each word left to right (merges of different words interfere, as in
    any BPE: "warehouse" ends up in pieces; "radio" and "tower" come out whole)."""
    from flight_app.perception.model_io import _bytes_to_unicode

    tokens = list(_bytes_to_unicode().values())
    tokens += [t + "</w>" for t in tokens]
    merges = ["#version: 0.2"]
    for word in OWL_WORDS:
        for k in range(2, len(word) + 1):
            left, right = word[: k - 1], word[k - 1]
            end = "</w>" if k == len(word) else ""
            merges.append(f"{left} {right}{end}")
            tokens.append(word[:k] + end)
    vocab: dict[str, int] = {}
    for t in [*tokens, "<|startoftext|>", "<|endoftext|>"]:
        vocab.setdefault(t, len(vocab))
    return vocab, merges


def owl_text_encoder_model(path: Path, vocab: dict[str, int], hit_word: str) -> None:
    """input_ids / attention_mask [Q, 16] -> text_embeds [Q, 8]: the sum of token embeddings; only
    ``hit_word`` has one (axis 0), so a query's embedding says whether it contains that word."""
    from onnx import TensorProto as T
    from onnx import helper

    table = np.zeros((len(vocab), OWL_EMBED), np.float32)
    table[vocab[hit_word + "</w>"], 0] = 1.0
    n = helper.make_node
    nodes = [
        _const("table", table),
        _const("zero", np.array(0.0, np.float32)),
        n("Gather", ["table", "input_ids"], ["per_token"], axis=0),  # [Q, 16, 8]
        n("ReduceSum", ["per_token", "axis1"], ["summed"], keepdims=0),  # [Q, 8]
        n("Cast", ["attention_mask"], ["m_f"], to=T.FLOAT),
        n("ReduceSum", ["m_f"], ["m_s"], keepdims=0),
        n("Mul", ["m_s", "zero"], ["nothing"]),
        n("Add", ["summed", "nothing"], ["text_embeds"]),
    ]
    nodes.insert(0, _const("axis1", np.array([1], np.int64)))
    graph = helper.make_graph(
        nodes,
        "tiny_owlvit_text",
        [
            _tensor("input_ids", T.INT64, ["queries", OWL_CONTEXT]),
            _tensor("attention_mask", T.INT64, ["queries", OWL_CONTEXT]),
        ],
        [_tensor("text_embeds", T.FLOAT, ["queries", OWL_EMBED])],
    )
    _save(graph, path)


def owl_image_model(path: Path, box_cxcywh: tuple[float, float, float, float]) -> None:
    """pixel_values [1, 3, 768, 768] + text_embeds [Q, 8] -> logits [1, 4, Q], pred_boxes [1, 4, 4]:
    patch 0 scores +8 on queries whose embedding has axis 0 set, every other logit is -8."""
    from onnx import TensorProto as T
    from onnx import helper

    w = np.zeros((OWL_PATCHES, OWL_EMBED), np.float32)
    w[0, 0] = 16.0
    boxes = np.tile(np.array([0.5, 0.5, 0.1, 0.1], np.float32), (1, OWL_PATCHES, 1))
    boxes[0, 0] = box_cxcywh
    n = helper.make_node
    nodes = [
        _const("w", w),
        _const("eight", np.array(8.0, np.float32)),
        _const("zero", np.array(0.0, np.float32)),
        _const("boxes_c", boxes),
        _const("axis0", np.array([0], np.int64)),
        n("Transpose", ["text_embeds"], ["te_t"], perm=[1, 0]),  # [8, Q]
        n("MatMul", ["w", "te_t"], ["raw"]),  # [4, Q]
        n("Sub", ["raw", "eight"], ["lg"]),
        n("ReduceMean", ["pixel_values"], ["img_mean"], keepdims=0),
        n("Mul", ["img_mean", "zero"], ["nothing"]),
        n("Add", ["lg", "nothing"], ["lg2"]),
        n("Unsqueeze", ["lg2", "axis0"], ["logits"]),
        n("Add", ["boxes_c", "nothing"], ["pred_boxes"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_owlvit_image",
        [_tensor("pixel_values", T.FLOAT, [1, 3, 768, 768]), _tensor("text_embeds", T.FLOAT, ["queries", OWL_EMBED])],
        [_tensor("logits", T.FLOAT, [1, OWL_PATCHES, "queries"]), _tensor("pred_boxes", T.FLOAT, [1, OWL_PATCHES, 4])],
    )
    _save(graph, path)


def write_tiny_owl_models(
    directory: Path,
    *,
    hit_word: str = "tower",
    box_cxcywh: tuple[float, float, float, float] = (0.5, 0.25, 0.2, 0.3),
) -> Path:
    """An OWL-ViT text encoder + image model pair and their manifest (no segmenter)."""
    import json

    directory.mkdir(parents=True, exist_ok=True)
    vocab, merges = clip_vocab_and_merges()
    (directory / "vocab.json").write_text(json.dumps(vocab))
    (directory / "merges.txt").write_text("\n".join(merges) + "\n")
    owl_text_encoder_model(directory / "owl_text.onnx", vocab, hit_word)
    owl_image_model(directory / "owl_image.onnx", box_cxcywh)
    return write_manifest(
        directory,
        kind="owlvit",
        detector=directory / "owl_image.onnx",
        tokenizer=directory / "vocab.json",
        merges=directory / "merges.txt",
        text_encoder=directory / "owl_text.onnx",
        detector_inputs={"image": "pixel_values", "text_embeds": "text_embeds"},
        detector_outputs={"logits": "logits", "boxes": "pred_boxes"},
        text_names=({"input_ids": "input_ids", "attention_mask": "attention_mask"}, {"text_embeds": "text_embeds"}),
        description="tiny OWL-ViT stand-ins (NanoOWL's text / image split)",
        detector_options={
            "mean": [0.48145466, 0.4578275, 0.40821073],
            "std": [0.26862954, 0.26130258, 0.27577711],
            "box_threshold": 0.1,
        },
    )

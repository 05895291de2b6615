#!/usr/bin/env python3
"""Export the perception models to ONNX and write models/manifest.toml (see models/README.md).

Runs where the internet and PyTorch are available (a workstation, not the drone, never CI):

    pip install torch transformers segment-anything onnx
    python scripts/export_models.py --out models/ \
        --detector IDEA-Research/grounding-dino-tiny --sam-checkpoint sam_vit_b_01ec64.pth --sam-type vit_b

Then copy the output folder to the Jetson (/opt/flight-app/models) and run
`flight-app safety-check`, which loads the models with TensorRT (the first engine build takes
minutes; the engine cache keeps it) and reports the providers in use.

* Detector: Hugging Face's Grounding DINO at a fixed input size (default 544 x 960, NVIDIA TAO's),
  256 text tokens; inputs pixel_values / input_ids / attention_mask / token_type_ids (position ids and
  the phrase-wise text mask are computed inside the HF model), outputs logits [1, 900, 256] and
  pred_boxes [1, 900, 4]. The tokenizer's vocab.txt is written beside it.
* Segmenter: segment-anything's image encoder ([1, 3, 1024, 1024] normalised, padded input ->
  image_embeddings [1, 256, 64, 64]) and its prompt decoder (SamOnnxModel, the official export:
  image_embeddings, point_coords, point_labels, mask_input, has_mask_input, orig_im_size -> masks,
  iou_predictions, low_res_masks). MobileSAM's checkpoint works with --sam-type vit_t when the
  mobile_sam package is installed instead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flight_app.perception.manifest import write_manifest  # noqa: E402

OPSET = 17


def export_detector(out: Path, model_id: str, height: int, width: int, text_len: int = 256) -> tuple[Path, Path]:
    import torch
    from transformers import AutoProcessor, GroundingDinoForObjectDetection

    processor = AutoProcessor.from_pretrained(model_id)
    model = GroundingDinoForObjectDetection.from_pretrained(model_id).eval()

    class Detector(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.m = model

        def forward(self, pixel_values, input_ids, attention_mask, token_type_ids):  # type: ignore[no-untyped-def]
            o = self.m(
                pixel_values=pixel_values,
                input_ids=input_ids,
                attention_mask=attention_mask,
                token_type_ids=token_type_ids,
            )
            return o.logits, o.pred_boxes

    text = processor.tokenizer("object .", padding="max_length", max_length=text_len, return_tensors="pt")
    args = (torch.zeros(1, 3, height, width), text["input_ids"], text["attention_mask"], text["token_type_ids"])
    path = out / "grounding_dino.onnx"
    torch.onnx.export(
        Detector(),
        args,
        str(path),
        input_names=["pixel_values", "input_ids", "attention_mask", "token_type_ids"],
        output_names=["logits", "pred_boxes"],
        opset_version=OPSET,
        do_constant_folding=True,
    )
    processor.tokenizer.save_vocabulary(str(out))  # writes vocab.txt
    return path, out / "vocab.txt"


def export_owlvit(out: Path, model_id: str, size: int = 768, context: int = 16) -> dict[str, Path]:
    """OWL-ViT as NanoOWL runs it: a text encoder (CLIP BPE queries -> projected text embeddings),
    run once per vocabulary, and an image model (pixels + those embeddings -> per-patch logits and
    boxes). Uses the Hugging Face model's own image_embedder / class_predictor / box_predictor."""
    import torch
    from transformers import OwlViTForObjectDetection, OwlViTProcessor

    processor = OwlViTProcessor.from_pretrained(model_id)
    model = OwlViTForObjectDetection.from_pretrained(model_id).eval()

    class Text(torch.nn.Module):
        def forward(self, input_ids, attention_mask):  # type: ignore[no-untyped-def]
            return model.owlvit.get_text_features(input_ids=input_ids, attention_mask=attention_mask)

    class Image(torch.nn.Module):
        def forward(self, pixel_values, text_embeds):  # type: ignore[no-untyped-def]
            feature_map = model.image_embedder(pixel_values=pixel_values)[0]
            b, h, w, d = feature_map.shape
            feats = feature_map.reshape(b, h * w, d)
            logits, _ = model.class_predictor(feats, text_embeds[None], None)
            boxes = model.box_predictor(feats, feature_map)
            return logits, boxes

    tok = processor.tokenizer(["object"], padding="max_length", max_length=context, return_tensors="pt")
    text_path, image_path = out / "owlvit_text.onnx", out / "owlvit_image.onnx"
    torch.onnx.export(
        Text(),
        (tok["input_ids"], tok["attention_mask"]),
        str(text_path),
        input_names=["input_ids", "attention_mask"],
        output_names=["text_embeds"],
        dynamic_axes={"input_ids": {0: "queries"}, "attention_mask": {0: "queries"}, "text_embeds": {0: "queries"}},
        opset_version=OPSET,
    )
    dim = model.config.text_config.projection_dim if hasattr(model.config.text_config, "projection_dim") else 512
    torch.onnx.export(
        Image(),
        (torch.zeros(1, 3, size, size), torch.zeros(1, dim)),
        str(image_path),
        input_names=["pixel_values", "text_embeds"],
        output_names=["logits", "pred_boxes"],
        dynamic_axes={"text_embeds": {0: "queries"}, "logits": {2: "queries"}},
        opset_version=OPSET,
    )
    processor.tokenizer.save_vocabulary(str(out))  # vocab.json + merges.txt
    return {"image": image_path, "text": text_path, "vocab": out / "vocab.json", "merges": out / "merges.txt"}


def export_sam(out: Path, checkpoint: Path, sam_type: str) -> tuple[Path, Path]:
    import torch

    if sam_type == "vit_t":
        from mobile_sam import sam_model_registry
        from mobile_sam.utils.onnx import SamOnnxModel
    else:
        from segment_anything import sam_model_registry
        from segment_anything.utils.onnx import SamOnnxModel

    sam = sam_model_registry[sam_type](checkpoint=str(checkpoint)).eval()
    encoder = out / "sam_encoder.onnx"
    torch.onnx.export(
        sam.image_encoder,
        (torch.zeros(1, 3, 1024, 1024),),
        str(encoder),
        input_names=["image"],
        output_names=["image_embeddings"],
        opset_version=OPSET,
    )
    decoder = out / "sam_decoder.onnx"
    onnx_model = SamOnnxModel(sam, return_single_mask=True)
    embed = sam.prompt_encoder.embed_dim
    size = sam.prompt_encoder.image_embedding_size
    dummy = {
        "image_embeddings": torch.randn(1, embed, *size),
        "point_coords": torch.randint(0, 1024, (1, 2, 2), dtype=torch.float),
        "point_labels": torch.tensor([[2.0, 3.0]]),
        "mask_input": torch.zeros(1, 1, 4 * size[0], 4 * size[1]),
        "has_mask_input": torch.tensor([0.0]),
        "orig_im_size": torch.tensor([480.0, 640.0]),
    }
    torch.onnx.export(
        onnx_model,
        tuple(dummy.values()),
        str(decoder),
        input_names=list(dummy),
        output_names=["masks", "iou_predictions", "low_res_masks"],
        dynamic_axes={"point_coords": {1: "num_points"}, "point_labels": {1: "num_points"}},
        opset_version=OPSET,
    )
    return encoder, decoder


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "models")
    ap.add_argument("--detector", default="IDEA-Research/grounding-dino-tiny", help="Hugging Face model id")
    ap.add_argument("--owlvit", metavar="MODEL_ID", help="export OWL-ViT (e.g. google/owlvit-base-patch32) instead")
    ap.add_argument("--det-size", default="544x960", help="fixed detector input HEIGHTxWIDTH")
    ap.add_argument("--sam-checkpoint", type=Path, help="SAM / MobileSAM checkpoint (.pth); omit: boxes only")
    ap.add_argument("--sam-type", default="vit_b", choices=["vit_b", "vit_l", "vit_h", "vit_t"])
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    h, w = (int(v) for v in args.det_size.lower().split("x"))
    enc = dec = None
    if args.sam_checkpoint is not None:
        enc, dec = export_sam(args.out, args.sam_checkpoint, args.sam_type)
    if args.owlvit:
        owl = export_owlvit(args.out, args.owlvit)
        detector: dict[str, object] = {
            "kind": "owlvit",
            "detector": owl["image"],
            "tokenizer": owl["vocab"],
            "merges": owl["merges"],
            "text_encoder": owl["text"],
            "text_names": (
                {"input_ids": "input_ids", "attention_mask": "attention_mask"},
                {"text_embeds": "text_embeds"},
            ),
            "detector_inputs": {"image": "pixel_values", "text_embeds": "text_embeds"},
            "detector_options": {
                "mean": [0.48145466, 0.4578275, 0.40821073],
                "std": [0.26862954, 0.26130258, 0.27577711],
                "box_threshold": 0.1,
            },
        }
        what = f"{args.owlvit} (text encoder + image model)"
    else:
        det, vocab = export_detector(args.out, args.detector, h, w)
        detector = {
            "detector": det,
            "tokenizer": vocab,
            "detector_inputs": {
                "image": "pixel_values",
                "input_ids": "input_ids",
                "attention_mask": "attention_mask",
                "token_type_ids": "token_type_ids",
            },
        }
        what = f"{args.detector} at {h}x{w}"
    manifest = write_manifest(
        args.out,
        **detector,  # type: ignore[arg-type]
        detector_outputs={"logits": "logits", "boxes": "pred_boxes"},
        encoder=enc,
        decoder=dec,
        encoder_names=({"image": "image"}, {"embeddings": "image_embeddings"}),
        decoder_names=(
            {k: k for k in ("point_coords", "point_labels", "mask_input", "has_mask_input", "orig_im_size")}
            | {"embeddings": "image_embeddings"},
            {"low_res_masks": "low_res_masks", "iou_predictions": "iou_predictions"},
        ),
        description=what + (f" + SAM {args.sam_type}" if enc else ""),
    )
    print(f"wrote {manifest}")  # noqa: T201
    return 0


if __name__ == "__main__":
    sys.exit(main())

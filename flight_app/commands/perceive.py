"""`flight-app perceive`: the perception models on pictures."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from flight_app.commands.base import CONFIG_HELP, EXIT_CHECK_FAILED, EXIT_OK, EXIT_USAGE, err, load, out


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    pc = sub.add_parser(
        "perceive", parents=[common], help="run the perception models on pictures (check them before a flight)"
    )
    pc.add_argument("images", nargs="+", metavar="IMAGE")
    pc.add_argument("--phrases", required=True, help='the landmarks to look for, comma-separated: "dog, bicycle"')
    pc.add_argument("--manifest", metavar="FILE", help="the models' manifest; default: the config's")
    pc.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    pc.add_argument("--box-threshold", type=float, metavar="P", help="default: the config's")
    pc.add_argument("--out", metavar="DIR", help="write IMAGE.perceived.png (masks, boxes, phrase, score) here")
    pc.add_argument("--json", action="store_true", help="print the result as one JSON object")
    pc.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    """Run the configured models on pictures: what was found, and annotated copies with ``--out``."""

    from flight_app.perception.onnx_models import OnnxPerceptor
    from flight_app.perception.types import PerceptionError

    config = load(args.config, args)
    p = config.perception
    phrases = [ph.strip() for ph in args.phrases.split(",") if ph.strip()]
    if not phrases:
        err("flight-app perceive: --phrases names no landmark")
        return EXIT_USAGE
    try:
        perceptor = OnnxPerceptor(
            Path(args.manifest) if args.manifest else p.manifest,
            providers=p.providers,
            trt_cache_dir=p.tensorrt_cache_dir,
            box_threshold=args.box_threshold if args.box_threshold is not None else p.box_threshold,
            text_threshold=p.text_threshold,
            box_mask_fraction=p.box_mask_fraction,
        )
        perceptor.set_vocabulary(phrases)
    except (PerceptionError, ValueError) as exc:
        err(f"flight-app perceive: {exc}")
        return EXIT_CHECK_FAILED
    out_dir = Path(args.out) if args.out else None
    results = []
    for k, name in enumerate(args.images):
        entry = _perceive_one(perceptor, k, name, out_dir)
        if entry is None:
            err(f"flight-app perceive: cannot read the picture {name}")
            return EXIT_USAGE
        results.append(entry)
    if args.json:
        out(json.dumps({"manifest": str(perceptor.manifest_path), "phrases": phrases, "images": results}))
        return EXIT_OK
    out(f"models {perceptor.manifest_path} ({', '.join(perceptor.providers_in_use)}); phrases: {', '.join(phrases)}")
    for entry in results:
        found = ", ".join(f"{f['phrase']} {f['score']:.2f}" for f in entry["found"]) or "nothing"
        ms = sum(entry["timings_ms"].values())
        out(f"{entry['image']}: {found} ({ms:.0f} ms)" + (f" -> {entry['annotated']}" if "annotated" in entry else ""))
    return EXIT_OK


def _perceive_one(perceptor: Any, k: int, name: str, out_dir: Path | None) -> dict[str, Any] | None:
    """What the models found in the picture ``name`` (None: not a picture), annotated into
    ``out_dir`` when given."""
    import cv2
    import numpy as np

    from flight_app.mapping.geometry import Intrinsics
    from flight_app.perception.annotate import annotate
    from flight_app.sources.frames import Frame

    bgr = cv2.imread(name, cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    rgb = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8)
    h, w = rgb.shape[:2]
    no_depth = np.zeros((h, w), np.float32)  # perception needs none; the frame type carries it
    result = perceptor.perceive(Frame(k, 0.0, rgb, no_depth, Intrinsics(w, h, w, w, w / 2, h / 2), None))
    entry: dict[str, Any] = {
        "image": name,
        "found": [
            {"phrase": i.phrase, "score": round(i.score, 3), "box_xyxy_px": [round(v, 1) for v in i.box_xyxy_px]}
            for i in result.instances
        ],
        "timings_ms": result.timings_ms,
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / f"{Path(name).stem}.perceived.png"
        cv2.imwrite(str(path), cv2.cvtColor(annotate(rgb, result), cv2.COLOR_RGB2BGR))
        entry["annotated"] = str(path)
    return entry

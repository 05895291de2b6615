"""Local ONNX perception through real onnxruntime sessions on tiny generated models (same tensor
names, shapes and dtypes as the real Grounding DINO / SAM exports), its pure pre- and
post-processing, and every way a model file can be wrong."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import tomli
import tomli_w

from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.manifest import ManifestError, load_manifest, sha256_of
from flight_app.perception.model_io import (
    WordPiece,
    cxcywh_to_xyxy,
    grounding_detections,
    grounding_text,
    nms,
    pack_masks,
    sam_box_prompt,
    sam_mask,
    unpack_masks,
)
from flight_app.perception.onnx_models import PROVIDERS, OnnxPerceptor
from flight_app.sources.frames import Frame
from flight_app.testing.models import VOCAB, write_tiny_models

INTR = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
TOK = WordPiece.from_lines(VOCAB)


def _frame(seq: int = 1) -> Frame:
    rng = np.random.default_rng(seq)
    return Frame(seq, 0.0, rng.integers(0, 255, (480, 640, 3), np.uint8), np.zeros((480, 640), np.float32), INTR)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return write_tiny_models(tmp_path_factory.mktemp("models"))


@pytest.fixture(scope="module")
def perceptor(models):
    return OnnxPerceptor(models, providers=("tensorrt", "cuda", "cpu"))


def test_known_box_and_mask_come_out_where_expected(perceptor):
    perceptor.set_vocabulary(["red brick building", "radio tower"])
    r = perceptor.perceive(_frame())
    assert len(r.instances) == 1
    inst = r.instances[0]
    # The tiny detector fires on the token "tower": phrase 2; its box is (0.5, 0.25, 0.2, 0.3) cxcywh.
    assert (inst.label, inst.phrase) == (2, "radio tower") and inst.score > 0.99
    assert inst.box_xyxy_px == pytest.approx((256.0, 48.0, 384.0, 192.0))
    ys, xs = np.nonzero(inst.mask)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (256, 383, 48, 191)  # SAM's mask = the box
    assert {"detector", "postprocess", "segmenter"} <= r.timings_ms.keys()
    # The label follows the text, not a position: with the phrases swapped it is label 1.
    perceptor.set_vocabulary(["radio tower", "parking lot"])
    assert [i.label for i in perceptor.perceive(_frame()).instances] == [1]


def test_providers_in_use_and_warm_up_are_reported(perceptor):
    """The providers asked for (TensorRT, CUDA, CPU) that this onnxruntime offers, in that order:
    CPU alone here, TensorRT / CUDA first on a Jetson or a GPU ground station."""
    import onnxruntime as ort

    offered = set(ort.get_available_providers())
    wanted = [PROVIDERS[p] for p in ("tensorrt", "cuda", "cpu") if PROVIDERS[p] in offered]
    d = perceptor.describe()
    assert d["backend"] == "onnx" and d["providers"] == wanted
    assert d["warmup_ms"] > 0 and set(d["files"]) == {"detector", "tokenizer", "encoder", "decoder"}


def test_empty_vocabulary_and_zero_detections_are_empty_results(perceptor):
    perceptor.set_vocabulary([])
    assert perceptor.perceive(_frame()).note == "no vocabulary"
    perceptor.set_vocabulary(["parking lot"])  # the tiny detector fires only on "tower"
    assert perceptor.perceive(_frame()).instances == ()


def test_without_segmenter_the_box_is_the_mask(tmp_path):
    p = OnnxPerceptor(write_tiny_models(tmp_path, segmenter=False), providers=("cpu",), box_mask_fraction=1.0)
    p.set_vocabulary(["radio tower"])
    (inst,) = p.perceive(_frame()).instances
    assert inst.pixels == 128 * 144
    p.box_mask_fraction = 0.5  # the default 0.6 shrinks it the same way: the centre of the box
    (inst,) = p.perceive(_frame()).instances
    ys, xs = np.nonzero(inst.mask)
    assert (xs.min(), xs.max() + 1, ys.min(), ys.max() + 1) == (288, 352, 84, 156)


def _copy(models, tmp_path):
    d = tmp_path / "m"
    shutil.copytree(models.parent, d)
    return d / "manifest.toml"


def test_missing_file_wrong_hash_and_corrupt_model(models, tmp_path):
    m = _copy(models, tmp_path)
    (m.parent / "sam_decoder.onnx").unlink()
    with pytest.raises(ManifestError, match=r"segmenter.decoder_file: file .*sam_decoder.onnx is missing"):
        load_manifest(m)
    m = _copy(models, tmp_path / "b")
    (m.parent / "detector.onnx").write_bytes(b"not a model")
    with pytest.raises(ManifestError, match=r"detector.file: .* has sha256 .* the manifest says"):
        load_manifest(m)
    # A corrupt file whose hash was (wrongly) updated: onnxruntime refuses it with a clear message.
    text = m.read_text().replace(sha256_of(models.parent / "detector.onnx"), sha256_of(m.parent / "detector.onnx"))
    m.write_text(text)
    with pytest.raises(ManifestError, match="onnxruntime cannot load it"):
        OnnxPerceptor(m, providers=("cpu",))
    with pytest.raises(ManifestError, match="is missing"):
        load_manifest(tmp_path / "nowhere.toml")


def _set(path: str, value):
    def mutate(data: dict) -> None:
        *parents, last = path.split(".")
        node = data
        for k in parents:
            node = node[k]
        if value is None:
            del node[last]
        else:
            node[last] = value

    return mutate


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (_set("detector.outputs.boxes.name", "boxes"), "no tensor 'boxes'"),
        (_set("detector.inputs.input_ids.dtype", "int32"), "is int64, the manifest says int32"),
        (
            _set("detector.outputs.boxes.shape", [1, 300, 4]),
            r"has shape \[1, 900, 4\], the manifest says \[1, 300, 4\]",
        ),
        (_set("segmenter.decoder_inputs.point_coords.shape", [1, 2]), "point_coords"),
        (_set("detector.inputs.input_ids", None), "lacks input_ids"),
        (_set("version", 2), "version"),
        (_set("detector.box_threshold", 3.5), "box_threshold"),
        (_set("detector.surprise", 1), "surprise"),
        # A zero std passed every check before and made every inference NaN.
        (_set("detector.std", [0.0, 0.0, 0.0]), "must be positive"),
        (_set("segmenter.std", [58.0, -1.0, 57.0]), "must be positive"),
        # Finite normalisation that still overflows float32: the warm-up sees the non-finite output.
        (_set("detector.mean", [1e38, 1e38, 1e38]), "non-finite outputs on the warm-up frame"),
    ],
)
def test_manifest_that_does_not_match_the_model_is_refused(models, tmp_path, mutate, message):
    m = _copy(models, tmp_path)
    data = tomli.loads(m.read_text())
    mutate(data)
    m.write_text(tomli_w.dumps(data))
    with pytest.raises(ManifestError, match=message):
        OnnxPerceptor(m, providers=("cpu",))


def test_invalid_toml_is_refused(models, tmp_path):
    m = _copy(models, tmp_path)
    m.write_text("[detector\n")
    with pytest.raises(ManifestError, match="not valid TOML"):
        load_manifest(m)


def test_hugging_face_layout_without_the_optional_text_tensors(models, tmp_path):
    """HF's Grounding DINO export computes position ids and the text mask inside: a manifest that
    does not list them is valid, and only the listed tensors are fed."""
    m = _copy(models, tmp_path)
    data = tomli.loads(m.read_text())
    for k in ("position_ids", "token_type_ids", "text_token_mask"):
        del data["detector"]["inputs"][k]
    m.write_text(tomli_w.dumps(data))
    manifest, _ = load_manifest(m)
    assert set(manifest.detector.inputs) == {"image", "input_ids", "attention_mask"}
    # These tiny models do take the TAO inputs, so a session refuses the shortened manifest.
    with pytest.raises(ManifestError, match="the model needs position_ids, text_token_mask, token_type_ids"):
        OnnxPerceptor(m, providers=("cpu",))


def test_wordpiece_and_grounding_text():
    assert TOK.tokenize("Blue Warehouse.") == ["blue", "ware", "##house", "."]
    assert TOK.tokenize("zeppelin") == ["[UNK]"]
    t = grounding_text(TOK, ["red building", "blue warehouse"], max_len=16)
    # [CLS] red building . blue ware ##house . [SEP]
    assert t.phrase_tokens == ((1, 2), (4, 5, 6))
    assert t.input_ids[0, :9].tolist() == [
        VOCAB.index(w) for w in ("[CLS]", "red", "building", ".", "blue", "ware", "##house", ".", "[SEP]")
    ]
    assert t.attention_mask[0].sum() == 9 and t.position_ids[0, :9].tolist() == [0, 0, 1, 2, 0, 1, 2, 3, 0]
    mask = t.text_token_mask[0]
    assert mask[1, 2] and mask[2, 1] and not mask[1, 4] and not mask[4, 1] and mask[4, 6]  # phrase-wise
    assert mask[10, 10] and not mask[0, 1]
    with pytest.raises(ValueError, match="needs 9 tokens; the model takes 8"):
        grounding_text(TOK, ["red building", "blue warehouse"], max_len=8)
    with pytest.raises(ValueError, match="empty vocabulary"):
        grounding_text(TOK, [])


def test_box_decoding_nms_and_detections():
    np.testing.assert_allclose(cxcywh_to_xyxy(np.array([[0.5, 0.5, 2.0, 0.5]]), 100, 50), [[0, 12.5, 100, 37.5]])
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], np.float32)
    assert nms(boxes, np.array([0.5, 0.9, 0.7])) == [1, 2]
    logits = np.full((3, 8), -9.0, np.float32)
    logits[0, 1] = logits[1, 1] = 5.0  # two overlapping queries on phrase 0
    logits[2, 4] = 0.0  # probability 0.5 on phrase 1: passes 0.35 / 0.25
    bx = np.array([[0.5, 0.5, 0.2, 0.2], [0.51, 0.5, 0.2, 0.2], [0.2, 0.2, 0.1, 0.1]], np.float32)
    dets = grounding_detections(
        logits, bx, [(1, 2), (4,)], width=100, height=100, box_threshold=0.35, text_threshold=0.25
    )
    assert [(d.phrase_index, round(d.score, 2)) for d in dets] == [(0, 0.99), (1, 0.5)]
    with pytest.raises(ValueError, match="NaN"):
        grounding_detections(logits * np.nan, bx, [(1,)], width=1, height=1, box_threshold=0.3, text_threshold=0.2)
    with pytest.raises(ValueError, match="do not fit"):
        grounding_detections(logits, bx[:2], [(1,)], width=1, height=1, box_threshold=0.3, text_threshold=0.2)


def test_sam_geometry_and_mask_packing():
    coords, labels = sam_box_prompt((10, 20, 30, 40), 2.0)
    assert coords.tolist() == [[[20, 40], [60, 80]]] and labels.tolist() == [[2, 3]]
    low = np.full((256, 256), -1.0, np.float32)
    low[:96, :128] = 1.0  # the top-left of the padded 1024 frame, in 4-pixel cells
    m = sam_mask(low, 1024, 1024 / 640, 480, 640)
    assert m.shape == (480, 640) and m[:240, :320].mean() > 0.95 and not m[300:, 400:].any()
    masks = np.random.default_rng(0).random((3, 7, 9)) > 0.5
    np.testing.assert_array_equal(unpack_masks(pack_masks(masks), 7, 9), masks)
    with pytest.raises(ValueError, match="do not fit a 8x9 frame"):
        unpack_masks(pack_masks(masks), 8, 9)


def test_safety_check_loads_the_models_and_reports_providers(models, tmp_path):
    from flight_app.config import AppConfig
    from flight_app.flight.preflight import _model_item

    item = _model_item(AppConfig(perception={"backend": "onnx", "manifest": str(models)}))
    assert item.status == "WARN" and "CPUExecutionProvider" in item.detail and "warm-up" in item.detail
    cpu_only = AppConfig(perception={"backend": "onnx", "manifest": str(models), "providers": ["cpu"]})
    assert _model_item(cpu_only).status == "PASS"
    missing = AppConfig(perception={"backend": "onnx", "manifest": str(tmp_path / "none.toml")})
    item = _model_item(missing)
    assert item.status == "FAIL" and "is missing" in item.detail


def test_owlvit_pair_encodes_text_once_and_finds_the_known_box(tmp_path):
    from flight_app.testing.models import write_tiny_owl_models

    p = OnnxPerceptor(write_tiny_owl_models(tmp_path), providers=("cpu",), box_mask_fraction=1.0)
    assert p.describe()["files"].keys() >= {"text_encoder", "merges"}
    inv = {v: k for k, v in p.clip.vocab.items()}
    assert [inv[i] for i in p.clip.encode("Radio Tower!")] == ["radio</w>", "tower</w>", "!</w>"]
    ids, mask = p.clip.queries(["radio tower", ""], 16)
    assert ids[0, 0] == p.clip.sot and ids[0, 3] == p.clip.eot and mask.sum(axis=1).tolist() == [4, 2]
    p.set_vocabulary(["red brick building", "radio tower"])
    assert p._text_embeds is not None and p._text_embeds.shape == (2, 8)  # encoded at set_vocabulary
    (inst,) = p.perceive(_frame()).instances
    assert (inst.label, inst.phrase) == (2, "radio tower")
    assert inst.box_xyxy_px == pytest.approx((256.0, 48.0, 384.0, 192.0)) and inst.pixels == 128 * 144


def test_owlvit_manifest_needs_its_text_encoder_and_merges(tmp_path):
    from flight_app.testing.models import write_tiny_owl_models

    m = write_tiny_owl_models(tmp_path)
    data = tomli.loads(m.read_text())
    del data["detector"]["merges"]
    m.write_text(tomli_w.dumps(data))
    with pytest.raises(ManifestError, match=r"owlvit detector needs detector.merges"):
        load_manifest(m)
    m = write_tiny_owl_models(tmp_path / "b")
    data = tomli.loads(m.read_text())
    del data["detector"]["text_inputs"]["attention_mask"]
    m.write_text(tomli_w.dumps(data))
    with pytest.raises(ManifestError, match="text_inputs lacks attention_mask"):
        load_manifest(m)


@pytest.mark.parametrize("kind", ["missing", "directory", "bad"])
def test_bench_perception_with_a_bad_manifest_is_a_clear_error(models, tmp_path, kind):
    import subprocess
    import sys

    target = {"missing": tmp_path / "none.toml", "directory": tmp_path}.get(kind)
    if kind == "bad":
        target = _copy(models, tmp_path)
        target.write_text(target.read_text().replace('name = "pred_boxes"', 'name = "boxes_renamed"'))
    out = subprocess.run(
        [sys.executable, "-m", "flight_app", "bench", "perception", "--frames", "1", "--manifest", str(target)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr[-2000:]
    assert ("boxes_renamed" if kind == "bad" else str(target)) in out.stderr


def test_bench_perception_on_an_install_without_onnx_says_what_to_install():
    """The drone's install has no test extras: the stand-in models cannot be written, and the
    benchmark says so in its table (the other stages still run) instead of a traceback."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['onnx'] = None; "  # as if `pip install flight-app` without [testing]
        "from flight_app.cli import main; sys.exit(main(['bench', 'perception', '--frames', '1']))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr[-2000:]
    (line,) = [x for x in out.stdout.splitlines() if x.startswith("  onnx: ")]
    assert "install flight-app[testing]" in line and "no module 'onnx'" in line

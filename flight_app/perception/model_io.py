"""Pre- and post-processing for the perception models. Pure numpy (+ OpenCV resizing); no I/O.

* Grounding DINO text: BERT WordPiece tokenisation of "phrase one . phrase two ." with the
  model's phrase-wise attention mask and position ids (phrases are separated by the special tokens
  ``[CLS] [SEP] . ?``, as in the reference implementation), and the token span of each phrase.
* OWL-ViT text: CLIP's byte-level BPE (vocab.json + merges.txt), each phrase one query of
  ``<|startoftext|> ... <|endoftext|>`` padded to the context length.
* Grounding DINO image: resize to the export's fixed input, normalise (ImageNet mean / std), NCHW.
* Boxes: normalised (cx, cy, w, h) -> pixel (x0, y0, x1, y1); per-phrase non-maximum suppression.
* SAM: longest side to ``image_size``, pad, normalise in 0-255 units; a box prompt is two points
  labelled 2 and 3 in that frame; the decoder's 256 x 256 low-resolution logits are warped to the
  frame around the box only (threshold at 0).
* Masks for the wire: bit-packed, row-major.
"""

from __future__ import annotations

import itertools
import re
import unicodedata
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

SPECIAL_TOKENS = ("[CLS]", "[SEP]", ".", "?")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# ------------------------------------------------------------------ WordPiece (BERT uncased)
class WordPiece:
    """The BERT uncased tokenizer: lower case, accents stripped, split on whitespace and
    punctuation, then greedy longest-match word pieces ("##" continuation) from ``vocab``."""

    def __init__(self, vocab: Mapping[str, int], *, unk: str = "[UNK]", max_chars: int = 100) -> None:
        for tok in ("[CLS]", "[SEP]", "[PAD]", unk):
            if tok not in vocab:
                raise ValueError(f"tokenizer vocabulary lacks {tok}")
        self.vocab = dict(vocab)
        self.unk = unk
        self.max_chars = max_chars

    @classmethod
    def from_lines(cls, lines: Sequence[str]) -> WordPiece:
        """A ``vocab.txt`` (one token per line; the id is the line number)."""
        return cls({line.rstrip("\n"): i for i, line in enumerate(lines) if line.rstrip("\n")})

    @staticmethod
    def basic_tokens(text: str) -> list[str]:
        text = unicodedata.normalize("NFD", text.lower())
        text = "".join(c for c in text if unicodedata.category(c) != "Mn")
        out: list[str] = []
        word = ""
        for c in text:
            if c.isspace() or _is_punct(c):
                if word:
                    out.append(word)
                    word = ""
                if not c.isspace():
                    out.append(c)
            else:
                word += c
        if word:
            out.append(word)
        return out

    def wordpieces(self, word: str) -> list[str]:
        if len(word) > self.max_chars:
            return [self.unk]
        pieces: list[str] = []
        start = 0
        while start < len(word):
            end = len(word)
            piece = None
            while start < end:
                sub = word[start:end] if start == 0 else "##" + word[start:end]
                if sub in self.vocab:
                    piece = sub
                    break
                end -= 1
            if piece is None:
                return [self.unk]
            pieces.append(piece)
            start = end
        return pieces

    def tokenize(self, text: str) -> list[str]:
        return [p for w in self.basic_tokens(text) for p in self.wordpieces(w)]


def _is_punct(c: str) -> bool:
    cp = ord(c)
    if 33 <= cp <= 47 or 58 <= cp <= 64 or 91 <= cp <= 96 or 123 <= cp <= 126:
        return True
    return unicodedata.category(c).startswith("P")


@dataclass(frozen=True)
class TextInputs:
    """Grounding DINO's text tensors for one vocabulary (all [1, L] int64, mask [1, L, L] bool) and
    the token positions of each phrase."""

    input_ids: npt.NDArray[np.int64]
    attention_mask: npt.NDArray[np.int64]
    position_ids: npt.NDArray[np.int64]
    token_type_ids: npt.NDArray[np.int64]
    text_token_mask: npt.NDArray[np.bool_]
    phrase_tokens: tuple[tuple[int, ...], ...]
    caption: str


def grounding_text(tok: WordPiece, phrases: Sequence[str], max_len: int = 256) -> TextInputs:
    """``phrases`` -> "p1 . p2 . ... ." tokenised, padded to ``max_len``; phrases that do not fit
    are an error (the vocabulary is too long for the model)."""
    if not phrases:
        raise ValueError("empty vocabulary: nothing to detect")
    tokens = ["[CLS]"]
    spans: list[tuple[int, ...]] = []
    for p in phrases:
        pieces = tok.tokenize(p)
        if not pieces:
            raise ValueError(f"landmark {p!r} has no tokens")
        spans.append(tuple(range(len(tokens), len(tokens) + len(pieces))))
        tokens += [*pieces, "."]
    tokens.append("[SEP]")
    if len(tokens) > max_len:
        raise ValueError(f"vocabulary needs {len(tokens)} tokens; the model takes {max_len}")
    ids = np.zeros((1, max_len), np.int64)
    ids[0, : len(tokens)] = [tok.vocab.get(t, tok.vocab[tok.unk]) for t in tokens]
    attn = np.zeros((1, max_len), np.int64)
    attn[0, : len(tokens)] = 1
    # Phrase-wise attention and position ids: each span between special tokens attends to itself.
    mask = np.zeros((1, max_len, max_len), np.bool_)
    mask[0, np.arange(max_len), np.arange(max_len)] = True
    pos = np.zeros((1, max_len), np.int64)
    special = [i for i, t in enumerate(tokens) if t in SPECIAL_TOKENS]
    prev = special[0]
    for cur in special[1:]:
        mask[0, prev + 1 : cur + 1, prev + 1 : cur + 1] = True
        pos[0, prev + 1 : cur + 1] = np.arange(cur - prev)
        prev = cur
    return TextInputs(ids, attn, pos, np.zeros((1, max_len), np.int64), mask, tuple(spans), " . ".join(phrases) + " .")


# ------------------------------------------------------------------ CLIP BPE (OWL-ViT)
def _bytes_to_unicode() -> dict[int, str]:
    """CLIP / GPT-2's reversible byte -> printable character table."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("\xa1"), ord("\xac") + 1))
    bs += list(range(ord("\xae"), ord("\xff") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, (chr(c) for c in cs), strict=True))


# CLIP's pattern with \p{L} / \p{N} written for the standard library's re.
_CLIP_PATTERN = re.compile(r"<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[^\W\d_]+|\d|[^\s\w]+", re.I)


class ClipBpe:
    """CLIP's tokenizer: lower case, byte-level BPE with ``</w>`` word ends."""

    def __init__(self, vocab: Mapping[str, int], merges: Sequence[str]) -> None:
        for tok in ("<|startoftext|>", "<|endoftext|>"):
            if tok not in vocab:
                raise ValueError(f"CLIP vocabulary lacks {tok}")
        self.vocab = dict(vocab)
        lines = [m for m in merges if m.strip() and not m.startswith("#version")]
        self.ranks = {tuple(m.split()): i for i, m in enumerate(lines)}
        self.byte_encoder = _bytes_to_unicode()
        self.sot, self.eot = self.vocab["<|startoftext|>"], self.vocab["<|endoftext|>"]

    def bpe(self, token: str) -> list[str]:
        word = [*token[:-1], token[-1] + "</w>"]
        while len(word) > 1:
            pairs = {(a, b) for a, b in itertools.pairwise(word)}
            best = min(pairs, key=lambda p: self.ranks.get(p, 1 << 60))
            if best not in self.ranks:
                break
            merged: list[str] = []
            i = 0
            while i < len(word):
                if i < len(word) - 1 and (word[i], word[i + 1]) == best:
                    merged.append(word[i] + word[i + 1])
                    i += 2
                else:
                    merged.append(word[i])
                    i += 1
            word = merged
        return word

    def encode(self, text: str) -> list[int]:
        out: list[int] = []
        for tok in _CLIP_PATTERN.findall(" ".join(text.split()).lower()):
            chars = "".join(self.byte_encoder[b] for b in tok.encode("utf-8"))
            for piece in self.bpe(chars):
                if piece not in self.vocab:
                    raise ValueError(f"token {piece!r} of {text!r} is not in the CLIP vocabulary")
                out.append(self.vocab[piece])
        return out

    def queries(self, phrases: Sequence[str], context: int = 16) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """input_ids and attention_mask [len(phrases), context] (too long phrases are cut)."""
        ids = np.zeros((len(phrases), context), np.int64)
        mask = np.zeros((len(phrases), context), np.int64)
        for q, p in enumerate(phrases):
            toks = [self.sot, *self.encode(p)[: context - 2], self.eot]
            ids[q, : len(toks)] = toks
            mask[q, : len(toks)] = 1
        return ids, mask


# ------------------------------------------------------------------ images
def normalized_nchw(
    rgb: npt.NDArray[np.uint8],
    size_wh: tuple[int, int],
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> npt.NDArray[np.float32]:
    """Resize (no aspect preservation: the exports take a fixed size), scale to 0-1, normalise. The
    straightforward form, kept as the reference :class:`ImageInput` is tested and benchmarked against."""
    img: npt.NDArray[np.float32] = cv2.resize(rgb, size_wh, interpolation=cv2.INTER_LINEAR).astype(np.float32)
    scaled = (img / np.float32(255.0) - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    out: npt.NDArray[np.float32] = np.ascontiguousarray(scaled.transpose(2, 0, 1)[None], dtype=np.float32)
    return out


def sam_image(
    rgb: npt.NDArray[np.uint8], image_size: int, mean: Sequence[float], std: Sequence[float]
) -> tuple[npt.NDArray[np.float32], float]:
    """SAM's input: longest side to ``image_size``, normalised in 0-255 units, zero-padded to a
    square, NCHW; and the scale factor applied. The reference form of ``ImageInput(pad_square=True)``."""
    h, w = rgb.shape[:2]
    scale = image_size / max(h, w)
    nh, nw = round(h * scale), round(w * scale)
    img: npt.NDArray[np.float32] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    scaled = (img - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    out = np.zeros((1, 3, image_size, image_size), np.float32)
    out[0, :, :nh, :nw] = scaled.transpose(2, 0, 1)
    return out, scale


class ImageInput:
    """The same preprocessing as :func:`normalized_nchw` (``pad_square=False``) or :func:`sam_image`
    (``pad_square=True``: longest side to ``size``, zero-padded), fast: one lookup table per channel
    (uint8 -> normalised float32) written straight into a buffer allocated once, instead of float
    arithmetic broadcast over the colour axis, a transpose copy and, for SAM, a fresh 12.6 MB zero pad
    per frame. The returned array is that buffer: use it before the next call."""

    def __init__(
        self,
        size_wh: tuple[int, int],
        mean: Sequence[float],
        std: Sequence[float],
        *,
        unit: float = 1.0 / 255.0,
        pad_square: bool = False,
    ) -> None:
        self.size_wh = size_wh
        self.pad_square = pad_square
        levels = np.arange(256, dtype=np.float64)
        with np.errstate(over="ignore"):  # a normalisation beyond float32 gives inf: the warm-up refuses it
            self._lut = np.stack(
                [((levels * unit - m) / s).astype(np.float32) for m, s in zip(mean, std, strict=True)]
            )  # (3, 256)
        self._out = np.zeros((1, 3, size_wh[1], size_wh[0]), np.float32)
        self._last_hw: tuple[int, int] | None = None

    def __call__(self, rgb: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.float32], float]:
        """(the NCHW input, the scale applied: 1.0 unless ``pad_square``)."""
        w, h = self.size_wh
        scale = 1.0
        if self.pad_square:
            scale = w / max(rgb.shape[:2])
            nh, nw = round(rgb.shape[0] * scale), round(rgb.shape[1] * scale)
            if self._last_hw != (nh, nw):  # a new frame size: clear the padding once
                self._out.fill(0.0)
                self._last_hw = (nh, nw)
        else:
            nh, nw = h, w
        small = np.asarray(cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR), np.uint8)
        for c in range(3):
            np.take(self._lut[c], small[:, :, c], out=self._out[0, c, :nh, :nw])
        return self._out, scale


def sam_box_prompt(box_xyxy: Sequence[float], scale: float) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """A box as SAM's decoder wants it: point_coords [1, 2, 2] (corners in the resized frame) and
    point_labels [1, 2] = (2, 3)."""
    x0, y0, x1, y1 = (float(v) * scale for v in box_xyxy)
    return np.array([[[x0, y0], [x1, y1]]], np.float32), np.array([[2.0, 3.0]], np.float32)


def sam_mask(
    low_res_logits: npt.NDArray[np.floating],
    image_size: int,
    scale: float,
    height: int,
    width: int,
    box_xyxy: Sequence[float] | None = None,
) -> npt.NDArray[np.bool_]:
    """256 x 256 low-resolution logits -> a boolean HxW mask of the original frame. With the prompt's
    ``box_xyxy`` (frame pixels) only the box and a margin around it (a quarter of its size, at least
    16 px) are upsampled, in one affine warp from the logits: SAM's masks stay near their box, and
    the frame outside it costs nothing. Without it: the whole frame, as SAM's own postprocessing
    (upsample to the padded square, crop, resize)."""
    logits = np.asarray(low_res_logits, np.float32)
    if logits.ndim != 2:
        raise ValueError(f"expected one 2-D low-resolution mask, got shape {logits.shape}")
    if box_xyxy is None:
        up = cv2.resize(logits, (image_size, image_size), interpolation=cv2.INTER_LINEAR)
        nh, nw = round(height * scale), round(width * scale)
        full = cv2.resize(up[:nh, :nw], (width, height), interpolation=cv2.INTER_LINEAR)
        whole: npt.NDArray[np.bool_] = full > 0.0
        return whole
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    mx, my = max(16.0, 0.25 * (x1 - x0)), max(16.0, 0.25 * (y1 - y0))
    u0, v0 = max(0, int(x0 - mx)), max(0, int(y0 - my))
    u1, v1 = min(width, int(np.ceil(x1 + mx))), min(height, int(np.ceil(y1 + my)))
    out = np.zeros((height, width), np.bool_)
    if u0 >= u1 or v0 >= v1:
        return out
    # Frame pixel centre -> logit pixel: the composition of SAM's two resizes, as one affine map.
    a = scale * logits.shape[1] / image_size
    b = scale * logits.shape[0] / image_size
    warp = np.array([[a, 0.0, a * (u0 + 0.5) - 0.5], [0.0, b, b * (v0 + 0.5) - 0.5]], np.float64)
    roi = cv2.warpAffine(
        logits, warp, (u1 - u0, v1 - v0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
    )
    out[v0:v1, u0:u1] = roi > 0.0
    return out


# ------------------------------------------------------------------ boxes
def cxcywh_to_xyxy(boxes: npt.NDArray[np.floating], width: int, height: int) -> npt.NDArray[np.float32]:
    b = np.asarray(boxes, np.float32)
    cx, cy, w, h = b[:, 0] * width, b[:, 1] * height, b[:, 2] * width, b[:, 3] * height
    out: npt.NDArray[np.float32] = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float32)
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0, width)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0, height)
    return out


def _area(z: npt.NDArray[np.floating]) -> npt.NDArray[np.floating]:
    out: npt.NDArray[np.floating] = np.clip(z[..., 2] - z[..., 0], 0, None) * np.clip(z[..., 3] - z[..., 1], 0, None)
    return out


def iou(a: npt.NDArray[np.floating], b: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
    """IoU of one box ``a`` (4,) with each of ``b`` (N, 4)."""
    x0 = np.maximum(a[0], b[:, 0])
    y0 = np.maximum(a[1], b[:, 1])
    x1 = np.minimum(a[2], b[:, 2])
    y1 = np.minimum(a[3], b[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = _area(a) + _area(b) - inter
    out: npt.NDArray[np.float32] = np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0).astype(np.float32)
    return out


def nms(boxes: npt.NDArray[np.floating], scores: npt.NDArray[np.floating], iou_threshold: float = 0.5) -> list[int]:
    """Indices kept by greedy non-maximum suppression, best first."""
    order = list(np.argsort(-np.asarray(scores), kind="stable"))
    keep: list[int] = []
    while order:
        i = int(order.pop(0))
        keep.append(i)
        if order:
            rest = np.asarray(order)
            overlaps = iou(np.asarray(boxes)[i], np.asarray(boxes)[rest])
            order = [int(j) for j, o in zip(rest, overlaps, strict=True) if o <= iou_threshold]
    return keep


@dataclass(frozen=True)
class Detection:
    box_xyxy_px: tuple[float, float, float, float]
    phrase_index: int
    score: float


def _checked(logits: npt.NDArray[np.floating], boxes: npt.NDArray[np.floating]) -> tuple[np.ndarray, np.ndarray]:
    lg = np.asarray(logits, np.float32)
    bx = np.asarray(boxes, np.float32)
    if lg.ndim != 2 or bx.shape != (lg.shape[0], 4):
        raise ValueError(f"logits {lg.shape} and boxes {bx.shape} do not fit together")
    if not np.isfinite(lg).all() or not np.isfinite(bx).all():
        raise ValueError("the detector produced NaN or infinite values")
    return lg, bx


def _per_phrase(
    xyxy: npt.NDArray[np.float32],
    phrase: npt.NDArray[np.intp],
    score: npt.NDArray[np.floating],
    keep: npt.NDArray[np.bool_],
    n_phrases: int,
    iou_threshold: float,
) -> list[Detection]:
    """Kept candidates -> non-maximum suppression per phrase -> detections of at least 1 px, best first."""
    out: list[Detection] = []
    for p in range(n_phrases):
        idx = np.flatnonzero(keep & (phrase == p))
        if idx.size == 0:
            continue
        for k in nms(xyxy[idx], score[idx], iou_threshold):
            x0, y0, x1, y1 = (float(v) for v in xyxy[idx[k]])
            if x1 - x0 >= 1.0 and y1 - y0 >= 1.0:
                out.append(Detection((x0, y0, x1, y1), p, float(score[idx[k]])))
    return sorted(out, key=lambda d: -d.score)


def owl_detections(
    logits: npt.NDArray[np.floating],
    boxes_cxcywh: npt.NDArray[np.floating],
    n_phrases: int,
    *,
    width: int,
    height: int,
    threshold: float,
    iou_threshold: float = 0.5,
) -> list[Detection]:
    """OWL-ViT outputs ([P, Q] per-patch query logits, [P, 4] boxes) -> detections: each patch's best
    query among the first ``n_phrases`` (the rest are padding), kept above ``threshold``, then
    non-maximum suppression per phrase."""
    lg, bx = _checked(logits, boxes_cxcywh)
    if lg.shape[1] < n_phrases:
        raise ValueError(f"logits {lg.shape} have fewer queries than the {n_phrases} phrases")
    prob = 1.0 / (1.0 + np.exp(-lg[:, :n_phrases]))
    best = prob.argmax(axis=1)
    score = prob[np.arange(len(best)), best]
    return _per_phrase(cxcywh_to_xyxy(bx, width, height), best, score, score > threshold, n_phrases, iou_threshold)


def grounding_detections(
    logits: npt.NDArray[np.floating],
    boxes_cxcywh: npt.NDArray[np.floating],
    phrase_tokens: Sequence[Sequence[int]],
    *,
    width: int,
    height: int,
    box_threshold: float,
    text_threshold: float,
    iou_threshold: float = 0.5,
) -> list[Detection]:
    """Grounding DINO outputs ([Q, L] logits, [Q, 4] boxes) -> detections: a query is kept when its
    best token probability passes ``box_threshold``; its phrase is the one whose tokens score highest
    (which must pass ``text_threshold``); then non-maximum suppression per phrase."""
    lg, bx = _checked(logits, boxes_cxcywh)
    prob = 1.0 / (1.0 + np.exp(-lg))
    per_phrase = np.stack([prob[:, list(t)].max(axis=1) for t in phrase_tokens], axis=1)  # [Q, P]
    best = per_phrase.argmax(axis=1)
    best_score = per_phrase[np.arange(len(best)), best]
    keep = (prob.max(axis=1) > box_threshold) & (best_score > text_threshold)
    xyxy = cxcywh_to_xyxy(bx, width, height)
    return _per_phrase(xyxy, best, best_score, keep, len(phrase_tokens), iou_threshold)


# ------------------------------------------------------------------ masks on the wire
def pack_masks(masks: npt.NDArray[np.bool_]) -> npt.NDArray[np.uint8]:
    """[N, H, W] bool -> [N, ceil(H W / 8)] uint8 (row-major, most significant bit first)."""
    m = np.asarray(masks, np.bool_)
    out: npt.NDArray[np.uint8] = np.packbits(m.reshape(m.shape[0], -1), axis=1)
    return out


def unpack_masks(packed: npt.NDArray[np.uint8], height: int, width: int) -> npt.NDArray[np.bool_]:
    p = np.asarray(packed, np.uint8)
    need = (height * width + 7) // 8
    if p.ndim != 2 or p.shape[1] != need:
        raise ValueError(f"packed masks of shape {p.shape} do not fit a {height}x{width} frame (need N x {need})")
    out: npt.NDArray[np.bool_] = np.unpackbits(p, axis=1, count=height * width).reshape(-1, height, width) > 0
    return out

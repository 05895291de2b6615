"""The KServe v2 / Triton HTTP inference protocol with the binary tensor extension. Pure: bytes in,
bytes out; both the client (:mod:`flight_app.perception.remote`) and the test ground station use it.

A body is a JSON header followed by the raw tensors in the order the header lists them; the
``Inference-Header-Content-Length`` HTTP header gives the JSON's length, each tensor's
``parameters.binary_data_size`` its byte count. BYTES tensors are each element as a 4-byte
little-endian length and the bytes. See the Triton "binary tensor data extension" document.

A server may also answer in plain JSON (each output's ``data`` list, no binary part): both are read.

The perception model on the ground station takes ``IMAGE`` and ``TEXT`` (BYTES [K]: the vocabulary,
UTF-8) and returns ``boxes`` (FP32 [N, 4], x0 y0 x1 y1 pixels), ``scores`` (FP32 [N]),
``phrase_ids`` (INT32 [N], index into TEXT), ``masks`` (UINT8 [N, ceil(H W / 8)], bit-packed
row-major) and ``captions`` (BYTES [N]). ``IMAGE`` is one of three encodings, chosen from the
model's metadata by :func:`image_encoding`:

- ``jpeg_uint8``: UINT8 [L], the JPEG file's bytes. The default, and what every server takes: a
  stock KServe Python server turns every BYTES input into JSON strings and so refuses a JPEG sent as
  BYTES (its ``Failed to encode ... using UTF-8``), while UINT8 passes through any V2 server.
- ``jpeg_bytes``: BYTES [1], the JPEG as one element (a Triton model that declares TYPE_STRING).
- ``rgb_uint8``: UINT8 [H, W, 3], the raw image, no JPEG (a model that declares three dimensions).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from flight_app.errors import FlightAppError

HEADER_LENGTH = "Inference-Header-Content-Length"
_DTYPES = {
    "FP32": np.float32,
    "FP16": np.float16,
    "INT32": np.int32,
    "INT64": np.int64,
    "UINT8": np.uint8,
    "BOOL": np.bool_,
}
_NAMES = {np.dtype(v).str: k for k, v in _DTYPES.items()}
MAX_TENSOR_BYTES = 64 * 1024 * 1024
INPUTS = ("IMAGE", "TEXT")
OUTPUTS = {"boxes": "FP32", "scores": "FP32", "phrase_ids": "INT32", "masks": "UINT8", "captions": "BYTES"}
ImageEncoding = Literal["jpeg_uint8", "jpeg_bytes", "rgb_uint8"]


class ProtocolError(FlightAppError, ValueError):
    """The peer's body does not follow the protocol (a clear message, never a crash)."""


@dataclass(frozen=True)
class Tensor:
    name: str
    datatype: str  # FP32 | INT32 | UINT8 | BYTES | ...
    shape: tuple[int, ...]
    data: bytes

    @classmethod
    def of(cls, name: str, array: np.ndarray) -> Tensor:
        a = np.ascontiguousarray(array)
        if a.dtype.str not in _NAMES:
            raise ValueError(f"no KServe datatype for {a.dtype}")
        return cls(name, _NAMES[a.dtype.str], tuple(a.shape), a.tobytes())

    @classmethod
    def of_bytes(cls, name: str, items: Sequence[bytes]) -> Tensor:
        return cls(name, "BYTES", (len(items),), b"".join(struct.pack("<I", len(b)) + b for b in items))

    @classmethod
    def of_json(cls, name: str, datatype: str, shape: tuple[int, ...], data: Any) -> Tensor:
        """A tensor given as JSON ``data`` (row-major values, nested or flat; BYTES as strings)."""
        count = int(np.prod(shape)) if shape else 1
        if datatype == "BYTES":
            flat = np.asarray(data, dtype=object).reshape(-1).tolist() if data != [] else []
            if len(flat) != count or not all(isinstance(v, str) for v in flat):
                raise ProtocolError(f"tensor {name!r}: BYTES data must be {count} strings")
            return cls.of_bytes(name, [v.encode() for v in flat])
        if datatype not in _DTYPES:
            raise ProtocolError(f"tensor {name!r}: unknown datatype {datatype!r}")
        try:
            a: np.ndarray = np.asarray(data, dtype=_DTYPES[datatype]).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            raise ProtocolError(f"tensor {name!r}: data are not {datatype} numbers") from None
        if a.size != count:
            raise ProtocolError(f"tensor {name!r}: {a.size} values, shape {list(shape)} says {count}")
        return cls(name, datatype, shape, a.tobytes())

    def array(self) -> np.ndarray:
        if self.datatype not in _DTYPES:
            raise ProtocolError(f"tensor {self.name!r}: {self.datatype} is not a numeric datatype")
        dt = np.dtype(_DTYPES[self.datatype])
        count = int(np.prod(self.shape)) if self.shape else 1
        if count * dt.itemsize != len(self.data):
            raise ProtocolError(
                f"tensor {self.name!r}: {len(self.data)} bytes do not hold {self.shape} {self.datatype}"
            )
        return np.frombuffer(self.data, dt).reshape(self.shape)

    def items(self) -> list[bytes]:
        if self.datatype != "BYTES":
            raise ProtocolError(f"tensor {self.name!r} is {self.datatype}, not BYTES")
        out, i = [], 0
        while i < len(self.data):
            if i + 4 > len(self.data):
                raise ProtocolError(f"tensor {self.name!r}: truncated BYTES element")
            (n,) = struct.unpack_from("<I", self.data, i)
            i += 4
            if i + n > len(self.data):
                raise ProtocolError(f"tensor {self.name!r}: truncated BYTES element")
            out.append(self.data[i : i + n])
            i += n
        expected = int(np.prod(self.shape)) if self.shape else 1
        if len(out) != expected:
            raise ProtocolError(f"tensor {self.name!r}: {len(out)} elements, shape says {expected}")
        return out


def encode(
    kind: str, tensors: Sequence[Tensor], *, outputs: Sequence[str] = (), extra: dict[str, Any] | None = None
) -> tuple[bytes, int]:
    """A request (``kind="inputs"``, asking for ``outputs`` as binary) or a response
    (``kind="outputs"``): (body, JSON header length)."""
    header: dict[str, Any] = dict(extra or {})
    header[kind] = [
        {
            "name": t.name,
            "datatype": t.datatype,
            "shape": list(t.shape),
            "parameters": {"binary_data_size": len(t.data)},
        }
        for t in tensors
    ]
    if outputs:
        header["outputs"] = [{"name": n, "parameters": {"binary_data": True}} for n in outputs]
    head = json.dumps(header).encode()
    return head + b"".join(t.data for t in tensors), len(head)


def decode(kind: str, body: bytes, header_length: int | None) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """Parse a request (``kind="inputs"``) or response (``kind="outputs"``) body into its tensors
    by name and the JSON header."""
    if header_length is None:
        header_length = len(body)  # plain JSON (an error reply, or no binary data)
    if not 0 < header_length <= len(body):
        raise ProtocolError(f"header length {header_length} does not fit a body of {len(body)} bytes")
    try:
        header = json.loads(body[:header_length])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError(f"the JSON header is not JSON: {exc}") from None
    if not isinstance(header, dict):
        raise ProtocolError("the JSON header is not an object")
    if "error" in header and kind not in header:
        raise ProtocolError(f"the server says: {str(header['error'])[:300]}")
    entries = header.get(kind)
    if not isinstance(entries, list):
        raise ProtocolError(f"no {kind!r} list in the header")
    out: dict[str, Tensor] = {}
    offset = header_length
    for e in entries:
        try:
            name, dtype = str(e["name"]), str(e["datatype"])
            shape = tuple(int(v) for v in e["shape"])
            params = e.get("parameters") or {}
            size = int(params["binary_data_size"]) if "binary_data_size" in params else None
        except (KeyError, TypeError, ValueError, AttributeError):
            raise ProtocolError(f"malformed {kind} entry {str(e)[:200]}") from None
        if any(d < 0 for d in shape):
            raise ProtocolError(f"tensor {name!r}: implausible shape {shape}")
        if size is None:
            if float(np.prod(shape, dtype=np.float64)) > MAX_TENSOR_BYTES // 8:
                raise ProtocolError(f"tensor {name!r}: implausible shape {shape}")
            if "data" not in e:
                raise ProtocolError(f"tensor {name!r} has neither data nor binary_data_size")
            out[name] = Tensor.of_json(name, dtype, shape, e["data"])
            continue
        if size < 0 or size > MAX_TENSOR_BYTES:
            raise ProtocolError(f"tensor {name!r}: implausible size {size}")
        if offset + size > len(body):
            raise ProtocolError(f"tensor {name!r}: body ends before its {size} bytes")
        out[name] = Tensor(name, dtype, shape, body[offset : offset + size])
        offset += size
    return out, header


def image_encoding(metadata: dict[str, Any], model: str) -> ImageEncoding:
    """The ``IMAGE`` encoding a model's V2 metadata (``GET /v2/models/NAME``) asks for, after checking
    that its inputs and outputs fit the contract. A model that lists no inputs (a stock KServe model's
    default) gets ``jpeg_uint8``. Raises :class:`ProtocolError` naming the model, the tensor and the
    mismatch."""
    if not isinstance(metadata, dict):
        raise ProtocolError(f"model {model!r}: the metadata is not a JSON object")

    def entries(key: str) -> dict[str, dict[str, Any]]:
        listed = metadata.get(key) or []
        if not isinstance(listed, list) or not all(isinstance(e, dict) and "name" in e for e in listed):
            raise ProtocolError(f"model {model!r}: metadata {key!r} is not a list of tensors")
        return {str(e["name"]): e for e in listed}

    inputs, outputs = entries("inputs"), entries("outputs")
    encoding: ImageEncoding = "jpeg_uint8"
    if inputs:
        missing = [n for n in INPUTS if n not in inputs]
        if missing:
            raise ProtocolError(f"model {model!r} has no input {', '.join(missing)} (it takes {sorted(inputs)})")
        image, text = inputs["IMAGE"], inputs["TEXT"]
        dtype, rank = image.get("datatype"), len(image.get("shape") or [])
        if dtype == "UINT8" and rank == 1:
            encoding = "jpeg_uint8"
        elif dtype == "UINT8" and rank == 3 and (image["shape"][2] in (3, -1)):
            encoding = "rgb_uint8"
        elif dtype == "BYTES" and rank == 1:
            encoding = "jpeg_bytes"
        else:
            raise ProtocolError(
                f"model {model!r}: input IMAGE is {dtype} {image.get('shape')}; the contract takes UINT8 [-1] "
                "(JPEG), UINT8 [H, W, 3] (RGB) or BYTES [1] (JPEG)"
            )
        if text.get("datatype") != "BYTES":
            raise ProtocolError(f"model {model!r}: input TEXT is {text.get('datatype')}, the contract says BYTES")
    if outputs:
        for name, dtype in OUTPUTS.items():
            if name not in outputs:
                raise ProtocolError(f"model {model!r} has no output {name!r} (it gives {sorted(outputs)})")
            if outputs[name].get("datatype") != dtype:
                raise ProtocolError(
                    f"model {model!r}: output {name!r} is {outputs[name].get('datatype')}, the contract says {dtype}"
                )
    return encoding


def image_tensor(encoding: ImageEncoding, *, jpeg: bytes | None = None, rgb: np.ndarray | None = None) -> Tensor:
    """The ``IMAGE`` input in the encoding the model takes (``jpeg`` for the JPEG ones, ``rgb`` else)."""
    if encoding == "rgb_uint8":
        if rgb is None:
            raise ValueError("rgb_uint8 needs the RGB image")
        return Tensor.of("IMAGE", rgb)
    if jpeg is None:
        raise ValueError(f"{encoding} needs the JPEG")
    if encoding == "jpeg_bytes":
        return Tensor.of_bytes("IMAGE", [jpeg])
    return Tensor("IMAGE", "UINT8", (len(jpeg),), jpeg)

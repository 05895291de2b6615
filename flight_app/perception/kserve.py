"""The KServe v2 / Triton HTTP inference protocol with the binary tensor extension. Pure: bytes in,
bytes out; both the client (:mod:`flight_app.perception.remote`) and the test ground station use it.

A body is a JSON header followed by the raw tensors in the order the header lists them; the
``Inference-Header-Content-Length`` HTTP header gives the JSON's length, each tensor's
``parameters.binary_data_size`` its byte count. BYTES tensors are each element as a 4-byte
little-endian length and the bytes. See the Triton "binary tensor data extension" document.

The perception model on the ground station takes ``IMAGE`` (BYTES [1]: the JPEG) and ``TEXT``
(BYTES [K]: the vocabulary) and returns ``boxes`` (FP32 [N, 4], x0 y0 x1 y1 pixels), ``scores``
(FP32 [N]), ``phrase_ids`` (INT32 [N], index into TEXT), ``masks`` (UINT8 [N, ceil(H W / 8)],
bit-packed row-major) and ``captions`` (BYTES [N]).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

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


class ProtocolError(ValueError):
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
            size = int(e.get("parameters", {})["binary_data_size"])
        except (KeyError, TypeError, ValueError):
            raise ProtocolError(f"malformed {kind} entry {str(e)[:200]}") from None
        if size < 0 or size > MAX_TENSOR_BYTES or any(d < 0 for d in shape):
            raise ProtocolError(f"tensor {name!r}: implausible size {size} or shape {shape}")
        if offset + size > len(body):
            raise ProtocolError(f"tensor {name!r}: body ends before its {size} bytes")
        out[name] = Tensor(name, dtype, shape, body[offset : offset + size])
        offset += size
    return out, header

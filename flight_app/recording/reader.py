"""Reading a flight recording back: every message in file order as a dict, damage reported with
its offset, images decoded. The file is untrusted: a message that cannot be decoded is reported
and skipped, a truncated or corrupt file is read up to the damage. The writer and this reader are
the only modules that import mcap."""

from __future__ import annotations

import base64
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from google.protobuf.json_format import MessageToDict
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from flight_app.errors import FlightAppError


class RecordingError(FlightAppError):
    """A recording that could not be read to its end; ``offset`` is where reading stopped."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(f"{message} (at byte offset {offset})")
        self.offset = offset


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time_ns: int
    data: dict[str, Any]
    offset: int = 0  # about where in the file (bytes) the message was read


def read_messages(path: Path | str, errors: list[RecordingError] | None = None) -> Iterator[RecordedMessage]:
    """Every message in file order, as a dict (protobuf messages as ``MessageToDict`` gives them:
    bytes as base64, field names as in the schema). A message that cannot be decoded is skipped and
    reported (channel and offset); a corrupt or truncated file yields everything before the damage.
    Damage is appended to ``errors`` (or raised at the end when ``errors`` is None)."""
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    decoders = DecoderFactory()
    found: list[RecordingError] = []
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=256 * 2**20)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    try:
                        if ch.message_encoding == "protobuf":
                            decode = decoders.decoder_for(ch.message_encoding, schemas.get(ch.schema_id))
                            if decode is None:
                                raise ValueError("no protobuf schema for the channel")
                            data = MessageToDict(
                                decode(record.data),
                                preserving_proto_field_name=True,
                                always_print_fields_with_no_presence=True,
                                use_integers_for_enums=True,
                            )
                        else:
                            data = json.loads(record.data)
                        if not isinstance(data, dict):
                            raise ValueError(f"payload is a JSON {type(data).__name__}, not an object")
                    except Exception as exc:  # one bad payload (JSON, protobuf, schema): skip it, read on
                        found.append(RecordingError(f"{ch.topic}: {type(exc).__name__}: {exc}", f.tell()))
                        continue
                    yield RecordedMessage(ch.topic, record.log_time, data, f.tell())
        except Exception as exc:  # the framing itself is damaged: report where, keep what was read
            found.append(RecordingError(f"{Path(path).name}: {type(exc).__name__}: {exc}", f.tell()))
    if errors is not None:
        errors.extend(found)
    elif found:
        raise found[0]


def decode_image(payload: dict[str, Any]) -> np.ndarray:
    """A foxglove.CompressedImage or RawImage payload -> numpy: RGB uint8 for colour, uint16 for
    ``16UC1``, uint8 for ``mono8`` / gray PNG."""
    if "encoding" in payload:  # foxglove.RawImage
        size = {"16UC1": 2, "mono16": 2, "mono8": 1, "8UC1": 1}.get(payload["encoding"])
        raw = base64.b64decode(payload["data"])
        h, w = int(payload["height"]), int(payload["width"])
        if size is None or len(raw) != h * w * size:
            raise ValueError(f"undecodable image ({payload['encoding']}, {len(raw)} bytes for {w} x {h})")
        pixels = np.frombuffer(raw, "<u2" if size == 2 else np.uint8).reshape(h, w)
        return pixels.astype(np.uint16) if size == 2 else pixels.copy()
    buf = np.frombuffer(base64.b64decode(payload["data"]), np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("undecodable image")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img

"""The ground station's side of the perception contract (:mod:`flight_app.perception.kserve`): the
manifest's ONNX models behind KServe's Python model server (``flight-app station``), and the same
core for a Triton Python-backend model (:func:`triton_layout`).

:class:`StationCore` is the pure part: an image (any of the contract's IMAGE encodings, as the server
hands it over) and the vocabulary in, the five output arrays out. :func:`serve` is the only place
that imports ``kserve`` (the ``station`` extra; the drone does not need it). The server answers the
health endpoints at once and reports the model ready only when the models are loaded (a TensorRT
engine can take minutes to build), so a pre-flight check run meanwhile says "not ready".
"""

from __future__ import annotations

import asyncio
import socket
import sys
import threading
import uuid
from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from flight_app.logs import get_logger
from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.kserve import OUTPUTS
from flight_app.perception.model_io import pack_masks
from flight_app.perception.types import PerceptionError, Perceptor
from flight_app.sources.frames import Frame

log = get_logger("station")
MODEL = "stmr_perception"
#: What the station's metadata lists: the JPEG as UINT8, which every V2 server passes through.
INPUT_TYPES: list[dict[str, Any]] = [
    {"name": "IMAGE", "datatype": "UINT8", "shape": [-1]},
    {"name": "TEXT", "datatype": "BYTES", "shape": [-1]},
]
OUTPUT_SHAPES = {"boxes": [-1, 4], "scores": [-1], "phrase_ids": [-1], "masks": [-1, -1], "captions": [-1]}
OUTPUT_TYPES: list[dict[str, Any]] = [{"name": n, "datatype": d, "shape": OUTPUT_SHAPES[n]} for n, d in OUTPUTS.items()]


def decode_image(image: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
    """RGB uint8 HxWx3 from a JPEG (UINT8 [L], or one BYTES element) or a raw RGB tensor."""
    if image.dtype == np.object_:
        image = np.frombuffer(bytes(image.reshape(-1)[0]), np.uint8)
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if image.ndim != 1 or image.dtype != np.uint8:
        raise ValueError(f"IMAGE must be UINT8 [L] (JPEG) or UINT8 [H, W, 3], got {image.dtype} {list(image.shape)}")
    bgr = cv2.imdecode(image, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("IMAGE is not a JPEG the decoder can read")
    return np.ascontiguousarray(bgr[:, :, ::-1])


class StationCore:
    """One perceptor, one inference at a time (the sessions are not shared between threads); the
    vocabulary is encoded again only when it changes (once per instruction)."""

    def __init__(self, perceptor: Perceptor) -> None:
        self.perceptor = perceptor
        self._vocabulary: tuple[str, ...] = ()
        self._lock = threading.Lock()
        self._seq = 0

    def infer(self, image: npt.NDArray[Any], vocabulary: Sequence[str]) -> dict[str, npt.NDArray[Any]]:
        rgb = decode_image(image)
        h, w = rgb.shape[:2]
        with self._lock:
            if tuple(vocabulary) != self._vocabulary:
                self.perceptor.set_vocabulary(vocabulary)
                self._vocabulary = tuple(vocabulary)
            self._seq += 1
            # The perceptor reads the colour image alone; depth and intrinsics only make a valid Frame.
            intrinsics = Intrinsics(w, h, float(w), float(w), w / 2.0, h / 2.0)
            frame = Frame(self._seq, 0.0, rgb, np.zeros((h, w), np.float32), intrinsics)
            result = self.perceptor.perceive(frame)
        inst = result.instances
        masks = np.stack([i.mask for i in inst]) if inst else np.zeros((0, h, w), np.bool_)
        return {
            "boxes": np.array([i.box_xyxy_px for i in inst], np.float32).reshape(-1, 4),
            "scores": np.array([i.score for i in inst], np.float32),
            "phrase_ids": np.array([i.label - 1 for i in inst], np.int32),
            "masks": pack_masks(masks) if inst else np.zeros((0, (h * w + 7) // 8), np.uint8),
            "captions": np.array([(i.caption or "").encode() for i in inst], dtype=np.object_),
        }


def _kserve() -> Any:
    """Import kserve without letting it read this process's command line (it parses ``sys.argv``
    with its own flags at import time)."""
    argv, sys.argv = sys.argv, sys.argv[:1]
    try:
        import kserve
        from kserve.constants.constants import FASTAPI_APP_IMPORT_STRING
        from kserve.protocol.infer_type import InferOutput, InferResponse
        from kserve.protocol.rest.server import RESTServer
    except ImportError as exc:
        raise PerceptionError(
            f"the ground station needs KServe ({exc.name}): pip install 'flight-app[station]'"
        ) from None
    finally:
        sys.argv = argv
    return kserve, FASTAPI_APP_IMPORT_STRING, InferOutput, InferResponse, RESTServer


def _station_model(model: str) -> Any:
    """A kserve.Model named ``model`` whose predict decodes IMAGE / TEXT, runs the station's core in
    a worker thread and answers the tensors of OUTPUT_TYPES (binary when the request asks so); its
    ``core`` is set once the models have loaded."""
    kserve, _, InferOutput, InferResponse, _ = _kserve()
    from kserve.errors import InvalidInput

    class StationModel(kserve.Model):  # type: ignore[misc,name-defined]
        def __init__(self) -> None:
            super().__init__(model)
            self.core: StationCore | None = None
            self.ready = False

        def get_input_types(self) -> list[dict[str, Any]]:
            return INPUT_TYPES

        def get_output_types(self) -> list[dict[str, Any]]:
            return OUTPUT_TYPES

        async def predict(self, payload: Any, headers: Any = None, response_headers: Any = None) -> Any:
            inputs = {i.name: i for i in payload.inputs}
            if "IMAGE" not in inputs or "TEXT" not in inputs:
                raise InvalidInput(f"the model takes IMAGE and TEXT, got {sorted(inputs)}")
            vocabulary = [v.decode() if isinstance(v, bytes) else str(v) for v in inputs["TEXT"].as_numpy().ravel()]
            assert self.core is not None  # kserve routes no inference to a model that is not ready
            try:
                arrays = await asyncio.to_thread(self.core.infer, inputs["IMAGE"].as_numpy(), vocabulary)
            except ValueError as exc:
                raise InvalidInput(str(exc)) from None
            outputs = []
            for spec in OUTPUT_TYPES:
                a = arrays[spec["name"]]
                o = InferOutput(name=spec["name"], shape=list(a.shape), datatype=spec["datatype"])
                o.set_data_from_numpy(a, binary_data=True)
                outputs.append(o)
            return InferResponse(
                model_name=model,
                infer_outputs=outputs,
                response_id=payload.id or str(uuid.uuid4()),
                # binary tensors when the request asks for them (its outputs' binary_data), else JSON
                use_binary_outputs=payload.use_binary_outputs,
                requested_outputs=payload.request_outputs,
            )

    return StationModel()


def serve(
    load: Callable[[], StationCore],
    *,
    host: str,
    port: int,
    model: str = MODEL,
    on_listening: Callable[[str, int], None] | None = None,
) -> None:
    """Serve ``load()``'s core as ``model`` over KServe v2 REST on ``host:port`` (port 0: a free one;
    ``on_listening(host, port)`` is told which) until SIGINT / SIGTERM. ``load`` runs in a thread
    after the socket is listening; the model is ready when it returns."""
    kserve, app_import, _, _, RESTServer = _kserve()
    station = _station_model(model)
    server = kserve.ModelServer(http_port=port, enable_grpc=False, workers=1)
    server.register_model(station)
    rest = RESTServer(app_import, server.dataplane, server.model_repository_extension, port)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    bound_port = sock.getsockname()[1]

    def load_models() -> None:
        try:
            station.core = load()
        except Exception as exc:  # the server stays up, the model not ready, the reason logged
            log.error("station.load_failed", model=model, error=f"{type(exc).__name__}: {exc}")
            return
        station.ready = True
        log.info("station.ready", model=model, host=host, port=bound_port)

    threading.Thread(target=load_models, name="station-load", daemon=True).start()
    log.info("station.listening", model=model, host=host, port=bound_port)
    if on_listening is not None:
        on_listening(host, bound_port)
    rest.run(sockets=[sock])


def triton_layout(manifest: str, model: str = MODEL) -> dict[str, str]:
    """A Triton model repository for the same core: relative path -> file text (a Python-backend
    model that runs :class:`StationCore` over the manifest's ONNX models)."""

    def tensors(kind: str, specs: list[dict[str, Any]]) -> str:
        types = {"UINT8": "TYPE_UINT8", "BYTES": "TYPE_STRING", "FP32": "TYPE_FP32", "INT32": "TYPE_INT32"}
        rows = [
            f'  {{ name: "{s["name"]}" data_type: {types[s["datatype"]]} dims: {s["shape"]} }}'.replace("'", "")
            for s in specs
        ]
        return f"{kind} [\n" + ",\n".join(rows) + "\n]\n"

    config = (
        f'name: "{model}"\nbackend: "python"\nmax_batch_size: 0\n'
        + tensors("input", INPUT_TYPES)
        + tensors("output", OUTPUT_TYPES)
        + "instance_group [{ kind: KIND_GPU count: 1 }]\n"
    )
    code = f'''"""Triton Python backend for flight-app's perception contract (written by flight-app station)."""

import numpy as np
import triton_python_backend_utils as pb_utils

from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.perception.station import OUTPUT_TYPES, StationCore

MANIFEST = {manifest!r}


class TritonPythonModel:
    def initialize(self, args):
        self.core = StationCore(OnnxPerceptor(MANIFEST))

    def execute(self, requests):
        responses = []
        for request in requests:
            image = pb_utils.get_input_tensor_by_name(request, "IMAGE").as_numpy()
            text = pb_utils.get_input_tensor_by_name(request, "TEXT").as_numpy().reshape(-1)
            vocabulary = [t.decode() if isinstance(t, bytes) else str(t) for t in text]
            try:
                arrays = self.core.infer(image, vocabulary)
            except ValueError as exc:
                responses.append(pb_utils.InferenceResponse(error=pb_utils.TritonError(str(exc))))
                continue
            outputs = [pb_utils.Tensor(s["name"], np.asarray(arrays[s["name"]])) for s in OUTPUT_TYPES]
            responses.append(pb_utils.InferenceResponse(output_tensors=outputs))
        return responses
'''
    return {f"{model}/config.pbtxt": config, f"{model}/1/model.py": code}

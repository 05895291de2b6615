"""`flight-app station`: the ground station that offloaded perception talks to (KServe v2 REST)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from flight_app.commands.base import CONFIG_HELP, EXIT_OK, EXIT_USAGE, err, load, out


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    st = sub.add_parser(
        "station",
        parents=[common],
        help="serve the manifest's models to drones over KServe v2 (pip install 'flight-app[station]')",
        description="Serve the perception models (the config's manifest, onnxruntime with TensorRT / CUDA "
        'where present) as a KServe v2 REST model for `perception.backend = "remote"`. It listens on '
        "127.0.0.1 unless --host names the address the drone reaches it on.",
    )
    st.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    st.add_argument("--manifest", metavar="FILE", help="the models' manifest; default: the config's")
    st.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    st.add_argument("--port", type=int, default=8080, help="TCP port (default 8080; 0 picks a free one)")
    st.add_argument("--model", default=None, help="model name (default: the config's perception.remote_model)")
    st.add_argument(
        "--triton-layout",
        metavar="DIR",
        help="write a Triton model repository for the same models into DIR and exit (serves nothing)",
    )
    st.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    from flight_app.perception.manifest import load_manifest
    from flight_app.perception.station import StationCore, serve, triton_layout
    from flight_app.perception.types import PerceptionError

    config = load(args.config, args)
    p = config.perception
    manifest = Path(args.manifest) if args.manifest else p.manifest
    model = args.model or p.remote_model
    if args.triton_layout:
        root = Path(args.triton_layout)
        for rel, text in triton_layout(str(manifest.resolve()), model).items():
            path = root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            out(str(path))
        out(f"tritonserver --model-repository {root.resolve()}  (flight-app must be importable by its Python backend)")
        return EXIT_OK
    if not 0 <= args.port <= 65535:
        err(f"flight-app station: --port {args.port} is not a TCP port")
        return EXIT_USAGE
    try:
        load_manifest(manifest)  # a bad manifest stops here; the models load once the port is open
    except PerceptionError as exc:
        err(f"flight-app station: {exc}")
        return EXIT_USAGE

    def load_core() -> StationCore:
        from flight_app.perception.onnx_models import OnnxPerceptor

        return StationCore(
            OnnxPerceptor(
                manifest,
                providers=p.providers,
                trt_cache_dir=p.tensorrt_cache_dir,
                box_threshold=p.box_threshold,
                text_threshold=p.text_threshold,
                box_mask_fraction=p.box_mask_fraction,
            )
        )

    def listening(host: str, port: int) -> None:
        out(f"station: model {model!r} on http://{host}:{port} (ready once the models are loaded)")

    try:
        serve(load_core, host=args.host, port=args.port, model=model, on_listening=listening)
    except PerceptionError as exc:
        err(f"flight-app station: {exc}")
        return EXIT_USAGE
    except OSError as exc:
        err(f"flight-app station: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}")
        return EXIT_USAGE
    return EXIT_OK

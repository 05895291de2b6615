"""`flight-app` command line: one parser, one function per subcommand.

Exit codes: 0 ok, 1 a check failed, 2 usage or configuration error. Command output goes to stdout
(``--json`` prints exactly one JSON document there); logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flight_app import __version__

if TYPE_CHECKING:
    from flight_app.config import AppConfig

# Nothing heavy at import time: `flight-app --version` and `--help` must not build the pydantic
# models or structlog (0.45 s before); each command imports what it uses.

EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_USAGE = 2

Handler = Callable[[argparse.Namespace], int]


def _out(text: str) -> None:
    from flight_app.logs import redact

    text = redact(text)
    sys.stdout.write(text if text.endswith("\n") else text + "\n")
    sys.stdout.flush()


def _err(text: str) -> None:
    from flight_app.logs import redact

    text = redact(text)
    sys.stderr.write(text if text.endswith("\n") else text + "\n")
    sys.stderr.flush()


_CONFIG_HELP = (
    "TOML file; default: $FLIGHT_APP_CONFIG, else /etc/flight-app/flight-app.toml, else "
    "~/.config/flight-app/flight-app.toml, else built-in defaults"
)


def _load(path: str | None, args: argparse.Namespace, *, lookup: bool = True) -> AppConfig:
    """Load the config (``path``, else the default lookup unless ``lookup`` is off), apply the
    ``--llm-url`` / ``--llm-model`` overrides and the logging section (``--log-level`` still wins).
    ``args.config_source`` names the file used."""
    import structlog
    from pydantic import ValidationError

    from flight_app.config import ConfigError, LlmConfig, find_config_file, format_validation_error, load_config
    from flight_app.logs import configure_logging

    resolved = Path(path) if path else (find_config_file() if lookup else None)
    args.config_source = str(resolved) if resolved else "built-in defaults"
    config = load_config(resolved)
    given = (("base_url", getattr(args, "llm_url", None)), ("model", getattr(args, "llm_model", None)))
    llm = {k: v for k, v in given if v}
    if llm:
        try:
            merged = LlmConfig.model_validate({**config.planner.llm.model_dump(), **llm})
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, source="--llm-url / --llm-model")) from None
        config = config.model_copy(update={"planner": config.planner.model_copy(update={"llm": merged})})
    flight_id = structlog.contextvars.get_contextvars().get("flight_id")
    configure_logging(level=_log_level(args, config), fmt=config.logging.format, flight_id=flight_id)
    return config


def _log_level(args: argparse.Namespace, config: AppConfig) -> str:
    """``--log-level``, else the config's when it sets one, else ``warning`` for a flight shown in a
    terminal (the progress lines are the view; info logs would drown them), else ``info``."""
    if args.log_level:
        return str(args.log_level)
    if "level" in config.logging.model_fields_set:
        return config.logging.level
    progress_view = getattr(args, "command", "") in ("sim", "run", "fly") and not getattr(args, "json", False)
    return "warning" if progress_view and sys.stdout.isatty() else config.logging.level


def cmd_config_show(args: argparse.Namespace) -> int:
    config = _load(args.config, args)
    _out(f"# effective flight-app configuration ({args.config_source} + FLIGHT_APP_* env)")
    import tomli_w

    from flight_app.config import config_to_toml_dict

    _out(tomli_w.dumps(config_to_toml_dict(config)))
    return EXIT_OK


def cmd_config_validate(args: argparse.Namespace) -> int:
    _load(args.file, args)
    _out(f"{args.file}: valid")
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    """A benchmark from ``_BENCHMARKS``: run it, print its table or one JSON document."""
    import importlib

    from flight_app.perception.types import PerceptionError

    module, run, formatter = _BENCHMARKS[args.bench_command]
    mod = importlib.import_module(f"flight_app.bench.{module}")
    try:
        results = run(mod, args)
    except PerceptionError as exc:  # a bad --manifest (ManifestError) or models that cannot run
        _err(f"flight-app: {exc}")
        return EXIT_USAGE
    _out(json.dumps(results, indent=2) if args.json else getattr(mod, formatter)(results))
    return EXIT_OK


def _manifest(args: argparse.Namespace) -> Path | None:
    return Path(args.manifest) if args.manifest else None


#: bench command -> (module in flight_app.bench, its run called with the parsed arguments, its formatter)
_BENCHMARKS: dict[str, tuple[str, Callable[[Any, argparse.Namespace], Any], str]] = {
    "prompt": ("prompt", lambda m, a: m.run(calls=a.calls), "format_table"),
    "render": ("render", lambda m, a: m.run(frames=a.frames), "format_table"),
    "matching": ("matching", lambda m, a: m.run(), "format_table"),
    "perception": ("perception", lambda m, a: m.run(frames=a.frames, manifest=_manifest(a)), "format_table"),
    "pump": ("pipeline", lambda m, a: m.run(planner_delay_s=a.planner_delay, load=a.load), "format_pump"),
    "e2e": ("pipeline", lambda m, a: m.run(planner_delay_s=a.planner_delay, load=a.load), "format_e2e"),
    "soak": ("soak", lambda m, a: m.run(sim_hours=a.sim_hours), "format_table"),
}


def cmd_bench_mapping(args: argparse.Namespace) -> int:
    from flight_app.bench import mapping
    from flight_app.logs import get_logger

    log = get_logger("bench")
    results = mapping.run(
        frames=args.frames,
        prefill_voxels=args.prefill_voxels,
        progress=None if args.json else (lambda msg: log.info("bench.progress", step=msg)),
    )
    _out(json.dumps(results, indent=2) if args.json else mapping.format_table(results))
    return EXIT_OK


def cmd_sim_px4(args: argparse.Namespace) -> int:
    import contextlib
    import time

    from flight_app.sim.px4 import GcsHeartbeat, SimPx4

    params = dict(args.param or [])
    from flight_app.logs import get_logger

    log = get_logger("sim-px4")
    try:
        sim = SimPx4(args.target, params=params)
    except (ValueError, OSError) as exc:
        _err(f"flight-app: cannot start the simulated PX4: {exc}")
        return EXIT_USAGE
    with sim, contextlib.ExitStack() as stack:
        if not args.no_gcs:  # what QGroundControl's heartbeat would do (PX4 arms with NAV_DLL_ACT > 0 only then)
            stack.enter_context(GcsHeartbeat(sim.port))
        log.info("sim_px4.running", target=args.target, hint="connect with udpin://0.0.0.0:14540; Ctrl-C stops")
        seen = 0
        try:
            while True:
                time.sleep(0.5)
                for line in sim.status_log[seen:]:
                    log.info("sim_px4.status", text=line)
                seen = len(sim.status_log)
        except KeyboardInterrupt:
            log.info("sim_px4.stopped")
    return EXIT_OK


def cmd_fly(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.flight import bringup
    from flight_app.flight.preflight import CheckReport
    from flight_app.safety.actions import ActionParseError, parse_actions
    from flight_app.safety.geofence import FenceError
    from flight_app.vehicle.base import VehicleError

    config = _load(args.config, args)
    try:
        actions = parse_actions(args.actions)
    except ActionParseError as exc:
        _err(f"flight-app: {exc}")
        return EXIT_USAGE

    def show_report(report: CheckReport) -> None:
        for line in report.lines():
            _err(line)

    if args.skip_checks:
        _err("flight-app: WARNING: --skip-checks: flying without the pre-flight check")
    try:
        summary = asyncio.run(bringup.fly(config, actions, skip_checks=args.skip_checks, on_report=show_report))
    except (VehicleError, FenceError) as exc:
        _err(f"flight-app: {exc}")
        return EXIT_CHECK_FAILED
    if args.json:
        _out(json.dumps(summary.as_dict(), default=str))
    else:
        for a in summary.actions:
            err = f", final error {a.final_error_m} m" if a.final_error_m is not None else ""
            _out(f"{a.verdict:<9} {a.action:<16} {a.reason}{err}")
        for f in summary.failsafes:
            _out(f"failsafe  {f['action']:<16} {f['reason']}")
        pos = summary.final_position_ned_m
        where = f"at NED ({pos[0]:.1f}, {pos[1]:.1f}, {pos[2]:.1f})" if pos else ""
        _out(f"outcome: {summary.outcome} {summary.detail} {where}; landed={summary.landed} armed={summary.armed}")
    return EXIT_OK if summary.ok else EXIT_CHECK_FAILED


def _progress(quiet_stdout: bool) -> Callable[[str], None]:
    import time

    t0 = time.monotonic()

    def say(text: str) -> None:
        line = f"[{time.monotonic() - t0:6.1f} s] {text}"
        (_err if quiet_stdout else _out)(line)

    return say


def cmd_sim(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.clock import run_virtual
    from flight_app.mission.sim import fly_sim
    from flight_app.planning.llm_client import LlmError
    from flight_app.vehicle.base import VehicleError

    config = _load(args.config, args)
    say = _progress(args.json)
    say(f"simulated mission, world seed {args.seed}, planner {args.planner or config.planner.kind}, {args.vehicle}")
    mission = fly_sim(
        config,
        seed=args.seed,
        planner=args.planner,
        vehicle=args.vehicle,
        out_dir=Path(args.out),
        px4_params=dict(args.px4_param or []),
        on_state=say,
    )
    try:
        # The kinematic vehicle flies in virtual time: the same mission, as fast as the CPU allows.
        outcome = run_virtual(mission) if args.vehicle == "kinematic" else asyncio.run(mission)
    except (VehicleError, ValueError, LlmError) as exc:
        _err(f"flight-app: {exc}")
        return EXIT_CHECK_FAILED
    r = outcome.as_dict()
    if args.json:
        _out(json.dumps(r, default=str))
    else:
        for step in outcome.mission.steps:
            _out(f"  step {step.step:>3} {step.action or '-':<18} {step.verdict:<9} {step.reason}")
        for f in outcome.mission.flight.failsafes:
            _out(f"  failsafe {f['action']}: {f['reason']}")
        _out(f"instruction: {r['instruction']}")
        _out(f"outcome: {r['outcome']} {r['detail']}".rstrip())
        _out(
            f"NE {r['ne_m']:.1f} m  SR {r['sr']}  OSR {r['osr']}  nDTW {r['ndtw']:.3f}  SDTW {r['sdtw']:.3f}  "
            f"steps {r['steps']}  fence violations {r['fence_violations']}  failsafes {len(r['failsafes'])}"
        )
        if r["outcome"] == "goal reached" and not r["sr"]:
            _out(f"the planner stopped, but NOT at the goal: {r['ne_m']:.1f} m from it (success is <= 20 m)")
        elif r["outcome"] != "goal reached":
            _out("the mission did not end with the planner reaching its goal")
        _out(f"report: {r['report']}  recording: {r['recording']}")
    return EXIT_OK if outcome.ok else EXIT_CHECK_FAILED


def _take_instruction(args: argparse.Namespace) -> str | None:
    """The instruction from --instruction, or from --instruction-file, which is consumed (renamed to
    ``*.taken``) so that each written instruction authorizes exactly one flight; None when absent."""
    if args.instruction:
        return str(args.instruction)
    path = Path(args.instruction_file)
    try:
        text = " ".join(path.read_text().split())
        path.replace(path.with_name(path.name + ".taken"))
    except FileNotFoundError:
        return None
    return text or None


def cmd_run(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.flight import bringup
    from flight_app.flight.preflight import CheckReport
    from flight_app.mission.app import fly_mission, observe
    from flight_app.perception.types import PerceptionError
    from flight_app.planning.llm_client import LlmError
    from flight_app.vehicle.base import VehicleError

    config = _load(args.config, args)
    say = _progress(args.json)
    instruction = _take_instruction(args)
    world = None
    if config.camera.source == "sim":  # a simulated camera over any autopilot (PX4 SITL, sim-px4)
        from flight_app.sim.world import generate_world

        world = generate_world(config.camera.sim_world_seed)

    def authorize(report: CheckReport) -> bool:
        for line in report.lines():
            _err(line)
        if args.yes:
            return True
        _err(f"fly '{instruction}'? type 'fly' to authorize: ")
        return sys.stdin.readline().strip() == "fly"

    async def go() -> int:
        recorder = bringup.new_recorder(config)
        try:
            async with bringup.connected(config) as vehicle:
                if instruction is None:
                    why = await observe(config, vehicle, recorder)
                    _out(f"observe only (no authorized instruction): {why}")
                    return EXIT_OK
                run = await fly_mission(
                    config, vehicle, instruction, world=world, authorize=authorize, on_state=say, recorder=recorder
                )
                result = run.result
                if result.outcome == "observe_only":  # restarted in the air: watch until it is down
                    result.detail += "; " + await observe(config, vehicle, recorder)
        finally:
            path = await bringup.close_recorder(recorder)
        if args.json:
            _out(json.dumps({**result.as_dict(), "recording": path}, default=str))
        else:
            _out(f"outcome: {result.outcome} {result.detail}; steps {len(result.steps)}; recording {path}")
        return (
            EXIT_OK
            if result.outcome in ("goal reached", "observe_only") and not result.fence_violations
            else (EXIT_CHECK_FAILED)
        )

    try:
        return asyncio.run(go())
    except (VehicleError, PerceptionError, LlmError) as exc:
        _err(f"flight-app: {exc}")
        return EXIT_CHECK_FAILED


def cmd_safety_check(args: argparse.Namespace) -> int:
    import asyncio

    from flight_app.flight import bringup

    config = _load(args.config, args)

    def confirm(changes: list[str]) -> bool:
        _err("the approved profile will write:")
        for line in changes:
            _err(f"  {line}")
        if args.yes:
            return True
        if not sys.stdin.isatty():
            _err("flight-app: not a terminal: pass --yes to write without asking")
            return False
        return input("write these to the vehicle? [y/N] ").strip().lower() in ("y", "yes")

    report, done = asyncio.run(bringup.safety_check(config, apply=args.apply_profile, confirm=confirm))
    if args.json:
        _out(json.dumps({**report.as_dict(), "applied": done}))
    else:
        for line in done:
            _out(f"applied: {line}")
        for line in report.lines():
            _out(line)
    return EXIT_OK if report.passed else EXIT_CHECK_FAILED


def cmd_tasks(args: argparse.Namespace) -> int:
    from flight_app.eval.tasks import generate_suite, save_suite

    episodes = generate_suite(args.split, args.episodes, first_world_seed=args.first_seed)
    save_suite(Path(args.out), args.split, episodes, first_world_seed=args.first_seed, count=args.episodes)
    _out(f"wrote {len(episodes)} {args.split} episodes to {args.out}")
    return EXIT_OK


def cmd_eval(args: argparse.Namespace) -> int:
    from flight_app.eval.runner import EvalOptions, evaluate, markdown_table
    from flight_app.eval.tasks import load_suite

    _load(None, args, lookup=False)  # an evaluation is defined by its options, not by a local config
    try:
        split, episodes = load_suite(args.suite)
    except (OSError, ValueError, KeyError) as exc:
        _err(f"flight-app: cannot read the suite {args.suite!r}: {exc}")
        return EXIT_USAGE
    episodes = episodes[: args.episodes] if args.episodes else episodes
    opts = EvalOptions(
        planner=args.planner,
        llm_url=args.llm_url,
        llm_model=args.llm_model,
        spatial_format=args.format,
        status_updates=not args.no_status_updates,
        cells=args.cells,
        vehicle=args.vehicle,
        max_steps=args.max_steps,
        seed=args.seed,
        px4_params=tuple(args.px4_param or ()),
    )
    report = evaluate(split, episodes, opts, out_dir=Path(args.out), workers=args.workers, progress=_err)
    if args.json:
        _out(json.dumps({k: report[k] for k in ("split", "run", "options", "summary")}))
    else:
        _out(markdown_table([report]))
        s = report["summary"]
        if s.get("speedup_x"):
            _out(f"flew {s['simulated_s']:.0f} s of simulated flight {s['speedup_x']:g}x faster than real time")
        _out(f"details: {args.out}/results-{split}-{opts.run_name}.json, .md, trajectories and metrics .png")
    return EXIT_OK


def cmd_bench_all(args: argparse.Namespace) -> int:
    """Every benchmark, one JSON document (what a Jetson owner runs and compares)."""
    import platform

    from flight_app.bench import mapping, matching, perception, pipeline, prompt, render, soak
    from flight_app.logs import get_logger

    log = get_logger("bench")
    doc: dict[str, object] = {
        "version": __version__,
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
    }
    steps: list[tuple[str, Callable[[], object]]] = [
        ("mapping", lambda: mapping.run(frames=20)),
        ("render", render.run),
        ("prompt", prompt.run),
        ("matching", matching.run),
        ("perception", perception.run),
        ("pipeline", pipeline.run),
        ("soak", lambda: soak.run(sim_hours=args.sim_hours)),
    ]
    for name, fn in steps:
        log.info("bench.running", benchmark=name)
        doc[name] = fn()
    soak_doc = doc.get("soak")
    if isinstance(soak_doc, dict):
        soak_doc.pop("samples", None)  # the summary only
    _out(json.dumps(doc, indent=None if args.json else 2, default=str))
    return EXIT_OK


def cmd_perceive(args: argparse.Namespace) -> int:
    """Run the configured models on pictures: what was found, and annotated copies with ``--out``."""
    import cv2
    import numpy as np

    from flight_app.mapping.geometry import Intrinsics
    from flight_app.perception.annotate import annotate
    from flight_app.perception.onnx_models import OnnxPerceptor
    from flight_app.perception.types import PerceptionError
    from flight_app.sources.frames import Frame

    config = _load(args.config, args)
    p = config.perception
    phrases = [ph.strip() for ph in args.phrases.split(",") if ph.strip()]
    if not phrases:
        _err("flight-app perceive: --phrases names no landmark")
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
        _err(f"flight-app perceive: {exc}")
        return EXIT_CHECK_FAILED
    out_dir = Path(args.out) if args.out else None
    results = []
    for k, name in enumerate(args.images):
        bgr = cv2.imread(name, cv2.IMREAD_COLOR)
        if bgr is None:
            _err(f"flight-app perceive: cannot read the picture {name}")
            return EXIT_USAGE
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
        results.append(entry)
    if args.json:
        _out(json.dumps({"manifest": str(perceptor.manifest_path), "phrases": phrases, "images": results}))
        return EXIT_OK
    _out(f"models {perceptor.manifest_path} ({', '.join(perceptor.providers_in_use)}); phrases: {', '.join(phrases)}")
    for entry in results:
        found = ", ".join(f"{f['phrase']} {f['score']:.2f}" for f in entry["found"]) or "nothing"
        ms = sum(entry["timings_ms"].values())
        _out(f"{entry['image']}: {found} ({ms:.0f} ms)" + (f" -> {entry['annotated']}" if "annotated" in entry else ""))
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    from flight_app.replay import replan, replay

    path = Path(args.file)
    if not path.is_file():
        _err(f"flight-app: no recording at {path}")
        return EXIT_USAGE
    planner = None
    close = None
    if args.planner:
        from pydantic import ValidationError

        from flight_app.config import AppConfig, format_validation_error
        from flight_app.mission.app import build_planner

        data: dict[str, Any] = {"planner": {"kind": args.planner}}
        if args.llm_url:
            data["planner"]["llm"] = {"base_url": args.llm_url}
        try:
            replay_config = AppConfig.model_validate(data)
        except ValidationError as exc:
            _err(f"flight-app: {format_validation_error(exc, source='command line')}")
            return EXIT_USAGE
        planner, close = build_planner(replay_config)
    perceptor = None
    if args.manifest:
        from flight_app.perception.manifest import ManifestError
        from flight_app.perception.onnx_models import OnnxPerceptor

        try:
            perceptor = OnnxPerceptor(args.manifest)
        except ManifestError as exc:
            _err(f"flight-app: {exc}")
            return EXIT_USAGE
    report = replay(path, perceptor)
    if planner is not None:
        import asyncio

        async def again() -> None:
            try:
                await replan(report, planner)
            finally:
                if close is not None:
                    await close()

        asyncio.run(again())
    if args.json:
        _out(json.dumps(report.as_dict()))
    else:
        _out(
            f"{path}: {report.frames} frames ({report.frames_without_pose} without pose), "
            f"{report.stmr_identical}/{report.stmr_compared} STMR windows identical"
        )
        for d in report.differences[:20]:
            _out(f"  step {d['step']}: {d['cells_differing']} cells differ")
        if planner is not None:
            _out(f"  {report.decisions_identical}/{report.decisions_compared} decisions identical ({args.planner})")
            for d in report.decision_differences[:20]:
                _out(f"  step {d['step']}: flown {d['flown']}, replayed {d['replayed']} ({d['reason']})")
        for d in report.damage[:20]:
            _out(f"  damaged: {d['error']}")
        if len(report.damage) > 20:
            _out(f"  ... {len(report.damage) - 20} more damaged messages")
    return EXIT_OK if report.reproduced else EXIT_CHECK_FAILED


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flight-app",
        description="Plain-language navigation for a PX4 drone: STMR map + LLM planner behind a safety gate.",
    )
    parser.add_argument("--version", action="version", version=f"flight-app {__version__}")
    parser.add_argument("--log-level", choices=LOG_LEVELS, default=None)
    # The global flags are accepted after the command too (`flight-app run ... --log-level info`, the
    # systemd unit's form); SUPPRESS keeps one given before the command.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--log-level", choices=LOG_LEVELS, default=argparse.SUPPRESS, help="as before the command")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    config = sub.add_parser("config", parents=[common], help="show or validate configuration")
    config_sub = config.add_subparsers(dest="config_command", metavar="ACTION")
    show = config_sub.add_parser(
        "show", parents=[common], help="print the effective configuration as TOML (secrets masked)"
    )
    show.add_argument("--config", metavar="FILE", help=_CONFIG_HELP)
    show.set_defaults(handler=cmd_config_show)
    validate = config_sub.add_parser(
        "validate", parents=[common], help="exit 0 if FILE is a valid configuration, else 2"
    )
    validate.add_argument("file", metavar="FILE")
    validate.set_defaults(handler=cmd_config_validate)

    sim = sub.add_parser("sim-px4", parents=[common], help="run the simulated PX4 (MAVLink over UDP) until Ctrl-C")
    sim.add_argument("--target", default="udpout://127.0.0.1:14540", help="udpout://HOST:PORT or udpin://HOST:PORT")
    sim.add_argument(
        "--param", action="append", type=_px4_param, metavar="NAME=VALUE", help="override a PX4 parameter default"
    )
    sim.add_argument(
        "--no-gcs",
        action="store_true",
        help="no simulated ground-station heartbeat (PX4 then refuses to arm with "
        "NAV_DLL_ACT > 0, as without QGroundControl)",
    )
    sim.set_defaults(handler=cmd_sim_px4)

    fly = sub.add_parser(
        "fly", parents=[common], help="arm, take off, fly scripted actions through the safety gate, land"
    )
    fly.add_argument("--config", metavar="FILE", help=_CONFIG_HELP)
    fly.add_argument("--actions", required=True, help='e.g. "up 5; forward 20; turn_right 90; forward 10; land"')
    fly.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    fly.add_argument(
        "--skip-checks", action="store_true", help="fly without the pre-flight check (logged loudly; bench use only)"
    )
    fly.set_defaults(handler=cmd_fly)

    msim = sub.add_parser(
        "sim", parents=[common], help="fly a mission in the built-in simulated world (needs nothing else)"
    )
    msim.add_argument("--config", metavar="FILE", help=_CONFIG_HELP)
    msim.add_argument("--seed", type=int, default=0, help="world and scenario seed (default 0)")
    msim.add_argument("--planner", choices=["heuristic", "llm", "random", "sampling"], help="default: the config's")
    msim.add_argument("--llm-url", metavar="URL", help="OpenAI-compatible base URL (with --planner llm)")
    msim.add_argument("--llm-model", metavar="NAME", help="the model to ask; default: the config's")
    msim.add_argument(
        "--vehicle",
        type=_vehicle_kind,
        default="mavlink",
        metavar="KIND|URL",
        help="mavlink (the built-in simulated PX4 over MAVLink, real time; default), kinematic (in-process, "
        "virtual time: seconds a mission) or an external autopilot's URL, e.g. PX4 SITL",
    )
    msim.add_argument("--out", metavar="DIR", default="sim-out", help="report and recording folder (default sim-out)")
    msim.add_argument(
        "--px4-param", action="append", type=_px4_param, metavar="NAME=VALUE", help="simulated PX4 parameter"
    )
    msim.add_argument("--json", action="store_true", help="print the result as one JSON object")
    msim.set_defaults(handler=cmd_sim)

    ev = sub.add_parser(
        "eval", parents=[common], help="fly a task suite's episodes as missions and report NE / SR / nDTW ..."
    )
    ev.add_argument("--suite", default="simple", help="simple | complex | a task file (default simple)")
    ev.add_argument("--episodes", type=_positive_int, help="only the first N episodes")
    ev.add_argument("--planner", choices=["heuristic", "llm", "random", "sampling"], default="heuristic")
    ev.add_argument("--llm-url", metavar="URL", help="OpenAI-compatible base URL (with --planner llm)")
    ev.add_argument("--llm-model", metavar="NAME", help="the model to ask; default: the server's only one")
    ev.add_argument("--format", choices=["stmr", "topo", "metric"], default="stmr", help="LLM spatial format")
    ev.add_argument("--no-status-updates", action="store_true", help="ablation: the LLM cannot update sub-goals")
    ev.add_argument("--cells", type=_positive_int, default=20, help="STMR matrix size (default 20)")
    ev.add_argument(
        "--vehicle",
        type=_vehicle_kind,
        default="kinematic",
        metavar="kinematic|mavlink|URL",
        help="kinematic (in-process, virtual time; default), mavlink (the built-in simulated PX4, real time) or "
        "an autopilot URL such as udpin://0.0.0.0:14540 (PX4 SITL: episodes one after another, profile and fence "
        "applied each time); every one flies the whole mission runtime",
    )
    ev.add_argument("--max-steps", type=_positive_int, default=80)
    ev.add_argument(
        "--px4-param", action="append", type=_px4_param, metavar="NAME=VALUE", help="simulated PX4 parameter"
    )
    ev.add_argument("--seed", type=int, default=0, help="seed of the random / sampling baselines")
    ev.add_argument("--workers", type=_positive_int, default=2, help="worker processes (default 2)")
    ev.add_argument("--out", metavar="DIR", default="eval-out", help="results; rerun to resume (default eval-out)")
    ev.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    ev.set_defaults(handler=cmd_eval)

    tasks = sub.add_parser("tasks", parents=[common], help="generate an evaluation task suite (seeded, versioned JSON)")
    tasks.add_argument("--split", choices=["simple", "complex"], required=True)
    tasks.add_argument("--episodes", type=_positive_int, default=50)
    tasks.add_argument("--first-seed", type=int, default=0)
    tasks.add_argument("--out", metavar="FILE", required=True)
    tasks.set_defaults(handler=cmd_tasks)

    run = sub.add_parser(
        "run", parents=[common], help="the real flight: camera, perception, planner, MAVSDK, from the config"
    )
    run.add_argument("--config", metavar="FILE", required=True, help="TOML file")
    what = run.add_mutually_exclusive_group(required=True)
    what.add_argument("--instruction", help="what to do, in plain language")
    what.add_argument(
        "--instruction-file", metavar="FILE", help="read (and consume) the instruction; missing: observe only"
    )
    run.add_argument("--yes", action="store_true", help="authorize without asking (the service does)")
    run.add_argument("--llm-model", metavar="NAME", help="the model to ask instead of the config's")
    run.add_argument("--json", action="store_true", help="print the result as one JSON object")
    run.set_defaults(handler=cmd_run)

    check = sub.add_parser("safety-check", parents=[common], help="pre-take-off checks: PASS / WARN / FAIL per item")
    check.add_argument("--config", metavar="FILE", help=_CONFIG_HELP)
    check.add_argument("--json", action="store_true", help="print the report as one JSON object")
    check.add_argument("--apply-profile", action="store_true", help="write the approved PX4 profile and fence first")
    check.add_argument("--yes", action="store_true", help="with --apply-profile: do not ask")
    check.set_defaults(handler=cmd_safety_check)

    bench = sub.add_parser("bench", parents=[common], help="performance benchmarks (print figures)")
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    bm = bench_sub.add_parser("mapping", parents=[common], help="depth -> voxel map -> STMR per-frame cost")
    bm.add_argument("--json", action="store_true", help="print one JSON document")
    bm.add_argument("--frames", type=_positive_int, default=40)
    bm.add_argument("--prefill-voxels", type=_positive_int, default=5_000_000)
    bm.set_defaults(handler=cmd_bench_mapping)
    bp = bench_sub.add_parser(
        "prompt", parents=[common], help="prompt size per format and matrix size; LLM client overhead"
    )
    bp.add_argument("--json", action="store_true", help="print one JSON document")
    bp.add_argument("--calls", type=_positive_int, default=50)
    bp.set_defaults(handler=cmd_bench)
    br = bench_sub.add_parser("render", parents=[common], help="simulated camera: ms per frame at 320x240 and 640x480")
    br.add_argument("--json", action="store_true", help="print one JSON document")
    br.add_argument("--frames", type=_positive_int, default=20)
    br.set_defaults(handler=cmd_bench)
    bmt = bench_sub.add_parser(
        "matching", parents=[common], help="landmark matchers: precision / recall on a labelled phrase set"
    )
    bmt.add_argument("--json", action="store_true", help="print one JSON document")
    bmt.set_defaults(handler=cmd_bench)
    bpc = bench_sub.add_parser(
        "perception", parents=[common], help="per-stage perception latency (ONNX on this machine's provider)"
    )
    bpc.add_argument("--json", action="store_true", help="print one JSON document")
    bpc.add_argument("--frames", type=_positive_int, default=10)
    bpc.add_argument("--manifest", metavar="FILE", help="real models' manifest; default: tiny generated models")
    bpc.set_defaults(handler=cmd_bench)
    for name, help_text in (
        ("pump", "setpoint interval jitter and loop stalls during a mission with a slow planner"),
        ("e2e", "frame -> setpoint latency during a mission, planner time excluded"),
    ):
        b = bench_sub.add_parser(name, parents=[common], help=help_text)
        b.add_argument("--json", action="store_true", help="print one JSON document (pump and e2e together)")
        b.add_argument("--planner-delay", type=float, default=1.0, metavar="S", help="planner wait per step")
        b.add_argument("--load", type=int, default=0, metavar="N", help="N busy processes hog the CPU meanwhile")
        b.set_defaults(handler=cmd_bench)
    bs = bench_sub.add_parser(
        "soak", parents=[common], help="an accelerated long flight: memory, threads, tasks, recorder drops"
    )
    bs.add_argument("--json", action="store_true", help="print one JSON document")
    bs.add_argument("--sim-hours", type=float, default=1.0)
    bs.set_defaults(handler=cmd_bench)
    ba = bench_sub.add_parser("all", parents=[common], help="every benchmark, one JSON document")
    ba.add_argument("--json", action="store_true", help="compact JSON (one line)")
    ba.add_argument("--sim-hours", type=float, default=1.0, help="soak length")
    ba.set_defaults(handler=cmd_bench_all)

    pc = sub.add_parser(
        "perceive", parents=[common], help="run the perception models on pictures (check them before a flight)"
    )
    pc.add_argument("images", nargs="+", metavar="IMAGE")
    pc.add_argument("--phrases", required=True, help='the landmarks to look for, comma-separated: "dog, bicycle"')
    pc.add_argument("--manifest", metavar="FILE", help="the models' manifest; default: the config's")
    pc.add_argument("--config", metavar="FILE", help=_CONFIG_HELP)
    pc.add_argument("--box-threshold", type=float, metavar="P", help="default: the config's")
    pc.add_argument("--out", metavar="DIR", help="write IMAGE.perceived.png (masks, boxes, phrase, score) here")
    pc.add_argument("--json", action="store_true", help="print the result as one JSON object")
    pc.set_defaults(handler=cmd_perceive)

    rp = sub.add_parser(
        "replay", parents=[common], help="re-run map -> STMR from a flight recording (.mcap) and compare"
    )
    rp.add_argument("file", metavar="FILE.mcap")
    rp.add_argument("--manifest", metavar="FILE", help="run perception again with these ONNX models")
    rp.add_argument("--planner", choices=["heuristic", "llm"], help="also ask this planner every recorded decision")
    rp.add_argument("--llm-url", metavar="URL", help="OpenAI-compatible base URL (with --planner llm)")
    rp.add_argument("--json", action="store_true", help="print the report as one JSON object")
    rp.set_defaults(handler=cmd_replay)
    return parser


LOG_LEVELS = ("debug", "info", "warning", "error")


def _px4_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        sep = ""
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"wants NAME=VALUE, got {text!r}")
    return name.strip().upper(), number


def _vehicle_kind(text: str) -> str:
    if text in ("kinematic", "mavlink") or text.startswith(
        ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")
    ):
        return text
    raise argparse.ArgumentTypeError(f"kinematic, mavlink or an autopilot URL (udpin://...), got {text!r}")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:  # no command, or a group without its action (`flight-app config`)
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    from flight_app.config import ConfigError
    from flight_app.logs import configure_logging

    configure_logging(level=args.log_level or "info")
    try:
        return handler(args)
    except ConfigError as exc:
        _err(f"flight-app: {exc}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        _err("flight-app: interrupted")
        return 130
    except BrokenPipeError:  # `flight-app config show | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return EXIT_OK

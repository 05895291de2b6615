"""`flight-app sim-px4`: the simulated PX4 on a UDP port until Ctrl-C."""

from __future__ import annotations

import argparse
from typing import Any

from flight_app.commands.base import EXIT_OK, EXIT_USAGE, err, px4_param


def add_to(sub: Any, common: argparse.ArgumentParser) -> None:
    sim = sub.add_parser("sim-px4", parents=[common], help="run the simulated PX4 (MAVLink over UDP) until Ctrl-C")
    sim.add_argument("--target", default="udpout://127.0.0.1:14540", help="udpout://HOST:PORT or udpin://HOST:PORT")
    sim.add_argument(
        "--param", action="append", type=px4_param, metavar="NAME=VALUE", help="override a PX4 parameter default"
    )
    sim.add_argument(
        "--no-gcs",
        action="store_true",
        help="no simulated ground-station heartbeat (PX4 then refuses to arm with "
        "NAV_DLL_ACT > 0, as without QGroundControl)",
    )
    sim.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    import contextlib
    import time

    from flight_app.sim.px4 import GcsHeartbeat, SimPx4

    params = dict(args.param or [])
    from flight_app.logs import get_logger

    log = get_logger("sim-px4")
    try:
        sim = SimPx4(args.target, params=params)
    except (ValueError, OSError) as exc:
        err(f"flight-app: cannot start the simulated PX4: {exc}")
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

"""The commands of `flight-app`, one module each: ``add_to(sub, common)`` adds its parser (arguments
and handler side by side), the handler runs it. Listed in the order ``--help`` shows them."""

from __future__ import annotations

from flight_app.commands import (
    bench,
    config,
    evaluate,
    fly,
    perceive,
    replay,
    run,
    safety_check,
    sim,
    sim_px4,
    station,
    tasks,
)

COMMANDS = (config, sim_px4, fly, sim, evaluate, tasks, run, safety_check, bench, perceive, station, replay)

"""The app's one way to run blocking work (numpy, inference, rendering, file I/O) off the event loop.

The worker threads run at the event loop's own priority. Running them 10 nicer (so that a busy CPU
would slow them first, not the setpoint pump) was measured to make the pump worse, not better: with
two CPU hogs on two cores the setpoint interval p99 was 1.9-2.2x nominal with niced workers against
1.2x at equal priority (`bench pump --load 2`, alternating runs). A niced worker that holds the GIL
and is preempted by the hogs keeps the loop's thread waiting for it (priority inversion). So the
heaviest work (perception, mapping's reduction) runs in child processes at a lower priority
(:mod:`flight_app.compute`); the worker thread that calls one only waits for it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import anyio
import anyio.to_thread

from flight_app.clock import computing

T = TypeVar("T")


async def run_sync(func: Callable[..., T], *args: Any, limiter: anyio.CapacityLimiter | None = None) -> T:
    """``anyio.to_thread.run_sync``, and under virtual time the clock waits for it
    (:func:`flight_app.clock.computing`)."""
    with computing():
        return await anyio.to_thread.run_sync(func, *args, limiter=limiter)

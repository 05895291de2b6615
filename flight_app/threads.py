"""Thread priorities: the heavy workers (inference, mapping, rendering, recording) run below the event
loop's thread, which streams the setpoints and runs the monitor, so a busy CPU slows the workers
first, not the pump. Linux schedules each thread as a task with its own nice value; elsewhere (or
without permission) this does nothing."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import anyio
import anyio.to_thread

from flight_app.clock import computing

T = TypeVar("T")

#: How much nicer than the process the workers are (the pump's thread keeps the process's value;
#: `bench pump --load` compares with 0).
WORKER_NICENESS = 10
_this_thread = threading.local()


def lower_this_thread() -> None:
    """Make the calling worker thread nicer by :data:`WORKER_NICENESS`, once per thread. Never call
    it on the event loop's thread."""
    if getattr(_this_thread, "lowered", False) or not hasattr(os, "setpriority"):
        return
    _this_thread.lowered = True
    tid = threading.get_native_id()
    try:
        current = os.getpriority(os.PRIO_PROCESS, tid)
        os.setpriority(os.PRIO_PROCESS, tid, min(19, current + WORKER_NICENESS))
    except OSError:  # not permitted, or not a Linux thread id: keep the priority
        pass


async def run_sync(func: Callable[..., T], *args: Any, limiter: anyio.CapacityLimiter | None = None) -> T:
    """The app's one way to run blocking work (numpy, inference, rendering, file I/O) off the event
    loop: ``anyio.to_thread.run_sync``, and under virtual time the clock waits for it
    (:func:`flight_app.clock.computing`)."""
    with computing():
        return await anyio.to_thread.run_sync(func, *args, limiter=limiter)

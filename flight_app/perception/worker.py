"""The perception stage: newest frame in, labelled masks out, in a worker thread.

Reads the frame cell, runs ``perceptor.perceive`` in a thread (capacity 1: one inference at a time,
the event loop never waits on it) and publishes ``(frame, perception)``. Frames that arrive while an
inference runs are replaced by newer ones and counted as ``frames_skipped``. A perceptor that raises
on a frame gives an empty result with the reason and a counted error, never a dead flight loop.
"""

from __future__ import annotations

import time

import anyio

from flight_app.cells import LatestCell
from flight_app.clock import Clock, RealClock
from flight_app.logs import get_logger
from flight_app.perception.types import Perception, Perceptor
from flight_app.sources.frames import Frame
from flight_app.threads import run_sync

log = get_logger("perception")


class PerceptionWorker:
    def __init__(self, perceptor: Perceptor, clock: Clock | None = None) -> None:
        self.perceptor = perceptor
        self.clock = clock or RealClock()
        self.limiter = anyio.CapacityLimiter(1)
        self.frames_done = 0
        self.frames_skipped = 0
        self.errors = 0
        self.last_error = ""

    def perceive(self, frame: Frame) -> Perception:
        """One frame, synchronously (the thread body); exceptions become an empty result."""
        t0 = time.perf_counter()
        try:
            result = self.perceptor.perceive(frame)
        except Exception as exc:
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            if self.errors <= 3 or self.errors % 100 == 0:
                log.warning("perception.failed", error=self.last_error, errors=self.errors, seq=frame.seq)
            return Perception(frame.seq, frame.t_s, note=f"perceptor failed: {self.last_error}")
        self.frames_done += 1
        if "total" not in result.timings_ms:
            result.timings_ms["total"] = round((time.perf_counter() - t0) * 1000.0, 2)
        return result

    async def run(self, frames: LatestCell[Frame], results: LatestCell[tuple[Frame, Perception]]) -> None:
        """Forever (until cancelled): take the newest frame, perceive it, publish."""
        seen = 0  # the newest frame already in the cell counts too
        while True:
            seq, frame = await frames.next_after(seen)
            self.frames_skipped += max(0, seq - seen - 1)
            seen = seq
            result = await run_sync(self.perceive, frame, limiter=self.limiter)
            results.publish((frame, result), self.clock.monotonic())

    def stats(self) -> dict[str, int | str]:
        return {
            "frames_perceived": self.frames_done,
            "frames_skipped": self.frames_skipped,
            "errors": self.errors,
            "last_error": self.last_error,
        }

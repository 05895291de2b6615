"""Latest-value hand-off between pipeline stages: a queue between a 30 fps camera
and a 2 fps perceptor only stores latency, so each stage publishes its newest value here and the next
stage takes the newest one; values a reader never saw are counted as skipped. asyncio only; a cell
belongs to one event loop."""

from __future__ import annotations

import asyncio
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestCell(Generic[T]):
    def __init__(self, name: str) -> None:
        self.name = name
        self.seq = 0  # how many values were published
        self.t_s: float | None = None  # monotonic time of the newest value
        self.skipped = 0  # values replaced before any reader took them
        self._value: T | None = None
        self._taken = True
        self._changed = asyncio.Event()

    def publish(self, value: T, t_s: float) -> None:
        if not self._taken:
            self.skipped += 1
        self._value, self.t_s, self._taken = value, t_s, False
        self.seq += 1
        self._changed.set()
        self._changed = asyncio.Event()

    def peek(self) -> T | None:
        """The newest value (None before the first), without consuming it."""
        return self._value

    async def next_after(self, seq: int, timeout_s: float | None = None) -> tuple[int, T]:
        """Wait for a value newer than ``seq``; returns (its seq, the value). TimeoutError after
        ``timeout_s``."""
        while self.seq <= seq:
            await asyncio.wait_for(self._changed.wait(), timeout_s)
        assert self._value is not None
        self._taken = True
        return self.seq, self._value

"""Time as a dependency: the app reads a monotonic clock and sleeps through this, so a run can be
moved into virtual time.

:class:`VirtualTimeLoop` is an asyncio event loop whose clock jumps to the next timer whenever every
task is waiting on one (the way trio's ``MockClock(autojump_threshold=0)`` drives a whole program):
an evaluation flies the real mission runtime, pump and monitor included, many times faster than real
time. Two kinds of waiting are not timers, and the loop honours both:

- work in a worker thread (:func:`computing`, which :func:`flight_app.threads.run_sync` enters):
  virtual time stands still until it returns, so computing costs no flight time and a run is
  repeatable;
- real I/O with real deadlines (:func:`real_io`, e.g. an LLM server): virtual time runs at the wall
  clock's rate, so timeouts mean what they say; or, where that latency must cost no flight time,
  the I/O on a :class:`RealTimeLoop`: virtual time stands still and its deadlines are real seconds.

Everything else (sleeps, ``anyio.fail_after``, ``asyncio.wait_for``) reads the loop's clock, and
:func:`current_clock` gives code the :class:`Clock` that matches the running loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import selectors
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from typing import Any, Protocol, TypeVar

T = TypeVar("T")


class Clock(Protocol):
    def monotonic(self) -> float:
        """Seconds on a monotonic clock."""
        ...

    async def sleep(self, seconds: float) -> None: ...


class RealClock:
    """The host's monotonic clock (asyncio's own loops keep time with it)."""

    def monotonic(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


class _VirtualSelector(selectors.DefaultSelector):
    """The platform's selector; its waits go through the loop that owns it."""

    loop: VirtualTimeLoop

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        return self.loop._virtual_select(super().select, timeout)


_Select = Callable[[float | None], list[tuple[selectors.SelectorKey, int]]]


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop in virtual time (see the module docstring). ``start_s`` is its first reading."""

    def __init__(self, start_s: float = 10_000.0) -> None:
        selector = _VirtualSelector()
        selector.loop = self
        super().__init__(selector)
        self._files = selector.get_map()  # what the loop polls: its wake-up pipe, sockets
        self._now_s = start_s
        self._computing = 0
        self._real_io = 0

    def time(self) -> float:
        return self._now_s

    def _virtual_select(self, select: _Select, timeout: float | None) -> list[tuple[selectors.SelectorKey, int]]:
        if timeout is not None and timeout <= 0:
            if not (self._computing or self._real_io) and len(self._files) <= 1:
                # Callbacks are ready and nothing but the loop's wake-up pipe could be polled (a
                # thread's callback is queued without the pipe's help): the next time step polls.
                return []
            return select(0)
        if self._real_io:
            t0 = time.monotonic()
            events = select(timeout)
            self._now_s += time.monotonic() - t0
            return events
        if self._computing:
            # A worker thread reports back through the loop's self-pipe; time waits for it.
            return select(1.0)
        events = select(0)
        if events or timeout is None:
            return events or select(None)  # nothing scheduled: only real I/O can wake us
        self._now_s += timeout
        return []

    def run_in_executor(  # type: ignore[override]  # the same call, typed loosely
        self, executor: Any, func: Callable[..., T], *args: Any
    ) -> asyncio.Future[T]:
        self._computing += 1
        future = super().run_in_executor(executor, func, *args)

        def done(_: object) -> None:
            self._computing -= 1

        future.add_done_callback(done)
        return future


class VirtualClock(RealClock):
    """The clock of a :class:`VirtualTimeLoop`; readable from any thread."""

    def __init__(self, loop: VirtualTimeLoop) -> None:
        self._loop = loop

    def monotonic(self) -> float:
        return self._loop.time()


def current_clock() -> Clock:
    """The clock of the running event loop: virtual under :func:`run_virtual`, else the host's."""
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:
        return RealClock()
    return VirtualClock(loop) if isinstance(loop, VirtualTimeLoop) else RealClock()


def _virtual_loop() -> VirtualTimeLoop | None:
    try:
        loop = asyncio.get_running_loop()
    except RuntimeError:
        return None
    return loop if isinstance(loop, VirtualTimeLoop) else None


@contextlib.contextmanager
def computing() -> Iterator[None]:
    """Around an await on a worker thread: under virtual time the clock waits for it."""
    loop = _virtual_loop()
    if loop is None:
        yield
        return
    loop._computing += 1
    try:
        yield
    finally:
        loop._computing -= 1


@contextlib.contextmanager
def real_io() -> Iterator[None]:
    """Around an await on real I/O with real deadlines: under virtual time the clock runs at the
    wall clock's rate meanwhile."""
    loop = _virtual_loop()
    if loop is None:
        yield
        return
    loop._real_io += 1
    try:
        yield
    finally:
        loop._real_io -= 1


def in_virtual_time() -> bool:
    """Whether the running event loop is a :class:`VirtualTimeLoop`."""
    return _virtual_loop() is not None


class RealTimeLoop:
    """An asyncio loop of its own, in a daemon thread, on the host's clock. Awaiting a coroutine on it
    (:meth:`run`) from a virtual-time loop stands virtual time still, the way :func:`computing` does,
    while the coroutine's own timeouts run in real seconds: real I/O whose latency must cost no
    flight time but whose deadlines must still hold (an LLM server in an evaluation). Objects bound
    to a loop (an httpx client) must then be used on this one only."""

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def _started(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            self._loop = asyncio.new_event_loop()
            self._thread = threading.Thread(target=self._loop.run_forever, name="real-time-io", daemon=True)
            self._thread.start()
        return self._loop

    async def run(self, coro: Coroutine[Any, Any, T]) -> T:
        future = asyncio.run_coroutine_threadsafe(coro, self._started())
        with computing():
            try:
                return await asyncio.wrap_future(future)
            except asyncio.CancelledError:
                future.cancel()
                raise

    def close(self) -> None:
        """Stop the thread (after the coroutines run on it have finished)."""
        if self._loop is None:
            return
        self._loop.call_soon_threadsafe(self._loop.stop)
        assert self._thread is not None
        self._thread.join(timeout=5.0)
        if not self._thread.is_alive():
            self._loop.close()
        self._loop = self._thread = None


def run_virtual(main: Coroutine[Any, Any, T], *, start_s: float = 10_000.0) -> T:
    """``asyncio.run(main)`` in virtual time (a fresh :class:`VirtualTimeLoop`, closed afterwards)."""
    loop = VirtualTimeLoop(start_s)
    try:
        asyncio.set_event_loop(loop)
        return loop.run_until_complete(main)
    finally:
        try:
            tasks = asyncio.all_tasks(loop)
            for task in tasks:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
        finally:
            asyncio.set_event_loop(None)
            loop.close()

"""Virtual time: the loop jumps to the next timer, waits for worker threads, and runs at the wall
clock's rate around real I/O."""

from __future__ import annotations

import asyncio
import time

import anyio
import pytest

from flight_app.clock import RealClock, VirtualClock, VirtualTimeLoop, current_clock, real_io, run_virtual
from flight_app.threads import run_sync


def test_sleeps_and_deadlines_take_no_wall_time():
    async def main() -> tuple[float, float, bool]:
        clock = current_clock()
        t0 = clock.monotonic()
        await asyncio.sleep(3600.0)
        with anyio.move_on_after(60.0) as scope:
            await anyio.sleep(120.0)
        return t0, clock.monotonic(), scope.cancelled_caught

    wall = time.perf_counter()
    t0, t1, cancelled = run_virtual(main())
    assert t1 - t0 == pytest.approx(3660.0) and cancelled
    assert time.perf_counter() - wall < 5.0  # an hour and a minute of virtual time


def test_concurrent_tasks_wake_in_timer_order():
    order: list[tuple[str, float]] = []

    async def ticker(name: str, period_s: float, n: int, clock: VirtualClock | RealClock) -> None:
        for _ in range(n):
            await anyio.sleep(period_s)
            order.append((name, round(clock.monotonic() % 1000, 3)))

    async def main() -> None:
        clock = current_clock()
        assert isinstance(clock, VirtualClock)
        async with anyio.create_task_group() as tg:
            tg.start_soon(ticker, "fast", 0.05, 4, clock)
            tg.start_soon(ticker, "slow", 0.12, 1, clock)

    run_virtual(main(), start_s=1000.0)
    assert [name for name, _ in order] == ["fast", "fast", "slow", "fast", "fast"]
    assert [t for _, t in order] == [0.05, 0.1, 0.12, 0.15, 0.2]


def test_time_stands_still_while_a_worker_thread_computes():
    """A blocking call in a worker costs no virtual time: a timer due meanwhile fires after it."""

    async def main() -> tuple[float, float]:
        clock = current_clock()
        t0 = clock.monotonic()
        await run_sync(time.sleep, 0.2)  # 0.2 s of real work
        return t0, clock.monotonic()

    t0, t1 = run_virtual(main())
    assert t1 == t0

    async def racing() -> list[str]:
        events: list[str] = []

        async def timer() -> None:
            await anyio.sleep(0.01)
            events.append("timer")

        async def work() -> None:
            await run_sync(time.sleep, 0.1)
            events.append("work")

        async with anyio.create_task_group() as tg:
            tg.start_soon(timer)
            tg.start_soon(work)
        return events

    # Under the wall clock the 10 ms timer would fire first; in virtual time the work took none.
    assert run_virtual(racing()) == ["work", "timer"]


def test_real_io_runs_at_the_wall_clock_rate():
    async def main() -> float:
        clock = current_clock()
        t0 = clock.monotonic()
        reader, writer = await asyncio.open_connection(*server)
        with real_io():
            with anyio.move_on_after(0.2):
                await reader.read(1)  # the server never answers: a real 0.2 s deadline
        writer.close()
        return clock.monotonic() - t0

    import socket

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    server = listener.getsockname()
    try:
        wall = time.perf_counter()
        elapsed = run_virtual(main())
        assert 0.19 <= elapsed < 2.0 and time.perf_counter() - wall >= 0.19
    finally:
        listener.close()


def test_outside_virtual_time_everything_is_the_host_clock():
    assert isinstance(current_clock(), RealClock) and not isinstance(current_clock(), VirtualClock)
    loop = VirtualTimeLoop(start_s=5.0)
    try:
        assert VirtualClock(loop).monotonic() == 5.0
    finally:
        loop.close()


def test_run_virtual_cancels_what_is_left_and_closes_the_loop():
    cancelled: list[bool] = []

    async def forever() -> None:
        try:
            await asyncio.sleep(1e9)
        except asyncio.CancelledError:
            cancelled.append(True)
            raise

    async def main() -> str:
        asyncio.get_running_loop().create_task(forever())
        await asyncio.sleep(1.0)
        return "done"

    assert run_virtual(main()) == "done" and cancelled == [True]

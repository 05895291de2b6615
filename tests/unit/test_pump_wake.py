"""The pump's sleep between ticks (flight.runner._Wake): a new target wakes it at once, a tick
that times out returns, and a stop that comes as the time runs out still stops it."""

from __future__ import annotations

import asyncio

import anyio

from flight_app.clock import run_virtual
from flight_app.flight.runner import _Wake


def test_a_wait_times_out_after_its_seconds_and_a_set_ends_it_at_once():
    async def main() -> list[tuple[bool, float]]:
        loop = asyncio.get_running_loop()
        out = []
        wake = _Wake()
        t0 = loop.time()
        out.append((await wake.wait(0.05), round(loop.time() - t0, 6)))
        loop.call_later(0.02, wake.set)
        t0 = loop.time()
        out.append((await wake.wait(0.05), round(loop.time() - t0, 6)))
        t0 = loop.time()
        out.append((await wake.wait(0.05), round(loop.time() - t0, 6)))  # still set: at once
        return out

    assert run_virtual(main()) == [(False, 0.05), (True, 0.02), (True, 0.0)]


def test_a_stop_that_comes_as_the_time_runs_out_wins():
    async def main() -> list[str]:
        loop = asyncio.get_running_loop()
        ran: list[str] = []
        scope = anyio.CancelScope()

        async def pump() -> None:
            with scope:
                while True:
                    await _Wake().wait(0.05)
                    ran.append("tick")

        async with anyio.create_task_group() as tg:
            tg.start_soon(pump)
            await asyncio.sleep(0)  # the pump's first wait has its timer now
            loop.call_later(0.05, scope.cancel)  # due the same instant, after the wait's timer
        return ran

    assert run_virtual(main()) == []

"""Fixtures: a simulated PX4 on a free UDP port per test (stopped afterwards)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from flight_app.mission.sim import free_udp_port
from flight_app.sim.px4 import SimPx4
from tests.integration.helpers import FAST_PX4


@pytest.fixture
def sim_factory() -> Iterator[Callable[..., tuple[SimPx4, int]]]:
    sims: list[SimPx4] = []

    def make(**params: float) -> tuple[SimPx4, int]:
        port = free_udp_port()
        sim = SimPx4(f"udpout://127.0.0.1:{port}", params={**FAST_PX4, **params}).start()
        sims.append(sim)
        return sim, port

    yield make
    for sim in sims:
        sim.stop()


@pytest.fixture
def sim(sim_factory: Callable[..., tuple[SimPx4, int]]) -> tuple[SimPx4, int]:
    return sim_factory()

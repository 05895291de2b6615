"""Fixtures: a simulated PX4 on a free UDP port per test (stopped afterwards)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from flight_app.mission.simulated import free_udp_port
from flight_app.sim.px4 import GcsHeartbeat, SimPx4
from tests.integration.helpers import FAST_PX4


@pytest.fixture
def sim_factory() -> Iterator[Callable[..., tuple[SimPx4, int]]]:
    running: list[SimPx4 | GcsHeartbeat] = []

    def make(
        *, gcs: bool = True, yaw_deg: float = 0.0, start_ne_m: tuple[float, float] = (0.0, 0.0), **params: float
    ) -> tuple[SimPx4, int]:
        """A simulated PX4 (fast airframe + ``params``, standing at ``start_ne_m`` facing ``yaw_deg``)
        and, unless ``gcs=False``, a ground station."""
        port = free_udp_port()
        sim = SimPx4(
            f"udpout://127.0.0.1:{port}", params={**FAST_PX4, **params}, yaw_deg=yaw_deg, start_ne_m=start_ne_m
        ).start()
        running.append(sim)
        if gcs:
            running.append(GcsHeartbeat(sim.port).start())
        return sim, port

    yield make
    for thing in reversed(running):
        thing.stop()


@pytest.fixture
def sim(sim_factory: Callable[..., tuple[SimPx4, int]]) -> tuple[SimPx4, int]:
    return sim_factory()

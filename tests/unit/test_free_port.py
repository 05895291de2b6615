"""The loopback port a simulated PX4 is told to send to stays free until its listener binds it."""

from __future__ import annotations

import socket

from flight_app.mission.simulated import _ephemeral_ports, free_udp_port


def test_the_port_is_outside_the_kernels_ephemeral_range_and_free():
    ephemeral = _ephemeral_ports()
    ports = {free_udp_port() for _ in range(50)}
    assert not ports & set(ephemeral)
    assert len(ports) > 40  # chosen at random, so two simulators started together pick apart
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))


def test_ports_bound_to_port_0_never_take_it():
    """The failure this prevents: a socket bound to port 0 between the pick and the listener's bind
    (the simulator's own sending socket was one) was handed the picked port."""
    port = free_udp_port()
    squatters = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(200)]
    try:
        for s in squatters:
            s.bind(("127.0.0.1", 0))
        assert port not in {s.getsockname()[1] for s in squatters}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
            listener.bind(("127.0.0.1", port))
    finally:
        for s in squatters:
            s.close()


def test_a_port_already_taken_is_never_picked(monkeypatch):
    import flight_app.mission.simulated as simulated

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken_port = free_udp_port()
        taken.bind(("127.0.0.1", taken_port))
        monkeypatch.setattr(simulated, "_LOWEST_PORT", taken_port)
        monkeypatch.setattr(simulated, "_ephemeral_ports", lambda: range(taken_port + 1001, 65536))
        picks = [free_udp_port() for _ in range(30)]
    assert taken_port not in picks
    assert all(taken_port < p <= taken_port + 1000 for p in picks)

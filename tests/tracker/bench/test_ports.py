"""tracker.bench.ports: the loopback ports the benches and the tests listen on."""

import socket

from tracker.bench import ports


def test_ports_are_free_distinct_and_below_the_ephemeral_range():
    lo = ports._ephemeral_low()
    got = [ports.free_port() for _ in range(50)]
    assert len(set(got)) == len(got)
    assert all(10_000 <= p < lo for p in got)
    for p in got[:5]:
        with socket.socket() as s:
            s.bind(("127.0.0.1", p))  # still free: nothing was left bound


def test_a_port_in_use_is_never_given(monkeypatch):
    with socket.socket() as held:
        held.bind(("127.0.0.1", ports.free_port()))
        held.listen()
        taken = held.getsockname()[1]
        ports._GIVEN.discard(taken)
        real, calls = ports._PORTS.randrange, []

        def offer(a: int, b: int) -> int:  # the port in use twice, then any
            calls.append(None)
            return taken if len(calls) <= 2 else real(a, b)

        monkeypatch.setattr(ports._PORTS, "randrange", offer)
        got = ports.free_port()
    assert got != taken and len(calls) >= 3

"""Loopback ports for the benches' own daemons and peers (and the tests')."""

from __future__ import annotations

import random
import socket
from pathlib import Path

_PORTS = random.Random()  # its own: callers that seed the global one must not repeat ports
_GIVEN: set[int] = set()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` nobody listens on right now, never the same twice in a
    process, and below the kernel's ephemeral range: a port the kernel handed out (bind
    to port 0) can be taken as the source port of any outgoing connection before the
    caller's server binds it (seen: a daemon's listen refused, exit 2, in a full test
    run)."""
    lo = _ephemeral_low()
    for _ in range(1000):
        port = _PORTS.randrange(10_000, lo)
        if port in _GIVEN:
            continue
        with socket.socket() as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
        _GIVEN.add(port)
        return port
    raise RuntimeError(f"no free port in 10000–{lo}")


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default

"""`tracker sim-robot`: the simulated UR controller (drivers.ur_sim) as a command."""

from __future__ import annotations

import ipaddress
import math

from drivers.ur_sim.server import SimConfig, parse_version, run
from tracker.app import logs
from tracker.errors import InputError


def config_from(host: str, version: str, rate: str | None) -> SimConfig:
    """The simulator's config from the command's options; InputError on a bad one."""
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise InputError(f"--host must be an IPv4 address, got {host!r}") from None
    try:
        v = parse_version(version)
    except ValueError as e:
        raise InputError(f"--version: {e}") from None
    hz = None
    if rate is not None:
        try:
            hz = float(rate)
        except ValueError:
            hz = math.nan
        if not (math.isfinite(hz) and 1.0 <= hz <= 2000.0):
            raise InputError(f"--rate must be a number of Hz in [1, 2000], got {rate!r}")
    return SimConfig(host=host, version=v, rate_hz=hz)


def main(host: str, version: str, rate: str | None, log_level: str = "info") -> int:
    """Serve until SIGINT/SIGTERM. InputError on bad options or a port already bound."""
    cfg = config_from(host, version, rate)
    logs.configure(log_level)
    try:
        return run(cfg)
    except OSError as e:
        raise InputError(f"cannot serve on {host}: {e}") from None

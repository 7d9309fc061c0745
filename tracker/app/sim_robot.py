"""`tracker sim-robot`: the simulated UR controller (drivers.ur_sim) as a command."""

from __future__ import annotations

import ipaddress
import math

import numpy as np

from drivers.ur_sim.server import SimConfig, parse_version, run
from tracker.app import logs
from tracker.errors import InputError
from tracker.sim.ur_model import URModel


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


def kinematic_error(error_mm: str, error_deg: str) -> np.ndarray:
    """The reported TCP's offset (6,) [m, m, m, rad, rad, rad] for a total translation
    error (mm) and rotation error (degrees), spread equally over the three axes."""
    try:
        mm, deg = float(error_mm), float(error_deg)
    except ValueError:
        mm = deg = math.nan
    if not (math.isfinite(mm) and math.isfinite(deg) and 0 <= mm <= 100 and 0 <= deg <= 30):
        raise InputError(
            f"--error-mm / --error-deg: expected 0–100 mm and 0–30°, got {error_mm!r}, "
            f"{error_deg!r}"
        )
    t, r = mm / 1e3 / math.sqrt(3), math.radians(deg) / math.sqrt(3)
    return np.array([t, t, t, r, r, r])


def main(
    host: str,
    version: str,
    rate: str | None,
    log_level: str = "info",
    error: tuple[str, str] = ("0", "0"),
) -> int:
    """Serve until SIGINT/SIGTERM. InputError on bad options or a port already bound.
    ``error``: the reported TCP's kinematic error, (mm, degrees) as given."""
    cfg = config_from(host, version, rate)
    offset = kinematic_error(*error)
    logs.configure(log_level)
    model = URModel()
    model.set_offset(offset)
    try:
        return run(cfg, model)
    except OSError as e:
        raise InputError(f"cannot serve on {host}: {e}") from None

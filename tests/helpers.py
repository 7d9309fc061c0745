"""Helpers shared by the tests (importable: pytest puts tests/ on the path)."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args: object, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """The `tracker` command in a subprocess (this interpreter), output captured."""
    return subprocess.run(
        [sys.executable, "-m", "tracker.app.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def free_port() -> int:
    """A TCP port on 127.0.0.1 nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

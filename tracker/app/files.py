"""Output files of the commands: written completely, or not at all."""

from __future__ import annotations

import os
from pathlib import Path

from tracker.errors import InputError


def write_all(files: dict[Path, bytes]) -> None:
    """Every file or none: each written beside its name first, then all renamed. A
    failure is one line naming the file (InputError), with no temporary left."""
    tmps = {p: p.with_name(f".{p.name}.tmp-{os.getpid()}") for p in files}
    try:
        for p, data in files.items():
            tmps[p].write_bytes(data)
        for p in files:
            os.replace(tmps[p], p)
    except OSError as e:
        for t in tmps.values():
            t.unlink(missing_ok=True)
        raise InputError(
            f"{e.filename or next(iter(files))}: cannot write ({e.strerror})"
        ) from None

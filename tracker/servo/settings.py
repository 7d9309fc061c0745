"""A setting of the servo's records: its default, what it is, its unit and the range a
config may give it (the `tracker` config reads these; the records check themselves)."""

from __future__ import annotations

from dataclasses import field
from typing import Any


def setting(default: Any, doc: str, lo: float | None = None, hi: float | None = None,
            unit: str = "") -> Any:  # fmt: skip
    """A dataclass field with ``doc``, the range ``lo``–``hi`` in ``unit``."""
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi, "unit": unit})

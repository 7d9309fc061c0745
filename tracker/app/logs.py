"""Logs as JSON lines, through stdlib :mod:`logging`.

Every record — the daemon's and any library's that logs through :mod:`logging` — is one
JSON object per line: ``t`` (UTC, ISO 8601, ms), ``level``, ``logger``, ``msg``, then the
record's fields (``event(log, "info", "camera open", camera="demo")``) and ``error`` with
the exception when there is one.
"""

from __future__ import annotations

import json
import logging
import sys
from datetime import UTC, datetime
from typing import TextIO

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}  # fmt: skip


class JsonFormatter(logging.Formatter):
    """One JSON object per record, on one line."""

    def format(self, record: logging.LogRecord) -> str:
        out = {
            "t": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        out.update(getattr(record, "fields", {}))
        if record.exc_info:
            out["error"] = self.formatException(record.exc_info).splitlines()[-1]
        return json.dumps(out, default=str)


def configure(level: str = "info", stream: TextIO | None = None) -> logging.Handler:
    """Send every log record at ``level`` or above to ``stream`` (stderr) as JSON lines;
    replaces the handler an earlier call installed. Returns the handler."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h.formatter, JsonFormatter):
            root.removeHandler(h)
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter())
    root.addHandler(handler)
    root.setLevel(LEVELS[level])
    return handler


def event(log: logging.Logger, level: str, msg: str, **fields: object) -> None:
    """Log ``msg`` with structured ``fields`` (they become keys of the JSON line)."""
    log.log(LEVELS[level], msg, extra={"fields": fields})

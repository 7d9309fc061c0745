"""Logs as JSON lines, through stdlib :mod:`logging`, written so they never block.

Every record — the daemon's and any library's that logs through :mod:`logging` — is one
JSON object per line: ``t`` (UTC, ISO 8601, ms), ``level``, ``logger``, ``msg``, then the
record's fields (``event(log, "info", "camera open", camera="demo")``) and ``error`` with
the exception when there is one.

Logging to stderr (:func:`configure` without a stream, as the `tracker` command does) goes
through :class:`QueuedWriter`: the logging call only formats the line and puts it in a
bounded queue; a writer thread writes it to a duplicate of file descriptor 2. A reader
that does not drain the pipe, or a full disk (``2>/dev/full``), then costs log lines,
never a frame: lines that find the queue full or whose write fails are counted
(:func:`lost`, the status field ``log_lost``), and a ``log lines lost`` line says how many
as soon as a write succeeds again. At exit the queue gets a bounded time to drain.

A warning that can repeat at frame rate goes through :class:`Summarised`: the first one
at once, then one summary line every few seconds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import sys
import threading
import time
import traceback
from datetime import UTC, datetime
from typing import TextIO

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}  # fmt: skip

#: Lines the stderr queue holds (≈ 300 bytes each): a reader may fall ~3 MB behind
#: before lines are dropped.
QUEUE_LINES = 10_000
#: How long the queue may take to drain at exit (s): bounds a stop when nobody reads.
FLUSH_TIMEOUT_S = 0.3


class JsonFormatter(logging.Formatter):
    """One JSON object per record, on one line."""

    def format(self, record: logging.LogRecord) -> str:
        return _json_line(
            record.created,
            record.levelname.lower(),
            record.name,
            record.getMessage(),
            getattr(record, "fields", {}),
            self.formatException(record.exc_info).splitlines()[-1] if record.exc_info else None,
        )


def _json_line(
    created: float, level: str, logger: str, msg: str, fields: dict, error: str | None = None
) -> str:
    out = {
        "t": datetime.fromtimestamp(created, UTC).isoformat(timespec="milliseconds"),
        "level": level,
        "logger": logger,
        "msg": msg,
    }
    out.update(fields)
    if error is not None:
        out["error"] = error
    return json.dumps(out, default=str)


class QueuedWriter(logging.Handler):
    """A handler that never blocks its caller: formatted lines go into a queue of
    ``capacity`` lines, a daemon thread writes them to file descriptor ``fd``.

    Counters (read any time): ``dropped`` (the queue was full), ``failed`` (the write
    raised, e.g. ENOSPC or EPIPE), ``unformattable`` (the record itself raised);
    ``lost`` is their sum, ``last_error`` the newest write error. Lost lines are reported
    by one ``log lines lost`` line before the next line that can be written.
    """

    def __init__(self, fd: int, capacity: int = QUEUE_LINES) -> None:
        super().__init__()
        self.fd = fd
        self._q: queue.Queue[bytes | None] = queue.Queue(capacity)
        self.dropped = self.failed = self.unformattable = 0
        self.last_error: str | None = None
        self._reported = 0
        self._stuck = False  # the last flush timed out: the reader is not reading
        self._thread = threading.Thread(target=self._write_loop, name="log-writer", daemon=True)
        self._thread.start()

    @property
    def lost(self) -> int:
        return self.dropped + self.failed + self.unformattable

    def emit(self, record: logging.LogRecord) -> None:
        # Called under the handler's lock: the counters need no lock of their own.
        try:
            line = (self.format(record) + "\n").encode("utf-8", "replace")
        except Exception:
            self.unformattable += 1
            return
        try:
            self._q.put_nowait(line)
        except queue.Full:
            self.dropped += 1

    def handleError(self, record: logging.LogRecord) -> None:
        # The stdlib default prints to sys.stderr: the very write that may block.
        self.unformattable += 1

    def _write(self, data: bytes) -> bool:
        view = memoryview(data)
        try:
            while view:
                view = view[os.write(self.fd, view) :]
        except OSError as e:
            self.last_error = f"{e.__class__.__name__}: {e.strerror or e}"
            return False
        return True

    def _report_losses(self) -> None:
        lost = self.lost
        if lost > self._reported:
            line = _json_line(time.time(), "warning", "tracker.logs", "log lines lost",
                              {"lost": lost - self._reported, "lost_total": lost,
                               "dropped": self.dropped, "failed": self.failed,
                               "last_error": self.last_error})  # fmt: skip
            if self._write((line + "\n").encode()):
                self._reported = lost

    def _write_loop(self) -> None:
        while True:
            line = self._q.get()
            try:
                if line is None:
                    return
                self._report_losses()
                if not self._write(line):
                    self.failed += 1
            finally:
                self._q.task_done()

    def flush(self, timeout: float = FLUSH_TIMEOUT_S) -> bool:
        """Wait up to ``timeout`` s for the queue to be written; True if it was."""
        q = self._q
        with q.all_tasks_done:
            done = q.all_tasks_done.wait_for(lambda: q.unfinished_tasks == 0, timeout)
        self._stuck = not done
        return done

    def close(self) -> None:
        """Flush (bounded; not again after a flush that timed out), stop the writer, and
        close the descriptor unless the writer is still stuck in a write."""
        if not self._stuck:
            self.flush()
        with contextlib.suppress(queue.Full):
            self._q.put_nowait(None)
        self._thread.join(timeout=0.05)
        if not self._thread.is_alive():
            with contextlib.suppress(OSError):
                os.close(self.fd)
        super().close()


def _stderr_handler() -> logging.Handler:
    try:
        fd = os.dup(sys.stderr.fileno())
    except (AttributeError, OSError, ValueError):  # no descriptor (an embedding, a test)
        return logging.StreamHandler(sys.stderr)
    return QueuedWriter(fd)


def _log_thread_exception(args: threading.ExceptHookArgs) -> None:
    # The default hooks print to sys.stderr, which may block the thread forever.
    name = args.thread.name if args.thread is not None else "?"
    _log_exception(args.exc_type, args.exc_value, args.exc_traceback, thread=name)


def _log_exception(exc_type, exc, tb, thread: str = "MainThread") -> None:
    text = "".join(traceback.format_exception(exc_type, exc, tb))
    event(logging.getLogger("tracker.thread"), "error", "uncaught exception", thread=thread,
          error=repr(exc), traceback=text)  # fmt: skip


def configure(level: str = "info", stream: TextIO | None = None) -> logging.Handler:
    """Send every log record at ``level`` or above as JSON lines to stderr (through a
    :class:`QueuedWriter`: never blocking) or to ``stream`` (written synchronously: tests
    and tools whose lines must interleave with their output); replaces the handler an
    earlier call installed. Returns the handler."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h.formatter, JsonFormatter):
            root.removeHandler(h)
            if isinstance(h, QueuedWriter):
                h.close()
    handler = _stderr_handler() if stream is None else logging.StreamHandler(stream)
    handler.setFormatter(JsonFormatter())
    root.addHandler(handler)
    root.setLevel(LEVELS[level])
    if isinstance(handler, QueuedWriter):
        logging.captureWarnings(True)
        threading.excepthook = _log_thread_exception
        sys.excepthook = _log_exception
    return handler


def lost() -> int:
    """Log lines lost so far by the installed stderr writer (0 when there is none)."""
    return sum(h.lost for h in logging.getLogger().handlers if isinstance(h, QueuedWriter))


def flush(timeout: float = FLUSH_TIMEOUT_S) -> None:
    """Give the installed stderr writer up to ``timeout`` s to write what it holds."""
    for h in logging.getLogger().handlers:
        if isinstance(h, QueuedWriter):
            h.flush(timeout)


def event(log: logging.Logger, level: str, msg: str, **fields: object) -> None:
    """Log ``msg`` with structured ``fields`` (they become keys of the JSON line)."""
    log.log(LEVELS[level], msg, extra={"fields": fields})


class Summarised:
    """A message that may repeat at frame rate (bad frames, failed reconnects): the
    first :meth:`add` logs at once; later ones are counted and logged as one line with
    ``count`` (since the previous line), ``total`` and the latest ``fields`` at most every
    ``every_s`` seconds — at an :meth:`add` or a :meth:`tick` once that time is up."""

    def __init__(self, log: logging.Logger, level: str, msg: str, every_s: float) -> None:
        self.log, self.level, self.msg, self.every_s = log, level, msg, every_s
        self.total = 0
        self._pending = 0
        self._fields: dict = {}
        self._next = 0.0  # monotonic s: the earliest next line
        self._lock = threading.Lock()  # one thread adds, another may tick

    def add(self, n: int = 1, **fields: object) -> None:
        """``n`` more occurrences; ``fields`` describe the latest one."""
        with self._lock:
            self.total += n
            self._pending += n
            self._fields = fields
        self.tick()

    def tick(self, force: bool = False) -> None:
        """Log the pending summary if ``every_s`` passed since the previous line (or
        anyway: ``force``, at the end)."""
        now = time.monotonic()
        with self._lock:
            if not self._pending or (now < self._next and not force):
                return
            fields = {"count": self._pending, "total": self.total, **self._fields}
            if self.total == self._pending:
                fields["next_summary_s"] = self.every_s
            self._pending = 0
            self._next = now + self.every_s
        event(self.log, self.level, self.msg, **fields)

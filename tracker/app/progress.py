"""Progress of the steps that take more than a second or two, on stderr.

On a terminal, a tqdm bar (shown after :data:`MIN_GAP_S`, gone when the step ends).
Anywhere else (a pipe, a log file, CI) a plain line at each tenth of the way (at most one
every :data:`MIN_GAP_S`), at least one every :data:`EVERY_S`, one for each stage, and
the last one — enough to show the step is alive, never a line a frame.
Never on stdout: that carries the tables and JSON that scripts parse.

The benchmarks use it too (``tracker.bench`` may import the app; the app never imports
the benchmarks).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import TextIO, TypeVar

T = TypeVar("T")

#: Without a total, or between tenths of a long step: a plain line at least this often (s).
EVERY_S = 5.0
#: Tenths closer than this (s) share a line: a step of a second says only its end.
MIN_GAP_S = 1.0


def _is_tty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


def _num(x: float) -> str:
    return f"{x:.0f}" if float(x).is_integer() else f"{x:.1f}"


class Progress:
    """One step's progress: ``update(n)`` counts units done, ``set(done)`` says how many
    are done, ``stage(name)`` starts the next stage (the one before is done). ``total``:
    the units the step will take, or None if not known (then only the count is shown).
    Use it as a context manager: the last line (100 %) is written only if the step got
    there without an exception."""

    def __init__(
        self, what: str, total: float | None = None, unit: str = "", stream: TextIO | None = None
    ) -> None:
        self.what, self.unit = what, unit
        self.total = total if total else None
        self.stream = stream if stream is not None else sys.stderr
        self.done: float = 0
        self.note = ""
        self._t0 = time.monotonic()
        self._said_t = self._t0
        self._said: tuple | None = None  # (done, note) of the last plain line
        self._tenth = 0
        self._stage_open = False
        self._bar = None
        if _is_tty(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total, desc=what, unit=unit or "it", file=self.stream,
                leave=False, dynamic_ncols=True, delay=MIN_GAP_S,
            )  # fmt: skip

    def update(self, n: float = 1) -> None:
        """``n`` more units are done."""
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
        else:
            self._maybe_say()

    def set(self, done: float) -> None:
        """``done`` units are done (a count that only grows, e.g. seconds recorded)."""
        if done <= self.done:
            return
        self.done = done
        if self._bar is not None:
            self._bar.n = done  # not += a difference: floats would show 0.30000000000000004
            self._bar.update(0)  # redraws at tqdm's own pace
        else:
            self._maybe_say()

    def stage(self, name: str) -> None:
        """Stage ``name`` starts; the one before it (if any) is done. A plain line each."""
        if self._stage_open:
            self.done += 1
            if self._bar is not None:
                self._bar.update(1)
        self._stage_open = True
        self.note = name
        if self._bar is not None:
            self._bar.set_postfix_str(name)
        else:
            self._say()

    def close(self, finished: bool = True) -> None:
        """End the step; ``finished``: it got to its end (write the last plain line)."""
        if self._stage_open and finished:
            self.done += 1
            self._stage_open = False
            self.note = ""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif finished and self._said != (self.done, self.note):
            self._say()

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(finished=exc_type is None)

    def line(self) -> str:
        """The plain line for where the step is now."""
        if self.total:
            pct = 100.0 * self.done / self.total
            text = f"{self.what}: {_num(self.done)}/{_num(self.total)} {self.unit} ({pct:.0f} %)"
        else:
            text = f"{self.what}: {_num(self.done)} {self.unit}"
        if self.unit != "s":  # a count of seconds is its own elapsed time
            text = f"{text.rstrip()}, {time.monotonic() - self._t0:.1f} s"
        return f"{text} — {self.note}" if self.note else text

    def _maybe_say(self) -> None:
        gap = time.monotonic() - self._said_t
        tenth = math.floor(10 * self.done / self.total) if self.total else 0
        if (tenth > self._tenth and gap >= MIN_GAP_S) or gap >= EVERY_S:
            self._tenth = tenth
            self._say()

    def _say(self) -> None:
        print(self.line(), file=self.stream, flush=True)
        self._said_t = time.monotonic()
        self._said = (self.done, self.note)


def each(items: Iterable[T], what: str, total: float | None = None, unit: str = "") -> Iterator[T]:
    """``items``, each counted as done when the next one is asked for."""
    with Progress(what, total, unit) as p:
        for item in items:
            yield item
            p.update()

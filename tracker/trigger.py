"""External trigger pulses and the frames they belong to (pure: no port, no thread).

A pulse is ``(seq, t_ns)``: its number since the input opened (0, 1, …) and when it
happened on this host's ``time.monotonic_ns()`` clock. A frame captured at ``t_capture_ns``
belongs to the newest pulse in ``[t_capture_ns − window_ns, t_capture_ns]`` that no earlier
frame took: a pulse starts one exposure, so it is attached to one frame at most, and a
frame with no such pulse (a free-running frame, a pulse lost on the line) gets none.

:class:`EdgeDetector` turns samples of a modem line (CTS/DSR, polled) into pulse times.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Pulse:
    """One trigger pulse: ``seq`` its number (from 0), ``t_ns`` monotonic ns."""

    seq: int
    t_ns: int


class PulseLog:
    """The last ``keep`` pulses, oldest first, and which one was last attached.

    Not thread-safe: a driver that adds from a reader thread and matches from the frame
    path holds a lock around both (each is a few µs)."""

    def __init__(self, keep: int = 256) -> None:
        self._pulses: deque[Pulse] = deque(maxlen=keep)
        self._next_seq = 0
        self._last_taken = -1
        self.attached = 0

    @property
    def count(self) -> int:
        """Pulses added since the start."""
        return self._next_seq

    def add(self, t_ns: int) -> Pulse:
        """A pulse at ``t_ns`` (monotonic ns); its seq is the next number."""
        p = Pulse(self._next_seq, int(t_ns))
        self._next_seq += 1
        self._pulses.append(p)
        return p

    def match(self, t_capture_ns: int, window_ns: int) -> Pulse | None:
        """The pulse of a frame captured at ``t_capture_ns``: the newest one not yet
        attached within ``window_ns`` before it (the capture instant included), or None.
        Frames must be matched in capture order: a pulse taken is never given again."""
        lo = t_capture_ns - window_ns
        for p in reversed(self._pulses):
            if p.seq <= self._last_taken or p.t_ns < lo:
                return None
            if p.t_ns <= t_capture_ns:
                self._last_taken = p.seq
                self.attached += 1
                return p
        return None


def quality_fields(pulse: Pulse | None) -> dict:
    """What a frame's ``tracker.pose/1`` quality says of its trigger (with ``[trigger]``
    on): ``trigger_seq`` (the pulse's number) and ``trigger_t_ns`` (its time, monotonic
    ns), both null when no pulse belongs to the frame."""
    if pulse is None:
        return {"trigger_seq": None, "trigger_t_ns": None}
    return {"trigger_seq": pulse.seq, "trigger_t_ns": pulse.t_ns}


class EdgeDetector:
    """Rising edges of a polled line: ``sample(t_ns, level)`` returns the edge's time (the
    midpoint between the last low sample and this high one: ± half the poll interval)
    when ``level`` went from low to high, else None. The first sample only sets the level."""

    def __init__(self) -> None:
        self._level: bool | None = None
        self._t_ns = 0

    def sample(self, t_ns: int, level: bool) -> int | None:
        prev, t_prev = self._level, self._t_ns
        self._level, self._t_ns = bool(level), int(t_ns)
        if prev is False and level:
            return (t_prev + int(t_ns)) // 2
        return None

"""Whether poses are flowing: the daemon's liveliness token follows this.

The frame path calls :meth:`Watchdog.beat` after each pose reached the sinks; a thread
of its own checks every ``poll_s``. No beat for longer than :meth:`Watchdog.bound_s` —
``stall_s``, or four typical frame intervals of the source when that is longer (a 5 fps
camera is not stalled between two frames) — is a stall; the next beat ends it. Each
change of state calls ``on_change(state, seconds)`` from the watchdog's thread:
``"flowing"`` (seconds: the gap between the last two beats), ``"stalled"`` (seconds since the last
beat, or since the start when there never was one: the first pose gets
:data:`FIRST_POSE_S`).

The watchdog's thread needs the GIL to run: a frame path stuck in a C call that holds
the GIL for good stops it too (Python code, NumPy, OpenCV and Zenoh calls release it
or let it switch).
"""

from __future__ import annotations

import logging
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable

#: The states, in the order a run meets them.
STARTING, FLOWING, STALLED = "starting", "flowing", "stalled"
#: Frame intervals kept for the typical interval (the median).
INTERVALS = 64
#: The bound is at least this many typical frame intervals.
INTERVALS_PER_BOUND = 4
#: The first pose may take this long after the start before that is a stall (s): the
#: first frames of a camera (exposure, a first decode) are slower than the rest.
FIRST_POSE_S = 2.0


class Watchdog:
    """A stall detector for one frame path (times: monotonic ns)."""

    def __init__(
        self,
        stall_s: float,
        on_change: Callable[[str, float], None],
        poll_s: float = 0.05,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.stall_s, self.poll_s, self._clock = stall_s, poll_s, clock
        self.on_change = on_change
        self.state = STARTING
        self.stalls = 0  # flowing → stalled transitions
        self.last_beat_ns: int | None = None
        self._since_ns = clock()  # start, or when the current state began
        self._intervals: deque[int] = deque(maxlen=INTERVALS)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def beat(self) -> None:
        """A pose reached the sinks (called by the frame path: cheap, never blocks)."""
        now = self._clock()
        if self.last_beat_ns is not None:
            self._intervals.append(now - self.last_beat_ns)
        self.last_beat_ns = now
        if self.state != FLOWING:
            self._wake.set()

    def bound_s(self) -> float:
        """No beat for longer than this is a stall (s)."""
        if len(self._intervals) < 3:
            return self.stall_s
        typical = statistics.median(list(self._intervals)) / 1e9
        return max(self.stall_s, INTERVALS_PER_BOUND * typical)

    def age_s(self) -> float | None:
        """Seconds since the last beat; None before the first."""
        last = self.last_beat_ns
        return None if last is None else (self._clock() - last) / 1e9

    def start(self) -> None:
        self._since_ns = self._clock()
        self._thread = threading.Thread(target=self._loop, name="watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def check(self) -> None:
        """One check (the thread's step; tests may call it directly)."""
        now = self._clock()
        last = self.last_beat_ns
        if self.state == FLOWING:
            if last is not None and (now - last) / 1e9 > self.bound_s():
                self._change(STALLED, (now - last) / 1e9, now)
        elif last is not None and last >= self._since_ns:
            gap = self._intervals[-1] if self._intervals else now - self._since_ns
            self._change(FLOWING, gap / 1e9, now)
        elif self.state == STARTING and (now - self._since_ns) / 1e9 > max(
            FIRST_POSE_S, self.bound_s()
        ):
            self._change(STALLED, (now - self._since_ns) / 1e9, now)

    def _change(self, state: str, seconds: float, now: int) -> None:
        if state == STALLED and self.state == FLOWING:
            self.stalls += 1
        self.state, self._since_ns = state, now
        self.on_change(state, seconds)

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.poll_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self.check()
            except Exception:  # on_change's own errors: keep watching
                logging.getLogger("tracker.daemon").exception("watchdog step failed")

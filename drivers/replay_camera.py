"""A recording played back as if it were a camera.

Frame i becomes available at ``start + (t_i − t_0) / speed`` on the monotonic clock
(``speed=0``: as fast as the reader reads). ``read_next`` waits for the next frame in
order; ``read_latest`` returns the newest available one and counts the ones it jumps
over. Each frame's ``t_ns`` is the monotonic time it became available (its "capture"),
``t_source_ns`` the recording's stamp; the recorded robot pose and ground truth ride
along. Images are decoded before the wait, so decoding never delays delivery.

Faults for tests: frames that never arrive (``drop``), a stall (no frame for
``stall_s``, then the stream goes on from where it stopped, later), a disconnect (reads
raise :class:`CameraDisconnected` and ``open()`` fails until it is over; the frames due
meanwhile are lost and counted as dropped).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from drivers.protocols import CameraDisconnected, CameraHealth, EndOfStream, Frame
from drivers.recording import Recording
from tracker.errors import InputError

# Sleep until this close to a deadline, then poll with sleep(0) — which releases the GIL,
# so a paced replay never starves the thread that processes its frames.
_SPIN_S = 0.0002


@dataclass
class ReplayFaults:
    """Injected faults, by recorded seq."""

    drop: set[int] = field(default_factory=set)
    stall_at: int | None = None
    stall_s: float = 0.0
    disconnect_at: int | None = None
    disconnect_s: float = 0.0


def sleep_until(deadline_ns: int) -> None:
    """Sleep until the monotonic clock reaches deadline_ns (plain sleeps, GIL released)."""
    while True:
        left = (deadline_ns - time.monotonic_ns()) / 1e9
        if left <= 0:
            return
        time.sleep(left - _SPIN_S if left > _SPIN_S else 0)


class ReplayCamera:
    """Camera protocol over a ``tracker-recording/1`` directory."""

    def __init__(
        self,
        path: str | os.PathLike[str] | Recording,
        *,
        speed: float = 1.0,
        loop: bool = False,
        preload: bool = False,
        faults: ReplayFaults | None = None,
    ) -> None:
        if speed < 0:
            raise ValueError(f"replay: speed must be ≥ 0, got {speed}")
        self.recording = path if isinstance(path, Recording) else Recording(path)
        self.speed = speed
        self.loop = loop
        self.faults = faults or ReplayFaults()
        self._cache = [self._load(i) for i in range(len(self.recording))] if preload else None
        self._health = CameraHealth()
        self._opened = False
        self._next = 0  # position of the next frame to deliver, counting loops
        self._t0: int | None = None
        self._shift_ns = 0  # accumulated stall time
        self._stalled: set[int] = set()
        self._down_until: int | None = None
        self._disconnected_once = False

    def _load(self, i: int):
        """The decoded image of frame i, or the InputError that says why it cannot be."""
        try:
            return self.recording.image(i)
        except InputError as e:
            return e

    # ------------------------------------------------------------------ protocol

    def open(self) -> None:
        now = time.monotonic_ns()
        if self._down_until is not None:
            if now < self._down_until:
                raise CameraDisconnected("replay: camera disconnected (injected)")
            self._down_until = None
            self._health.reconnects += 1
            # Resume with the frame due now: what played while we were away is lost.
            resume = max(self._next, self._due_index(now))
            self._health.dropped += resume - self._next
            self._next = resume
        if self._t0 is None:
            self._t0 = now
        self._opened = True
        self._health.connected = True

    def close(self) -> None:
        self._opened = False
        self._health.connected = False

    def health(self) -> CameraHealth:
        return self._health

    @property
    def preloaded(self) -> bool:
        """Whether every frame was decoded at construction."""
        return self._cache is not None

    def read_next(self, timeout: float) -> Frame | None:
        return self._read(timeout, latest=False)

    def read_latest(self, timeout: float) -> Frame | None:
        return self._read(timeout, latest=True)

    # ------------------------------------------------------------------ internals

    def _n(self) -> int:
        return len(self.recording.frames)

    def _rec(self, k: int):
        return self.recording.frames[k % self._n()]

    def _schedule_ns(self, k: int) -> int:
        """Monotonic time at which frame position k (loops counted) is available."""
        if self.speed == 0:
            return 0
        frames = self.recording.frames
        n = self._n()
        loops, i = divmod(k, n)
        # One loop lasts the recording plus one mean frame interval.
        period = (
            frames[-1].t_ns
            - frames[0].t_ns
            + max(1, (frames[-1].t_ns - frames[0].t_ns) // max(1, n - 1))
        )
        rel = loops * period + frames[i].t_ns - frames[0].t_ns
        assert self._t0 is not None
        return self._t0 + self._shift_ns + int(rel / self.speed)

    def _due_index(self, now: int) -> int:
        """First position whose schedule is after ``now`` minus one: the newest due."""
        if self.speed == 0:
            return self._next
        k = self._next
        limit = self._n() * (10**6 if self.loop else 1)
        while k + 1 < limit and self._schedule_ns(k + 1) <= now:
            k += 1
        return k

    def _finished(self, k: int) -> bool:
        return not self.loop and k >= self._n()

    def _read(self, timeout: float, latest: bool) -> Frame | None:
        if self._down_until is not None or not self._opened:
            raise CameraDisconnected("replay: camera not open")
        deadline = time.monotonic_ns() + int(timeout * 1e9)
        first = True
        while True:
            if not first and time.monotonic_ns() > deadline:
                return None  # e.g. every frame bad in a looped, unpaced replay
            first = False
            k = self._next
            if self._finished(k):
                raise EndOfStream("replay: end of recording")
            if latest and self.speed > 0:
                k = max(k, self._due_index(time.monotonic_ns()))
                if self._finished(k):
                    raise EndOfStream("replay: end of recording")
            rec = self._rec(k)
            f = self.faults
            if f.disconnect_at == rec.seq and not self._disconnected_once:
                self._disconnected_once = True
                self._down_until = time.monotonic_ns() + int(f.disconnect_s * 1e9)
                self._opened = False
                self._health.connected = False
                self._health.last_error = "disconnected (injected)"
                raise CameraDisconnected("replay: camera disconnected (injected)")
            if f.stall_at == rec.seq and k not in self._stalled:
                self._stalled.add(k)
                self._shift_ns += int(f.stall_s * 1e9)
            due = self._schedule_ns(k)
            if due > deadline:
                sleep_until(deadline)
                return None
            skipped = k - self._next
            self._next = k + 1
            if rec.seq in f.drop:
                self._health.dropped += 1
                continue
            image = (
                self._cache[k % self._n()] if self._cache is not None else self._load(k % self._n())
            )
            if isinstance(image, InputError):
                # A bad frame in the recording is a frame the camera lost: count it, go on.
                self._health.dropped += 1
                self._health.last_error = str(image)
                continue
            sleep_until(due)
            self._health.skipped += skipped
            self._health.delivered += 1
            loops = k // self._n()
            return Frame(
                seq=rec.seq + loops * (self.recording.frames[-1].seq + 1),
                t_ns=max(due, 0) if self.speed > 0 else time.monotonic_ns(),
                image=image,
                t_source_ns=rec.t_ns,
                T_base_tcp=None if rec.T_base_tcp is None else np.array(rec.T_base_tcp),
                T_cam_tool_true=None
                if rec.T_cam_tool_true is None
                else np.array(rec.T_cam_tool_true),
            )

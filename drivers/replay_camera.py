"""A recording played back as if it were a camera.

Frame i becomes available at ``start + (t_i − t_0) / speed`` on the monotonic clock
(``speed=0``: whenever the reader asks — :attr:`ReplayCamera.paced` is False). Looped,
one pass lasts the recording plus one mean frame interval (a single frame:
:data:`LOOP_INTERVAL_S`), at ``speed`` too. ``read_next`` waits for the next frame in
order; ``read_latest`` returns the newest available one and counts the ones it jumps
over. Each frame's ``t_ns`` is the monotonic time it became available (its "capture"),
``t_source_ns`` the recording's stamp; the recorded robot pose and ground truth ride
along. Images are decoded before the wait, so decoding never delays delivery.
Faults (drops, stalls, disconnects) come from wrapping it in
:class:`drivers.faults.FaultyCamera`.
"""

from __future__ import annotations

import os
import time

import numpy as np

from drivers.protocols import CameraDisconnected, CameraHealth, EndOfStream, Frame
from drivers.recording import Recording
from tracker.errors import InputError

# Sleep until this close to a deadline, then poll with sleep(0) — which releases the GIL,
# so a paced replay never starves the thread that processes its frames.
_SPIN_S = 0.0002
#: A looped one-frame recording has no frame interval: it plays at this one (s, at speed 1).
LOOP_INTERVAL_S = 1 / 30


def sleep_until(deadline_ns: int) -> None:
    """Sleep until the monotonic clock reaches deadline_ns (plain sleeps, GIL released)."""
    while True:
        left = (deadline_ns - time.monotonic_ns()) / 1e9
        if left <= 0:
            return
        time.sleep(left - _SPIN_S if left > _SPIN_S else 0)


def decoded_bytes(recording: Recording) -> int:
    """The memory all decoded frames take (bytes): every frame is the camera's size (the
    reader refuses others before decoding), 3 bytes a pixel at most."""
    return len(recording) * recording.camera.width * recording.camera.height * 3


def memory_bytes() -> int | None:
    """This machine's physical memory (bytes), or None where it cannot be read."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def preload_fits(recording: Recording, budget_bytes: int) -> bool:
    """Whether decoding every frame at start stays within ``budget_bytes`` and half of the
    machine's memory (a budget larger than the machine must not make the daemon swap)."""
    need = decoded_bytes(recording)
    mem = memory_bytes()
    return need <= budget_bytes and (mem is None or need <= mem // 2)


class ReplayCamera:
    """Camera protocol over a ``tracker-recording/1`` directory."""

    def __init__(
        self,
        path: str | os.PathLike[str] | Recording,
        *,
        speed: float = 1.0,
        loop: bool = False,
        preload: bool = False,
        align: bool = False,
    ) -> None:
        if speed < 0:
            raise ValueError(f"replay: speed must be ≥ 0, got {speed}")
        self.recording = path if isinstance(path, Recording) else Recording(path)
        self.speed = speed
        self.loop = loop
        self._cache = [self._load(i) for i in range(len(self.recording))] if preload else None
        self._health = CameraHealth()
        self._opened = False
        self._next = 0  # position of the next frame to deliver, counting loops
        self._t0: int | None = None
        self._period_ns = self._loop_period_ns()
        #: Start on a multiple of the loop period (at this speed) of the monotonic clock:
        #: replays of recordings stamped alike, opened at any time, deliver frame i at the
        #: same instants (the recordings of a stereo pair, as synchronised cameras).
        self.align = align

    def _load(self, i: int):
        """The decoded image of frame i, or an InputError that says why it cannot be."""
        try:
            return self.recording.image(i)
        except InputError as e:
            # A new error, without the traceback: the raised one's frames hold the locals
            # of the decoding (a whole image), and a preloaded error is kept for the run.
            return InputError(str(e))

    # ------------------------------------------------------------------ protocol

    def open(self) -> None:
        if self._t0 is None:
            now = time.monotonic_ns()
            period = int(self._period_ns / self.speed) if self.speed > 0 else 0
            self._t0 = -(-now // period) * period if self.align and period > 0 else now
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

    @property
    def paced(self) -> bool:
        """Whether frames come on the recorded schedule (speed > 0); unpaced, a frame is
        there whenever the reader asks, so a reader should take only what it can use."""
        return self.speed > 0

    def _loop_period_ns(self) -> int:
        """How long one pass lasts at speed 1 (ns): the recording plus one mean frame
        interval (a one-frame recording has none: :data:`LOOP_INTERVAL_S`)."""
        frames = self.recording.frames
        span = frames[-1].t_ns - frames[0].t_ns
        if len(frames) < 2:
            return int(LOOP_INTERVAL_S * 1e9)
        return span + max(1, span // (len(frames) - 1))

    def _schedule_ns(self, k: int) -> int:
        """Monotonic time at which frame position k (loops counted) is available."""
        if self.speed == 0:
            return 0
        frames = self.recording.frames
        loops, i = divmod(k, self._n())
        rel = loops * self._period_ns + frames[i].t_ns - frames[0].t_ns
        return (self._t0 or 0) + int(rel / self.speed)

    def _due_index(self, now: int) -> int:
        """The newest position due by ``now`` (at least the next one to deliver)."""
        if self.speed == 0:
            return self._next
        last = None if self.loop else self._n() - 1
        # Galloping then bisection: a reader that fell far behind costs log(behind).
        lo, step = self._next, 1
        while True:
            cand = lo + step if last is None else min(lo + step, last)
            if cand <= lo or self._schedule_ns(cand) > now:
                break
            lo, step = cand, 2 * step
        top = lo + step if last is None else min(lo + step, last + 1)
        while top - lo > 1:
            mid = (lo + top) // 2
            if self._schedule_ns(mid) <= now:
                lo = mid
            else:
                top = mid
        return lo

    def _finished(self, k: int) -> bool:
        return not self.loop and k >= self._n()

    def _read(self, timeout: float, latest: bool) -> Frame | None:
        if not self._opened:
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
            due = self._schedule_ns(k)
            if due > deadline:
                sleep_until(deadline)
                return None
            skipped = k - self._next
            self._next = k + 1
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

"""Time alignment of a second sensor (the robot) with the camera's frames.

A robot reports its TCP pose a few hundred times per second, stamped by its own clock;
a frame is stamped at capture on this host's ``time.monotonic_ns()``. To use the robot's
pose as the prior for a frame, both are put on one clock (:class:`ClockMap`) and the
pose is interpolated at the frame's capture time (:class:`PoseHistory`): at 0.25 m/s,
taking "the latest" pose 10 ms after capture is 2.5 mm off.

Pure: no threads (a driver guards these with its own lock), no I/O. Times are int
nanoseconds unless a name says ``_s``.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np

from tracker._types import F64
from tracker.transforms import interpolate_one


class ClockMap:
    """Maps a device's clock (seconds since it started) onto this host's monotonic ns.

    Each report gives ``host_ns − device_s·1e9`` = the offset plus the transport delay,
    which is never negative: the smallest value over a sliding window is the best offset
    estimate (it follows a slow drift between the two clocks, and a delay spike never
    drags it late).
    """

    def __init__(self, window: int = 500) -> None:
        if window < 1:
            raise ValueError(f"ClockMap: window must be ≥ 1, got {window}")
        self._offsets: deque[int] = deque(maxlen=window)
        self._min: int | None = None

    def observe(self, device_s: float, host_ns: int) -> None:
        """One report: the device's stamp (s) and when this host received it (ns)."""
        if not math.isfinite(device_s):
            raise ValueError(f"ClockMap: device time {device_s} is not finite")
        offset = host_ns - round(device_s * 1e9)
        full = len(self._offsets) == self._offsets.maxlen
        dropped = self._offsets[0] if full else None
        self._offsets.append(offset)
        if self._min is None or offset <= self._min:
            self._min = offset
        elif dropped is not None and dropped == self._min:
            self._min = min(self._offsets)

    def reset(self) -> None:
        """Forget the estimate (the device restarted: its clock starts again)."""
        self._offsets.clear()
        self._min = None

    @property
    def ready(self) -> bool:
        return self._min is not None

    def to_host_ns(self, device_s: float) -> int:
        """The host time (monotonic ns) of a device stamp; needs one observation."""
        if self._min is None:
            raise RuntimeError("ClockMap: no observation yet")
        return round(device_s * 1e9) + self._min


@dataclass(frozen=True)
class PoseAt:
    """A pose looked up at a time: the pose (4, 4) or None, and why not when None
    (``"empty"``, ``"stale"``, ``"gap"``, ``"future"``, ``"past"``)."""

    T: F64 | None
    reason: str | None = None
    #: Age (ns) of the newest report at the time asked (how far the history lags it).
    age_ns: int | None = None


class PoseHistory:
    """The last ``capacity`` poses with their host times, looked up at any time between
    them by SE(3) interpolation (translation linearly, rotation on the geodesic).

    A lookup is refused rather than guessed: before the oldest report (``past``), more
    than ``max_extrapolation_ns`` after the newest (``future``), across a gap longer than
    ``max_gap_ns`` between two reports (``gap``), or when the newest report is older
    than ``max_age_ns`` at the time asked (``stale``).
    """

    def __init__(
        self,
        capacity: int = 1000,
        max_gap_ns: int = 50_000_000,
        max_extrapolation_ns: int = 5_000_000,
        max_age_ns: int = 100_000_000,
    ) -> None:
        if capacity < 2:
            raise ValueError(f"PoseHistory: capacity must be ≥ 2, got {capacity}")
        self._t: deque[int] = deque(maxlen=capacity)
        self._T: deque[F64] = deque(maxlen=capacity)
        self.max_gap_ns = max_gap_ns
        self.max_extrapolation_ns = max_extrapolation_ns
        self.max_age_ns = max_age_ns

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t_ns: int, T: F64) -> None:
        """Append a report taken at host time ``t_ns``; out-of-order or repeated stamps
        are ignored (a device re-sending its last package)."""
        if self._t and t_ns <= self._t[-1]:
            return
        self._t.append(int(t_ns))
        self._T.append(np.asarray(T, dtype=np.float64))

    def clear(self) -> None:
        self._t.clear()
        self._T.clear()

    @property
    def newest_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    def at(self, t_ns: int) -> PoseAt:
        """The pose at host time ``t_ns``, or why there is none."""
        if not self._t:
            return PoseAt(None, "empty")
        newest = self._t[-1]
        age = t_ns - newest
        if age > self.max_age_ns:
            return PoseAt(None, "stale", age)
        if t_ns < self._t[0]:
            return PoseAt(None, "past", age)
        if t_ns >= newest:
            if age == 0:
                return PoseAt(self._T[-1], None, 0)
            if age > self.max_extrapolation_ns or len(self._t) < 2:
                return PoseAt(None, "future", age)
            i = len(self._t) - 1  # extrapolate the last segment a little
        else:
            i = bisect_left(self._t, t_ns)
            if self._t[i] == t_ns:
                return PoseAt(self._T[i], None, age)
        t0, t1 = self._t[i - 1], self._t[i]
        if t1 - t0 > self.max_gap_ns:
            return PoseAt(None, "gap", age)
        f = (t_ns - t0) / (t1 - t0)
        return PoseAt(interpolate_one(self._T[i - 1], self._T[i], f), None, age)


class DevicePoses:
    """Poses a device stamps with its own clock, kept on this host's: a :class:`ClockMap`
    feeding a :class:`PoseHistory` (what every robot link needs for the prior)."""

    def __init__(self, history: PoseHistory, clock_window: int) -> None:
        self.history = history
        self.clock = ClockMap(window=clock_window)

    def add(self, device_s: float, host_recv_ns: int, T: F64) -> int:
        """One pose stamped ``device_s`` (device clock, s), received at ``host_recv_ns``;
        returns its host time (ns). ValueError if the stamp is not finite."""
        self.clock.observe(device_s, host_recv_ns)
        t_ns = self.clock.to_host_ns(device_s)
        self.history.add(t_ns, T)
        return t_ns

    def at(self, t_ns: int) -> PoseAt:
        return self.history.at(t_ns)

    def age_s(self, now_ns: int) -> float | None:
        """How old the newest pose is at ``now_ns``, s; None before the first."""
        newest = self.history.newest_ns
        return None if newest is None else (now_ns - newest) / 1e9

    def clear(self) -> None:
        """Forget poses and the clock estimate (the device restarted)."""
        self.clock.reset()
        self.history.clear()


# ---- a camera's frames: capture time and frame intervals

#: A device's buffer timestamp is believed only when it is at most this long before the
#: host read the frame (ns): an older one is not this frame's (a stalled clock, a file
#: position read as a time), and one after the read is impossible.
MAX_DEVICE_LEAD_NS = 1_000_000_000

#: How a frame's capture time was found (drivers.protocols.Frame.time_source).
TIME_READ, TIME_DEVICE, TIME_MID_EXPOSURE = "read", "device", "device_mid_exposure"


def capture_time(
    read_ns: int, device_ns: int | None, exposure_ns: int | None = None
) -> tuple[int, str]:
    """The capture time (host ``time.monotonic_ns()``) of a frame the host had at
    ``read_ns``, and how it was found.

    ``device_ns``: the source's buffer timestamp on the same clock, the start of the
    exposure (V4L2/uvcvideo's CLOCK_MONOTONIC stamp), or None. ``exposure_ns``: the
    exposure time when it is known (manual exposure). The middle of the exposure is when
    the image was taken (:data:`TIME_MID_EXPOSURE`); without the exposure, its start
    (:data:`TIME_DEVICE`); without a plausible device stamp (see
    :data:`MAX_DEVICE_LEAD_NS`), the read time (:data:`TIME_READ`), late by the
    transfer and the queue."""
    if device_ns is None or not 0 <= read_ns - device_ns <= MAX_DEVICE_LEAD_NS:
        return int(read_ns), TIME_READ
    if exposure_ns is not None and exposure_ns > 0 and device_ns + exposure_ns // 2 <= read_ns:
        return int(device_ns + exposure_ns // 2), TIME_MID_EXPOSURE
    return int(device_ns), TIME_DEVICE


class FrameIntervals:
    """Intervals between a source's own frame timestamps: the median over the last
    ``window`` (the rate the source really runs at, whatever was asked) and the frames a
    gap lost (an interval of k ≥ 1.5 median intervals holds round(k) − 1 missing frames).
    Gaps are counted only once ``min_intervals`` intervals set the median.

    Every interval, gaps too, goes into the window: a few gaps barely move its median,
    and a source that changes its rate for good (a UVC camera halving it in dim light
    under auto exposure) has the new rate within half a window, after which its frames
    stop counting as lost."""

    def __init__(self, window: int = 60, min_intervals: int = 10) -> None:
        if window < min_intervals or min_intervals < 2:
            raise ValueError(f"FrameIntervals: window {window}, min_intervals {min_intervals}")
        self._dt: deque[int] = deque(maxlen=window)
        self._min = min_intervals
        self._last: int | None = None
        self._median: int | None = None

    def add(self, t_ns: int) -> int:
        """One frame's timestamp (ns, any clock); the frames lost just before it. A stamp
        not after the previous one (a restarted source) starts over."""
        last, self._last = self._last, int(t_ns)
        if last is None or t_ns <= last:
            self._dt.clear()
            self._median = None
            return 0
        dt = t_ns - last
        lost = 0
        if self._median is not None and dt >= 1.5 * self._median:
            lost = round(dt / self._median) - 1
        self._dt.append(dt)
        if len(self._dt) >= self._min:
            self._median = int(np.median(self._dt))
        return lost

    @property
    def median_ns(self) -> int | None:
        """The median interval (ns), once ``min_intervals`` were seen; else None."""
        return self._median

    def jitter_ns(self) -> int | None:
        """The spread of the intervals (ns): 95th − 5th percentile; None before the median."""
        if self._median is None:
            return None
        p5, p95 = np.percentile(self._dt, [5, 95])
        return int(p95 - p5)

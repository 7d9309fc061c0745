"""Fault injection around any driver, for tests and rehearsals.

:class:`FaultyCamera` wraps a :class:`drivers.protocols.Camera` and makes it misbehave the
way real cameras do, keyed by the source's frame ``seq``:

- ``drop``: those frames never arrive;
- a stall: from frame ``stall_at`` on, nothing arrives for ``stall_s``; the frames
  captured meanwhile are lost, then the stream goes on;
- a disconnect: at frame ``disconnect_at`` reads raise :class:`CameraDisconnected` and
  ``open()`` fails for ``disconnect_s``; what was captured meanwhile is lost.

Lost frames count as ``dropped`` in the health the wrapper reports (on top of the
wrapped camera's own counts), including those a ``read_latest`` jumped over while the
fault lasted (the wrapped camera calls them ``skipped``). Faults match the ``seq`` the
source delivers — a looped replay's keeps counting — so each happens once.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

from drivers.protocols import Camera, CameraDisconnected, CameraHealth, Frame


@dataclass(frozen=True)
class CameraFaults:
    """Faults by source seq; times in seconds."""

    drop: frozenset[int] = field(default_factory=frozenset)
    stall_at: int | None = None
    stall_s: float = 0.0
    disconnect_at: int | None = None
    disconnect_s: float = 0.0


class FaultyCamera:
    """A :class:`Camera` that injects :class:`CameraFaults` into another one."""

    def __init__(self, camera: Camera, faults: CameraFaults) -> None:
        self.camera = camera
        self.faults = faults
        self._dropped = 0
        self._reconnects = 0
        self._down_until: int | None = None  # monotonic ns
        self._lost_before: int | None = None  # frames captured before this are lost
        self._stalled = self._disconnected = False
        self._error: str | None = None
        self._skipped_at_loss: int | None = None  # the camera's skipped count then
        self._skipped_lost = 0  # of the camera's skipped, those that were lost

    @property
    def paced(self) -> bool:
        """The wrapped camera's (see :attr:`drivers.replay_camera.ReplayCamera.paced`)."""
        return getattr(self.camera, "paced", True)

    def open(self) -> None:
        if self._down_until is not None:
            if time.monotonic_ns() < self._down_until:
                raise CameraDisconnected("camera disconnected (injected)")
            self._down_until = None
            self._reconnects += 1
        self.camera.open()

    def close(self) -> None:
        self.camera.close()

    def health(self) -> CameraHealth:
        h = self.camera.health()
        return replace(
            h,
            connected=h.connected and self._down_until is None,
            dropped=h.dropped + self._dropped,
            skipped=h.skipped - self._skipped_lost,
            reconnects=h.reconnects + self._reconnects,
            last_error=self._error or h.last_error,
        )

    def read_next(self, timeout: float) -> Frame | None:
        return self._read(timeout, self.camera.read_next)

    def read_latest(self, timeout: float) -> Frame | None:
        return self._read(timeout, self.camera.read_latest)

    def _start_loss(self, until_ns: int) -> None:
        self._lost_before = until_ns
        self._skipped_at_loss = self.camera.health().skipped

    def _end_loss(self) -> None:
        """The first frame after a loss window: what the camera skipped meanwhile was lost."""
        if self._skipped_at_loss is not None:
            moved = self.camera.health().skipped - self._skipped_at_loss
            self._dropped += moved
            self._skipped_lost += moved
            self._skipped_at_loss = None

    def _read(self, timeout: float, read) -> Frame | None:
        if self._down_until is not None:
            raise CameraDisconnected("camera disconnected (injected)")
        deadline = time.monotonic_ns() + int(timeout * 1e9)
        f = self.faults
        while True:
            frame = read(max(0.0, (deadline - time.monotonic_ns()) / 1e9))
            if frame is None:
                return None
            lost = (self._lost_before is not None and frame.t_ns < self._lost_before) or (
                frame.seq in f.drop
            )
            if frame.seq == f.disconnect_at and not self._disconnected:
                self._disconnected = True
                self._dropped += 1
                self._down_until = time.monotonic_ns() + int(f.disconnect_s * 1e9)
                self._start_loss(self._down_until)
                self._error = "disconnected (injected)"
                raise CameraDisconnected("camera disconnected (injected)")
            if frame.seq == f.stall_at and not self._stalled:
                self._stalled = True
                self._start_loss(time.monotonic_ns() + int(f.stall_s * 1e9))
                lost = True
            if not lost:
                self._end_loss()
                return frame
            self._dropped += 1
            if time.monotonic_ns() > deadline:
                return None

"""The camera protocol every camera driver implements (OpenCV/V4L2, DepthAI, replay)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray


class CameraError(RuntimeError):
    """The camera cannot deliver (bad device, bad recording)."""


class CameraDisconnected(CameraError):
    """The camera went away; ``open()`` again (with backoff) to reconnect."""


class EndOfStream(CameraError):
    """A finite source (a recording without loop) has no more frames."""


@dataclass(frozen=True)
class Frame:
    """One image and what is known about it.

    seq: frame counter of the source (strictly increasing; gaps are drops).
    t_ns: capture time on this process's ``time.monotonic_ns()`` clock.
    image: (H, W, 3) BGR or (H, W) grey, uint8.
    t_source_ns: the source's own timestamp (device clock, or the recording's t_ns).
    T_base_tcp: the robot's reported TCP pose at capture (4×4), when the source has it.
    T_cam_tool_true: ground truth (rendered recordings only).
    """

    seq: int
    t_ns: int
    image: NDArray[np.uint8]
    t_source_ns: int | None = None
    T_base_tcp: NDArray[np.float64] | None = None
    T_cam_tool_true: NDArray[np.float64] | None = None


@dataclass
class CameraHealth:
    """Counters a driver keeps; ``dropped`` counts frames the source had and lost."""

    connected: bool = False
    delivered: int = 0
    dropped: int = 0
    skipped: int = 0  # frames a read_latest() jumped over on purpose
    reconnects: int = 0
    last_error: str | None = None


@runtime_checkable
class Camera(Protocol):
    """Open, read frames (the next one in order, or the newest), close, report health."""

    def open(self) -> None: ...

    def read_next(self, timeout: float) -> Frame | None:
        """The next frame in order; None if none arrives within ``timeout`` seconds."""
        ...

    def read_latest(self, timeout: float) -> Frame | None:
        """The newest frame not yet read, skipping older ones (counted as ``skipped``)."""
        ...

    def close(self) -> None: ...

    def health(self) -> CameraHealth: ...

"""Frames to a file people can watch: a video (``.mp4``: mp4v, ``.avi``: MJPG) or a folder
of PNGs (any other name). Nothing half-written: frames go to a hidden temporary name
beside the target, which is renamed into place only by :meth:`FrameWriter.commit`;
:meth:`FrameWriter.discard` (or leaving the ``with`` block by an exception) deletes it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker.errors import InputError

#: Video containers by suffix → their codec (both are in OpenCV's bundled FFmpeg).
CODECS = {".mp4": "mp4v", ".avi": "MJPG"}


class FrameWriter:
    """Writes (H, W, 3) BGR uint8 frames of one size to ``out``; ``fps`` for a video.

    A target that exists is replaced at commit if it is a file (a video); a PNG folder
    must not exist yet, or be empty (a folder of someone's frames is never merged into).
    A missing parent folder is an :class:`InputError` naming ``out``.
    """

    def __init__(self, out: str | Path, fps: float) -> None:
        self.out = Path(out)
        self.fps = fps if fps > 0 else 30.0
        self.frames = 0
        self.video = self.out.suffix.lower() in CODECS
        if not self.out.parent.is_dir():
            raise InputError(f"{self.out}: --overlay: folder {self.out.parent} does not exist")
        if self.video and self.out.is_dir():
            raise InputError(f"{self.out}: --overlay: is a folder, not a video file")
        if not self.video and self.out.exists() and (self.out.is_file() or any(self.out.iterdir())):
            raise InputError(f"{self.out}: --overlay: exists (a PNG folder must be new or empty)")
        # The video's temporary keeps its suffix: OpenCV picks the container by it.
        self.tmp = self.out.with_name(f".{self.out.stem}.tmp{self.out.suffix}")
        self._writer: cv2.VideoWriter | None = None
        if not self.video:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp.mkdir()

    def write(self, image: NDArray[np.uint8]) -> None:
        """Append one frame."""
        if self.video:
            if self._writer is None:
                self._open(image.shape[1], image.shape[0])
            self._writer.write(image)
        elif not cv2.imwrite(str(self.tmp / f"{self.frames:06d}.png"), image):
            raise OSError(f"{self.out}: could not write frame {self.frames}")
        self.frames += 1

    def _open(self, width: int, height: int) -> None:
        fourcc = cv2.VideoWriter_fourcc(*CODECS[self.out.suffix.lower()])
        self._writer = cv2.VideoWriter(str(self.tmp), fourcc, self.fps, (width, height), True)
        if not self._writer.isOpened():
            raise InputError(f"{self.out}: --overlay: OpenCV cannot write this video")

    def commit(self) -> None:
        """Close and rename into place."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self.video and not self.tmp.exists():
            raise OSError(f"{self.out}: no frames were written")
        if not self.video and self.out.is_dir():
            self.out.rmdir()  # empty (checked at start): the rename needs it gone
        os.replace(self.tmp, self.out)

    def discard(self) -> None:
        """Close and delete the temporary."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self.tmp.is_dir():
            shutil.rmtree(self.tmp, ignore_errors=True)
        else:
            self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if kind is not None:
            self.discard()
            return
        try:
            self.commit()
        except BaseException:
            self.discard()
            raise

"""OpenCV capture (V4L2 devices, video files, GStreamer/FFmpeg URLs) as a camera.

A thread reads frames as fast as the device delivers them and keeps only the newest,
stamped with ``time.monotonic_ns()`` when ``read()`` returned (OpenCV exposes no
reliable device timestamp across backends). ``read_latest`` hands out that newest frame;
``read_next`` the next one in order, as long as the reader keeps up.

``open()`` reads the first frame itself: a source that cannot be opened, or opens but
gives no frame (an empty or undecodable file, a V4L2 node that is not a capture device),
raises :class:`CameraDisconnected` with one line naming it. OpenCV's and FFmpeg's own
warnings are silenced (they repeat on every reconnect and say less than that line);
set ``OPENCV_LOG_LEVEL`` / ``OPENCV_FFMPEG_LOGLEVEL`` to have them back.
"""

from __future__ import annotations

import os
import sys
import threading
import time

import cv2

from drivers.protocols import CameraDisconnected, CameraHealth, EndOfStream, Frame


def is_stream(device: str) -> bool:
    """Whether a device string is a GStreamer pipeline or a URL rather than a path."""
    return "!" in device or "://" in device


def describe(device: int | str) -> str:
    """The source as a person names it: ``/dev/video2`` for index 2 on Linux."""
    if isinstance(device, int):
        return f"/dev/video{device}" if sys.platform.startswith("linux") else f"camera {device}"
    return device


def _quiet_opencv() -> None:
    # Errors only, unless the user chose a level: a failed open is our one line.
    if "OPENCV_LOG_LEVEL" not in os.environ:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    # FFmpeg reads this at its first use in the process; -8 is AV_LOG_QUIET.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


def _missing(device: int | str) -> str | None:
    """Why ``device`` is not there, or None; asked of the file system, as OpenCV only
    answers False."""
    if isinstance(device, str) and (is_stream(device) or "%" in device):
        return None  # a pipeline, a URL or an image sequence: only OpenCV can tell
    path = describe(device)
    if path.startswith("camera ") or os.path.exists(path):  # an index off Linux, or there
        return None
    return "no such device" if path.startswith("/dev/") else "no such file"


def _not_opened(device: int | str) -> str:
    """Why OpenCV may have refused a source that exists."""
    if isinstance(device, str) and os.path.isfile(device):
        return "not a video OpenCV can read"
    if isinstance(device, int) or device.startswith("/dev/"):
        return "busy, or not a capture device"
    return "OpenCV cannot open it"


class OpenCVCamera:
    """Camera protocol over ``cv2.VideoCapture``."""

    def __init__(
        self,
        device: int | str = 0,
        width: int = 0,
        height: int = 0,
        fps: float = 0.0,
        fourcc: str = "",
    ) -> None:
        self.device, self.width, self.height, self.fps, self.fourcc = (
            device,
            width,
            height,
            fps,
            fourcc,
        )
        self._cap: cv2.VideoCapture | None = None
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._taken = -1
        self._seq = 0
        self._quit = threading.Event()
        self._failed: str | None = None
        self._eos = False
        self._health = CameraHealth()
        # A path to an existing regular file plays at its nominal rate and ends; anything
        # else (a device, a URL, a GStreamer pipeline) is a live source that can drop out.
        self._is_file = isinstance(device, str) and os.path.isfile(device)

    def open(self) -> None:
        """Open the source and read its first frame; CameraDisconnected (one line naming
        the source) if either fails."""
        self.close()
        _quiet_opencv()
        what = describe(self.device)
        if (why := _missing(self.device)) is not None:
            self._fail(f"cannot open {what}: {why}")
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            self._fail(f"cannot open {what}: {_not_opened(self.device)}")
        if self.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        if self.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        if self.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        # A source that opens can still have nothing to give (an empty file, a metadata
        # node of a UVC camera): the first frame is read here, so that shows at open.
        ok, img = cap.read()
        if not ok or img is None:
            cap.release()
            self._fail(f"{what}: opened, but gave no frame")
        with self._cond:
            self._put(img, time.monotonic_ns())
        self._cap, self._failed, self._eos = cap, None, False
        self._quit = threading.Event()  # this reader's own stop flag
        if self._health.delivered or self._health.last_error:
            self._health.reconnects += 1
        self._health.connected = True
        self._thread = threading.Thread(
            target=self._run, args=(cap, self._quit), name="opencv-capture", daemon=True
        )
        self._thread.start()

    def _put(self, img, t_ns: int) -> None:
        """The newest frame (under ``_cond``): one not read before it is skipped."""
        if self._frame is not None and self._frame.seq > self._taken:
            self._health.skipped += 1
        self._frame = Frame(seq=self._seq, t_ns=t_ns, image=img)
        self._seq += 1
        self._cond.notify_all()

    def _fail(self, why: str) -> None:
        self._health.last_error = why
        raise CameraDisconnected(f"opencv: {why}")

    def _run(self, cap: cv2.VideoCapture, quit_: threading.Event) -> None:
        # This thread owns its capture and releases it: close() never releases a device
        # that is inside read().
        try:
            self._loop(cap, quit_)
        finally:
            cap.release()

    def _loop(self, cap: cv2.VideoCapture, quit_: threading.Event) -> None:
        period = 1.0 / self.fps if (self._is_file and self.fps) else 0.0
        next_t = time.monotonic()  # open() read the first frame just now
        while not quit_.is_set():
            if period:  # a file plays at its nominal rate, like a camera would
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            ok, img = cap.read()
            t = time.monotonic_ns()
            with self._cond:
                if not ok:
                    if self._is_file:
                        self._eos = True
                    else:
                        self._failed = "read failed (device gone?)"
                    self._cond.notify_all()
                    return
                self._put(img, t)

    def _read(self, timeout: float) -> Frame | None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self._frame is not None and self._frame.seq > self._taken:
                    f = self._frame
                    self._taken = f.seq
                    self._health.delivered += 1
                    return f
                if self._eos:
                    raise EndOfStream("opencv: end of file")
                if self._failed is not None or self._cap is None:
                    self._health.connected = False
                    self._health.last_error = self._failed
                    raise CameraDisconnected(f"opencv: {self._failed or 'not open'}")
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def read_latest(self, timeout: float) -> Frame | None:
        return self._read(timeout)

    def read_next(self, timeout: float) -> Frame | None:
        # The thread keeps one frame: "next" is the newest not yet read.
        return self._read(timeout)

    def close(self) -> None:
        """Stop reading; the reader thread releases the device when its read returns."""
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout=0.5)
            self._thread = None
        self._cap = None
        self._health.connected = False

    def health(self) -> CameraHealth:
        return self._health

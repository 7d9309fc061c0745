"""OpenCV capture (V4L2 devices, video files, GStreamer/FFmpeg URLs) as a camera.

A thread reads frames as fast as the device delivers them and keeps only the newest.
``read_latest`` hands out that newest frame; ``read_next`` the next one in order, as
long as the reader keeps up.

A V4L2 device (an index, or a ``/dev/`` path, on Linux) is opened with the V4L2 backend
and its settings passed at open time (FOURCC, size, rate, buffer count: changing them
later restarts the stream), then read back: what the camera changed is logged as one
warning naming each setting asked and got. Manual exposure (µs) and gain when
configured, else the camera's automatic ones. Its frames are stamped from the V4L2
buffer timestamp (``CAP_PROP_POS_MSEC``: CLOCK_MONOTONIC at the start of the exposure)
plus half the exposure when that is manual (:func:`tracker.timing.capture_time`),
else with the time ``read()`` returned; each frame's ``time_source`` says which. The
device's stamps also give the real frame interval and the frames the driver lost
(:class:`tracker.timing.FrameIntervals`, in :meth:`OpenCVCamera.health`).

``open()`` reads the first frame itself: a source that cannot be opened, or opens but
gives no frame (an empty or undecodable file, a V4L2 node that is not a capture device),
raises :class:`CameraDisconnected` with one line naming it. OpenCV's and FFmpeg's own
warnings are silenced (they repeat on every reconnect and say less than that line);
set ``OPENCV_LOG_LEVEL`` / ``OPENCV_FFMPEG_LOGLEVEL`` to have them back.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time

import cv2

from drivers.protocols import CameraDisconnected, CameraHealth, EndOfStream, Frame
from tracker.timing import FrameIntervals, capture_time

log = logging.getLogger("drivers.opencv_camera")

#: V4L2's exposure_absolute unit, as OpenCV's CAP_PROP_EXPOSURE carries it (ns).
V4L2_EXPOSURE_UNIT_NS = 100_000
#: CAP_PROP_AUTO_EXPOSURE on V4L2: 1 manual, 3 aperture priority (the cameras' "auto").
_MANUAL, _AUTO = 1, 3


def is_stream(device: str) -> bool:
    """Whether a device string is a GStreamer pipeline or a URL rather than a path."""
    return "!" in device or "://" in device


def describe(device: int | str) -> str:
    """The source as a person names it: ``/dev/video2`` for index 2 on Linux."""
    if isinstance(device, int):
        return f"/dev/video{device}" if sys.platform.startswith("linux") else f"camera {device}"
    return device


def _same(asked: object, got: object) -> bool:
    """A setting given as asked (numbers to 1 %: a rate of 59.94 for 60 is the same)."""
    if isinstance(asked, int | float) and isinstance(got, int | float):
        return abs(got - asked) <= 0.01 * abs(asked)
    return asked == got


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


def is_v4l2(device: int | str) -> bool:
    """Whether OpenCV opens ``device`` with its V4L2 backend here: a camera index or a
    ``/dev/`` path, on Linux."""
    linux = sys.platform.startswith("linux")
    return linux and (isinstance(device, int) or str(device).startswith("/dev/"))


def _fourcc_text(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00")


class OpenCVCamera:
    """Camera protocol over ``cv2.VideoCapture``.

    width, height (px), fps, fourcc: asked of the source (0 / "" leave its own);
    exposure_us (µs) and gain (the device's units): manual when given, else the camera's
    automatic ones (V4L2 only); buffer_size: the driver's frame queue (V4L2; 1 keeps
    the newest only, so a slow reader is not served stale frames).
    """

    def __init__(
        self,
        device: int | str = 0,
        width: int = 0,
        height: int = 0,
        fps: float = 0.0,
        fourcc: str = "",
        exposure_us: float | None = None,
        gain: float | None = None,
        buffer_size: int = 1,
    ) -> None:
        self.device, self.width, self.height, self.fps, self.fourcc = (
            device,
            width,
            height,
            fps,
            fourcc,
        )
        self.exposure_us, self.gain, self.buffer_size = exposure_us, gain, buffer_size
        #: What the source was asked and gave at the last open: {setting: (asked, got)}.
        self.settings: dict[str, tuple[object, object]] = {}
        self._v4l2 = is_v4l2(device)
        self._exposure_ns: int | None = None
        self._intervals = FrameIntervals()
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
        # A file or an image sequence (frames/%06d.png) plays at its nominal rate and
        # ends; anything else (a device, a URL, a GStreamer pipeline) is a live source
        # that can drop out.
        self._is_file = isinstance(device, str) and (
            os.path.isfile(device) or ("%" in device and not is_stream(device))
        )

    def open(self) -> None:
        """Open the source and read its first frame; CameraDisconnected (one line naming
        the source) if either fails."""
        self.close()
        _quiet_opencv()
        what = describe(self.device)
        if (why := _missing(self.device)) is not None:
            self._fail(f"cannot open {what}: {why}")
        asked = self._asked()
        # V4L2 takes integer settings at open (set later, each restarts the stream);
        # anything else, or a rate like 59.94, is set once open.
        at_open = {k: v for k, v in asked.items() if self._v4l2 and float(v[1]).is_integer()}
        if self._v4l2:
            params = [int(x) for prop, v in at_open.values() for x in (prop, v)]
            cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2, params)
        else:
            cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            self._fail(f"cannot open {what}: {_not_opened(self.device)}")
        for name, (prop, v) in asked.items():
            if name not in at_open:
                cap.set(prop, v)
        self._set_exposure(cap)
        # A source that opens can still have nothing to give (an empty file, a metadata
        # node of a UVC camera): the first frame is read here, so that shows at open.
        ok, img = cap.read()
        if not ok or img is None:
            cap.release()
            self._fail(f"{what}: opened, but gave no frame")
        self._read_back(cap, asked)
        self._intervals = FrameIntervals()
        with self._cond:
            self._put(img, time.monotonic_ns(), self._device_ns(cap))
        self._cap, self._failed, self._eos = cap, None, False
        self._quit = threading.Event()  # this reader's own stop flag
        if self._health.delivered or self._health.last_error:
            self._health.reconnects += 1
        self._health.connected = True
        self._thread = threading.Thread(
            target=self._run, args=(cap, self._quit), name="opencv-capture", daemon=True
        )
        self._thread.start()

    def _asked(self) -> dict[str, tuple[int, float]]:
        """The settings to ask for: {name: (CAP_PROP_*, value)}."""
        asked: dict[str, tuple[int, float]] = {}
        if self.fourcc:
            asked["fourcc"] = (cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        if self.width:
            asked["width"] = (cv2.CAP_PROP_FRAME_WIDTH, self.width)
        if self.height:
            asked["height"] = (cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps:
            asked["fps"] = (cv2.CAP_PROP_FPS, self.fps)
        if self._v4l2:
            asked["buffer_size"] = (cv2.CAP_PROP_BUFFERSIZE, self.buffer_size)
        return asked

    def _set_exposure(self, cap: cv2.VideoCapture) -> None:
        """Manual exposure and gain when configured (V4L2). Some UVC cameras take manual
        mode only after a switch through auto (opencv #9738): 3 then 1 if 1 alone fails."""
        self._exposure_ns = None
        if not self._v4l2:
            return
        if self.exposure_us is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _MANUAL)
            if cap.get(cv2.CAP_PROP_AUTO_EXPOSURE) != _MANUAL:
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _AUTO)
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _MANUAL)
            cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure_us * 1e3 / V4L2_EXPOSURE_UNIT_NS)
            got = cap.get(cv2.CAP_PROP_EXPOSURE)
            if cap.get(cv2.CAP_PROP_AUTO_EXPOSURE) == _MANUAL and got > 0:
                self._exposure_ns = int(got * V4L2_EXPOSURE_UNIT_NS)
        if self.gain is not None:
            cap.set(cv2.CAP_PROP_GAIN, self.gain)

    def _read_back(self, cap: cv2.VideoCapture, asked: dict) -> None:
        """What the source gave for each setting asked; for a live source, one warning
        naming those it changed."""
        got: dict[str, object] = {
            "fourcc": _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": round(cap.get(cv2.CAP_PROP_FPS), 3),
            "buffer_size": int(cap.get(cv2.CAP_PROP_BUFFERSIZE)),
        }
        want: dict[str, object] = {k: v for k, (_, v) in asked.items()}
        if "fourcc" in want:
            want["fourcc"] = self.fourcc
        if self.exposure_us is not None and self._v4l2:
            want["exposure_us"] = self.exposure_us
            got["exposure_us"] = None if self._exposure_ns is None else self._exposure_ns / 1e3
        if self.gain is not None and self._v4l2:
            want["gain"], got["gain"] = self.gain, cap.get(cv2.CAP_PROP_GAIN)
        self.settings = {k: (v, got[k]) for k, v in want.items()}
        if self._is_file:  # a file plays at the rate asked, in its own size: nothing to say
            return
        changed = {k: f"{a} → {g}" for k, (a, g) in self.settings.items() if not _same(a, g)}
        if changed:
            log.warning(
                "camera changed the settings asked",
                extra={"fields": {"camera": describe(self.device), **changed}},
            )

    def _device_ns(self, cap: cv2.VideoCapture) -> int | None:
        """The V4L2 buffer timestamp of the frame just read (ns, CLOCK_MONOTONIC), or
        None (not V4L2, or none given: 0 before the first frame). Elsewhere the property
        is a position in a file, not a time."""
        if not self._v4l2:
            return None
        ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        return round(ms * 1e6) if ms > 0 else None

    def _put(self, img, read_ns: int, device_ns: int | None = None) -> None:
        """The newest frame (under ``_cond``): one not read before it is skipped."""
        if self._frame is not None and self._frame.seq > self._taken:
            self._health.skipped += 1
        t_ns, source = capture_time(read_ns, device_ns, self._exposure_ns)
        if device_ns is not None:
            self._health.dropped += self._intervals.add(device_ns)
            median, jitter = self._intervals.median_ns, self._intervals.jitter_ns()
            self._health.interval_ms = None if median is None else median / 1e6
            self._health.interval_jitter_ms = None if jitter is None else jitter / 1e6
        self._frame = Frame(
            seq=self._seq, t_ns=t_ns, image=img, t_source_ns=device_ns, time_source=source
        )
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
            device_ns = self._device_ns(cap) if ok else None
            with self._cond:
                if not ok:
                    if self._is_file:
                        self._eos = True
                    else:
                        self._failed = "read failed (device gone?)"
                    self._cond.notify_all()
                    return
                self._put(img, t, device_ns)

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

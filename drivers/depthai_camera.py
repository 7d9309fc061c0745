"""DepthAI v3 (Luxonis OAK) cameras, and OAK video files replayed host-only.

Every call into a device goes through a small seam, :class:`OakSource`: open (find the
device, boot it, start its pipeline), ``get`` the next ``dai.ImgFrame``, ``get_all`` the
ones waiting, the device's calibration, close. :class:`_Oak` is that seam on a real
device, :class:`ReplayVideoSource` on an mp4 through DepthAI's host-only ``ReplayVideo``
node; the tests drive a fake. :class:`DepthAICamera` is the rest, device-free: frames,
timestamps, newest-frame reads, drops, health, reconnects.

- Frames: ``GRAY8`` (``mono``) as (H, W) uint8, ``BGR888i`` as (H, W, 3) uint8, each with
  one copy out of the message (``ImgFrame.getFrame``), which also hands the device's
  buffer back to its pool at once; any other type goes through ``getCvFrame``.
- Timestamps: ``getTimestamp(CameraExposureOffset.MIDDLE)``, mid-exposure on the host's
  steady clock (DepthAI syncs the device clock to it; ``std::chrono::steady_clock`` is
  ``CLOCK_MONOTONIC``, the clock of ``time.monotonic_ns()``), to the microsecond;
  ``t_source_ns`` is the device's own clock at the same point of the exposure.
- Sequence numbers: the device's (``getSequenceNum``), offset after a reconnect so they
  keep increasing; a gap is a frame the device or the link lost (``dropped``), a frame
  ``read_latest`` passed over is ``skipped``.
- No device: one line naming the driver within ~2 s (``DEPTHAI_SEARCH_TIMEOUT``, in ms,
  defaults to :data:`SEARCH_TIMEOUT_MS` here instead of DepthAI's 10 s). A device that
  drops is :class:`CameraDisconnected`; ``open()`` again (the daemon does, with backoff).
- DepthAI's own log lines are silenced below errors (``DEPTHAI_LEVEL``; it warns on
  every import where USB is not available): set ``DEPTHAI_LEVEL=warn`` to have them.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from drivers.protocols import (
    CameraDisconnected,
    CameraError,
    CameraHealth,
    EndOfStream,
    Frame,
)
from tracker.camera import CameraModel
from tracker.timing import TIME_MID_EXPOSURE

#: How long DepthAI looks for a device (ms) unless DEPTHAI_SEARCH_TIMEOUT says: with
#: 500 its search gives up after ~1.8 s here (DepthAI's own default is 10 s).
SEARCH_TIMEOUT_MS = 500
#: Frames the host-side queue holds: at 120 fps, 67 ms of slack for the capture thread;
#: older ones are dropped by DepthAI (a gap in the sequence numbers).
QUEUE_SIZE = 8
#: ISO with a manual exposure when none is configured: the sensor's base sensitivity.
DEFAULT_ISO = 100
#: Largest error (px, anywhere in the image) of the plumb-bob fit to a device's rational
#: calibration that is still used; beyond it the calibration is refused.
MAX_FIT_ERROR_PX = 0.05
#: The board sockets DepthAI names.
SOCKETS = tuple(f"CAM_{c}" for c in "ABCDEFGHIJ")


def load_depthai():
    """The depthai module, imported with this driver's defaults (its search timeout, its
    log level) unless the environment sets them."""
    os.environ.setdefault("DEPTHAI_SEARCH_TIMEOUT", str(SEARCH_TIMEOUT_MS))
    os.environ.setdefault("DEPTHAI_LEVEL", "error")
    try:
        import depthai
    except ImportError:
        raise CameraError(
            "depthai: the depthai module is not installed (pip install 'marker-tracker[depthai]')"
        ) from None
    return depthai


def timedelta_ns(td: datetime.timedelta) -> int:
    """A ``datetime.timedelta`` as integer nanoseconds (exact: it holds whole µs)."""
    return (td.days * 86_400 + td.seconds) * 1_000_000_000 + td.microseconds * 1_000


def _one_line(e: BaseException) -> str:
    return (str(e).strip() or e.__class__.__name__).splitlines()[0]


# ---------------------------------------------------------------------------- the seam


@dataclass(frozen=True)
class DeviceCalibration:
    """A sensor's calibration as the device stores it, for one image size.

    K: (3, 3) intrinsics at the requested size (px). D: distortion in OpenCV's order,
    up to 14 (k1, k2, p1, p2, k3, k4, k5, k6, s1–s4, τx, τy). model: DepthAI's name of
    the distortion model (``Perspective`` is OpenCV's rational one).
    """

    K: NDArray[np.float64]
    D: NDArray[np.float64]
    model: str


class OakSource(Protocol):
    """Everything :class:`DepthAICamera` asks of a device (or a host-only pipeline).

    ``open``/``get``/``get_all`` raise :class:`CameraDisconnected` (one line) when the
    device is not there or went away, :class:`EndOfStream` when a finite source ended.
    Messages are ``dai.ImgFrame`` or anything with its getters.
    """

    def open(self) -> None: ...

    def get(self, timeout: float) -> Any | None:
        """The next message, waiting up to ``timeout`` s; None if none came."""
        ...

    def get_all(self) -> list[Any]:
        """Every message waiting, oldest first, without waiting."""
        ...

    def calibration(self, width: int, height: int) -> DeviceCalibration: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class OakSettings:
    """What to ask of the device. exposure_us: manual exposure (µs), None for auto;
    iso: with it (100–1600), None for :data:`DEFAULT_ISO`. device: an OAK's id, name or
    IP address, empty for the first one found."""

    socket: str = "CAM_A"
    width: int = 1280
    height: int = 800
    fps: float = 120.0
    mono: bool = False
    exposure_us: int | None = None
    iso: int | None = None
    device: str = ""


def _queue_get(queue, timeout: float, closed: type[CameraError], what: str):
    dai = load_depthai()
    try:
        return queue.get(timeout=datetime.timedelta(seconds=max(0.0, timeout)))
    except (dai.MessageQueue.QueueException, RuntimeError) as e:
        raise closed(f"depthai: {what}: {_one_line(e)}") from None


def _queue_all(queue, closed: type[CameraError], what: str) -> list:
    dai = load_depthai()
    try:
        return list(queue.tryGetAll())
    except (dai.MessageQueue.QueueException, RuntimeError) as e:
        raise closed(f"depthai: {what}: {_one_line(e)}") from None


def calibration_from(handler, socket: str, width: int, height: int) -> DeviceCalibration:
    """The calibration of ``socket`` at ``width`` × ``height`` from a
    ``dai.CalibrationHandler``: DepthAI scales the intrinsics from the calibrated size.
    CameraError when the device has none for that socket, or when the size's aspect ratio
    is not the calibrated one (which crop the camera's output then takes of the sensor
    depends on its modes: not known without the device, so not guessed)."""
    dai = load_depthai()
    sock = getattr(dai.CameraBoardSocket, socket)
    try:
        _, cw, ch = handler.getDefaultIntrinsics(sock)
    except RuntimeError:
        raise CameraError(
            f"depthai: the device has no calibration for {socket}: set camera.calibration"
        ) from None
    if width * ch != height * cw:
        raise CameraError(
            f"depthai: {width}×{height} is not the aspect ratio of {socket}'s calibration "
            f"({cw}×{ch}): ask for a size of that ratio, or set camera.calibration"
        )
    try:
        K = np.array(handler.getCameraIntrinsics(sock, width, height), dtype=np.float64)
        D = np.array(handler.getDistortionCoefficients(sock), dtype=np.float64)
        model = handler.getDistortionModel(sock).name
    except RuntimeError:
        raise CameraError(
            f"depthai: the device has no calibration for {socket}: set camera.calibration"
        ) from None
    return DeviceCalibration(K=K, D=D, model=model)


class _Oak:
    """The seam on a real OAK: one device, one Camera node, one output queue."""

    def __init__(self, s: OakSettings) -> None:
        self.s = s
        self._device = None
        self._pipeline = None
        self._queue = None

    def _connect(self) -> None:
        if self._device is not None and not self._device.isClosed():
            return
        dai = load_depthai()
        try:
            self._device = dai.Device(self.s.device) if self.s.device else dai.Device()
        except RuntimeError as e:
            ms = os.environ.get("DEPTHAI_SEARCH_TIMEOUT")
            who = f"OAK {self.s.device!r}" if self.s.device else "OAK device"
            raise CameraDisconnected(
                f"depthai: no {who} found ({_one_line(e)}; searched {ms} ms)"
            ) from None
        # The daemon reconnects (with backoff, rebuilding the pipeline): not DepthAI.
        self._device.setMaxReconnectionAttempts(0)

    def open(self) -> None:
        self._connect()
        dai = load_depthai()
        s = self.s
        try:
            p = dai.Pipeline(self._device)
            cam = p.create(dai.node.Camera).build(getattr(dai.CameraBoardSocket, s.socket))
            if s.exposure_us is not None:
                cam.initialControl.setManualExposure(s.exposure_us, s.iso or DEFAULT_ISO)
            kind = dai.ImgFrame.Type.GRAY8 if s.mono else dai.ImgFrame.Type.BGR888i
            # Raw (distorted) frames: the calibration's distortion is applied by the tracker.
            out = cam.requestOutput((s.width, s.height), kind, fps=s.fps, enableUndistortion=False)
            self._queue = out.createOutputQueue(maxSize=QUEUE_SIZE, blocking=False)
            p.start()
        except RuntimeError as e:
            self.close()
            raise CameraDisconnected(f"depthai: {s.socket}: {_one_line(e)}") from None
        self._pipeline = p

    def get(self, timeout: float):
        if self._queue is None:
            raise CameraDisconnected("depthai: not open")
        return _queue_get(self._queue, timeout, CameraDisconnected, "device lost")

    def get_all(self) -> list:
        if self._queue is None:
            raise CameraDisconnected("depthai: not open")
        return _queue_all(self._queue, CameraDisconnected, "device lost")

    def calibration(self, width: int, height: int) -> DeviceCalibration:
        self._connect()
        try:
            handler = self._device.readCalibration()
        except RuntimeError as e:
            raise CameraError(f"depthai: cannot read the calibration: {_one_line(e)}") from None
        return calibration_from(handler, self.s.socket, width, height)

    def close(self) -> None:
        p, d = self._pipeline, self._device
        self._pipeline = self._queue = self._device = None
        for step in (getattr(p, "stop", None), getattr(d, "close", None)):
            try:
                if step is not None:
                    step()
            except RuntimeError:
                pass  # a device that is gone closes as it can


class ReplayVideoSource:
    """The seam on a video file through DepthAI's host-only ``ReplayVideo`` node (no
    device): what an OAK recorded with ``RecordVideo``, or any mp4. Its end is
    :class:`EndOfStream` once every frame was read (``loop``: it starts again).
    ``calibration`` is that of ``handler`` (a ``dai.CalibrationHandler``), if given.

    DepthAI closes a pipeline's queues when its last node ends, dropping what they still
    hold: frames are taken off the queue as they arrive (its callback, on DepthAI's
    thread) into a buffer of :data:`QUEUE_SIZE` that outlives the pipeline.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        mono: bool = False,
        fps: float | None = None,
        loop: bool = False,
        socket: str = "CAM_A",
        handler=None,
    ) -> None:
        self.path, self.mono, self.fps, self.loop = str(path), mono, fps, loop
        self.socket, self.handler = socket, handler
        self._pipeline = None
        self._cond = threading.Condition()
        self._buf: deque = deque(maxlen=QUEUE_SIZE)  # the oldest goes, as in DepthAI's queue

    def open(self) -> None:
        self.close()
        if not os.path.isfile(self.path):
            raise CameraDisconnected(f"depthai: {self.path}: no such file")
        dai = load_depthai()
        p = dai.Pipeline(createImplicitDevice=False)
        r = p.create(dai.node.ReplayVideo)
        r.setReplayVideoFile(self.path)
        r.setOutFrameType(dai.ImgFrame.Type.GRAY8 if self.mono else dai.ImgFrame.Type.BGR888i)
        r.setLoop(self.loop)
        if self.fps:
            r.setFps(self.fps)
        queue = r.out.createOutputQueue(maxSize=QUEUE_SIZE, blocking=False)
        with self._cond:
            self._buf.clear()
        queue.addCallback(self._arrived)
        p.start()
        self._pipeline = p

    def _arrived(self, *args) -> None:
        with self._cond:
            self._buf.append(args[-1])  # (message) or (queue name, message)
            self._cond.notify_all()

    def _ended(self) -> bool:
        return self._pipeline is None or not self._pipeline.isRunning()

    def get(self, timeout: float):
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while not self._buf:
                if self._ended():
                    if self._pipeline is None:
                        raise CameraDisconnected("depthai: not open")
                    raise EndOfStream(f"depthai: {self.path}: end of file")
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                # Short waits: the end of the pipeline comes with no notification.
                self._cond.wait(min(left, 0.02))
            return self._buf.popleft()

    def get_all(self) -> list:
        with self._cond:
            out = list(self._buf)
            self._buf.clear()
        if not out and self._pipeline is None:
            raise CameraDisconnected("depthai: not open")
        return out

    def calibration(self, width: int, height: int) -> DeviceCalibration:
        if self.handler is None:
            raise CameraError(f"depthai: {self.path}: no calibration given")
        return calibration_from(self.handler, self.socket, width, height)

    def close(self) -> None:
        p, self._pipeline = self._pipeline, None
        if p is not None:
            p.stop()


# ---------------------------------------------------------------------------- the rest


def image_of(msg) -> NDArray[np.uint8]:
    """The (H, W) grey or (H, W, 3) BGR uint8 image of an ImgFrame."""
    kind = msg.getType().name
    if kind in ("GRAY8", "RAW8", "BGR888i"):
        # getFrame copies once, into the right shape; getCvFrame would copy again.
        return msg.getFrame()
    return msg.getCvFrame()  # NV12, planar, RGB: converted to BGR by DepthAI


def frame_of(msg, seq: int, middle) -> Frame:
    """A :class:`Frame` of an ImgFrame: mid-exposure (``middle``, DepthAI's
    ``CameraExposureOffset.MIDDLE``) host time as ``t_ns``, the device's as
    ``t_source_ns``."""
    return Frame(
        seq=seq,
        t_ns=timedelta_ns(msg.getTimestamp(middle)),
        image=image_of(msg),
        t_source_ns=timedelta_ns(msg.getTimestampDevice(middle)),
        time_source=TIME_MID_EXPOSURE,
    )


def plumb_bob_fit(
    K: NDArray[np.float64], D: NDArray[np.float64], width: int, height: int
) -> tuple[NDArray[np.float64], float]:
    """The plumb-bob coefficients (k1, k2, p1, p2, k3) closest to distortion ``D``
    (OpenCV's rational/thin-prism/tilted order, up to 14) over a ``width`` × ``height``
    image, and the fit's largest error (px). Exact (error 0) when D has no terms past k3.

    Distortion is linear in the five coefficients at fixed undistorted points, so this is
    one least-squares solve over a grid of the image's own rays.
    """
    D = np.asarray(D, dtype=np.float64).ravel()
    if D.size <= 5 or not np.any(D[5:]):
        d5 = np.zeros(5)
        d5[: min(5, D.size)] = D[:5]
        return d5, 0.0
    u, v = np.meshgrid(np.linspace(0, width - 1, 33), np.linspace(0, height - 1, 25))
    px = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    xn = cv2.undistortPoints(px, K, D, criteria=crit).reshape(-1, 2)
    pts = np.hstack([xn, np.ones((len(xn), 1))])
    target, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
    target = target.reshape(-1, 2)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    # Rows: distorted x and y minus the undistorted ones, against (k1, k2, p1, p2, k3).
    ax = np.stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3], axis=1) * fx
    ay = np.stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3], axis=1) * fy
    bx = target[:, 0] - (fx * x + cx)
    by = target[:, 1] - (fy * y + cy)
    d5, *_ = np.linalg.lstsq(np.vstack([ax, ay]), np.concatenate([bx, by]), rcond=None)
    err = np.hypot(ax @ d5 - bx, ay @ d5 - by)
    return d5, float(err.max())


def camera_model_of(
    cal: DeviceCalibration, width: int, height: int, name: str = "oak"
) -> CameraModel:
    """The :class:`CameraModel` of a device calibration at ``width`` × ``height``;
    CameraError (one line) when the tracker's plumb-bob model cannot hold it."""
    if cal.model != "Perspective":
        raise CameraError(
            f"depthai: the device's {cal.model} lens model is not plumb_bob: calibrate the "
            "camera (tracker calibrate intrinsics) and set camera.calibration"
        )
    d5, err = plumb_bob_fit(cal.K, cal.D, width, height)
    if err > MAX_FIT_ERROR_PX:
        raise CameraError(
            f"depthai: the device's rational lens model differs from plumb_bob by up to "
            f"{err:.2f} px: calibrate the camera (tracker calibrate intrinsics) and set "
            "camera.calibration"
        )
    K = np.array(cal.K, dtype=np.float64)
    K[0, 1] = 0.0  # DepthAI stores no skew; a rounding one would be refused
    try:
        return CameraModel(K=K, D=d5, width=width, height=height, name=name)
    except ValueError as e:
        raise CameraError(f"depthai: the device's calibration: {e}") from None


class DepthAICamera:
    """Camera protocol over an :class:`OakSource` (by default a real OAK: :class:`_Oak`).

    Not thread-safe: one thread reads it (the daemon's capture thread).
    """

    def __init__(self, settings: OakSettings | None = None, source: OakSource | None = None):
        self.settings = settings or OakSettings()
        self.source: OakSource = source if source is not None else _Oak(self.settings)
        self._health = CameraHealth()
        self._open = False
        self._seq_offset = 0  # added to the device's numbers: they restart at a reconnect
        self._last_device_seq: int | None = None  # newest seen (delivered or skipped)
        self._next_seq = 0  # the smallest seq a frame of the next session may have
        self._middle = None

    def camera_model(self, name: str = "oak") -> CameraModel:
        """The intrinsics and distortion from the device's calibration at the configured
        size (connects to the device if needed, and stays connected for ``open``)."""
        s = self.settings
        try:
            cal = self.source.calibration(s.width, s.height)
        except CameraError as e:
            self._health.last_error = str(e)
            raise
        return camera_model_of(cal, s.width, s.height, name)

    def open(self) -> None:
        """Start the stream; CameraDisconnected (one line naming the driver) if it cannot.
        A device that :meth:`camera_model` connected to is used as it is (no second boot)."""
        if self._open:
            self.close()
        if self._middle is None:
            self._middle = load_depthai().CameraExposureOffset.MIDDLE
        try:
            self.source.open()
        except CameraError as e:
            self._health.connected = False
            self._health.last_error = str(e)
            raise
        if self._health.delivered or self._health.last_error:
            self._health.reconnects += 1
        self._seq_offset, self._last_device_seq = self._next_seq, None
        self._open = True
        self._health.connected = True

    def _lost(self, e: CameraError) -> None:
        self._open = False
        self._health.connected = False
        self._health.last_error = str(e)

    def _see(self, msg) -> int:
        """Account for one message (in order): its frame seq; a gap is dropped frames."""
        dev = int(msg.getSequenceNum())
        last = self._last_device_seq
        if last is not None and dev > last + 1:
            self._health.dropped += dev - last - 1
        elif last is not None and dev <= last:  # the source started again (a looped file)
            self._seq_offset = self._next_seq - dev
        self._last_device_seq = dev
        seq = self._seq_offset + dev
        self._next_seq = max(self._next_seq, seq + 1)
        return seq

    def _deliver(self, msg, seq: int) -> Frame:
        self._health.delivered += 1
        return frame_of(msg, seq, self._middle)

    def _call(self, fn, *args):
        if not self._open:
            raise CameraDisconnected("depthai: camera not open")
        try:
            return fn(*args)
        except CameraError as e:
            self._lost(e)
            raise

    def read_next(self, timeout: float) -> Frame | None:
        msg = self._call(self.source.get, timeout)
        return None if msg is None else self._deliver(msg, self._see(msg))

    def read_latest(self, timeout: float) -> Frame | None:
        msgs = self._call(self.source.get_all)
        if not msgs:
            msg = self._call(self.source.get, timeout)
            if msg is None:
                return None
            msgs = [msg, *self._call(self.source.get_all)]
        seqs = [self._see(m) for m in msgs]
        self._health.skipped += len(msgs) - 1  # never converted: no cost for them
        return self._deliver(msgs[-1], seqs[-1])

    def close(self) -> None:
        self._open = False
        self._health.connected = False
        with contextlib.suppress(CameraError):  # a source gone closes as it can
            self.source.close()

    def health(self) -> CameraHealth:
        return self._health

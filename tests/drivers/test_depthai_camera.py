"""The DepthAI driver: the device boundary faked, the host-only ReplayVideo path real.

No OAK exists here: everything behind :class:`drivers.depthai_camera.OakSource` is
driven by :class:`FakeOak`; DepthAI itself runs where it can without a device (a
``ReplayVideo`` pipeline, a ``CalibrationHandler``, the device search that finds none).
"""

from __future__ import annotations

import datetime
import itertools
import os
import time
from collections import deque
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

os.environ.setdefault("DEPTHAI_SEARCH_TIMEOUT", "500")  # never DepthAI's 10 s here
dai = pytest.importorskip("depthai")

from drivers.depthai_camera import (  # noqa: E402
    DepthAICamera,
    DeviceCalibration,
    OakSettings,
    ReplayVideoSource,
    camera_model_of,
    image_of,
    plumb_bob_fit,
    timedelta_ns,
)
from drivers.protocols import Camera, CameraDisconnected, CameraError, EndOfStream  # noqa: E402
from tracker.camera import CameraModel  # noqa: E402

MIDDLE = dai.CameraExposureOffset.MIDDLE


class FakeImgFrame:
    """An ImgFrame's getters: exposure from ``t_start_us`` for ``exposure_us`` (host
    clock), the device clock ``device_offset_us`` behind."""

    def __init__(self, seq, t_start_us, image, exposure_us=1000, device_offset_us=-5_000_000):
        self.seq, self.t0, self.exp, self.off = seq, t_start_us, exposure_us, device_offset_us
        self.image = image
        self.converted = 0

    def _at(self, offset) -> int:
        return self.t0 + {0: 0, 1: self.exp // 2, 2: self.exp}[int(offset)]

    def getSequenceNum(self):
        return self.seq

    def getTimestamp(self, offset=dai.CameraExposureOffset.END):
        return datetime.timedelta(microseconds=self._at(offset))

    def getTimestampDevice(self, offset=dai.CameraExposureOffset.END):
        return datetime.timedelta(microseconds=self._at(offset) + self.off)

    def getType(self):
        return SimpleNamespace(name="GRAY8" if self.image.ndim == 2 else "BGR888i")

    def getFrame(self):
        self.converted += 1
        return self.image.copy()

    def getCvFrame(self):
        raise AssertionError("GRAY8/BGR888i never go through getCvFrame")


class FakeOak:
    """The seam, scripted: the test puts messages in, drops the device, counts calls."""

    def __init__(self, calibration: DeviceCalibration | None = None) -> None:
        self.waiting: deque = deque()
        self.opened = self.closed = 0
        self.fail_open: str | None = None
        self.gone = False
        self.cal = calibration
        self.asked: list[tuple[int, int]] = []

    def put(self, *msgs) -> None:
        self.waiting.extend(msgs)

    def open(self) -> None:
        if self.fail_open:
            raise CameraDisconnected(self.fail_open)
        self.opened += 1
        self.gone = False

    def _check(self) -> None:
        if self.gone:
            raise CameraDisconnected("depthai: device lost: X_LINK_ERROR")

    def get(self, timeout):
        self._check()
        return self.waiting.popleft() if self.waiting else None

    def get_all(self):
        self._check()
        out = []
        while self.waiting:  # popleft, not list() + clear(): a put between those is lost
            out.append(self.waiting.popleft())
        return out

    def calibration(self, width, height):
        self.asked.append((width, height))
        if self.cal is None:
            raise CameraError("depthai: the device has no calibration for CAM_A")
        return self.cal

    def close(self) -> None:
        self.closed += 1


def grey(v: int) -> np.ndarray:
    return np.full((4, 6), v, np.uint8)


def test_timestamps_are_mid_exposure_on_the_monotonic_clock_in_ns():
    oak = FakeOak()
    cam = DepthAICamera(OakSettings(), source=oak)
    assert isinstance(cam, Camera)
    cam.open()
    oak.put(FakeImgFrame(7, 1_234_567_000, grey(1), exposure_us=2001, device_offset_us=-1000))
    f = cam.read_next(0.1)
    # Mid-exposure (start + 1000 µs, DepthAI rounds to µs), as int ns of the same clock.
    assert f.t_ns == (1_234_567_000 + 1000) * 1000 and isinstance(f.t_ns, int)
    assert f.t_source_ns == (1_234_567_000 + 1000 - 1000) * 1000
    assert f.time_source == "device_mid_exposure"
    assert f.seq == 7 and f.image.shape == (4, 6) and f.image.dtype == np.uint8
    assert timedelta_ns(datetime.timedelta(days=1, microseconds=3)) == 86_400 * 10**9 + 3000


def test_read_latest_under_a_slow_consumer_takes_the_newest_and_converts_only_it():
    oak = FakeOak()
    cam = DepthAICamera(OakSettings(), source=oak)
    cam.open()
    msgs = [FakeImgFrame(i, 1_000_000 + 8333 * i, grey(i)) for i in range(5)]
    oak.put(*msgs)  # the consumer was away for five frames
    f = cam.read_latest(0.1)
    assert f.seq == 4 and f.image[0, 0] == 4
    assert [m.converted for m in msgs] == [0, 0, 0, 0, 1]  # the skipped ones cost nothing
    h = cam.health()
    assert (h.delivered, h.skipped, h.dropped) == (1, 4, 0)
    assert cam.read_latest(0.0) is None  # nothing new: no frame twice
    # In order, read_next gives every frame; a gap in the device's numbers is a drop.
    oak.put(FakeImgFrame(5, 2, grey(5)), FakeImgFrame(8, 3, grey(8)))
    assert [cam.read_next(0.1).seq for _ in range(2)] == [5, 8]
    assert cam.health().dropped == 2 and cam.health().skipped == 4


def test_a_device_drop_disconnects_and_a_reopen_continues_the_sequence():
    oak = FakeOak()
    cam = DepthAICamera(OakSettings(), source=oak)
    cam.open()
    oak.put(FakeImgFrame(0, 10, grey(0)), FakeImgFrame(1, 20, grey(1)))
    assert cam.read_next(0.1).seq == 0 and cam.read_next(0.1).seq == 1
    oak.gone = True
    with pytest.raises(CameraDisconnected, match="device lost"):
        cam.read_latest(0.1)
    h = cam.health()
    assert not h.connected and "device lost" in h.last_error
    with pytest.raises(CameraDisconnected, match="not open"):
        cam.read_next(0.1)
    # The daemon closes and reopens with backoff: the first reopen fails, the second works.
    cam.close()
    oak.fail_open = "depthai: no OAK device found (No available devices; searched 500 ms)"
    with pytest.raises(CameraDisconnected, match="no OAK device"):
        cam.open()
    oak.fail_open = None
    cam.open()
    assert cam.health().connected and cam.health().reconnects >= 1 and oak.opened == 2
    # The rebooted device counts from 0 again; the frames keep increasing, with no drop.
    oak.put(FakeImgFrame(0, 30, grey(2)), FakeImgFrame(1, 40, grey(3)))
    assert [cam.read_next(0.1).seq for _ in range(2)] == [2, 3]
    assert cam.health().dropped == 0


def test_the_daemons_reconnect_loop_over_the_fake(monkeypatch):
    """The service's capture loop (close, backoff, open) brings the camera back."""
    import threading

    from tracker.app import service
    from tracker.app.slot import LatestSlot

    oak = FakeOak()
    cam = DepthAICamera(OakSettings(), source=oak)
    cam.open()
    d = service.Daemon.__new__(service.Daemon)  # only what _capture uses
    d.camera, d._stop, d._slot = cam, threading.Event(), LatestSlot()
    d.stats, d.cfg = (
        service.Stats(),
        SimpleNamespace(camera=SimpleNamespace(name="oak", driver="depthai")),
    )
    d._reopen_fails = d._camera_drops = SimpleNamespace(add=lambda *a, **k: None)
    monkeypatch.setattr(service, "BACKOFF_S", (0.01, 0.02))
    t = threading.Thread(target=d._capture, daemon=True)
    oak.put(FakeImgFrame(0, 1, grey(0)))
    t.start()
    assert d._slot.take(2.0).seq == 0
    oak.gone = True  # the device drops; it comes back at the next open()
    deadline = time.monotonic() + 2.0
    while oak.opened < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    oak.put(FakeImgFrame(0, 2, grey(1)))
    f = d._slot.take(2.0)
    d._stop.set()
    t.join(2.0)
    assert oak.opened == 2 and f is not None and f.seq == 1
    assert cam.health().reconnects == 1 and oak.closed >= 1


def test_images_of_each_type():
    bgr = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    m = FakeImgFrame(0, 0, bgr)
    out = image_of(m)
    assert out.shape == (2, 3, 3) and np.array_equal(out, bgr) and m.converted == 1
    nv12 = SimpleNamespace(getType=lambda: SimpleNamespace(name="NV12"), getCvFrame=lambda: bgr)
    assert image_of(nv12) is bgr  # other types: DepthAI's conversion to BGR


# ---------------------------------------------------------------------------- calibration


def handler(K, w, h, D=(-0.1, 0.02, 0.001, -0.001, 0.0), socket="CAM_B"):
    """A real dai.CalibrationHandler, as a device would have it (no device needed)."""
    cal = dai.CalibrationHandler()
    sock = getattr(dai.CameraBoardSocket, socket)
    cal.setCameraIntrinsics(sock, [list(r) for r in K], w, h)
    cal.setDistortionCoefficients(sock, list(D) + [0.0] * (14 - len(D)))
    return cal


K800 = [[800.0, 0.0, 639.5], [0.0, 800.0, 399.5], [0.0, 0.0, 1.0]]


def test_the_device_calibration_is_the_model_at_the_requested_size(tmp_path):
    src = ReplayVideoSource(tmp_path / "x.mp4", socket="CAM_B", handler=handler(K800, 1280, 800))
    cam = DepthAICamera(OakSettings(socket="CAM_B", width=640, height=400), source=src)
    m = cam.camera_model(name="oak")
    assert isinstance(m, CameraModel) and (m.width, m.height, m.name) == (640, 400, "oak")
    # DepthAI's scaling: focal lengths and principal point halve with the size.
    assert np.allclose(m.K, [[400, 0, 319.75], [0, 400, 199.75], [0, 0, 1]])
    assert np.allclose(m.D, [-0.1, 0.02, 0.001, -0.001, 0.0], atol=1e-7)
    full = DepthAICamera(OakSettings(socket="CAM_B"), source=src).camera_model()
    assert (full.width, full.height) == (1280, 800) and np.allclose(full.K, K800)


def test_a_size_of_another_aspect_or_a_socket_without_calibration_is_refused(tmp_path):
    src = ReplayVideoSource(tmp_path / "x.mp4", socket="CAM_B", handler=handler(K800, 1280, 800))
    cam = DepthAICamera(OakSettings(socket="CAM_B", width=1280, height=720), source=src)
    with pytest.raises(CameraError, match=r"1280×720 is not the aspect ratio .*1280×800"):
        cam.camera_model()
    src.socket = "CAM_C"
    cam = DepthAICamera(OakSettings(socket="CAM_C", width=1280, height=800), source=src)
    with pytest.raises(CameraError, match=r"no calibration for CAM_C: set camera\.calibration"):
        cam.camera_model()
    oak = FakeOak(None)
    with pytest.raises(CameraError, match="no calibration"):
        DepthAICamera(OakSettings(width=640, height=400), source=oak).camera_model()
    assert oak.asked == [(640, 400)]


def _rational(D, w=1280, h=800):
    return DeviceCalibration(K=np.array(K800), D=np.array(D, dtype=float), model="Perspective")


def test_a_rational_calibration_is_fitted_to_plumb_bob_or_refused():
    # k4..k6 with k1..k3 as their first-order expansion (a mild lens): plumb_bob holds it.
    mild = [-0.1, 0.02, 0.0, 0.0, 0.0, 0.001, 0.0, 0.0]
    d5, err = plumb_bob_fit(np.array(K800), np.array(mild), 1280, 800)
    assert err < 0.05 and abs(d5[0] - (-0.1 - 0.001)) < 0.01
    m = camera_model_of(_rational(mild), 1280, 800)
    px = m.normalized_to_pixels(np.array([[0.6, 0.4]]))
    ref, _ = cv2.projectPoints(np.array([[0.6, 0.4, 1.0]]), np.zeros(3), np.zeros(3),
                               np.array(K800), np.array(mild))  # fmt: skip
    assert np.abs(px - ref.reshape(1, 2)).max() < 0.05
    strong = [-0.3, 0.1, 0.0, 0.0, 0.0, 0.5, 0.2, 0.0]
    with pytest.raises(CameraError, match=r"differs from plumb_bob by up to .* px"):
        camera_model_of(_rational(strong), 1280, 800)
    fisheye = DeviceCalibration(K=np.array(K800), D=np.zeros(4), model="Fisheye")
    with pytest.raises(CameraError, match="Fisheye lens model is not plumb_bob"):
        camera_model_of(fisheye, 1280, 800)


# ---------------------------------------------------------------------------- no device


def test_no_device_is_one_clear_line_within_seconds():
    cam = DepthAICamera(OakSettings())  # the real seam: DepthAI searches, finds nothing
    t0 = time.monotonic()
    with pytest.raises(CameraDisconnected) as e:
        cam.open()
    took = time.monotonic() - t0
    msg = str(e.value)
    assert took < 5.0, took
    assert msg.startswith("depthai: no OAK device found") and "\n" not in msg, msg
    assert not cam.health().connected and cam.health().last_error == msg


# ---------------------------------------------------------------------------- ReplayVideo


@pytest.fixture(scope="module")
def rendered_mp4(tmp_path_factory):
    """Rendered frames of the mark on a smooth path, written as an mp4 (mp4v), with the
    ground truth of each frame."""
    from tracker.sim import render as rd
    from tracker.sim import trajectory as tj

    cam = CameraModel.ideal(500.0, 320, 240)
    Ts = tj.smooth_random(24, 30.0, seed=3, depth=(0.3, 0.4), lateral=0.05,
                          max_tilt=np.radians(30))  # fmt: skip
    path = tmp_path_factory.mktemp("oak") / "oak.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (320, 240))
    assert w.isOpened()
    for T in Ts:
        w.write(rd.render(rd.Scene(cam, T_cam_tool=T, effects=rd.Effects(noise_sigma=1.0))))
    w.release()
    return path, cam, Ts


def test_replay_video_frames_through_the_driver_are_tracked(rendered_mp4):
    from tracker.detect import DetectorConfig
    from tracker.pipeline import Pipeline
    from tracker.sim import render as rd
    from tracker.transforms import pose_error

    path, model, truth = rendered_mp4
    cam = DepthAICamera(OakSettings(width=320, height=240), ReplayVideoSource(path, fps=60))
    frames = []
    cam.open()
    try:
        with pytest.raises(EndOfStream):
            for _ in range(200):
                before = time.monotonic_ns()
                f = cam.read_next(2.0)
                after = time.monotonic_ns()
                if f is None:
                    continue
                # Host-synced stamps on this process's monotonic clock: the replay stamps
                # a frame as it sends it, so it is at most a little before the read.
                assert before - 50_000_000 <= f.t_ns <= after, (before, f.t_ns, after)
                frames.append(f)
    finally:
        cam.close()
    # A reader that fell behind loses the oldest frames, counted as drops from the gaps.
    h = cam.health()
    assert len(frames) >= len(truth) - 4 and h.delivered == len(frames), h
    assert h.delivered + h.dropped == len(truth), h
    assert all(b.seq > a.seq and b.t_ns > a.t_ns for a, b in itertools.pairwise(frames))
    assert all(f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8 for f in frames)
    pl = Pipeline(model, rd.TOOL_TRIANGLE, DetectorConfig(edge_chroma_weight=0.3))
    errors, chosen = [], []
    for f in frames:
        res = pl.process(f.image, f.t_ns, f.seq)
        # Without a prior one view may be ambiguous: the truth is among the candidates,
        # and it is the chosen pose when there is one.
        errs = [pose_error(c, truth[f.seq]) for c in res.all_candidates]
        if errs:
            errors.append(min(errs, key=lambda e: e[0]))
        if res.T_cam_tool is not None:
            chosen.append(pose_error(res.T_cam_tool, truth[f.seq]))
    assert len(errors) >= len(frames) - 1, len(errors)
    pos, rot = np.array(errors).T
    assert np.median(pos) < 0.002 and np.median(rot) < np.radians(2.0), (pos, rot)
    assert all(e[0] < 0.005 for e in chosen), chosen


def test_replay_video_mono_gives_grey_frames_and_reopens(rendered_mp4):
    path, _, _ = rendered_mp4
    cam = DepthAICamera(OakSettings(mono=True), ReplayVideoSource(path, mono=True, fps=120))
    for _ in range(2):  # a second open starts a new pipeline
        cam.open()
        f = cam.read_next(2.0)
        assert f.image.shape == (240, 320) and f.image.dtype == np.uint8
        cam.close()
    assert cam.health().reconnects == 1 and cam.health().delivered == 2
    with pytest.raises(CameraDisconnected, match="no such file"):
        DepthAICamera(source=ReplayVideoSource(path.with_name("nope.mp4"))).open()

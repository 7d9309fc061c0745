import itertools

import cv2
import numpy as np
import pytest

from drivers.opencv_camera import OpenCVCamera
from drivers.protocols import Camera, CameraDisconnected, EndOfStream
from drivers.recording import Recording


@pytest.fixture(scope="module")
def video(small_recording, tmp_path_factory):
    rec = Recording(small_recording)
    path = tmp_path_factory.mktemp("vid") / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (320, 240))
    assert w.isOpened()
    for _, img in rec:
        w.write(img)
    w.release()
    return path, len(rec)


def test_reads_a_real_video_file_as_a_camera(video):
    path, n = video
    cam = OpenCVCamera(str(path), fps=120.0)
    assert isinstance(cam, Camera)
    cam.open()
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            f = cam.read_next(2.0)
            if f is not None:
                frames.append(f)
    cam.close()
    assert len(frames) >= n - 2  # a frame may be overwritten if the reader is slow
    assert all(f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8 for f in frames)
    assert all(b.t_ns > a.t_ns and b.seq > a.seq for a, b in itertools.pairwise(frames))
    h = cam.health()
    assert h.delivered == len(frames) and h.delivered + h.skipped == n


def test_missing_device_is_a_disconnect(tmp_path):
    cam = OpenCVCamera(str(tmp_path / "nope.avi"))
    with pytest.raises(CameraDisconnected):
        cam.open()


def test_a_video_without_frames_fails_at_open(tmp_path):
    path = tmp_path / "empty.avi"
    cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48)).release()
    cam = OpenCVCamera(str(path))
    with pytest.raises(CameraDisconnected, match=r"empty\.avi: opened, but gave no frame"):
        cam.open()
    assert cam.health().last_error.endswith("gave no frame") and not cam.health().connected


@pytest.mark.parametrize(
    ("device", "why"),
    [("NOPE", "no such file"), ("/dev/video99", "no such device"), (99, "no such device")],
)
def test_a_missing_source_names_itself(tmp_path, device, why):
    device = str(tmp_path / "nope.avi") if device == "NOPE" else device
    name = device if isinstance(device, str) else f"/dev/video{device}"
    with pytest.raises(CameraDisconnected) as e:
        OpenCVCamera(device).open()
    assert str(e.value) == f"opencv: cannot open {name}: {why}"


def test_a_live_stream_that_drops_raises_disconnected_and_reopens():
    from helpers import MJPEGServer

    server = MJPEGServer(frames=15, size=(64, 48))
    cam = OpenCVCamera(server.url)
    try:
        for attempt in (1, 2):
            cam.open()
            frames = []
            # A live source is not a file: its end is a disconnect, never EndOfStream.
            with pytest.raises(CameraDisconnected, match="read failed"):
                while True:
                    f = cam.read_next(2.0)
                    assert f is not None, "the stream stalled instead of ending"
                    frames.append(f)
            assert len(frames) >= 10 and frames[0].image.shape == (48, 64, 3)
            assert server.connections == attempt
            cam.close()
        assert cam.health().reconnects == 1
    finally:
        cam.close()
        server.stop()

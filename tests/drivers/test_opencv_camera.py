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

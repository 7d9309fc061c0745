import itertools
import time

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


@pytest.fixture(scope="module")
def sequence(small_recording, tmp_path_factory):
    """The recording as an image sequence (frames/%06d.png), each frame's index
    written into its top-left pixels so that order can be checked."""
    rec = Recording(small_recording)
    d = tmp_path_factory.mktemp("seq")
    for k, (_, img) in enumerate(rec):
        img = img.copy()
        img[:4, :4] = k
        cv2.imwrite(str(d / f"{k:06d}.png"), img)
    return str(d / "%06d.png"), len(rec)


def test_an_image_sequence_comes_in_order_with_its_read_times_and_ends(sequence):
    pattern, n = sequence
    cam = OpenCVCamera(pattern, fps=200.0)
    cam.open()
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            f = cam.read_next(2.0)
            if f is not None:
                frames.append(f)
    cam.close()
    index = [int(f.image[0, 0, 0]) for f in frames]
    assert index == sorted(index) and len(frames) >= n - 2
    # A file has no capture clock: every frame says it was timed when read.
    assert {f.time_source for f in frames} == {"read"}
    assert all(f.t_source_ns is None for f in frames)
    assert all(b.t_ns > a.t_ns for a, b in itertools.pairwise(frames))
    assert cam.health().interval_ms is None  # no device stamps, no interval


def test_a_slow_reader_gets_the_newest_frame_and_the_skipped_are_counted(sequence):
    pattern, n = sequence
    cam = OpenCVCamera(pattern, fps=100.0)  # a frame every 10 ms
    cam.open()
    got = []
    try:
        with pytest.raises(EndOfStream):
            while True:
                f = cam.read_latest(2.0)
                if f is not None:
                    got.append(int(f.image[0, 0, 0]))
                    time.sleep(0.035)  # the reader takes 3.5 frame periods
    finally:
        cam.close()
    h = cam.health()
    assert len(got) < n // 2 and got == sorted(got) and len(set(got)) == len(got)
    assert h.delivered == len(got) and h.delivered + h.skipped == n
    assert max(b - a for a, b in itertools.pairwise(got)) >= 3  # jumped to the newest


def test_settings_a_live_source_did_not_take_are_read_back_and_warned(caplog):
    from helpers import MJPEGServer

    server = MJPEGServer(frames=40, size=(64, 48))
    cam = OpenCVCamera(server.url, width=640, height=480)
    try:
        with caplog.at_level("WARNING", logger="drivers.opencv_camera"):
            cam.open()
    finally:
        cam.close()
        server.stop()
    assert cam.settings["width"] == (640, 64) and cam.settings["height"] == (480, 48)
    warned = [r for r in caplog.records if r.getMessage() == "camera changed the settings asked"]
    assert len(warned) == 1
    assert warned[0].fields["width"] == "640 → 64" and warned[0].fields["height"] == "480 → 48"


def test_a_file_plays_in_its_own_size_without_a_warning(video, caplog):
    path, _ = video
    cam = OpenCVCamera(str(path), width=640, height=480, fps=120.0)
    with caplog.at_level("WARNING", logger="drivers.opencv_camera"):
        cam.open()
    cam.close()
    assert cam.settings["width"] == (640, 320)  # read back all the same
    assert not [r for r in caplog.records if r.name == "drivers.opencv_camera"]

"""A compressed stream through the real OpenCV driver: the demo scene written as an MJPG
video file (what a USB webcam sends), read back frame by frame, detected as well as the
lossless frames."""

from dataclasses import replace

import cv2
import numpy as np

from drivers.opencv_camera import OpenCVCamera
from drivers.protocols import EndOfStream
from tracker.detect import DetectorConfig, TriangleDetector
from tracker.detect.config import COMPRESSED_CHROMA_WEIGHT, RAW_CHROMA_WEIGHT
from tracker.sim import scenes

FRAMES = 40


def _vertices(images, camera, weight):
    det = TriangleDetector(DetectorConfig(edge_chroma_weight=weight), camera=camera)
    return [None if (d := det.detect(img)) is None else d.vertices for img in images]


def test_an_mjpg_video_file_is_detected_like_the_lossless_frames(tmp_path):
    opt = replace(scenes.PRESETS["demo"], frames=FRAMES)
    cam = scenes.demo_camera(opt.width, opt.height, opt.distortion)
    images = [f[0] for f in scenes.frames(opt, cam, scenes.demo_rig(opt.seed))]
    path = tmp_path / "demo.avi"
    out = cv2.VideoWriter(
        str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"MJPG"), opt.fps, (opt.width, opt.height)
    )
    for img in images:
        out.write(img)
    out.release()
    # FFmpeg's default MJPG quality: about JPEG 80 in size, 30–50 kB a frame here.
    assert 15_000 < path.stat().st_size / FRAMES < 80_000

    camera = OpenCVCamera(str(path), fps=opt.fps)
    camera.open()
    got = {}
    try:
        while (f := camera.read_next(2.0)) is not None:
            got[f.seq] = f.image
    except EndOfStream:
        pass
    finally:
        camera.close()
    # The driver keeps the newest frame: on a loaded machine this loop may miss a few.
    seqs = sorted(got)
    assert set(seqs) <= set(range(FRAMES)) and len(seqs) >= 0.9 * FRAMES
    decoded = [got[i] for i in seqs]
    assert max(np.abs(got[i].astype(int) - images[i]).max() for i in seqs) > 5

    # What the daemon runs on each: the raw and the compressed stream's chroma weight
    # (tracker.app.config.compressed_stream).
    lossless = [_vertices(images, cam, RAW_CHROMA_WEIGHT)[i] for i in seqs]
    mjpg = _vertices(decoded, cam, COMPRESSED_CHROMA_WEIGHT)
    assert all(v is not None for v in lossless)
    assert sum(v is not None for v in mjpg) >= 0.98 * len(seqs)
    err = np.concatenate(
        [
            np.linalg.norm(a - b, axis=1)
            for a, b in zip(mjpg, lossless, strict=True)
            if a is not None
        ]
    )
    assert np.sqrt(np.mean(err**2)) <= 0.15

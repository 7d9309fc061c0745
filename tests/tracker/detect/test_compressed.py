"""The detector on frames the way real cameras deliver them: JPEG-compressed (4:2:0, as
MJPG webcams), noisy, over a photo-like background — against the exact projections."""

import numpy as np
import pytest

from tracker.detect import DetectorConfig, TriangleDetector
from tracker.detect.config import COMPRESSED_CHROMA_WEIGHT, RAW_CHROMA_WEIGHT
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera

CAM = demo_camera()
N = 40


@pytest.fixture(scope="module")
def sequence():
    T = tj.smooth_random(N, 60.0, seed=3, depth=(0.4, 0.8), lateral=0.12, max_tilt=np.radians(50))
    bg = rd.photo_like(CAM.width, CAM.height, seed=8)
    geometry = [rd.render(rd.Scene(CAM, T_cam_tool=Ti, background=bg), quantize=False) for Ti in T]
    truth = [rd.project_points(CAM, Ti, rd.TOOL_TRIANGLE) for Ti in T]
    return geometry, truth


def _run(sequence, weight=COMPRESSED_CHROMA_WEIGHT, **effects):
    geometry, truth = sequence
    det = TriangleDetector(DetectorConfig(edge_chroma_weight=weight), camera=CAM)
    errors, lost = [], 0
    for i, (g, t) in enumerate(zip(geometry, truth, strict=True)):
        d = det.detect(rd.degrade(g, rd.Effects(seed=i, **effects)))
        if d is None:
            lost += 1
            continue
        e = [np.roll(d.vertices, -r, axis=0) - t for r in range(3)]
        errors.append(min(e, key=lambda x: np.abs(x).max()))
    err = np.linalg.norm(np.concatenate(errors), axis=1)
    return lost, float(np.sqrt(np.mean(err**2))), float(err.max())


@pytest.mark.parametrize("quality,rms", [(95, 0.06), (80, 0.10)], ids=["jpeg95", "jpeg80"])
def test_jpeg_frames_are_found_and_accurate(sequence, quality, rms):
    lost, got, worst = _run(sequence, noise_sigma=3.0, jpeg_quality=quality)
    assert lost == 0
    assert got <= rms and worst < 0.5


def test_each_stream_has_its_chroma_weight(sequence):
    # Raw frames: chroma is sharp and carries most of the contrast; JPEG: it is not.
    _, raw_raw, _ = _run(sequence, RAW_CHROMA_WEIGHT, noise_sigma=2.0)
    _, raw_jpeg_weight, _ = _run(sequence, COMPRESSED_CHROMA_WEIGHT, noise_sigma=2.0)
    _, jpeg_raw_weight, _ = _run(sequence, RAW_CHROMA_WEIGHT, noise_sigma=2.0, jpeg_quality=80)
    _, jpeg_jpeg, _ = _run(sequence, COMPRESSED_CHROMA_WEIGHT, noise_sigma=2.0, jpeg_quality=80)
    assert raw_raw <= 0.04 and raw_raw < raw_jpeg_weight
    assert jpeg_jpeg < 0.7 * jpeg_raw_weight


def test_a_lost_frame_says_why():
    det = TriangleDetector(camera=CAM)
    assert det.detect(np.zeros((CAM.height, CAM.width, 3), np.uint8)) is None
    assert det.last_reason == "no_blob"
    img = rd.render(
        rd.Scene(
            CAM,
            T_cam_tool=tj.facing_pose(
                np.array([[0.0, 0.0, 0.5]]),
                np.array([0.3]),
                np.array([0.0]),
                np.array([0.4]),
                np.zeros(3),
            )[0],
            effects=rd.Effects(defocus_sigma=4.0),
        )
    )
    assert det.detect(img) is None and det.last_reason == "blurred"

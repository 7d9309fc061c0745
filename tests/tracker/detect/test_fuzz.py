"""The detector under fuzzed frames: it never raises, and whatever it returns is sane.

Bounded property tests (hypothesis): arbitrary arrays of any shape and dtype; frames
with random triangles of the mark's colour — degenerate, cut by the border, tiny, huge —
over noise; the same detector kept across frames, so tracking state is fuzzed too.
"""

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tracker.detect import TriangleDetector
from tracker.detect.reasons import Reason
from tracker.marks import MARK_BGR
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera

CAM = demo_camera(160, 120)
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _sane(det: TriangleDetector, d) -> None:
    if d is None:
        assert isinstance(det.last_reason, Reason)
        return
    assert det.last_reason is None
    assert d.vertices.shape == (3, 2) and np.isfinite(d.vertices).all()
    assert (d.vertices >= 0).all() and (d.vertices[:, 0] <= CAM.width - 1).all()
    assert (d.vertices[:, 1] <= CAM.height - 1).all()
    assert np.isfinite(d.normalized).all() and np.isfinite(d.vertex_cov).all()
    assert 0.0 <= d.score <= 1.0 and 0.0 <= d.vertex_sigma < 1.0


@FUZZ
@given(
    hnp.arrays(
        dtype=st.sampled_from([np.uint8, np.uint16, np.float32, np.float64, np.int8, bool]),
        shape=hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=40),
    )
)
def test_any_array_is_refused_or_searched_never_an_exception(a):
    det = TriangleDetector(camera=CAM)
    _sane(det, det.detect(a))


@st.composite
def frames(draw):
    """Grey noise with random triangles of the mark's colour on plates, or a rendered mark
    at a random pose; then random blur, noise, JPEG, an occluding bar."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        T = tj.facing_pose(
            np.array([[draw(st.floats(-0.1, 0.1)), draw(st.floats(-0.08, 0.08)),
                       draw(st.floats(0.15, 1.5))]]),
            np.array([draw(st.floats(0.0, 1.4))]), np.array([draw(st.floats(-3.2, 3.2))]),
            np.array([draw(st.floats(-3.2, 3.2))]), np.zeros(3),
        )[0]  # fmt: skip
        img = rd.render(rd.Scene(CAM, T_cam_tool=T))
    else:
        grey = rng.integers(60, 200, (CAM.height, CAM.width, 1), dtype=np.uint8)
        img = cv2.GaussianBlur(np.repeat(grey, 3, axis=2), (0, 0), draw(st.floats(0.5, 4.0)))
        for _ in range(draw(st.integers(0, 3))):
            c = np.array([draw(st.floats(-20, 180)), draw(st.floats(-20, 140))])
            pts = c + rng.normal(0, draw(st.floats(1, 60)), (3, 2))
            if draw(st.booleans()):
                plate = c + 1.6 * (pts - c)
                cv2.fillConvexPoly(img, np.int32(np.rint(plate * 16)), (178,) * 3, cv2.LINE_AA, 4)
            cv2.fillConvexPoly(img, np.int32(np.rint(pts * 16)), MARK_BGR, cv2.LINE_AA, 4)
    fx = rd.Effects(
        noise_sigma=draw(st.floats(0, 12)), defocus_sigma=draw(st.sampled_from([0, 0, 0.8, 2.5])),
        jpeg_quality=draw(st.sampled_from([0, 0, 90, 60, 20])), seed=int(rng.integers(1000)),
    )  # fmt: skip
    img = rd.degrade(img.astype(np.float32), fx)
    if draw(st.booleans()):
        x = draw(st.integers(0, CAM.width - 1))
        img[:, x : x + draw(st.integers(1, 40))] = draw(st.integers(0, 255))
    return img


@FUZZ
@given(st.lists(frames(), min_size=1, max_size=4), st.lists(st.integers(0, 10**12), max_size=4))
def test_fuzzed_frames_in_sequence_give_sane_detections(imgs, times):
    det = TriangleDetector(camera=CAM)
    for i, img in enumerate(imgs):
        t = times[i] if i < len(times) else None
        _sane(det, det.detect(img, t))

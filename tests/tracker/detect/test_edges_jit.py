"""The compiled edge pass (tracker.detect.edges_jit) against the NumPy one, on the same
frames: the same detections to 1e-6 px, the same covariance, the same reasons.

The kernel path is forced where numba is absent or turned off (TRACKER_JIT=0): then its
pure-Python body runs, and must agree all the same.
"""

import contextlib
from dataclasses import fields

import numpy as np
import pytest

from tracker import jit
from tracker.camera import CameraModel
from tracker.detect import DetectorConfig, TriangleDetector, edges
from tracker.detect.config import COMPRESSED_CHROMA_WEIGHT
from tracker.detect.lines import lines_from_vertices, vertices_from_lines
from tracker.detect.reasons import Reason
from tracker.detect.score import MarkScore
from tracker.sim import render as rd
from tracker.sim import trajectory as tj

LENS = CameraModel(
    K=np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]]),
    D=np.array([-0.08, 0.02, 0.0, 0.0, 0.0]),
    width=640,
    height=480,
)
PINHOLE = CameraModel.ideal(800.0, 640, 480)
BG = rd.clutter(640, 480, seed=3)
ANCHOR = rd.TOOL_TRIANGLE.mean(axis=0)
VERTEX_PX = 1e-6  # the bound; the paths agree to the last bit in practice
#: RMS residuals (and all that uses them) are within this, relative: numba's sqrt for
#: CPython's pow(x, 0.5) in the TLS residual (edges_jit's docstring).
RELATIVE = 1e-8


@pytest.fixture(scope="module", autouse=True)
def compiled():
    """The kernels compiled or loaded once for the module (nothing when numba is off)."""
    jit.warm_up()


@contextlib.contextmanager
def path(kernel: bool):
    """The kernel path (forced, compiled or not) or the NumPy one."""
    if not kernel:
        with jit.numpy_path():
            yield
        return
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(jit, "enabled", lambda: True)
        yield


def pose(spin=0.3, tilt=0.0, tilt_dir=0.0, pos=(0.0, 0.0, 0.5)):
    p = (np.array([pos]), np.array([tilt]), np.array([tilt_dir]), np.array([spin]))
    return tj.facing_pose(*p, ANCHOR)[0]


def frame(T, cam=LENS, seed=0, bg=BG, **fx):
    fx.setdefault("noise_sigma", 2.0)
    return rd.render(
        rd.Scene(cam, T_cam_tool=T, background=bg, effects=rd.Effects(seed=seed, **fx))
    )


def both(images, make_detector):
    """Each path's (detection, reason) per image, one detector per path (so tracked)."""
    from tracker.detect import edges_jit

    out, calls = {}, []
    refine = edges_jit.refine
    for kernel in (False, True):
        det = make_detector()
        with path(kernel), pytest.MonkeyPatch.context() as mp:
            mp.setattr(edges_jit, "refine", lambda *a, k=kernel: calls.append(k) or refine(*a))
            out[kernel] = [(det.detect(img), det.last_reason) for img in images]
    assert calls and all(calls)  # the kernel path ran the kernels, the NumPy path not
    return out[False], out[True]


def assert_same_detection(a, b):
    assert (a is None) == (b is None)
    if a is None:
        return
    np.testing.assert_allclose(b.vertices, a.vertices, rtol=0, atol=VERTEX_PX)
    np.testing.assert_allclose(b.vertex_cov, a.vertex_cov, rtol=RELATIVE, atol=0)
    for name in ("residuals", "vertex_sigma", "score"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=RELATIVE, atol=0)
    for name in ("lines", "normalized", "edge_width", "contrast", "label_margin"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None:
            assert y is None, name
        else:
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(b.n_points, a.n_points)
    assert (b.tracked, b.saturated) == (a.tracked, a.saturated)
    for name in ("vertices", "residuals", "n_points", "edge_width", "lines", "vertex_cov"):
        assert getattr(a, name).dtype == getattr(b, name).dtype, name


def assert_same_sequence(ref, got):
    for k, ((a, why_a), (b, why_b)) in enumerate(zip(ref, got, strict=True)):
        assert why_b is why_a, f"frame {k}"
        assert_same_detection(a, b)


def test_a_tracked_trajectory_tilted_and_noisy_is_the_same():
    T = tj.smooth_random(10, 60.0, seed=7, depth=(0.4, 0.6), lateral=0.12, max_tilt=np.radians(55))
    images = [frame(t, seed=i) for i, t in enumerate(T)]
    ref, got = both(images, lambda: TriangleDetector(camera=LENS))
    assert_same_sequence(ref, got)
    found = [d for d, _ in ref]
    assert all(d is not None for d in found) and all(d.tracked for d in found[1:])


def test_walking_off_the_border_tracks_then_fails_the_same():
    # near the right border, then partly outside it: found, then "outside"
    images = [frame(pose(pos=(x, 0.0, 0.5)), seed=i) for i, x in enumerate((0.17, 0.18, 0.19, 0.2))]
    ref, got = both(images, lambda: TriangleDetector(camera=LENS))
    assert_same_sequence(ref, got)
    assert ref[0][0] is not None and ref[-1][0] is None


@pytest.mark.parametrize(
    "effects",
    [
        dict(defocus_sigma=1.5),  # blurred, accepted: passes until it settles
        dict(defocus_sigma=3.0),  # blurred beyond use
        dict(gain=0.7, gradient=-0.5, gradient_angle=0.8),  # the light's change fitted
        dict(gain=1.6),  # clipped: saturated
        dict(occlusion=0.3, occlusion_angle=0.4),  # a corner cut off
    ],
    ids=["blurred", "too-blurred", "gradient", "overexposed", "occluded"],
)
def test_blur_light_and_occlusion_give_the_same_result(effects):
    T = pose(spin=0.7, tilt=0.5, tilt_dir=1.0)
    images = [frame(T, seed=s, **effects) for s in (1, 2)]  # acquired, then tracked
    ref, got = both(images, lambda: TriangleDetector(camera=LENS))
    assert_same_sequence(ref, got)


def test_jpeg_frames_and_specks_on_an_edge_are_the_same():
    # JPEG's blocky edges raise the residuals, so the outlier limit is 3 RMS; a speck of
    # plate colour on an edge makes outliers for it to drop.
    config = DetectorConfig(edge_chroma_weight=COMPRESSED_CHROMA_WEIGHT)
    T = tj.smooth_random(4, 60.0, seed=2, depth=(0.45, 0.5), lateral=0.05, max_tilt=0.5)
    jpeg = [frame(t, seed=i, jpeg_quality=60) for i, t in enumerate(T)]
    ref, got = both(jpeg, lambda: TriangleDetector(config, camera=LENS))
    assert_same_sequence(ref, got)
    specked = []
    for i, t in enumerate(T):
        img = frame(t, seed=10 + i)
        p, q = rd.project_points(LENS, t, rd.TOOL_TRIANGLE)[1:]
        for f in (0.35, 0.6):
            x, y = np.round(p + f * (q - p)).astype(int)
            img[y - 1 : y + 1, x - 1 : x + 1] = rd.PLATE_BGR
        specked.append(img)
    ref, got = both(specked, lambda: TriangleDetector(camera=LENS))
    assert_same_sequence(ref, got)
    assert all(d is not None for d, _ in ref)


def test_without_a_lens_grey_and_bgra_frames_are_the_same():
    T = pose(spin=1.1, tilt=0.3, tilt_dir=2.0)
    img = frame(T, cam=PINHOLE)
    bgra = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])  # BGR: not contiguous
    ref, got = both([img, img, bgra], lambda: TriangleDetector(camera=PINHOLE))
    assert_same_sequence(ref, got)
    tool = rd.ToolMark(color=(40, 40, 40), plate_color=(200, 200, 200))
    scene = rd.Scene(
        PINHOLE, T_cam_tool=T, tool=tool, background=BG, effects=rd.Effects(noise_sigma=2)
    )
    grey = rd.render(scene).mean(axis=2).astype(np.uint8)
    config = DetectorConfig(mode="grey", grey_polarity="dark")
    ref, got = both([grey, grey], lambda: TriangleDetector(config, camera=PINHOLE))
    assert_same_sequence(ref, got)
    assert ref[1][0] is not None and ref[1][0].tracked


def test_frames_without_a_mark_fail_for_the_same_reason():
    small = frame(pose(pos=(0.0, 0.0, 4.0)))
    first = frame(pose(spin=0.3, pos=(-0.08, 0.0, 0.5)), noise_sigma=0.0)
    two = frame(pose(spin=1.3, pos=(0.08, 0.02, 0.5)), bg=first)  # equally good: no guess
    blank = np.full((480, 640, 3), 128, np.uint8)
    ref, got = both([small, two, blank], lambda: TriangleDetector(camera=LENS))
    assert_same_sequence(ref, got)
    assert all(d is None for d, _ in ref)


#: One acceptance test made strict enough to refuse a clean tracked frame, and the
#: reason it gives (the kernel runs these tests, the NumPy path its _validate).
STRICT = [
    (dict(border_px=260), "outside"),
    (dict(min_side_px=150.0), "too_small"),
    (dict(min_coverage=1.01), "occluded"),
    (dict(max_edge_width_px=0.3), "blurred"),
    (dict(max_residual_px=1e-4), "edge_fit"),
    (dict(min_contrast_ratio=0.9999), "contrast"),
    (dict(plate_consistency=0.9999), "occluded"),
    (dict(max_vertex_sigma_px=1e-6), "edge_fit"),
    (dict(score_rms_px=0.01, sharp_width_px=0.1, score_width_px=0.2), None),  # the score
]


@pytest.mark.parametrize("strict, reason", STRICT, ids=[next(iter(s)) for s, _ in STRICT])
def test_each_acceptance_test_refuses_the_same_tracked_frame(strict, reason):
    from dataclasses import replace

    T = tj.smooth_random(2, 60.0, seed=4, depth=(0.45, 0.5), lateral=0.05, max_tilt=0.6)
    images = [frame(t, seed=20 + i, gain=1.3) for i, t in enumerate(T)]
    got = []
    for kernel in (False, True):
        det = TriangleDetector(camera=LENS)
        with path(kernel):
            assert det.detect(images[0]) is not None  # acquired with the defaults
            det.config = replace(det.config, **strict)
            # The tracked attempt itself (detect() would go on to an acquisition).
            r = det._refine(images[1], det._predict(None), tracked=True)
            got.append((None, r) if isinstance(r, Reason) else (r, None))
    assert_same_sequence(got[:1], got[1:])
    if reason is None:
        assert got[0][0] is not None and got[0][0].tracked and got[0][0].score < 0.5
    else:
        assert got[0][1] == reason


@pytest.mark.parametrize("lens", [False, True])
def test_one_pass_measures_the_same(lens):
    cam = LENS if lens else PINHOLE
    config = DetectorConfig()
    score = MarkScore(config)
    T = pose(spin=0.9, tilt=0.35, tilt_dir=2.0)
    img = frame(T, cam=cam, noise_sigma=1.0)
    true = rd.project_points(cam, T, rd.TOOL_TRIANGLE)
    v = [(x + 0.8 * (-1) ** i, y - 0.6) for i, (x, y) in enumerate(true.tolist())]
    args = (img, lines_from_vertices(v), v, config, score, cam.ideal_pixel_map if lens else None)
    results = []
    for kernel in (False, True):
        with path(kernel):
            results.append(edges.fit_edges(*args))
    (lines_a, fit_a), (lines_b, fit_b) = results
    np.testing.assert_allclose(lines_b, lines_a, rtol=1e-12, atol=1e-12)
    for f in fields(fit_a):
        x, y = getattr(fit_a, f.name), getattr(fit_b, f.name)
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        np.testing.assert_allclose(y, x, rtol=RELATIVE, atol=0, err_msg=f.name)
    corner = vertices_from_lines(lines_a)
    cut = img.copy()
    x, y = np.round(true[0]).astype(int)
    cut[y - 5 : y + 6, x - 5 : x + 6] = rd.PLATE_BGR  # a corner hidden by the plate
    seen = []
    for kernel in (False, True):
        with path(kernel):
            seen.append([edges.corners_ok(im, corner, fit_a, score, config) for im in (img, cut)])
    assert seen == [[True, False], [True, False]]


def test_the_kernels_sum_as_numpy_does():
    from tracker.detect import edges_jit

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 8, 9, 21, 129, 130, 300, 1000):  # numpy's pairwise blocks and splits
        x = rng.normal(size=n + 3) * 300.0
        ref = np.add.reduceat(x, [0, 3])[1]
        assert edges_jit._segment_sum(x, 3, n) == ref, n
    s = (rng.normal(size=(50, 21)) * 100).astype(np.float32)
    ref32 = s.sum(axis=1)
    got = [edges_jit._pairwise(row.astype(np.float64), 0, 21, True) for row in s]
    np.testing.assert_array_equal(np.array(got, dtype=np.float32), ref32)


def test_the_detector_calls_only_what_warm_up_compiled():
    took = jit.warm_up()
    if not jit.enabled():  # numba absent or off: nothing to compile, nothing compiled
        assert took == {}
        return
    from tracker.detect import edges_jit

    # (_refine's inner calls, e.g. the vertex covariance, are compiled into it)
    kernels = (edges_jit._refine, edges_jit._edge_pass, edges_jit._corners)
    assert [len(k.signatures) for k in kernels] == [1, 1, 1]
    T = pose(spin=0.4, tilt=0.3)
    img = frame(T)
    img.setflags(write=False)  # a camera's buffer
    TriangleDetector(camera=LENS).detect(img)
    TriangleDetector(camera=PINHOLE).detect(frame(T, cam=PINHOLE))
    grey = frame(T, cam=PINHOLE).mean(axis=2).astype(np.uint8)
    TriangleDetector(DetectorConfig(mode="grey", grey_polarity="bright")).detect(grey)
    config, score = DetectorConfig(), MarkScore(DetectorConfig())
    true = rd.project_points(LENS, T, rd.TOOL_TRIANGLE).tolist()
    result = edges.fit_edges(img, lines_from_vertices(true), true, config, score)
    assert not isinstance(result, edges.Reason)
    edges.corners_ok(img, true, result[1], score, config)
    assert [len(k.signatures) for k in kernels] == [1, 1, 1]  # no compile in the run

"""The compiled seed scan (tracker.detect.edges_jit.chains_to_lines) against the NumPy one: the same
lines and quality to the last bit on the blobs of rendered frames, and the same refusals.

Where numba is absent or turned off the kernel is its pure-Python body, which must agree
all the same (it is what the compiled kernel computes)."""

import cv2
import numpy as np
import pytest

from tracker import jit
from tracker.detect import TriangleDetector, acquire, edges_jit
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera


@pytest.fixture(scope="module", autouse=True)
def _kernels():
    jit.warm_up()


def both(blob, transpose, min_len):
    ref = acquire.chains_to_lines(blob.T if transpose else blob, min_len)
    lines = np.full((3, 3), 7.0)
    q = edges_jit.chains_to_lines(np.ascontiguousarray(blob), transpose, min_len, lines)
    return ref, (None if np.isnan(q) else (lines, q))


def blobs():
    """The candidate blobs of frames tilted up to 65°, near and far, as scan_triangle
    crops them."""
    cam = demo_camera(640, 480)
    T = tj.smooth_random(12, 60.0, seed=3, depth=(0.3, 0.9), lateral=0.15, max_tilt=1.13)
    det = TriangleDetector(camera=cam)
    score, cfg = det._score, det.config
    for i, t in enumerate(T):
        img = rd.render(rd.Scene(cam, T_cam_tool=t, effects=rd.Effects(noise_sigma=2, seed=i)))
        for x0, y0, x1, y1 in acquire.candidate_boxes(img, score, cfg):
            crop = img[max(0, y0 - 6) : y1 + 6, max(0, x0 - 6) : x1 + 6]
            mask = acquire.mark_mask(crop, score, cfg)
            _, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            yield lab == 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))


def test_the_lines_of_rendered_blobs_are_the_same_to_the_last_bit():
    n = 0
    for blob in blobs():
        for transpose in (False, True):
            for min_len in (1.0, 5.0):
                ref, got = both(blob, transpose, min_len)
                assert ref is not None and got is not None
                np.testing.assert_array_equal(got[0], ref[0])
                assert got[1] == ref[1]
                n += 1
    assert n >= 40


def test_what_the_numpy_path_refuses_the_kernel_refuses():
    blob = next(iter(blobs()))
    assert both(blob, False, 1e6) == (None, None)  # every column shorter than min_len
    thin = np.zeros((20, 20), bool)
    thin[5:15, 3:8] = True  # five columns: fewer than two chains' worth
    assert both(thin, False, 1.0) == (None, None)
    ref, got = both(thin, True, 1.0)  # ten rows: enough on the other axis
    assert ref is not None
    np.testing.assert_array_equal(got[0], ref[0])


def test_acquisition_uses_the_kernel_and_finds_the_same_vertices():
    cam = demo_camera(640, 480)
    T = tj.smooth_random(4, 60.0, seed=8, depth=(0.4, 0.6), lateral=0.1, max_tilt=0.8)
    images = [rd.render(rd.Scene(cam, T_cam_tool=t)) for t in T]
    calls = []
    kernel = edges_jit.chains_to_lines
    found = {}
    for on in (False, True):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(jit, "enabled", lambda on=on: on)
            mp.setattr(edges_jit, "chains_to_lines", lambda *a: calls.append(1) or kernel(*a))
            seeds = []
            det = TriangleDetector(camera=cam)
            for img in images:
                for box in acquire.candidate_boxes(img, det._score, det.config):
                    seeds.append(acquire.scan_triangle(img, box, det._score, det.config))
            found[on] = seeds
        assert bool(calls) == on
    assert len(found[True]) == len(found[False]) >= 4
    for a, b in zip(found[False], found[True], strict=True):
        np.testing.assert_array_equal(b, a)

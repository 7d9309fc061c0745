"""The subpixel edge pass: lines from the crossings, what it measures, the corner check."""

import numpy as np
import pytest

from tracker.camera import CameraModel
from tracker.detect import DetectorConfig
from tracker.detect.edges import EdgeFit, corners_ok, fit_edges
from tracker.detect.lines import lines_from_vertices, vertices_from_lines
from tracker.detect.reasons import Reason
from tracker.detect.score import MarkScore
from tracker.sim import render as rd
from tracker.sim import trajectory as tj

CAM = CameraModel.ideal(800.0, 640, 480)
LENS = CameraModel(K=CAM.K, D=np.array([-0.3, 0.1, 0.0, 0.0, 0.0]), width=640, height=480)
CONFIG = DetectorConfig()
SCORE = MarkScore(CONFIG)


def frame(cam=CAM, pos=(0.0, 0.0, 0.5), noise=1.0):
    p = (np.array([pos]), np.array([0.35]), np.array([2.0]), np.array([0.9]))
    T = tj.facing_pose(*p, rd.TOOL_TRIANGLE.mean(axis=0))[0]
    img = rd.render(rd.Scene(cam, T_cam_tool=T, effects=rd.Effects(noise_sigma=noise)))
    return img, rd.project_points(cam, T, rd.TOOL_TRIANGLE)


def start(true, error=(0.8, -0.6)):
    """A start triangle (three (x, y)) a fraction of a pixel off, and its lines."""
    v = [(x + error[0] * (-1) ** i, y + error[1]) for i, (x, y) in enumerate(true.tolist())]
    return lines_from_vertices(v), v


def test_lines_from_a_rough_start_are_subpixel():
    img, true = frame()
    L, v = start(true)
    lines, fit = fit_edges(img, L, v, CONFIG, SCORE)
    assert np.abs(np.array(vertices_from_lines(lines)) - true).max() < 0.05
    for a_b_c, ref in zip(lines, L, strict=True):  # oriented like the start lines
        assert a_b_c[0] * ref[0] + a_b_c[1] * ref[1] > 0.99
    assert isinstance(fit, EdgeFit)
    for name in ("n", "rms", "width", "coverage", "contrast", "level", "plate"):
        assert getattr(fit, name).shape == (3,), name
    assert fit.n.min() >= 4 and 0.7 < fit.coverage.min() <= 1.0
    assert fit.rms.max() < 0.2 and fit.width.max() < 2.0 and fit.contrast.min() > 0
    assert fit.plate.min() > 0.75 * fit.plate.max()


def test_with_a_lens_the_lines_are_in_ideal_pixels():
    img, true = frame(LENS, pos=(0.1, 0.07, 0.45))
    L, v = start(true)
    lines, _ = fit_edges(img, L, v, CONFIG, SCORE, LENS.ideal_pixel_map)
    ideal = np.array(vertices_from_lines(lines))
    assert np.abs(np.array(LENS.ideal_to_pixels(ideal.tolist())) - true).max() < 0.05


def test_no_lines_when_the_windows_leave_the_image_or_miss_the_edges():
    img, true = frame()
    L, v = start(true)
    cut = img[:, : int(true[:, 0].max()) + 2]
    assert fit_edges(cut, L, v, CONFIG, SCORE) is Reason.OUTSIDE
    far = true + np.array([150.0, 0.0])  # no mark there: no crossings, or no contrast
    assert fit_edges(img, *start(far), CONFIG, SCORE) is Reason.EDGE_MISSING


def test_edge_fit_is_frozen():
    img, true = frame()
    _, fit = fit_edges(img, *start(true), CONFIG, SCORE)
    with pytest.raises(AttributeError):
        fit.rms = fit.width


def test_a_cut_corner_is_seen():
    img, true = frame(noise=0.0)
    lines, fit = fit_edges(img, *start(true), CONFIG, SCORE)
    v = vertices_from_lines(lines)
    assert corners_ok(img, v, fit, SCORE, CONFIG)
    cut = img.copy()
    x, y = np.round(true[0]).astype(int)
    cut[y - 5 : y + 6, x - 5 : x + 6] = rd.PLATE_BGR  # the corner hidden by the plate colour
    assert not corners_ok(cut, v, fit, SCORE, CONFIG)

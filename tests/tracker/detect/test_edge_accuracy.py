"""The edge pass's accuracy against the exact projections: no phase bias on edges along
the pixel grid, blurred edges that settle where they are, a vertex covariance that
says how far the vertices really are."""

import numpy as np
import pytest

from tracker.camera import CameraModel
from tracker.detect import DetectorConfig, TriangleDetector
from tracker.detect.edges import _pair_sum_crossing, fit_edges, settled_px
from tracker.detect.lines import lines_from_vertices, vertices_from_lines
from tracker.detect.score import MarkScore
from tracker.sim import render as rd
from tracker.sim import trajectory as tj

CAM = CameraModel.ideal(800.0, 640, 480)
CONFIG = DetectorConfig()
SCORE = MarkScore(CONFIG)
ANCHOR = rd.TOOL_TRIANGLE.mean(axis=0)


def fronto(roll_deg, offset=(0.0, 0.0), **fx):
    """A frame of the mark squarely facing the camera, rolled in the image, and its truth."""
    pos = np.array([[offset[0], offset[1], 0.5]])
    T = tj.facing_pose(pos, np.zeros(1), np.zeros(1), np.radians([roll_deg]), ANCHOR)[0]
    img = rd.render(rd.Scene(CAM, T_cam_tool=T, effects=rd.Effects(**fx)))
    return img, rd.project_points(CAM, T, rd.TOOL_TRIANGLE)


def phases(n):
    """n sub-pixel offsets of the mark (m at 0.5 m: 1 px is 0.625 mm) over a pixel."""
    return [(0.0003 * k, 0.000625 * k / n) for k in range(n)]


def test_the_pair_sums_cross_exactly_where_a_pixel_sampled_step_is():
    # A sharp step at e on pixels i (each the mean over [i − ½, i + ½]), level ½.
    err_pairs, err_linear = [], []
    for e in np.linspace(3.0, 4.0, 41)[:-1]:
        i = np.arange(8.0)
        u = np.clip(i + 0.5 - e, 0.0, 1.0) - 0.5
        j = int(np.flatnonzero((u[:-1] < 0) & (u[1:] >= 0))[0])
        dm, d0, d1, dp = (np.array([u[j + k]]) for k in (-1, 0, 1, 2))
        frac, shift = _pair_sum_crossing(dm, d0, d1, dp, np.array([j]), len(u))
        err_pairs.append(j + frac[0] - e)
        err_linear.append(j + d0[0] / (d0[0] - d1[0]) - e)
        # a level ε higher moves the crossing by shift·ε
        lifted = _pair_sum_crossing(dm - 1e-6, d0 - 1e-6, d1 - 1e-6, dp - 1e-6, np.array([j]), 8)
        assert lifted[0][0] - frac[0] == pytest.approx(1e-6 * shift[0], rel=1e-3)
    assert np.abs(err_pairs).max() < 1e-12
    assert np.abs(err_linear).max() > 0.08  # the two samples' interpolation: up to 0.086 px


def test_a_sharp_edge_along_the_rows_has_no_phase_bias():
    # Rolled 0°, the mark's base runs along the pixel rows: every scan line of it has the
    # same phase, so a phase error does not average out along it.
    worst = 0.0
    for offset in phases(8):
        img, true = fronto(0.0, offset)
        lines, _ = fit_edges(img, lines_from_vertices(true.tolist()), true.tolist(), CONFIG, SCORE)
        worst = max(worst, float(np.abs(np.array(vertices_from_lines(lines)) - true).max()))
    assert worst < 0.015  # the linear interpolation: 0.1 px


@pytest.mark.parametrize("roll_deg,defocus", [(0.0, 2.0), (45.0, 1.0), (45.0, 2.0)])
def test_a_blurred_edge_settles_where_it_is(roll_deg, defocus):
    # From acquisition (±½ px): the level samples, and the scan windows' ends, sit on a
    # blurred ramp's tails and so lean towards where the last pass put the line.
    worst = 0.0
    for offset in phases(3):
        img, true = fronto(roll_deg, offset, defocus_sigma=defocus)
        det = TriangleDetector(camera=CAM).detect(img)
        assert det is not None
        e = [np.abs(np.roll(det.vertices, -r, axis=0) - true).max() for r in range(3)]
        worst = max(worst, min(e))
    assert worst < 0.1  # before: 0.3–0.6 px


def test_another_pass_only_where_the_blur_asks_for_it():
    sharp, _ = fronto(10.0)
    blurred, true = fronto(10.0, defocus_sigma=2.0)
    L = lines_from_vertices(true.tolist())
    widths = []
    for img in (sharp, blurred):
        lines, fit = fit_edges(img, L, true.tolist(), CONFIG, SCORE)
        widths.append(settled_px(lines, fit, CONFIG))
    assert widths[0] > CONFIG.rescan_px  # sharp: the detector's rescan_px decides
    assert 0.0 < widths[1] < 0.1


def test_the_vertex_covariance_is_honest():
    # Random views, noise σ 2: the vertices' errors against their covariance. With the
    # line fits' own term alone it was 3–5 times too small.
    rng = np.random.default_rng(5)
    n = 24
    T = tj.facing_pose(
        np.c_[rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(0.4, 0.7, n)],
        rng.uniform(0.0, np.radians(45), n),
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-np.pi, np.pi, n),
        ANCHOR,
    )
    z2 = []
    for i in range(n):
        img = rd.render(rd.Scene(CAM, T_cam_tool=T[i], effects=rd.Effects(noise_sigma=2.0, seed=i)))
        det = TriangleDetector(camera=CAM).detect(img)
        if det is None:
            continue  # one of these views is steep enough to lose an edge
        true = rd.project_points(CAM, T[i], rd.TOOL_TRIANGLE)
        order = [int(np.argmin(np.linalg.norm(det.vertices - t, axis=1))) for t in true]
        e = det.vertices[order] - true
        cov = det.vertex_cov[order]
        z2 += [float(e[k] @ np.linalg.solve(cov[k], e[k])) for k in range(3)]
    z2 = np.array(z2)
    assert len(z2) >= 3 * (n - 2)
    assert 0.7 < z2.mean() / 2 < 1.4  # χ²(2): mean 2
    assert 0.85 <= np.mean(z2 <= 5.991) <= 1.0  # 95 % inside its 95 % bound

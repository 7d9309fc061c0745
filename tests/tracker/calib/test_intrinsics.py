"""The intrinsics maths: corners found and numbered as the board is, refined past the
finder's own error, calibration from exact corners, the view that does not fit dropped,
and the report's measures (coverage, the test-grid error, the distortion field)."""

import math

import numpy as np
import pytest

from tracker.calib import intrinsics as ci
from tracker.camera import CameraModel
from tracker.sim import boards as sb
from tracker.sim import render as rd

CAM = sb.webcam()
SMALL = sb.webcam(320, 240)  # where only the numbering matters: a quarter of the pixels
B96 = ci.Board(9, 6, 0.025)


def render(board: ci.Board, T, cam=SMALL, seed=0):
    rng = np.random.default_rng(seed)
    fx = sb.webcam_effects(rng, seed)
    return sb.view(cam, rd.Checkerboard(board.cols, board.rows, board.square), T, fx)


def truth(board: ci.Board, T, cam=CAM):
    return rd.project_points(cam, T, board.points()).reshape(board.rows, board.cols, 2)


def rolled(board: ci.Board, roll: float, depth=0.5):
    return sb.facing_pose(
        SMALL, rd.Checkerboard(board.cols, board.rows, board.square), 165, 120, depth,
        (0.35, -0.3), roll,
    )  # fmt: skip


def test_board_points_are_the_renderers_corners_in_opencvs_order():
    assert np.allclose(B96.points(), rd.Checkerboard(9, 6, 0.025).corners())
    assert B96.points(2, 3).tolist() == [
        [0, 0, 0], [0.025, 0, 0], [0.05, 0, 0], [0, 0.025, 0], [0.025, 0.025, 0], [0.05, 0.025, 0]
    ]  # fmt: skip


@pytest.mark.parametrize("roll", [0.0, 1.3, math.pi, -2.2])
def test_a_9x6_board_is_numbered_as_printed_however_it_is_turned(roll):
    # 9 + 6 is odd: the dark square at the first corner tells the ends apart.
    T = rolled(B96, roll)
    v = ci.find(render(B96, T), B96)
    assert v is not None and v.grid == (6, 9)
    assert np.abs(v.image_points - truth(B96, T, SMALL)).max() < 0.15


@pytest.mark.parametrize(
    "board, roll, reversed_",
    [(ci.Board(8, 6, 0.025), 0.0, False), (ci.Board(8, 6, 0.025), math.pi, True),
     (ci.Board(7, 7, 0.025), 0.3, False), (ci.Board(7, 7, 0.025), math.pi + 0.3, True)],
)  # fmt: skip
def test_a_board_symmetric_under_a_half_turn_is_numbered_with_its_first_row_to_the_right(
    board, roll, reversed_
):
    T = rolled(board, roll)
    v = ci.find(render(board, T), board)
    assert v is not None
    t = truth(board, T, SMALL)
    expected = t[::-1, ::-1] if reversed_ else t
    assert np.abs(v.image_points - expected).max() < 0.15
    assert v.image_points[0, -1, 0] > v.image_points[0, 0, 0]


@pytest.fixture(scope="module")
def background():
    return rd.photo_like(640, 480, 5)


@pytest.fixture(scope="module")
def webcam_views(background):
    """Four rendered 640×480 webcam views (a photo-like background, noise, blur, uneven
    light)."""
    return sb.photo_set(CAM, rd.Checkerboard(9, 6, 0.025), 4, seed=4, backgrounds=[background])


def test_cornersubpix_refines_the_finders_corners(webcam_views):
    raw, refined = [], []
    for img, T in webcam_views:
        v = ci.find(img, B96)
        assert v is not None and v.finder.startswith("sb")
        t = truth(B96, T)
        raw.append(np.linalg.norm(v.raw - t, axis=-1).mean())
        refined.append(np.linalg.norm(v.image_points - t, axis=-1).mean())
    # Measured: ~0.07 px as found, ~0.03 px refined.
    assert np.mean(refined) < 0.045
    assert np.mean(refined) < 0.7 * np.mean(raw)


def test_no_board_no_view_and_the_board_shown_is_measured(webcam_views, background):
    empty = background
    assert ci.find(empty, B96) is None
    img = webcam_views[0][0]
    assert ci.find(img, ci.Board(10, 7, 0.025)) is None
    assert ci.measure(img) == (9, 6)
    assert ci.measure(empty) is None


def test_a_board_cut_by_the_image_edge_is_a_smaller_board_with_partial():
    T = sb.facing_pose(SMALL, rd.Checkerboard(9, 6, 0.025), 300, 120, 0.45, (0.2, 0.3), 0.1)
    img = render(B96, T)
    assert ci.find(img, B96) is None
    v = ci.find(img, B96, partial=True)
    assert v is not None and v.finder == "sb-partial"
    rows, cols = v.grid
    assert 27 <= rows * cols < 54
    # Every corner found is one of the board's, a square apart from its neighbours.
    t = truth(B96, T, SMALL).reshape(-1, 2)
    nearest = np.linalg.norm(v.pixels()[:, None] - t[None], axis=-1).min(axis=1)
    assert nearest.max() < 0.2
    assert v.object_points(B96).shape == (rows * cols, 3)


def held_out_grid(n=4):
    """A dense grid (25 × 19 points, 1 cm apart) at ``n`` poses covering the image."""
    grid = rd.Checkerboard(25, 19, 0.01)
    return grid.corners(), sb.covering_poses(CAM, grid, n, seed=99, depth=(0.35, 0.6))


def exact_views(n=16, seed=1, noise=0.02):
    rng = np.random.default_rng(seed)
    Ts = sb.covering_poses(CAM, rd.Checkerboard(9, 6, 0.025), n, seed=seed)
    px = [rd.project_points(CAM, T, B96.points()) + rng.normal(0, noise, (54, 2)) for T in Ts]
    return [B96.points()] * n, px, Ts


def test_calibration_from_exact_corners_recovers_the_lens():
    obj, px, Ts = exact_views()
    cal = ci.calibrate(obj, px, (640, 480), name="w")
    assert cal.camera.name == "w" and cal.dropped == () and len(cal.used) == 16
    assert np.allclose(cal.camera.K, CAM.K, rtol=2e-3)
    assert 0.02 < cal.rms < 0.035  # the noise put in: σ 0.02 px a coordinate, 0.028 px RMS
    assert ci.grid_residuals(cal.camera, CAM, *held_out_grid()).max() < 0.05
    assert cal.std.shape == (9,) and np.all(cal.std > 0) and cal.std[0] < 0.2
    assert np.allclose(cal.T_cam_board[0][:3, 3], Ts[0][:3, 3], atol=1e-3)


def test_the_view_that_does_not_fit_is_dropped_and_the_rest_recalibrated():
    obj, px, _ = exact_views()
    bent = px[5].copy()
    bent[:, 1] += 1.5 * np.sin(bent[:, 0] / 25.0)  # no pose of a plane explains this
    px[5] = bent
    cal = ci.calibrate(obj, px, (640, 480))
    assert [d.index for d in cal.dropped] == [5]
    assert cal.dropped[0].rms > 10 * cal.dropped[0].median
    assert 5 not in cal.used and len(cal.used) == 15
    assert cal.view_rms[5] == cal.dropped[0].rms
    assert cal.rms < 0.035 < cal.rms_all
    assert np.allclose(cal.camera.K, CAM.K, rtol=2e-3)


def test_views_merely_worse_than_the_median_are_kept():
    obj, px, _ = exact_views(noise=0.03)
    rng = np.random.default_rng(9)
    px[2] = px[2] + rng.normal(0, 0.06, px[2].shape)  # 2–3× the others, below 0.15 px
    cal = ci.calibrate(obj, px, (640, 480))
    assert cal.dropped == ()


def test_too_few_views_is_an_error():
    obj, px, _ = exact_views(n=3)
    with pytest.raises(ValueError, match="need at least 3"):
        ci.calibrate(obj[:2], px[:2], (640, 480))


def test_coverage_counts_the_cells_with_a_corner():
    corners = np.array([[0, 0], [639, 479], [639, 0], [0, 479], [1, 1]], float)
    hit = ci.coverage(corners, 640, 480)
    assert hit.shape == (6, 8) and hit.sum() == 4
    assert hit[0, 0] and hit[-1, -1] and hit[0, -1] and hit[-1, 0]


def test_grid_residuals_are_what_a_pose_cannot_absorb():
    assert ci.grid_residuals(CAM, CAM, *held_out_grid()).max() < 1e-6
    K = CAM.K.copy()
    K[0, 2] += 1.0  # a small turn of the camera nearly makes up for it
    r_pp = ci.grid_residuals(CameraModel(K, CAM.D, 640, 480), CAM, *held_out_grid())
    D = CAM.D.copy()
    D[0] += 0.01  # a different lens: the corners of the image move ~1 px
    r_k1 = ci.grid_residuals(CameraModel(CAM.K, D, 640, 480), CAM, *held_out_grid())
    assert r_pp.max() < 0.5 and r_k1.max() > 0.3
    assert r_pp.shape == (4, 25 * 19)


def test_the_distortion_field_is_where_the_lens_moves_ideal_pixels():
    px, d = ci.distortion_field(CameraModel.ideal(600, 640, 480))
    assert np.abs(d).max() == 0
    px, d = ci.distortion_field(CAM, step=40)
    i = int(np.argmax(np.linalg.norm(d, axis=1)))
    # The displacement lands where the model projects that ideal pixel's ray.
    K = CAM.K
    xn = (px[i] - K[:2, 2]) / np.diag(K)[:2]
    assert np.allclose(px[i] + d[i], CAM.normalized_to_pixels(xn))
    assert np.linalg.norm(d[i]) > 20  # barrel: the image corners move most
    assert np.linalg.norm(d[np.argmin(np.linalg.norm(px - K[:2, 2], axis=1))]) < 0.5


def test_cornersubpix_window_stays_inside_a_square():
    grid = np.stack(np.meshgrid(np.arange(4) * 12.0, np.arange(3) * 12.0), -1)
    assert ci._window(grid) == 4
    assert ci._window(grid * 10) == 10

"""The rendered calibration views' geometry: boards where they were asked to be, in view,
covering the image, seen by both cameras of a pair; the bent board's displacement."""

import math

import numpy as np

from tracker.calib import intrinsics as ci
from tracker.sim import boards as sb
from tracker.sim import render as rd
from tracker.transforms import R_from_rotvec, apply, inv, make_T

CAM = sb.webcam()
BOARD = rd.Checkerboard(9, 6, 0.025)


def test_facing_pose_puts_the_boards_centre_at_the_pixel_and_depth():
    T = sb.facing_pose(CAM, BOARD, 500.0, 100.0, 0.6, (0.3, -0.2), 0.4)
    centre = apply(T, BOARD.corners().mean(axis=0))
    assert np.allclose(CAM.project(centre), [500.0, 100.0], atol=1e-6)
    assert math.isclose(centre[2], 0.6)


def test_covering_poses_are_in_view_within_the_tilt_and_cover_the_image():
    Ts = sb.covering_poses(CAM, BOARD, 20, seed=3, max_tilt=math.radians(40))
    assert Ts.shape == (20, 4, 4)
    assert all(sb.in_view(CAM, T, BOARD, 4.0) for T in Ts)
    assert all(math.degrees(math.acos(abs(T[2, 2]))) <= 40.0 + 1e-9 for T in Ts)
    corners = np.concatenate([CAM.project(apply(T, BOARD.corners())) for T in Ts])
    assert ci.coverage(corners, 640, 480).mean() > 0.9
    again = sb.covering_poses(CAM, BOARD, 20, seed=3, max_tilt=math.radians(40))
    assert np.array_equal(Ts, again)  # deterministic


def test_stereo_poses_are_in_view_of_both_cameras():
    T01 = make_T(R_from_rotvec([0, -0.14, 0]), [0.12, 0, 0])
    Ts = sb.stereo_poses(CAM, CAM, T01, BOARD, 6, seed=1)
    assert all(sb.in_view(CAM, T, BOARD, 4.0) for T in Ts)
    assert all(sb.in_view(CAM, inv(T01) @ T, BOARD, 4.0) for T in Ts)


def test_bend_moves_each_column_by_its_sine():
    img = np.zeros((60, 80), np.uint8)
    img[30:, :] = 200  # a horizontal edge between rows 29 and 30
    out = sb.bend(img, amplitude=2.0, wavelength=80.0)
    for u, shift in ((0, 0.0), (20, 2.0), (60, -2.0)):
        column = out[:, u].astype(float)
        edge = 29.5 - (column[20:40].sum() - 200 * 10) / 200  # sub-pixel edge row
        assert abs(edge - (29.5 - shift)) < 0.1, (u, edge)

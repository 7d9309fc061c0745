"""The camera's pose from the rectangle's corners: exact from exact corners (both
solvers), views combined with the stray ones dropped."""

import math

import numpy as np
import pytest

from tracker.calib import extrinsics as ex
from tracker.marks import BASE_RECTANGLE
from tracker.sim import render as rd
from tracker.sim import scenes
from tracker.sim import trajectory as tj
from tracker.transforms import R_from_rotvec, make_T, pose_error

CAM = scenes.demo_camera()


def _pose(distance, tilt_deg, tilt_dir, spin_deg):
    return tj.facing_pose(
        np.array([[0.02, -0.01, distance]]), np.radians([tilt_deg]), np.array([tilt_dir]),
        np.radians([spin_deg]), np.zeros(3),
    )[0]  # fmt: skip


@pytest.mark.parametrize(("distance", "tilt"), [(0.5, 5), (0.8, 40), (1.2, 60)])
def test_exact_corners_give_the_pose_by_both_solvers(distance, tilt):
    T = _pose(distance, tilt, 0.7, 20)
    corners = rd.project_points(CAM, T, BASE_RECTANGLE)  # through the lens
    v = ex.solve_view(corners, CAM, BASE_RECTANGLE)
    for T_est in (v.T_cam_base, v.T_p4p, v.T_ippe):
        dt, dr = pose_error(T_est, T)
        assert dt < 1e-8 and dr < 1e-8
    assert v.residual_px.max() < 1e-6
    assert max(v.disagreement) < 1e-8 and max(v.closed_form_disagreement) < 1e-8


def test_noisy_corners_refined_p4p_and_ippe_agree_closer_than_their_closed_forms():
    rng = np.random.default_rng(3)
    T = _pose(1.0, 45, 2.0, -10)
    truth = rd.project_points(CAM, T, BASE_RECTANGLE)
    refined, closed = [], []
    for _ in range(40):
        v = ex.solve_view(truth + rng.normal(0, 0.05, truth.shape), CAM, BASE_RECTANGLE)
        refined.append(v.disagreement)
        closed.append(v.closed_form_disagreement)
        # The seed's closed form trusts P0's ray and drops three equations: LM fixes it.
        r0 = ex.reprojection(v.T_p4p, BASE_RECTANGLE, truth, CAM)
        assert v.residual_px.max() <= r0.max() + 1e-9
    refined, closed = np.median(refined, axis=0), np.median(closed, axis=0)
    assert refined[0] < closed[0] / 5 and refined[1] < closed[1] / 5


def test_robust_centre_ignores_one_far_pose():
    rng = np.random.default_rng(1)
    centre = make_T(R_from_rotvec([0.3, -0.2, 1.0]), [0.1, 0.2, 0.9])
    Ts = []
    for _ in range(9):
        d = make_T(R_from_rotvec(rng.normal(0, 1e-3, 3)), rng.normal(0, 1e-4, 3))
        Ts.append(centre @ d)
    Ts.append(centre @ make_T(R_from_rotvec([0.0, 0.5, 0.0]), [0.05, 0.0, 0.0]))
    dt, dr = pose_error(ex.robust_centre(np.array(Ts)), centre)
    assert dt < 1e-4 and dr < 1.5e-3


def test_combine_drops_a_stray_view_and_refines_over_the_rest():
    rng = np.random.default_rng(2)
    T = _pose(0.9, 35, 1.0, 15)
    truth = rd.project_points(CAM, T, BASE_RECTANGLE)
    corners = [truth + rng.normal(0, 0.02, truth.shape) for _ in range(7)]  # as measured
    corners[4] = corners[4] + np.array([1.5, -1.0])  # a bumped camera, or a bad detection
    views = [ex.solve_view(c, CAM, BASE_RECTANGLE) for c in corners]
    result = ex.combine(views, np.array(corners), CAM, BASE_RECTANGLE)
    assert result.inlier.tolist() == [True] * 4 + [False] + [True] * 2
    # The same result as from the six good views alone: the stray one had no say.
    good = [i for i in range(7) if i != 4]
    alone = ex.combine([views[i] for i in good], np.array(corners)[good], CAM, BASE_RECTANGLE)
    dt, dr = pose_error(result.T_cam_base, alone.T_cam_base)
    assert dt < 1e-7 and dr < 1e-7
    dt, dr = pose_error(result.T_cam_base, T)
    assert dt < 1e-3 and dr < math.radians(0.1)
    # The stray view's corners miss the result by its shift; the others fit it.
    assert result.residual_px[4].min() > 1.0 and result.rms_px < 0.1
    assert result.deviation_m.argmax() == 4


def test_two_views_are_both_kept():
    T = _pose(0.9, 35, 1.0, 15)
    truth = rd.project_points(CAM, T, BASE_RECTANGLE)
    corners = np.array([truth, truth + np.array([2.0, 0.0])])
    views = [ex.solve_view(c, CAM, BASE_RECTANGLE) for c in corners]
    result = ex.combine(views, corners, CAM, BASE_RECTANGLE)
    assert result.inlier.all()  # two cannot outvote each other


def test_viewing_angle():
    assert math.degrees(ex.viewing_angle(_pose(1.0, 0, 0.0, 0))) < 1.5  # 2 cm off-axis
    assert math.degrees(ex.viewing_angle(_pose(1.0, 40, 0.0, 0))) == pytest.approx(40, abs=1.5)


def test_degenerate_corners_give_none():
    collinear = np.array([[100.0, 100.0], [200.0, 100.0], [300.0, 100.0], [400.0, 100.0]])
    assert ex.solve_view(collinear, CAM, BASE_RECTANGLE) is None

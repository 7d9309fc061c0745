import math

import numpy as np
import pytest
from tool_views import candidates_of, views

from tracker.calib import handeye, tool
from tracker.transforms import R_from_rotvec, inv, make_T, pose_error


def _random_T(rng, n):
    return make_T(R_from_rotvec(rng.normal(scale=1.0, size=(n, 3))), rng.normal(size=(n, 3)))


def test_solve_ax_xb_exact():
    rng = np.random.default_rng(0)
    X = _random_T(rng, 1)[0]
    A = _random_T(rng, 2)
    B = inv(X) @ A @ X  # A X = X B
    dt, dr = pose_error(handeye.solve_ax_xb(A, B), X)
    assert dt < 1e-9 and dr < 1e-9


def test_cv2_robot_world_maps_opencvs_names_onto_ours():
    # Exact data: OpenCV's frames, renamed, must give back our Y = T_cam_base and X.
    B, _, T, rig = views(12)
    Y, X = handeye.cv2_robot_world(B, T)
    assert pose_error(Y, rig.T_cam_base)[0] < 1e-6
    assert pose_error(Y, rig.T_cam_base)[1] < 1e-6
    assert pose_error(X, rig.T_tcp_tool)[0] < 1e-6
    assert pose_error(X, rig.T_tcp_tool)[1] < 1e-6


def test_exact_views_give_both_transforms_exactly():
    B, C, _, rig = views(40)
    cal = handeye.calibrate_hand_eye(B, C)
    for got, want in ((cal.T_base_cam, rig.T_base_cam), (cal.T_tcp_tool, rig.T_tcp_tool)):
        dt, dr = pose_error(got, want)
        assert dt < 1e-8 and dr < 1e-8
    assert cal.frames.n_used == 40


def test_noisy_views_recover_both_within_their_standard_errors():
    B, C, _, rig = views(150, seed=4, jitter_mm=2.0, jitter_deg=0.5, noise_px=0.03)
    cal = handeye.calibrate_hand_eye(B, C)
    ct, cr = pose_error(cal.T_base_cam, rig.T_base_cam)
    tt, tr = pose_error(cal.T_tcp_tool, rig.T_tcp_tool)
    assert ct < 2e-3 and cr < math.radians(0.3)
    assert tt < 1.5e-3 and tr < math.radians(0.3)
    assert ct < 4 * cal.sigma_cam_translation and cr < 4 * cal.sigma_cam_rotation
    assert tt < 4 * cal.sigma_tool_translation and tr < 4 * cal.sigma_tool_rotation
    assert cal.frames.n_used >= 140


def test_frames_that_disagree_are_named_and_left_out():
    B, C, T, rig = views(40, seed=2, jitter_mm=0.5, jitter_deg=0.1)
    rng = np.random.default_rng(9)
    C = list(C)
    C[7] = candidates_of(T[7] @ make_T(np.eye(3), [0.0, 0.05, 0.0]), 0.0, rng)
    C[11] = np.zeros((0, 4, 4))
    cal = handeye.calibrate_hand_eye(B, C)
    reasons = {i: r for i, r in enumerate(cal.frames.reason) if r}
    assert reasons.pop(7) == tool.FAR and reasons.pop(11) == tool.NO_CANDIDATES
    # The others: near a fronto-parallel view, two branches within the gates of the truth.
    assert set(reasons.values()) <= {tool.AMBIGUOUS} and len(reasons) <= 3
    for i in reasons:
        dt, dr = pose_error(C[i], T[i])
        assert np.count_nonzero((dt < 0.01) & (dr < math.radians(3))) == 2
    assert pose_error(cal.T_base_cam, rig.T_base_cam)[0] < 1e-3


def test_a_robot_that_only_translates_is_a_motion_error():
    B, C, _, _ = views(30, seed=1)
    B = B.copy()
    B[:, :3, :3] = B[0, :3, :3]  # the reports never turn (whatever the images show)
    with pytest.raises(handeye.MotionError, match="turn by ≥ 10°"):
        handeye.calibrate_hand_eye(B, C)


def test_fewer_than_three_frames_with_candidates_is_an_error():
    B, C, _, _ = views(5)
    C = [C[0], C[1]] + [np.zeros((0, 4, 4))] * 3
    with pytest.raises(ValueError, match="fewer than three"):
        handeye.calibrate_hand_eye(B, C)


def test_reports_of_other_frames_explain_almost_nothing():
    B, C, _, _ = views(40, seed=1)
    B = B[np.random.default_rng(0).permutation(40)]  # each report with another frame
    try:
        cal = handeye.calibrate_hand_eye(B, C)
    except ValueError as e:
        assert "move as the robot does" in str(e)
    else:
        assert cal.frames.n_used < 5

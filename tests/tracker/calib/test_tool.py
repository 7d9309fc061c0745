import math

import numpy as np
import pytest
from tool_views import candidates_of, views

from tracker.calib import tool
from tracker.camera import CameraModel
from tracker.marks import TOOL_TRIANGLE
from tracker.transforms import R_from_rotvec, make_T, pose_error


def test_exact_views_give_T_tcp_tool_exactly():
    B, C, _, rig = views(40)
    assert min(len(c) for c in C) >= 6  # two or more branches, three labellings
    cal = tool.calibrate_tool(B, rig.T_base_cam, C)
    dt, dr = pose_error(cal.T_tcp_tool, rig.T_tcp_tool)
    assert dt < 1e-9 and dr < 1e-9
    assert cal.frames.n_used == 40 and set(cal.frames.reason) == {""}
    assert cal.consensus == 40


def test_robot_noise_averages_out_and_the_standard_error_says_how_far():
    # 2 mm / 0.5° per axis of report jitter; 0.03 px of vertex noise (the detector's
    # vertices on rendered frames: ~0.04° median rotation error of the true branch).
    B, C, _, rig = views(150, seed=3, jitter_mm=2.0, jitter_deg=0.5, noise_px=0.03)
    cal = tool.calibrate_tool(B, rig.T_base_cam, C)
    dt, dr = pose_error(cal.T_tcp_tool, rig.T_tcp_tool)
    assert dt < 1e-3 and dr < math.radians(0.2)
    n = cal.frames.n_used
    assert n >= 140
    t, r = cal.frames.rms()
    assert t == pytest.approx(2e-3 * math.sqrt(3), rel=0.2)  # the jitter itself
    assert r == pytest.approx(math.radians(0.5) * math.sqrt(3), rel=0.2)
    # The standard error of a mean of n: the scatter over √n.
    assert cal.sigma_translation == pytest.approx(t / math.sqrt(n), rel=0.1)
    assert cal.sigma_rotation == pytest.approx(r / math.sqrt(n), rel=0.1)
    assert dt < 4 * cal.sigma_translation and dr < 4 * cal.sigma_rotation


def test_frames_that_disagree_are_named_and_left_out():
    B, C, T, rig = views(40, seed=1, jitter_mm=0.5, jitter_deg=0.1)
    rng = np.random.default_rng(9)
    C = list(C)
    for i in (3, 17):  # the camera saw the mark 4 cm from where the robot says
        C[i] = candidates_of(T[i] @ make_T(np.eye(3), [0.04, 0.0, 0.0]), 0.0, rng)
    C[5] = np.zeros((0, 4, 4))  # no detection
    # Two candidates within the gates of each other: the frame cannot say which.
    C[8] = np.concatenate([C[8], C[8] @ make_T(R_from_rotvec([0.0, 0.02, 0.0]), [0, 0, 0])])
    cal = tool.calibrate_tool(B, rig.T_base_cam, C)
    reasons = {i: r for i, r in enumerate(cal.frames.reason) if r}
    assert reasons == {3: tool.FAR, 17: tool.FAR, 5: tool.NO_CANDIDATES, 8: tool.AMBIGUOUS}
    assert cal.frames.n_used == 36
    assert np.isnan(cal.frames.translation[5])
    assert cal.frames.translation[3] > 0.03  # the residual of the nearest says how far
    dt, dr = pose_error(cal.T_tcp_tool, rig.T_tcp_tool)
    assert dt < 0.5e-3 and dr < math.radians(0.1)


def test_a_wrong_branch_never_wins_even_when_the_gates_are_wide():
    B, C, T, rig = views(60, seed=5, jitter_mm=1.0, jitter_deg=0.2)
    cal = tool.calibrate_tool(B, rig.T_base_cam, C, tool.Gates(0.03, math.radians(8.0)))
    assert pose_error(cal.T_tcp_tool, rig.T_tcp_tool)[1] < math.radians(0.2)
    # Each used frame's pick is its true branch.
    S = tool.Stacked.of(C)
    idx, Cs = tool.chosen_poses(S, cal.frames)
    assert np.all(pose_error(Cs, T[idx])[1] < math.radians(1.0))


def test_no_candidates_at_all_is_an_error():
    with pytest.raises(ValueError, match="no frame has a candidate"):
        tool.calibrate_tool(np.tile(np.eye(4), (3, 1, 1)), np.eye(4), [np.zeros((0, 4, 4))] * 3)


def test_stacked_keeps_each_frames_candidates_in_order():
    a, b = np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (3, 1, 1))
    s = tool.Stacked.of([a, np.zeros((0, 4, 4)), b])
    assert s.frame.tolist() == [0, 0, 2, 2, 2]
    assert s.first.tolist() == [0, 2, 2]
    assert s.has().tolist() == [True, False, True]


def test_reprojection_rms_is_the_pixel_distance_of_the_vertices():
    cam = CameraModel.ideal(800.0, 640, 480)
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.5])
    shifted = T.copy()
    shifted[0, 3] += 0.001  # 1 mm sideways at 0.5 m: 800 × 0.002 = 1.6 px
    rms = tool.reprojection_rms(cam, TOOL_TRIANGLE, T[None], np.stack([shifted]))
    assert rms == pytest.approx([1.6])
    assert tool.reprojection_rms(cam, TOOL_TRIANGLE, T[None], T[None]) == pytest.approx([0.0])

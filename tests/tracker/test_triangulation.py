"""Stereo triangulation of the mark and the joint refinement (tracker.triangulation),
and the fusion of several cameras' frames (tracker.fusion), on exact projections."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracker import p3p, posterior, singularity
from tracker.fusion import CameraFrame, FusionSettings, chi2_quantile, fuse
from tracker.marks import TOOL_TRIANGLE
from tracker.schema import Status
from tracker.sim.scenes import demo_camera
from tracker.sim.stereo import camera1_pose
from tracker.sim.trajectory import danger_cylinder_pass, smooth_random
from tracker.transforms import R_from_rotvec, angle_between, inv, make_T
from tracker.triangulation import (
    View,
    linear_point,
    refine_joint,
    refine_point,
    rigid_fit,
    triangulate,
)

CAM = demo_camera()  # f = 800 px, barrel distortion
T01 = camera1_pose(0.2, 0.5)
X = TOOL_TRIANGLE


def _pixels(cam, T_cam_tool):
    return cam.project(X @ T_cam_tool[:3, :3].T + T_cam_tool[:3, 3])


def _views(T0_tool, noise_px=0.0, rng=None, shift1=0, cov=True):
    """Camera 0 (the reference) and camera 1 seeing the tool at T0_tool, vertex noise
    added in undistorted pixels (what the detector's covariance is about)."""
    out = []
    for k, T_ref_cam in enumerate((np.eye(4), T01)):
        T_cam_tool = inv(T_ref_cam) @ T0_tool
        px = _pixels(CAM, T_cam_tool)
        if noise_px:
            xn = CAM.undistort(px) + rng.normal(scale=noise_px / 800.0, size=(3, 2))
            px = CAM.normalized_to_pixels(xn)
        if k == 1 and shift1:
            px = px[[(i + shift1) % 3 for i in range(3)]]
        c = np.tile(np.eye(2) * max(noise_px, 0.1) ** 2, (3, 1, 1)) if cov else None
        out.append(View(CAM, T_ref_cam, px, c))
    return out


def _T_true(seed=0, n=1):
    return smooth_random(n, 2.0, seed=seed, depth=(0.4, 0.6), lateral=0.1, max_tilt=np.radians(35))


def test_linear_point_is_exact_and_needs_two_views():
    w = np.array([0.03, -0.02, 0.55])
    T_cam_ref = np.array([np.eye(4), inv(T01), inv(make_T(np.eye(3), [-0.1, 0.05, 0.0]))])
    c = w @ T_cam_ref[:, :3, :3].transpose(0, 2, 1) + T_cam_ref[:, :3, 3]
    xn = c[:, :2] / c[:, 2:]
    for n in (2, 3):
        assert np.allclose(linear_point(xn[:n], T_cam_ref[:n]), w, atol=1e-12)
        w2, r = refine_point(w + 1e-3, xn[:n], T_cam_ref[:n], np.full((n, 2), 800.0))
        assert np.allclose(w2, w, atol=1e-10) and np.abs(r).max() < 1e-6
    with pytest.raises(ValueError, match="at least 2"):
        linear_point(xn[:1], T_cam_ref[:1])
    with pytest.raises(ValueError, match="parallel"):  # two views from one centre
        linear_point(xn[[0, 0]], np.array([np.eye(4), np.eye(4)]))


def test_rigid_fit_recovers_a_rotation_never_a_reflection():
    T = make_T(R_from_rotvec([0.3, -1.2, 0.5]), [0.1, 0.2, 0.6])
    P = X @ T[:3, :3].T + T[:3, 3]
    Tf, rms = rigid_fit(X, P)
    assert np.allclose(Tf, T, atol=1e-12) and rms < 1e-12
    # A mirrored set: the best rotation, det +1 (the det fix), and a residual to show it.
    Pm = P * [1.0, 1.0, -1.0]
    Xm = np.vstack([X, [0.0, 0.02, 0.01]])
    Pm = np.vstack([Pm, (np.array([0.0, 0.02, 0.01]) @ T[:3, :3].T + T[:3, 3]) * [1, 1, -1]])
    Tm, rms_m = rigid_fit(Xm, Pm)
    assert np.isclose(np.linalg.det(Tm[:3, :3]), 1.0) and rms_m > 1e-4


@pytest.mark.parametrize("shift1", [0, 1, 2])
def test_triangulation_and_joint_refinement_are_exact_without_noise(shift1):
    for T in _T_true(seed=3, n=5):
        views = _views(T, shift1=shift1)
        tri = triangulate(X, views)
        # camera 1's labels found: tool vertex i is its vertex (i + shift) % 3
        assert tri.shifts == (0, (-shift1) % 3)
        assert np.allclose(tri.points_ref, X @ T[:3, :3].T + T[:3, 3], atol=1e-9)
        assert np.allclose(tri.T_ref_tool, T, atol=1e-8)
        assert tri.rigid_rms_m < 1e-9 and tri.residuals_px.max() < 1e-6
        assert np.all(np.degrees(tri.ray_angle_rad) > 15)  # 0.2 m baseline at ~0.5 m
        j = refine_joint(X, views, tri.T_ref_tool, shifts=tri.shifts)
        assert np.allclose(j.T_ref_tool, T, atol=1e-9) and j.chi2 < 1e-9
        assert np.isfinite(j.cov).all()


def test_joint_refinement_converges_from_a_start_off_the_truth():
    T = _T_true(seed=5)[0]
    views = _views(T)
    start = posterior.perturb(T, [0.01, -0.01, 0.02, 0.05, -0.03, 0.04])
    j = refine_joint(X, views, start)
    assert j.converged and np.allclose(j.T_ref_tool, T, atol=1e-8)


def _single_view_best(T_true, px):
    """Camera 0 alone: the P3P branch nearest the truth (an oracle choice, which only
    flatters the single view)."""
    xn = CAM.undistort(px)
    cands = [make_T(R, t) for R, t in p3p.solve(X, xn)]
    return min(cands, key=lambda T: np.linalg.norm(T[:3, 3] - T_true[:3, 3]))


def test_stereo_beats_one_camera_in_depth_and_rotation_at_noise_2px():
    """σ = 2 px on every vertex, the same noisy vertices for both estimates."""
    rng = np.random.default_rng(11)
    depth = {"mono": [], "stereo": []}
    rot = {"mono": [], "stereo": []}
    nees = []
    for T in _T_true(seed=7, n=150):
        views = _views(T, noise_px=2.0, rng=rng)
        # The labels as the detector gave them, unless the images contradict them (as
        # the single view gets them: the comparison is of the geometry alone).
        tri = triangulate(X, views, keep_labels_chi2=chi2_quantile(12, 1e-6))
        j = refine_joint(X, views, tri.T_ref_tool, shifts=tri.shifts)
        mono = _single_view_best(T, views[0].vertices_px)
        for key, Te in (("mono", mono), ("stereo", j.T_ref_tool)):
            depth[key].append(abs(Te[2, 3] - T[2, 3]) * 1e3)
            rot[key].append(math.degrees(angle_between(Te[:3, :3], T[:3, :3])))
        d = posterior.difference(j.T_ref_tool, T)
        nees.append(float(d @ np.linalg.solve(j.cov, d)))
    med = {k: (np.median(depth[k]), np.median(rot[k])) for k in depth}
    p95 = {k: (np.percentile(depth[k], 95), np.percentile(rot[k], 95)) for k in depth}
    print("median depth mm / rotation deg:", med, "p95:", p95)
    assert med["stereo"][0] < 0.5 * med["mono"][0]  # depth: measured here at 0.26×
    assert med["stereo"][1] < 0.8 * med["mono"][1]  # rotation: 0.57×
    assert p95["stereo"][0] < p95["mono"][0] and p95["stereo"][1] < p95["mono"][1]
    # The covariance says how far off it is: NEES ~ χ²(6), median 5.35, 90 % below 10.6.
    # At 2 px on a 5 cm mark the tail is heavier (measured 5.7, 13.1; p99 80): the
    # linearisation is stretched, so the median is what is held to χ².
    q50, q90 = np.percentile(nees, [50, 90])
    assert 4.3 < q50 < 6.5 and q90 < 16.0


def _frame(name, k, T0_tool, status=Status.AMBIGUOUS, noise=0.0, rng=None):
    v = _views(T0_tool, noise_px=noise, rng=rng)[k]
    return CameraFrame(name, status, v)


def test_frames_ambiguous_for_each_camera_fuse_into_one_ok_pose():
    T = _T_true(seed=9)[0]
    res = fuse(X, [_frame("a", 0, T), _frame("b", 1, T)], seq=4, t_capture_ns=123)
    assert res.status == Status.OK and res.selected_by == "stereo"
    assert np.allclose(res.T_cam_tool, T, atol=1e-8)
    assert res.quality["views"] == 2 and res.quality["cameras"] == ["a", "b"]
    assert np.isfinite(res.covariance).all() and res.seq == 4 and res.t_capture_ns == 123


def test_one_camera_missing_falls_back_to_the_other_with_its_own_status():
    T = _T_true(seed=9)[0]
    T1_tool = inv(T01) @ T
    f1 = CameraFrame("b", Status.OK, _views(T)[1], T_cam_tool=T1_tool,
                     covariance=np.eye(6) * 1e-6)  # fmt: skip
    f0 = CameraFrame("a", Status.LOST, None)
    res = fuse(X, [f0, f1], seq=1, t_capture_ns=1)
    assert res.status == Status.OK and res.quality["fused_by"] == "single:b"
    assert np.allclose(res.T_cam_tool, T, atol=1e-12)  # moved into the reference frame
    # ambiguous alone stays ambiguous, its candidates moved too
    cands = [T1_tool, T1_tool @ make_T(np.eye(3), [0, 0, 0.01])]
    f1a = CameraFrame("b", Status.AMBIGUOUS, _views(T)[1], candidates=cands)
    res = fuse(X, [f0, f1a], seq=1, t_capture_ns=1)
    assert res.status == Status.AMBIGUOUS and np.allclose(res.candidates[0], T)
    assert fuse(X, [f0], seq=1, t_capture_ns=1).status == Status.LOST


def test_near_the_danger_cylinder_of_one_camera_the_fused_pose_stays_ok():
    """σ 0.1 px per vertex (the detector's on rendered frames at noise σ 2)."""
    T_pass, s = danger_cylinder_pass(41, depth=0.5, s_range=(-0.3, 0.3))
    rng = np.random.default_rng(2)
    W = np.tile(np.eye(2) / 0.1, (3, 1, 1))
    for T, si in zip(T_pass, s, strict=True):
        assert abs(singularity.cylinder_distance_of(X, T) - si) < 0.05
        # camera 0 alone: its vision covariance grows without bound on the cylinder
        pinhole = CAM.__class__(K=CAM.K, width=CAM.width, height=CAM.height)
        mono = posterior.covariance_from_information(posterior.vision_information(X, W, pinhole, T))
        res = fuse(
            X,
            [_frame("a", 0, T, noise=0.1, rng=rng), _frame("b", 1, T, noise=0.1, rng=rng)],
            seq=0, t_capture_ns=0,
        )  # fmt: skip
        assert res.status == Status.OK, res.quality
        sp, sr = posterior.sigmas(res.covariance)
        assert sp < 1e-3 and sr < math.radians(0.5)
        if abs(si) < 0.05:
            assert posterior.sigmas(mono)[1] > 10 * sr
        assert np.linalg.norm(res.T_cam_tool[:3, 3] - T[:3, 3]) < 1e-3


def test_views_that_disagree_are_degraded_inconsistent():
    T = _T_true(seed=9)[0]
    f0 = _frame("a", 0, T)
    moved = _views(make_T(np.eye(3), [0.004, 0.0, 0.0]) @ T)[1]  # 4 mm: a stale frame
    res = fuse(X, [f0, CameraFrame("b", Status.OK, moved)], 0, 0, FusionSettings())
    assert res.status == Status.DEGRADED and res.quality["reason"] == "inconsistent"


def test_chi2_quantile_matches_the_pipeline_constants_and_tables():
    assert abs(chi2_quantile(6, 1e-6) - 38.26) < 0.01
    assert abs(chi2_quantile(6, 1e-4) - 27.86) < 0.01
    assert abs(chi2_quantile(6, 0.05) - 12.592) < 1e-3
    assert abs(chi2_quantile(1, 0.05) - 3.841) < 1e-3
    assert abs(chi2_quantile(3, 0.05) - 7.815) < 1e-3
    assert abs(chi2_quantile(12, 0.01) - 26.217) < 1e-3


def test_capture_matcher_pairs_by_time_waits_then_gives_what_came():
    from tracker.fusion import CaptureMatcher

    m = CaptureMatcher(["a", "b"], tolerance_ns=1000, wait_ns=50)
    assert m.add("a", 10_000, "a0", now_ns=0) == []
    assert m.add("b", 10_400, "b0", now_ns=1) == [(10_000, {"a": "a0", "b": "b0"})]
    # b's next frame is outside a's tolerance: two captures, each alone once due
    assert m.add("a", 20_000, "a1", now_ns=2) == []
    assert m.add("b", 22_000, "b1", now_ns=3) == []
    assert m.due(now_ns=20) == []
    assert m.due(now_ns=52) == [(20_000, {"a": "a1"})]
    assert m.due(now_ns=53) == [(22_000, {"b": "b1"})]
    # a frame older than everything still open, whose partner went out: late
    m.add("a", 30_000, "a2", now_ns=60)
    m.add("b", 30_000, "b2", now_ns=61)
    m.add("a", 40_000, "a3", now_ns=62)
    assert m.add("b", 25_000, "old", now_ns=63) == [] and m.late["b"] == 1
    with pytest.raises(ValueError):
        CaptureMatcher(["a", "a"], 1, 1)


def test_wall_clock_alignment_maps_each_run_by_its_newest_status():
    from tracker.fusion import WallClockAlignment

    a = WallClockAlignment()
    assert a.to_wall("a", "r1", 5) is None  # no status yet: cannot be placed
    a.note_status("a", "r1", t_ns=1_000, time_unix_ns=1_700_000_000_000_001_000)
    a.note_status("b", "r2", t_ns=9_000, time_unix_ns=1_700_000_000_000_001_000)
    # the same instant on two hosts' monotonic clocks lands on the same wall time
    assert a.to_wall("a", "r1", 1_500) == a.to_wall("b", "r2", 9_500)
    a.note_status("a", "r1", t_ns=2_000, time_unix_ns=1_700_000_000_000_002_010)  # slewed
    assert a.to_wall("a", "r1", 2_000) == 1_700_000_000_000_002_010
    assert a.to_wall("a", "other-run", 2_000) is None

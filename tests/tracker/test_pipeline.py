"""The pipeline on rendered frames: labels, fronts and the choice, in process."""

import numpy as np
import pytest

from tracker.camera import CameraModel
from tracker.detect import DetectorConfig
from tracker.pipeline import Pipeline, SelectionConfig
from tracker.schema import pose_message, validate
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.transforms import R_from_rotvec, inv, make_T, pose_error

CAM = CameraModel.ideal(800.0, 640, 480)


def _frames(points, T_tool_mark=None, n=12):
    """Frames of the standard mark, with the tool frame optionally elsewhere on it."""
    T = tj.smooth_random(n, 30.0, seed=6, depth=(0.4, 0.55), lateral=0.1, max_tilt=np.radians(40))
    for Ti in T:
        T_cam_tool = Ti if T_tool_mark is None else Ti @ inv(T_tool_mark)
        img = rd.render(rd.Scene(CAM, T_cam_tool=Ti, effects=rd.Effects(noise_sigma=1.0)))
        yield img, T_cam_tool


@pytest.mark.parametrize("swap", [False, True])
def test_the_detector_labels_against_the_pipelines_own_points(swap):
    pts = rd.TOOL_TRIANGLE[[0, 2, 1]] if swap else rd.TOOL_TRIANGLE
    # The mark faces +z either way; with P1, P2 swapped its front is still +z.
    pl = Pipeline(CAM, pts)  # no detector config given: it must use pts
    found = 0
    for i, (img, T) in enumerate(_frames(pts)):
        res = pl.process(img, i * 33_000_000, i)
        errs = [max(pose_error(c, T)) for c in res.all_candidates]
        found += bool(errs) and min(errs) < 0.01
    assert found == 12


def test_a_mark_off_the_tool_xy_plane_with_its_front_declared():
    # The same printed triangle, described in a tool frame where it lies in the x–z plane.
    T_tool_mark = make_T(R_from_rotvec([-np.pi / 2, 0.0, 0.0]), [0.01, 0.0, 0.02])
    pts = rd.TOOL_TRIANGLE @ T_tool_mark[:3, :3].T + T_tool_mark[:3, 3]
    front = tuple(T_tool_mark[:3, 2])  # the mark's +z, in the tool frame
    pl = Pipeline(CAM, pts, DetectorConfig(model_points=tuple(map(tuple, pts)), front=front))
    found = 0
    for i, (img, T) in enumerate(_frames(pts, T_tool_mark)):
        res = pl.process(img, i * 33_000_000, i)
        errs = [max(pose_error(c, T)) for c in res.all_candidates]
        found += bool(errs) and min(errs) < 0.01
    assert found == 12
    with pytest.raises(ValueError, match="front"):
        DetectorConfig(model_points=tuple(map(tuple, pts)), front=(0.0, 0.0, 1.0))


def test_prior_chooses_and_reports_through_the_schema():
    T_base_cam = make_T(R_from_rotvec([0.3, -0.2, 0.1]), [0.2, -0.1, 0.9])
    T_tcp_tool = make_T(R_from_rotvec([0.0, 0.0, 0.5]), [0.0, 0.0, 0.04])
    pl = Pipeline(CAM, rd.TOOL_TRIANGLE, T_base_cam=T_base_cam, T_tcp_tool=T_tcp_tool)
    for i, (img, T) in enumerate(_frames(rd.TOOL_TRIANGLE, n=6)):
        T_base_tcp = T_base_cam @ T @ inv(T_tcp_tool)
        res = pl.process(img, i * 33_000_000, i, T_base_tcp)
        assert res.status in ("ok", "degraded") and res.selected_by == "prior"
        assert max(pose_error(res.T_cam_tool, T)) < 0.01
        assert np.allclose(res.T_base_tool, T_base_cam @ res.T_cam_tool)
        msg = pose_message(res, "cam", 0)
        assert validate(msg) == []


def test_every_frame_without_an_ok_pose_says_why():
    pl = Pipeline(CAM, rd.TOOL_TRIANGLE)
    frames = list(_frames(rd.TOOL_TRIANGLE, n=3))
    # No mark at all: lost, no blob of its colour.
    empty = rd.render(rd.Scene(CAM, effects=rd.Effects(noise_sigma=1.0)))
    res = pl.process(empty, 0, 0)
    assert res.status == "lost" and res.quality["reason"] == "no_blob"
    # Not an image this camera gives: lost, bad image.
    res = pl.process(np.zeros((10, 10), np.uint8), 1, 1)
    assert res.status == "lost" and res.quality["reason"] == "bad_image"
    # A mark but no prior and no recent pose: ambiguous, no prior.
    res = pl.process(frames[0][0], 2, 2)
    assert res.status == "ambiguous" and res.quality["reason"] == "no_prior"
    # A prior far from every candidate: ambiguous, the prior is far.
    far = make_T(np.eye(3), [0.3, 0.0, 1.0])
    res = Pipeline(CAM, rd.TOOL_TRIANGLE, T_base_cam=np.eye(4), T_tcp_tool=np.eye(4)).process(
        frames[1][0], 3, 3, far
    )
    assert res.status == "ambiguous" and res.quality["reason"] == "prior_far"


def test_a_prior_a_little_off_everywhere_is_refused_after_one_refinement(monkeypatch):
    # An extrinsic 2 cm / 2° off: every frame is prior_far, and the second look gives up
    # after the refinement from the prior's own pose (not three per frame, for as long
    # as the cell is miscalibrated).
    from tracker import posterior

    calls = []
    real = posterior.refine_whitened

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(posterior, "refine_whitened", counted)
    off = make_T(R_from_rotvec([0.0, np.radians(2.0), 0.0]), [0.02, 0.0, 0.0])
    pl = Pipeline(CAM, rd.TOOL_TRIANGLE, T_base_cam=np.eye(4), T_tcp_tool=np.eye(4))
    for i, (img, T) in enumerate(_frames(rd.TOOL_TRIANGLE, n=4)):
        calls.clear()
        res = pl.process(img, i * 16_666_667, i, T @ off)
        assert res.status == "ambiguous" and res.quality["reason"] == "prior_far", i
        assert len(calls) == 1, (i, len(calls))


@pytest.mark.parametrize("fuse", [False, True])
def test_a_degraded_pose_says_why_and_an_ok_one_has_no_reason(fuse):
    # A pass through the danger cylinder (seed 002), with the true pose as the prior.
    poses, s_true = tj.danger_cylinder_pass(20, depth=0.5)
    reasons, undecided_s = {}, []
    sel = SelectionConfig(fuse_prior=fuse)
    for i, T in enumerate(poses):
        img = rd.render(rd.Scene(CAM, T_cam_tool=T, effects=rd.Effects(noise_sigma=1.0)))
        pl = Pipeline(
            CAM, rd.TOOL_TRIANGLE, selection=sel, T_base_cam=np.eye(4), T_tcp_tool=np.eye(4)
        )
        res = pl.process(img, i, i, T)
        reasons.setdefault(str(res.status), set()).add(res.quality.get("reason"))
        assert res.quality.get("saturated") in (None, False)
        if res.status == "ambiguous":
            undecided_s.append(s_true[i])
    assert reasons["ok"] == {None}  # an ok pose has no reason
    if fuse:
        # The prior is a measurement: where vision alone is singular, the posterior holds
        # and says how well (its covariance), so nothing is degraded or ambiguous.
        assert set(reasons) == {"ok"}
        return
    # The prior only judges: near the cylinder two branches are both about as likely
    # given it (what seed 002's merging solutions mean), which is not for it to pick.
    assert reasons.get("degraded", set()) <= {"near_singular", "close_solutions", "uncertain"}
    assert reasons["ambiguous"] == {"prior_undecided"}
    assert all(abs(s) < 0.5 for s in undecided_s) and len(undecided_s) >= 2


def _sheared(T):
    T = T.copy()
    T[0, 1] += 0.05
    return T


def _reflected(T):
    T = T.copy()
    T[:3, 2] *= -1.0
    return T


@pytest.mark.parametrize(
    "spoil",
    [
        lambda T: np.full((4, 4), np.nan),  # the finding: all NaN
        lambda T: np.where(np.eye(4, dtype=bool), np.nan, T),
        lambda T: np.where(np.arange(16).reshape(4, 4) == 3, np.inf, T),
        lambda T: T * np.r_[1.01, 1.01, 1.01, 1.0][:, None],  # scaled: not a rotation
        _sheared,
        _reflected,
        lambda T: T.tolist(),  # a valid one as lists is still a prior (and fine)
    ],
)
def test_a_bad_prior_never_chooses_and_continuity_does_not_cover_for_it(spoil):
    T_base_cam = make_T(R_from_rotvec([0.3, -0.2, 0.1]), [0.2, -0.1, 0.9])
    T_tcp_tool = make_T(R_from_rotvec([0.0, 0.0, 0.5]), [0.0, 0.0, 0.04])
    pl = Pipeline(CAM, rd.TOOL_TRIANGLE, T_base_cam=T_base_cam, T_tcp_tool=T_tcp_tool)
    frames = list(_frames(rd.TOOL_TRIANGLE, n=8))
    # Two frames with the true prior: a pose is chosen, so continuity has a reference.
    for i, (img, T) in enumerate(frames[:2]):
        assert pl.process(img, i * 33_000_000, i, T_base_cam @ T @ inv(T_tcp_tool)).status.chosen
    bad = 0
    for i, (img, T) in enumerate(frames[2:], start=2):
        prior = spoil(T_base_cam @ T @ inv(T_tcp_tool))
        res = pl.process(img, i * 33_000_000, i, prior)
        if isinstance(prior, list):
            assert res.status.chosen and res.selected_by == "prior"
            continue
        bad += 1
        assert res.status == "ambiguous" and res.quality["reason"] == "bad_prior"
        assert res.T_cam_tool is None and len(res.candidates) >= 2
        assert pl.prior_from_robot(prior) is None
        assert validate(pose_message(res, "cam", 0)) == []
    assert pl.bad_priors == bad and (bad == 0) == (pl.last_bad_prior is None)


def test_non_rigid_extrinsics_are_refused_at_construction():
    T = make_T(R_from_rotvec([0.3, -0.2, 0.1]), [0.2, -0.1, 0.9])
    for key, bad in (("T_base_cam", np.full((4, 4), np.nan)), ("T_tcp_tool", 2 * T)):
        with pytest.raises(ValueError, match=key):
            Pipeline(CAM, rd.TOOL_TRIANGLE, **{"T_base_cam": T, "T_tcp_tool": T, key: bad})

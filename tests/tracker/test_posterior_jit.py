"""The compiled posterior (tracker.posterior_jit) against the NumPy path, on the same input.

The kernel-path functions of tracker.posterior_jit are called directly, so without numba
(the kernels' pure-Python bodies) the same assertions run. Tolerance: the kernels invert
and solve by Cholesky where NumPy uses LU, and sum in their own order; the two agree to
~cond·1e-16, so 1e-9 relative (to the largest entry of a matrix, to max(1, |x|) for a
scalar) is tight and still leaves room for the conditioning of these 6×6 problems.
Decisions (iterations, convergence, which start works) must be the same.
"""

import math

import numpy as np
import pytest

from tracker import jit, p3p
from tracker import posterior as po
from tracker import posterior_jit as pj
from tracker.marks import TOOL_TRIANGLE
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera, demo_rig
from tracker.transforms import R_from_rotvec, make_T, rotvec_from_R

RTOL = 1e-9
X = np.array(TOOL_TRIANGLE, dtype=np.float64)
CAM = demo_camera()
PRIOR = po.PriorModel(sigma_m=0.002, sigma_rad=math.radians(0.6))
PRIOR_INFO = np.linalg.inv(PRIOR.cov)


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    """Compile or load the kernels once for the module."""
    jit.warm_up(("tracker.posterior_jit",))


def _numpy(fn, *args, **kw):
    with jit.numpy_path():
        return fn(*args, **kw)


def _close(a, b, rtol: float = RTOL) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if not np.isfinite(b).all():
        return bool(np.array_equal(a, b))
    return bool(np.abs(a - b).max() <= rtol * max(1.0, np.abs(b).max()))


def _cov_close(a, b, rtol: float = RTOL) -> bool:
    """Covariances relative to their largest entry (metres² and radians² are small)."""
    a, b = np.asarray(a), np.asarray(b)
    if not np.isfinite(b).all():
        return bool(np.array_equal(a, b))
    return bool(np.abs(a - b).max() <= rtol * np.abs(b).max())


def _problems(n: int, seed: int) -> list[dict]:
    """Random views like the demo's: the mark 0.3–0.9 m away, tilted 5–65°, anisotropic
    vertex covariances, pixels with 0.1 px noise, a prior a σ or two off, and every P3P
    candidate of the noisy pixels."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        z = rng.uniform(0.3, 0.9)
        pos = np.array([[rng.uniform(-0.1, 0.1) * z, rng.uniform(-0.1, 0.1) * z, z]])
        T = tj.facing_pose(
            pos,
            np.radians([rng.uniform(5.0, 65.0)]),
            rng.uniform(0, 2 * np.pi, 1),
            rng.uniform(0, 2 * np.pi, 1),
            X.mean(0),
        )[0]
        C = []
        for a in rng.uniform(0.0, np.pi, 3):
            U = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            C.append(U @ np.diag([rng.uniform(0.05, 0.2) ** 2, rng.uniform(0.02, 0.08) ** 2]) @ U.T)
        C = np.array(C)
        m_px = CAM.project((X @ T[:3, :3].T) + T[:3, 3]) + rng.normal(0, 0.1, (3, 2))
        cands = [make_T(R, t) for R, t in p3p.solve(X, CAM.undistort(m_px))]
        if not cands:
            continue
        prior_T = po.perturb(T, rng.normal(0, 1.0, 6) * np.array([0.002] * 3 + [0.01] * 3))
        out.append({"T": T, "C": C, "m_px": m_px, "cands": cands, "prior_T": prior_T})
    return out


PROBLEMS = _problems(40, seed=7)


def _rendered() -> list[dict]:
    """Detections of rendered frames (the detector on its NumPy path), with the demo rig's
    prior: what the pipeline passes, vertices in the detector's own labels."""
    from tracker.detect import TriangleDetector

    cam = demo_camera(640, 480)
    T = tj.smooth_random(8, 30.0, seed=3, depth=(0.4, 0.6), lateral=0.1, max_tilt=np.radians(50))
    rig = demo_rig()
    reps = rig.report(T)
    det = TriangleDetector(camera=cam)
    out = []
    with jit.numpy_path():
        for i, Ti in enumerate(T):
            img = rd.render(rd.Scene(cam, T_cam_tool=Ti, effects=rd.Effects(noise_sigma=2, seed=i)))
            d = det.detect(img, i * 33_333_333)
            if d is None:
                continue
            cands = [make_T(R, t) for R, t in p3p.solve(X, d.normalized)]
            if cands:
                prior = np.linalg.inv(rig.T_base_cam) @ reps[i] @ rig.T_tcp_tool
                K = cam.K
                m_px = d.normalized @ K[:2, :2].T + K[:2, 2]
                out.append({"C": d.vertex_cov, "m_px": m_px, "cands": cands, "prior_T": prior})
    return out


@pytest.fixture(scope="module")
def rendered():
    r = _rendered()
    assert len(r) >= 5
    return r


def _pinhole():
    from tracker.camera import CameraModel

    return CameraModel(K=CAM.K, D=np.zeros(5), width=CAM.width, height=CAM.height)


def _check_scores(Ts, infos, ref_T, ref_cov, ref_info, folded=None):
    """score_branches on both paths, and (folded = (X, Ws, camera)) score_candidates."""
    b = _numpy(po.score_branches, Ts, infos, ref_T, ref_cov, ref_info)
    runs = [pj.score_branches(Ts, infos, ref_T, ref_cov, ref_info)]
    if folded is not None:
        runs.append(pj.score_candidates(*folded, Ts, ref_T, ref_cov, ref_info))
    for a in runs:
        assert len(a) == len(b) == len(Ts)
        for sa, sb in zip(a, b, strict=True):
            assert isinstance(sa, po.BranchScore)
            assert _close(sa.log_evidence, sb.log_evidence), (sa.log_evidence, sb.log_evidence)
            assert _close(sa.chi2, sb.chi2), (sa.chi2, sb.chi2)
            assert _close(sa.step, sb.step)
            assert _cov_close(sa.cov, sb.cov)
            assert _cov_close(sa.vision_info, sb.vision_info)


def _check_map(a: po.MapResult, b: po.MapResult):
    assert (a.iterations, a.converged) == (b.iterations, b.converged)
    assert _close(a.T_cam_tool, b.T_cam_tool)
    assert _cov_close(a.cov, b.cov)
    for f in ("cost", "chi2_image"):
        assert _close(getattr(a, f), getattr(b, f), 1e-7), f  # ≈ 0 at a P3P pose: absolute
    assert (a.chi2_prior is None) == (b.chi2_prior is None)
    if b.chi2_prior is not None:
        assert _close(a.chi2_prior, b.chi2_prior)


def _whole_problem(p: dict, cam) -> None:
    W = pj.vertex_whitening(p["C"])
    assert _close(W, _numpy(po.vertex_whitening, p["C"]))
    Ts = p["cands"]
    infos = pj.vision_informations(X, [W] * len(Ts), cam, Ts)
    ref = _numpy(po.vision_informations, X, [W] * len(Ts), cam, Ts)
    assert all(_cov_close(a, b) for a, b in zip(infos, ref, strict=True))
    prior_T = p["prior_T"]
    folded = (X, [W] * len(Ts), cam)
    _check_scores(Ts, ref, prior_T, PRIOR.cov, PRIOR_INFO, folded)
    # continuity: a reference covariance that is not the prior's, inverted by the kernel
    ref_cov = PRIOR.cov * 4.0 + 1e-7 * np.outer(np.arange(6.0), np.arange(6.0))
    _check_scores(Ts, ref, Ts[0], ref_cov, None, folded)
    for T in Ts:
        assert _cov_close(
            pj.posterior_covariance(X, W, cam, T, prior_T, PRIOR_INFO),
            _numpy(po.posterior_covariance, X, W, cam, T, prior_T, PRIOR_INFO),
        )
        for args in ((prior_T, PRIOR), (None, None)):
            for T0 in (T, po.perturb(T, [1e-3, -2e-3, 3e-3, 0.02, -0.01, 0.015])):
                a = pj.refine_whitened(X, p["m_px"], W, cam, T0, *args, max_iter=20)
                b = _numpy(po.refine_whitened, X, p["m_px"], W, cam, T0, *args, max_iter=20)
                _check_map(a, b)


def test_the_kernels_give_the_numpy_paths_scores_maps_and_covariances():
    for p in PROBLEMS:
        _whole_problem(p, CAM)


def test_the_same_on_rendered_detections(rendered):
    cam = _pinhole()  # the pipeline's: undistorted vertices
    for p in rendered:
        _whole_problem(p, cam)


def test_an_unconverged_run_stops_after_the_same_iterations():
    p = PROBLEMS[0]
    W = pj.vertex_whitening(p["C"])
    T0 = po.perturb(p["T"], [0.01, 0.01, 0.05, 0.1, -0.1, 0.1])
    for k in (1, 2, 3, 5, 20):
        a = pj.refine_whitened(X, p["m_px"], W, CAM, T0, p["prior_T"], PRIOR, max_iter=k)
        b = _numpy(po.refine_whitened, X, p["m_px"], W, CAM, T0, p["prior_T"], PRIOR, max_iter=k)
        _check_map(a, b)
        assert a.iterations == min(k, a.iterations) and (k > 1 or not a.converged)


def test_behind_the_camera_is_a_value_error_on_both_paths():
    p = PROBLEMS[1]
    W = pj.vertex_whitening(p["C"])
    back = p["T"].copy()
    back[2, 3] = -0.5
    for fn, args in (
        ("vision_informations", (X, [W], CAM, [back])),
        ("posterior_covariance", (X, W, CAM, back, p["prior_T"], PRIOR_INFO)),
        ("refine_whitened", (X, p["m_px"], W, CAM, back, p["prior_T"], PRIOR)),
    ):
        for f in (getattr(pj, fn), lambda *a, fn=fn: _numpy(getattr(po, fn), *a)):
            with pytest.raises(ValueError, match="behind the camera"):
                f(*args)


def test_bad_vertex_covariances_are_the_same_value_error():
    good = PROBLEMS[0]["C"]
    for C, what in (
        (np.where(np.arange(12).reshape(3, 2, 2) == 5, np.nan, good), "expected finite"),
        (good * [[[1.0]], [[-1.0]], [[1.0]]], "not positive definite"),
        (np.array([[[1.0, 2.0], [2.0, 1.0]]] * 3), "not positive definite"),
        (np.eye(2), "expected finite"),
    ):
        for f in (pj.vertex_whitening, lambda C: _numpy(po.vertex_whitening, C)):
            with pytest.raises(ValueError, match=what):
                f(C)


def test_singular_information_is_reported_as_the_numpy_path_does():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(6, 6))
    J[:, 5] = J[:, 4]  # rank 5: a direction nothing sees
    for info in (np.zeros((6, 6)), J.T @ J, -np.eye(6), np.diag([1.0, 1, 1, 1, 1, np.inf])):
        for checked in (True, False):
            a = pj.covariance_from_information(info, checked)
            b = _numpy(po.covariance_from_information, info, checked)
            assert np.array_equal(a, b) or _cov_close(a, b)
    A = rng.normal(size=(6, 6))
    info = A @ A.T + np.eye(6)
    assert _cov_close(pj.covariance_from_information(info), np.linalg.inv(info))
    # A branch whose H = Hv + P is not positive definite: the NumPy path's answer.
    Ts = PROBLEMS[0]["cands"]
    bad = np.array([np.diag([-1e9, 0, 0, 0, 0, 0.0])] * len(Ts))  # det H < 0
    a = pj.score_branches(Ts, bad, Ts[0], PRIOR.cov, PRIOR_INFO)
    b = _numpy(po.score_branches, Ts, bad, Ts[0], PRIOR.cov, PRIOR_INFO)
    assert [s.log_evidence for s in a] == [s.log_evidence for s in b] == [-math.inf] * len(Ts)
    assert [s.chi2 for s in a] == [s.chi2 for s in b]
    assert pj.score_branches([], bad[:0], Ts[0], PRIOR.cov) == []


def test_without_a_prior_on_the_danger_cylinder_both_paths_agree():
    from tracker.singularity import circumcircle

    centre, rho, n = circumcircle(X)
    for s in (0.3, 0.03, 0.003):
        C = centre + rho * (1 + s) * np.array([math.cos(0.7), math.sin(0.7), 0.0]) + 0.4 * n
        z = X.mean(0) - C
        z /= np.linalg.norm(z)
        x = np.cross([0.0, 1.0, 0.3], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        T = make_T(R, -R @ C)
        m = CAM.project(X @ R.T + T[:3, 3])
        W = pj.vertex_whitening(np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)))
        a = pj.refine_whitened(X, m, W, CAM, T)
        b = _numpy(po.refine_whitened, X, m, W, CAM, T)
        assert (a.iterations, a.converged) == (b.iterations, b.converged)
        # The covariance is as ill-conditioned as vision: cond ~ 1/s² of LU vs Cholesky.
        assert _cov_close(a.cov, b.cov, 1e-9 / s**2)


def test_perturb_difference_and_sigmas():
    rng = np.random.default_rng(11)
    for _ in range(50):
        T = make_T(R_from_rotvec(rng.normal(size=3)), rng.normal(size=3))
        d = rng.normal(size=6) * [0.01, 0.01, 0.01, 0.5, 0.5, 0.5]
        assert _close(pj.perturb(T, d), _numpy(po.perturb, T, d))
        T2 = make_T(R_from_rotvec(rng.normal(size=3) * 1.5), rng.normal(size=3))
        assert _close(pj.difference(T2, T), _numpy(po.difference, T2, T))
        A = rng.normal(size=(6, 6))
        C = A @ A.T * 1e-6
        assert _close(pj.sigmas(C), _numpy(po.sigmas, C))
    assert pj.perturb(np.eye(4), [0, 0, 0, 0, 0, 0.0]).tolist() == np.eye(4).tolist()
    assert pj.sigmas(np.full((6, 6), np.inf)) == (math.inf, math.inf)
    C = np.eye(6)
    C[2, 4] = np.nan
    assert pj.sigmas(C) == _numpy(po.sigmas, C) == (math.inf, math.inf)


@pytest.mark.parametrize("gap", [0.05, 1e-3, 1e-6, 1e-9, 0.0])
def test_the_rotation_log_is_accurate_near_pi(gap):
    # beyond 3.1 rad the kernels take their own scalar branch, the NumPy path the
    # quaternion; at π itself the sign of the axis is either.
    rng = np.random.default_rng(int(gap * 1e9) + 1)
    for _ in range(20):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        rv = (math.pi - gap) * axis
        T_ref = make_T(R_from_rotvec(rng.normal(size=3)), rng.normal(size=3))
        T = make_T(R_from_rotvec(rv) @ T_ref[:3, :3], rng.normal(size=3))
        a = pj.difference(T, T_ref)[3:]
        b = _numpy(po.difference, T, T_ref)[3:]
        direct = pj.log_so3_near_pi(tuple(map(tuple, R_from_rotvec(rv).tolist())))
        for x in (a, np.array(direct)):
            if gap < 1e-8 and x @ b < 0:
                x = -x
            assert np.abs(x - b).max() < 1e-9, (x, b)
            assert np.abs(R_from_rotvec(x) - R_from_rotvec(b)).max() < 1e-12
        assert np.abs(rotvec_from_R(R_from_rotvec(rv)) - b).max() < 1e-8 or gap < 1e-8

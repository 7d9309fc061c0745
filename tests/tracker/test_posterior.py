"""tracker.posterior: the MAP pose of the three vertices (+ the robot prior) and its
covariance. Exact on noise-free input, closed-form Jacobians against finite differences,
and calibrated (NEES ≈ χ²(6)) on synthetic problems drawn like the demo's."""

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
import pytest

from tracker import p3p
from tracker import posterior as po
from tracker.camera import CameraModel
from tracker.marks import TOOL_TRIANGLE
from tracker.sim.scenes import demo_camera
from tracker.sim.trajectory import facing_pose
from tracker.singularity import circumcircle, cylinder_distance_of
from tracker.transforms import apply, make_T, pose_error

X = TOOL_TRIANGLE
CAM = demo_camera()
PRIOR = po.PriorModel(sigma_m=0.002, sigma_rad=math.radians(0.6))
CHI2_6_95 = 12.5916  # χ²(6) 95 % quantile
ISO = np.broadcast_to(np.eye(2) * 0.08**2, (3, 2, 2)).copy()  # σ = 0.08 px


def _pose(distance=0.6, tilt_deg=30.0, tilt_dir=0.4, spin=0.3, centre=(0.01, -0.02)) -> np.ndarray:
    """T_cam_tool of the mark's centroid at (centre·z, z), facing the camera, tilted."""
    z = distance
    pos = np.array([[centre[0] * z, centre[1] * z, z]])
    return facing_pose(
        pos, np.array([math.radians(tilt_deg)]), np.array([tilt_dir]), np.array([spin]), X.mean(0)
    )[0]


def _pixels(T: np.ndarray) -> np.ndarray:
    return CAM.project(apply(T, X))


def _anisotropic(rng: np.random.Generator) -> np.ndarray:
    """Vertex covariances (3, 2, 2) like the detector's: elongated along an edge, σ 0.05
    and 0.15 px, each vertex its own direction."""
    out = []
    for a in rng.uniform(0.0, np.pi, 3):
        U = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        out.append(U @ np.diag([0.15**2, 0.05**2]) @ U.T)
    return np.array(out)


# ---- exact


@pytest.mark.parametrize("with_prior", [False, True])
@pytest.mark.parametrize("tilt_deg", [3.0, 30.0, 60.0])
def test_noise_free_vertices_give_the_pose(with_prior, tilt_deg):
    T = _pose(tilt_deg=tilt_deg)
    # Near a P3P pose (as a candidate is): 0.1 mm, 0.1°. Near fronto-parallel, 1° away
    # would already be nearer the other branch of the flip than this one.
    T0 = po.perturb(T, [1e-4, -5e-5, 1e-4, 1e-3, -1.5e-3, 1e-3])
    kw = {"prior_T": T, "prior": PRIOR} if with_prior else {}
    r = po.refine(X, _pixels(T), ISO, CAM, T0, **kw)
    assert r.converged and r.iterations < 10
    # To a few 1e-5 of its own σ: refine stops there, far below what pixels can say (at
    # 3° of tilt that is still ~2e-7 rad about the weak axis).
    d = po.difference(r.T_cam_tool, T)
    assert d @ np.linalg.solve(r.cov, d) < 1e-9
    assert r.cost < 1e-9 and r.chi2_image < 1e-9
    assert (r.chi2_prior is None) is not with_prior
    assert r.cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(r.cov) > 0)


def test_without_a_prior_the_result_is_the_p3p_pose():
    rng = np.random.default_rng(5)
    T = _pose(tilt_deg=40.0)
    m = _pixels(T) + rng.normal(0.0, 0.3, (3, 2))
    for R, t in p3p.solve(X, CAM.undistort(m)):
        T0 = make_T(R, t)
        r = po.refine(X, m, ISO, CAM, T0)
        dt, dr = pose_error(r.T_cam_tool, T0)
        assert dt < 1e-9 and dr < 1e-9  # every branch is its own exact solution
        assert r.cost < 1e-12 and r.converged


def test_the_covariance_is_the_propagated_vertex_covariance():
    # Exactly determined: cov = J⁻¹ Σ J⁻ᵀ with J the pixel Jacobian in δ.
    rng = np.random.default_rng(2)
    T = _pose(tilt_deg=35.0)
    C = _anisotropic(rng)
    r = po.refine(X, _pixels(T), C, CAM, T)
    _, J = po.image_jacobian(X, T, CAM)
    S = np.zeros((6, 6))
    for i in range(3):
        S[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = C[i]
    Ji = np.linalg.inv(J)
    assert np.allclose(r.cov, Ji @ S @ Ji.T, rtol=1e-8, atol=0.0)


def _camera_near_cylinder(s: float, height: float = 0.4, phi: float = 0.7) -> np.ndarray:
    """T_cam_tool of a camera at cylinder distance s from the mark's danger cylinder,
    ``height`` m above the mark's plane, looking at its centroid."""
    centre, rho, n = circumcircle(X)
    C = centre + rho * (1 + s) * np.array([math.cos(phi), math.sin(phi), 0.0]) + height * n
    z = X.mean(0) - C
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.3], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return make_T(R, -R @ C)


def test_the_covariance_blows_up_towards_the_danger_cylinder():
    # Exactly determined, so the covariance says what three points can say: near the
    # cylinder (s → 0) the pose's largest σ grows without bound.
    print("\nlargest σ of the vision-only pose (σ = 0.08 px) against cylinder distance s")
    sig = {}
    for s in (3.0, 1.0, 0.3, 0.1, 0.03, 0.01, 0.003):
        T = _camera_near_cylinder(s)
        assert abs(cylinder_distance_of(X, T) - s) < 1e-9
        r = po.refine(X, _pixels(T), ISO, CAM, T)
        sig[s] = math.sqrt(np.max(np.linalg.eigvalsh(r.cov)))
        print(f"  s = {s:<6} σ_max = {sig[s]:.3g}")
    vals = list(sig.values())
    assert all(b > a for a, b in itertools.pairwise(vals))  # monotone as s falls
    assert sig[0.003] > 50.0 * sig[1.0]


# ---- Jacobians against central finite differences


def _fd(f, T: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """d f(perturb(T, δ)) / dδ by central differences, (len f, 6)."""
    cols = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        cols.append((f(po.perturb(T, d)) - f(po.perturb(T, -d))) / (2.0 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("tilt_deg", [0.0, 25.0, 55.0])
def test_the_image_jacobian_matches_finite_differences(tilt_deg):
    # Strong distortion and tangential terms, so every term of the closed form counts.
    cam = CameraModel(K=CAM.K, D=np.array([-0.3, 0.12, 0.004, -0.003, -0.02]))
    T = _pose(tilt_deg=tilt_deg, centre=(0.3, 0.2))
    px, J = po.image_jacobian(X, T, cam)
    assert np.allclose(px, cam.project(apply(T, X)), rtol=0.0, atol=1e-10)
    num = _fd(lambda Tp: cam.project(apply(Tp, X)).ravel(), T)
    assert np.max(np.abs(J - num)) < 1e-6 * np.max(np.abs(J))


@pytest.mark.parametrize("angle", [0.0, 1e-7, 0.01, 0.5, 3.0, 3.13])
def test_the_prior_jacobian_matches_finite_differences(angle):
    T = _pose()
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    T_prior = po.perturb(T, np.r_[0.003, -0.002, 0.001, angle * axis])
    r, J = po.prior_jacobian(T, T_prior)
    assert np.allclose(po.perturb(T_prior, r), T, atol=1e-12)
    num = _fd(lambda Tp: po.difference(Tp, T_prior), T)
    assert np.max(np.abs(J - num)) < 1e-6 * np.max(np.abs(J))


def test_perturb_and_difference_are_the_ros_convention():
    # Position along the camera's axes, rotation about the camera's fixed axes: a δ of pure
    # rotation leaves the translation alone and turns R on the left.
    T = _pose()
    d = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    Tp = po.perturb(T, d)
    assert np.allclose(Tp[:3, 3], T[:3, 3])
    c, s = math.cos(0.2), math.sin(0.2)
    assert np.allclose(Tp[:3, :3], np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ T[:3, :3])
    d = np.array([0.01, -0.02, 0.03, 0.1, -0.2, 0.3])
    assert np.allclose(po.difference(po.perturb(T, d), T), d, atol=1e-12)


def test_a_start_too_far_for_the_iterations_is_reported_unconverged():
    T = _pose()
    T0 = po.perturb(T, [0.01, 0.01, 0.05, 0.1, -0.1, 0.1])
    r = po.refine(X, _pixels(T), ISO, CAM, T0, T, PRIOR, max_iter=1)
    assert r.iterations == 1 and not r.converged
    assert pose_error(r.T_cam_tool, T)[0] > 1e-6
    assert po.refine(X, _pixels(T), ISO, CAM, T0, T, PRIOR).converged


# ---- bad input


def test_bad_input_is_a_value_error():
    T = _pose()
    m = _pixels(T)
    with pytest.raises(ValueError, match="m_px is not finite"):
        po.refine(X, np.where(np.eye(3, 2) > 0, np.nan, m), ISO, CAM, T)
    with pytest.raises(ValueError, match="T0 is not finite"):
        po.refine(X, m, ISO, CAM, np.full((4, 4), np.inf))
    with pytest.raises(ValueError, match="prior_T is not finite"):
        po.refine(X, m, ISO, CAM, T, np.full((4, 4), np.nan), PRIOR)
    with pytest.raises(ValueError, match="vertex_cov_px has shape"):
        po.refine(X, m, np.eye(2), CAM, T)
    with pytest.raises(ValueError, match="not positive definite"):
        po.refine(X, m, np.zeros((3, 2, 2)), CAM, T)
    with pytest.raises(ValueError, match="not symmetric"):
        po.refine(X, m, ISO + np.array([[0.0, 1e-3], [0.0, 0.0]]), CAM, T)
    with pytest.raises(ValueError, match="both or neither"):
        po.refine(X, m, ISO, CAM, T, prior=PRIOR)
    with pytest.raises(ValueError, match="behind the camera"):
        po.refine(X, m, ISO, CAM, po.perturb(T, [0, 0, -1.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="sigma_rad"):
        po.PriorModel(0.002, float("nan"))


# ---- calibration on synthetic problems like the demo's


@dataclass
class Trial:
    tilt_deg: float
    s: float  # cylinder distance
    e_vision: np.ndarray  # (6,) vision-only MAP − truth, the module's convention
    e_map: np.ndarray  # (6,) with the prior
    e_prior: np.ndarray  # (6,) the prior − truth
    nees_vision: float
    nees_map: float


def _trials(n: int, seed: int, cov: str, tilt_range=(0.0, 60.0)) -> list[Trial]:
    """n poses at 0.4–0.8 m, tilted ``tilt_range`` (deg), anywhere in the 640×480 view;
    vertices perturbed with the stated covariance, a prior drawn from PriorModel about the
    truth. The start is the P3P candidate nearest the truth (choosing a branch is not
    refine's job)."""
    rng = np.random.default_rng(seed)
    f = CAM.K[0, 0]
    out = []
    while len(out) < n:
        z = rng.uniform(0.4, 0.8)
        u, v = rng.uniform(60, 580) - CAM.K[0, 2], rng.uniform(60, 420) - CAM.K[1, 2]
        tilt = rng.uniform(*tilt_range)
        T = _pose(z, tilt, rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi), (u / f, v / f))
        C = ISO if cov == "iso" else _anisotropic(rng)
        noise = np.array([rng.multivariate_normal(np.zeros(2), C[i]) for i in range(3)])
        m = _pixels(T) + noise
        sols = [make_T(R, t) for R, t in p3p.solve(X, CAM.undistort(m))]
        if not sols:
            continue
        T0 = min(
            sols, key=lambda Tc: np.linalg.norm(po.difference(Tc, T) / [1, 1, 1, 0.1, 0.1, 0.1])
        )
        d = np.r_[rng.normal(0, PRIOR.sigma_m, 3), rng.normal(0, PRIOR.sigma_rad, 3)]
        T_prior = po.perturb(T, d)
        rv = po.refine(X, m, C, CAM, T0)
        rm = po.refine(X, m, C, CAM, T0, T_prior, PRIOR)
        ev, em = po.difference(rv.T_cam_tool, T), po.difference(rm.T_cam_tool, T)
        out.append(
            Trial(
                tilt,
                cylinder_distance_of(X, T),
                ev,
                em,
                d,
                float(ev @ np.linalg.solve(rv.cov, ev)),
                float(em @ np.linalg.solve(rm.cov, em)),
            )
        )
    return out


@pytest.fixture(scope="module", params=["iso", "aniso"])
def trials(request):
    return request.param, _trials(400, seed=11 if request.param == "iso" else 12, cov=request.param)


def _well_conditioned(t: Trial) -> bool:
    """Vision alone is linear enough to be calibrated: away from the danger cylinder, and
    tilted enough that the two P3P branches of the Necker flip are not merging."""
    return abs(t.s) > 0.2 and t.tilt_deg > 15.0


def _nees_row(name: str, nees: np.ndarray) -> tuple[float, float]:
    mean, inside = float(np.mean(nees)), float(np.mean(nees < CHI2_6_95))
    print(f"  {name:<32} {len(nees):>5} {mean:>10.2f} {100 * inside:>9.1f} %")
    return mean, inside


def test_the_covariance_is_calibrated(trials):
    cov, ts = trials
    print(f"\nNEES, vertex covariance {cov}, prior 2 mm / 0.6°")
    print(f"  {'':<32} {'n':>5} {'mean':>10} {'≤ 12.59':>11}")
    mean, inside = _nees_row("with the prior, all", np.array([t.nees_map for t in ts]))
    assert 4.5 <= mean <= 8.0 and 0.90 <= inside <= 0.98
    good = [t for t in ts if _well_conditioned(t)]
    assert len(good) > 0.5 * len(ts)
    mean, inside = _nees_row(
        "vision only, |s|>0.2, tilt>15°", np.array([t.nees_vision for t in good])
    )
    assert 4.5 <= mean <= 8.0 and 0.90 <= inside <= 0.98
    _nees_row("vision only, all (not asserted)", np.array([t.nees_vision for t in ts]))


def _error_table(title: str, ts: list[Trial]) -> dict[str, np.ndarray]:
    errs = {
        "vision only": np.array([np.abs(t.e_vision) for t in ts]).mean(0),
        "prior": np.array([np.abs(t.e_prior) for t in ts]).mean(0),
        "MAP": np.array([np.abs(t.e_map) for t in ts]).mean(0),
    }
    print(f"\n{title}: mean |error| per component (n = {len(ts)})")
    print(f"  {'':<12} {'x mm':>7} {'y mm':>7} {'z mm':>7} {'rx °':>7} {'ry °':>7} {'rz °':>7}")
    for name, e in errs.items():
        vals = np.r_[e[:3] * 1e3, np.degrees(e[3:])]
        print(f"  {name:<12} " + " ".join(f"{v:7.3f}" for v in vals))
    return errs


def test_the_map_is_never_worse_than_either_alone(trials):
    cov, ts = trials
    errs = _error_table(f"vertex covariance {cov}", ts)
    assert np.all(errs["MAP"] <= errs["vision only"])
    assert np.all(errs["MAP"] <= errs["prior"])


def test_near_fronto_parallel_the_rotation_stays_within_the_prior():
    # Tilt 5–8°: the two P3P branches are close and vision alone knows the out-of-plane
    # rotation poorly; with the prior it is no worse than the prior's σ on every axis.
    ts = _trials(150, seed=21, cov="aniso", tilt_range=(5.0, 8.0))
    errs = _error_table("near fronto-parallel, tilt 5–8°", ts)
    rms = np.sqrt(np.mean([t.e_map[3:] ** 2 for t in ts], axis=0))
    print("  MAP rotation RMS per axis (°):", np.round(np.degrees(rms), 3))
    assert np.all(rms <= PRIOR.sigma_rad)
    assert np.all(errs["MAP"][3:] <= errs["prior"][3:])


def test_cost_per_call():
    # Printed, not asserted: speed belongs in benchmarks.
    rng = np.random.default_rng(4)
    T = _pose()
    m = _pixels(T) + rng.normal(0.0, 0.08, (3, 2))
    T_prior = po.perturb(T, [0.002, -0.001, 0.001, 0.005, -0.008, 0.004])
    for kw, name in (({}, "vision only"), ({"prior_T": T_prior, "prior": PRIOR}, "with prior")):
        r = po.refine(X, m, ISO, CAM, T, **kw)
        n = 200
        t0 = time.perf_counter()
        for _ in range(n):
            po.refine(X, m, ISO, CAM, T, **kw)
        us = (time.perf_counter() - t0) / n * 1e6
        print(f"\nrefine, {name}: {us:.0f} µs per call ({r.iterations} iterations)")
        assert r.converged


def test_a_small_first_step_from_the_branch_is_the_map_already():
    # The pipeline's fast path (tracker.pipeline.Pipeline._map): a Gauss–Newton step from
    # the P3P branch (image residual zero) within LINEAR_STEP_M / _RAD lands on refine()'s
    # MAP to 1 % of its σ (typically 0.2 %); the scoring's covariance (linearised at the
    # branch, the prior's residual Jacobian taken as I) is refine()'s to 3 %.
    from tracker.pipeline import LINEAR_STEP_M, LINEAR_STEP_RAD

    pin = CameraModel(K=CAM.K, D=np.zeros(5), width=CAM.width, height=CAM.height)
    rng = np.random.default_rng(8)
    f = CAM.K[0, 0]
    fast = 0
    for _ in range(300):
        z = rng.uniform(0.4, 0.8)
        u, v = rng.uniform(60, 580) - CAM.K[0, 2], rng.uniform(60, 420) - CAM.K[1, 2]
        tilt = rng.uniform(10.0, 60.0)
        T = _pose(z, tilt, rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi), (u / f, v / f))
        C = _anisotropic(rng)
        m = pin.project(apply(T, X)) + [rng.multivariate_normal(np.zeros(2), c) for c in C]
        sols = [make_T(R, t) for R, t in p3p.solve(X, pin.undistort(m))]
        T0 = min(sols, key=lambda Tc: pose_error(Tc, T)[1])
        d = np.r_[rng.normal(0, PRIOR.sigma_m, 3), rng.normal(0, PRIOR.sigma_rad, 3)]
        T_prior = po.perturb(T, d)
        W = po.vertex_whitening(C)
        (score,) = po.score_branches(
            [T0], [po.vision_information(X, W, pin, T0)], T_prior, PRIOR.cov
        )
        if not (
            np.linalg.norm(score.step[:3]) <= LINEAR_STEP_M
            and np.linalg.norm(score.step[3:]) <= LINEAR_STEP_RAD
        ):
            continue
        fast += 1
        r = po.refine(X, m, C, pin, T0, T_prior, PRIOR)
        e = po.difference(po.perturb(T0, score.step), r.T_cam_tool)
        assert e @ np.linalg.solve(r.cov, e) < 1e-4
        L = np.linalg.cholesky(r.cov)
        white = np.linalg.solve(L, np.linalg.solve(L, score.cov).T)  # L⁻¹ C L⁻ᵀ: I if same
        assert np.abs(white - np.eye(6)).max() < 3e-2
        # ... and the one taken at the step's end, as the pipeline publishes, to 1e-3.
        C1 = po.posterior_covariance(X, W, pin, po.perturb(T0, score.step), T_prior,
                                     np.linalg.inv(PRIOR.cov))  # fmt: skip
        white = np.linalg.solve(L, np.linalg.solve(L, C1).T)
        assert np.abs(white - np.eye(6)).max() < 1e-3
    assert fast >= 100  # a common case, not a corner (a third to a half of frames)

"""Issue 15's choice of pose (docs/pose-schema.md, "How a pose is chosen", "covariance"):
the branch evidence of :func:`tracker.posterior.score_branches` against independent
forms of it, its calibration on many synthetic problems, the pipeline near
fronto-parallel with and without fusing the prior, continuity by the constant-velocity
model without one, and the published covariance of a fused pose against the prior's and
vision's alone."""

import math
import types
from dataclasses import dataclass, replace

import numpy as np
import pytest

from tracker import posterior as po
from tracker.camera import CameraModel
from tracker.marks import TOOL_TRIANGLE
from tracker.pipeline import Pipeline, SelectionConfig
from tracker.schema import Status
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.problems import triangle_set
from tracker.singularity import circumcircle, cylinder_distance_of
from tracker.transforms import make_T, rotation_angle

X = TOOL_TRIANGLE
CAM = CameraModel.ideal(800.0, 640, 480)  # triangle_set's camera: f = 800 px, 640×480
SEL = SelectionConfig()
#: (6,) the configured prior's σ per axis: m, m, m, rad, rad, rad.
PRIOR_SIGMA = np.sqrt(np.diag(SEL.prior.cov))
LOG_DECISIVE = math.log(SEL.min_branch_ratio)
CHI2_6_95 = 12.5916  # χ²(6) 95 % quantile
WRONG_ROT = math.radians(5.0)  # as tracker.app.evaluate: further is wrong, nearest or not


# ---- helpers


def _anisotropic(rng: np.random.Generator) -> np.ndarray:
    """Vertex covariances (3, 2, 2) px² like the detector's: σ 0.15 px along an edge and
    0.05 px across it, each vertex its own direction."""
    out = []
    for a in rng.uniform(0.0, np.pi, 3):
        U = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        out.append(U @ np.diag([0.15**2, 0.05**2]) @ U.T)
    return np.array(out)


def _candidates(pl: Pipeline, m: np.ndarray, tracked: bool = False) -> list:
    """The pipeline's front-facing P3P candidates of normalised vertices m (3, 2)."""
    return pl._candidates(types.SimpleNamespace(normalized=m, tracked=tracked))


def _order(shift: int) -> list[int]:
    return [(i + shift) % 3 for i in range(3)]


def _infos(cands: list, C: np.ndarray) -> list[np.ndarray]:
    """Vision information (6, 6) of each candidate, its vertex covariance C (3, 2, 2) in
    its own labelling, as the pipeline computes it."""
    W = {s: po.vertex_whitening(C[_order(s)]) for s in {c.shift for c in cands}}
    return [po.vision_information(X, W[c.shift], CAM, c.T_cam_tool) for c in cands]


def _nearest(Ts: list[np.ndarray], R_true: np.ndarray) -> int:
    """Index of the pose of Ts nearest R_true (3, 3) in rotation: the right branch, as
    ``tracker.app.evaluate.judge`` defines it."""
    return min(range(len(Ts)), key=lambda k: rotation_angle(Ts[k][:3, :3].T @ R_true))


def _view_tilt(T: np.ndarray) -> float:
    """Angle (rad) between the mark's normal and the line of sight to its centroid: near
    0 the Necker pair of P3P branches merges (fronto-parallel)."""
    n = T[:3, 2]
    q = T[:3, :3] @ X.mean(0) + T[:3, 3]
    return math.acos(min(1.0, abs(n @ q) / np.linalg.norm(q)))


def _noisy_prior(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """T (4, 4) moved by an error drawn from the configured prior's σ."""
    return po.perturb(T, rng.normal(0.0, 1.0, 6) * PRIOR_SIGMA)


def _blockdiag(C: np.ndarray) -> np.ndarray:
    S = np.zeros((6, 6))
    for i in range(3):
        S[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = C[i]
    return S


def _pixels(m: np.ndarray) -> np.ndarray:
    return m @ CAM.K[:2, :2].T + CAM.K[:2, 2]


def _normalised(px: np.ndarray) -> np.ndarray:
    return (px - CAM.K[:2, 2]) / np.diag(CAM.K)[:2]


def _random_spd(rng: np.random.Generator) -> np.ndarray:
    """A full (6, 6) reference covariance, like a motion model's: correlated, σ of a few
    mm and tenths of a degree."""
    A = rng.normal(size=(6, 6)) * np.r_[[2e-3] * 3, [1e-2] * 3][:, None]
    return A @ A.T + np.diag(PRIOR_SIGMA**2) * 0.1


# ---- 1. score_branches against independent forms


def _image_space_evidence(Tb, ref_T, ref_cov, C, shift) -> tuple[float, float]:
    """χ² and log p(pixels | branch) (up to a constant shared by every branch of a
    frame) computed in pixel space, without score_branches' Woodbury algebra: the
    branch reprojects the vertices exactly, so the pixels are N(J δ, Σ + J Σref Jᵀ) for
    δ = difference(ref_T, Tb) the reference's offset, J the pixel Jacobian (6, 6) at the
    branch, Σ the vertex covariance (6, 6) in the branch's labelling."""
    _, J = po.image_jacobian(X, Tb, CAM)
    S = _blockdiag(C[_order(shift)]) + J @ ref_cov @ J.T
    y = J @ po.difference(ref_T, Tb)
    chi2 = float(y @ np.linalg.solve(S, y))
    return chi2, -0.5 * chi2 - 0.5 * float(np.linalg.slogdet(S)[1])


@pytest.mark.parametrize("ref_kind", ["prior", "full"])
def test_chi2_and_evidence_match_the_direct_forms(ref_kind):
    rng = np.random.default_rng(31)
    pl = Pipeline(CAM, X)
    P = triangle_set(60, seed=31)
    checked = 0
    for i in range(len(P.m)):
        T = make_T(P.R[i], P.t[i])
        C = _anisotropic(rng)
        cands = _candidates(pl, P.m[i])
        infos = _infos(cands, C)
        ref_cov = SEL.prior.cov if ref_kind == "prior" else _random_spd(rng)
        ref_T = po.perturb(T, rng.multivariate_normal(np.zeros(6), ref_cov))
        scores = po.score_branches([c.T_cam_tool for c in cands], infos, ref_T, ref_cov)
        assert len(scores) == len(cands)
        direct = [_image_space_evidence(c.T_cam_tool, ref_T, ref_cov, C, c.shift) for c in cands]
        for c, s, info, (chi2_px, _) in zip(cands, scores, infos, direct, strict=True):
            r = po.difference(c.T_cam_tool, ref_T)
            if np.linalg.cond(info) < 1e12:  # Σv = inv(Hv) exists and is accurate
                chi2 = r @ np.linalg.solve(np.linalg.inv(info) + ref_cov, r)
                assert s.chi2 == pytest.approx(chi2, rel=1e-6, abs=1e-9)
                checked += 1
            assert s.chi2 == pytest.approx(chi2_px, rel=1e-6, abs=1e-9)
            assert s.vision_info is info
        # The evidence is defined up to a constant shared by the frame's branches: its
        # differences are the pixel-space Gaussian's, across labellings too.
        le = np.array([s.log_evidence for s in scores])
        lp = np.array([d[1] for d in direct])
        dl, dp = le - le[0], lp - lp[0]
        assert np.all(np.abs(dl - dp) <= 1e-6 * (1.0 + np.abs(dp))), (dl, dp)
    assert checked > 200


def _eig_basis_information(rank: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rank-deficient vision information (6, 6): a real pose's eigenvectors U, its
    strongest ``rank`` eigenvalues kept (the rest 0). Returns (Hv, U, λ)."""
    T = make_T(triangle_set(1, seed=2).R[0], triangle_set(1, seed=2).t[0])
    W = po.vertex_whitening(np.broadcast_to(np.eye(2) * 0.1**2, (3, 2, 2)))
    lam, U = np.linalg.eigh(po.vision_information(X, W, CAM, T))
    lam = np.where(np.arange(6) >= 6 - rank, lam, 0.0)
    return (U * lam) @ U.T, U, lam


@pytest.mark.parametrize("rank", [0, 3, 5])
def test_chi2_is_finite_where_vision_is_singular(rank):
    Hv, U, lam = _eig_basis_information(rank)
    T = make_T(triangle_set(1, seed=2).R[0], triangle_set(1, seed=2).t[0])
    rng = np.random.default_rng(rank)
    for ref_cov in (SEL.prior.cov, _random_spd(rng)):
        ref_T = po.perturb(T, rng.multivariate_normal(np.zeros(6), 4.0 * ref_cov))
        (s,) = po.score_branches([T], [Hv], ref_T, ref_cov)
        assert math.isfinite(s.chi2) and math.isfinite(s.log_evidence) and s.chi2 >= 0
        assert np.all(np.isfinite(s.step))
        # The limit of the direct form as the unseen directions' information → 0:
        # Σv(ε) = U diag(1 / (λ + ε [λ = 0])) Uᵀ, exact (no inverse of a singular matrix).
        r = po.difference(T, ref_T)
        errs = []
        for eps in (1e-1, 1e-2, 1e-3):
            Sv = (U / np.where(lam > 0, lam, eps)) @ U.T
            errs.append(abs(r @ np.linalg.solve(Sv + ref_cov, r) - s.chi2))
        assert errs[-1] <= 1e-4 * (1.0 + s.chi2)
        assert errs[0] >= errs[1] >= errs[2] or errs[0] < 1e-9  # converging on it
        # A reference off the branch only along what vision does not see is consistent
        # with the image whatever the offset: χ² = 0.
        off = po.perturb(T, U[:, : 6 - rank] @ rng.normal(0.0, 1e-3, 6 - rank))
        (s0,) = po.score_branches([T], [Hv], off, ref_cov)
        r0 = po.difference(T, off)
        assert s0.chi2 <= 1e-6 * (r0 @ np.linalg.solve(ref_cov, r0))
    if rank == 0:  # vision says nothing: every reference fits, the evidence is P's alone
        assert s.chi2 == pytest.approx(0.0, abs=1e-9)
        logdet_P = -np.linalg.slogdet(ref_cov)[1]
        assert s.log_evidence == pytest.approx(-0.5 * logdet_P, rel=1e-12)


def test_chi2_is_finite_on_the_danger_cylinder():
    # The optical centre on the cylinder (s = 0): vision's information is singular up to
    # rounding, the score still finite, and it still prefers the reference's own pose.
    centre, rho, n = circumcircle(X)
    C = centre + rho * np.array([math.cos(0.7), math.sin(0.7), 0.0]) + 0.4 * n
    z = X.mean(0) - C
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.3], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    T = make_T(R, -R @ C)
    assert abs(cylinder_distance_of(X, T)) < 1e-9
    W = po.vertex_whitening(np.broadcast_to(np.eye(2) * 0.1**2, (3, 2, 2)))
    info = po.vision_information(X, W, CAM, T)
    assert np.linalg.cond(info) > 1e12
    near = po.perturb(T, 0.5 * PRIOR_SIGMA)
    far = po.perturb(T, 8.0 * PRIOR_SIGMA)
    (s_near,) = po.score_branches([T], [info], near, SEL.prior.cov)
    (s_far,) = po.score_branches([T], [info], far, SEL.prior.cov)
    for s in (s_near, s_far):
        assert math.isfinite(s.chi2) and math.isfinite(s.log_evidence)
    assert s_near.chi2 < s_far.chi2 and s_near.log_evidence > s_far.log_evidence


def test_with_the_reference_at_the_truth_the_true_branch_wins():
    # Exact candidates (noise-free pixels), every labelling, the reference at the truth:
    # the true branch explains both perfectly (χ² = 0). It is never beaten decisively,
    # and away from the danger cylinder and from fronto-parallel (where branches merge)
    # it wins by far more than the decision needs.
    rng = np.random.default_rng(41)
    pl = Pipeline(CAM, X)
    P = triangle_set(1200, seed=41)
    clear, beaten = 0, []
    for i in range(len(P.m)):
        T = make_T(P.R[i], P.t[i])
        C = _anisotropic(rng) if i % 2 else np.broadcast_to(np.eye(2) * 0.1**2, (3, 2, 2))
        cands = _candidates(pl, P.m[i])
        exact = [k for k, c in enumerate(cands) if np.abs(c.T_cam_tool - T).max() < 1e-7]
        assert len(exact) == 1 and cands[exact[0]].shift == 0
        k_true = exact[0]
        scores = po.score_branches(
            [c.T_cam_tool for c in cands], _infos(cands, C), T, SEL.prior.cov
        )
        assert scores[k_true].chi2 < 1e-9
        le = np.array([s.log_evidence for s in scores])
        others = np.delete(le, k_true)
        margin = le[k_true] - others.max()  # > 0: the true branch is the likeliest
        assert margin > -LOG_DECISIVE, (i, margin)
        if margin <= 0.0:
            beaten.append(margin)
        if abs(cylinder_distance_of(X, T)) > 0.5 and _view_tilt(T) > math.radians(10.0):
            clear += 1
            assert margin > 2.0 * LOG_DECISIVE, (i, margin)  # ratio > 1000² = 1e6
    worst = math.exp(-min(beaten, default=0.0))
    print(f"\ntrue branch not the likeliest in {len(beaten)} of {len(P.m)}, by ≤ ×{worst:.4f}")
    assert clear > len(P.m) // 2


def test_the_step_moves_a_branch_towards_the_map():
    rng = np.random.default_rng(51)
    pl = Pipeline(CAM, X)
    P = triangle_set(200, seed=51)
    shrink = []
    for i in range(len(P.m)):
        T = make_T(P.R[i], P.t[i])
        C = _anisotropic(rng)
        px = _pixels(P.m[i]) + np.array([rng.multivariate_normal(np.zeros(2), c) for c in C])
        cands = _candidates(pl, _normalised(px), tracked=True)
        Tc = cands[_nearest([c.T_cam_tool for c in cands], P.R[i])].T_cam_tool
        prior_T = _noisy_prior(T, rng)
        info = po.vision_information(X, po.vertex_whitening(C), CAM, Tc)  # tracked: shift 0
        (s,) = po.score_branches([Tc], [info], prior_T, SEL.prior.cov)
        fit = po.refine(X, px, C, CAM, Tc, prior_T, SEL.prior)
        assert fit.converged
        H = np.linalg.inv(fit.cov)
        d0 = po.difference(Tc, fit.T_cam_tool)
        d1 = po.difference(po.perturb(Tc, s.step), fit.T_cam_tool)
        m0, m1 = d0 @ H @ d0, d1 @ H @ d1
        assert m1 < m0, (i, m0, m1)
        shrink.append(m1 / m0)
    # One Gauss–Newton step from an exact-vision start: most of the way, typically.
    assert np.median(shrink) < 0.01


# ---- 2. the likelihood ratio is calibrated


@dataclass
class Draw:
    s: float  # cylinder distance of the truth
    chi2_true: float  # the reference's χ² from the true branch
    chosen_true: list[bool | None]  # per pipeline: chose the true branch (None: chose none)
    merged: list[bool]
    #: With the prior fused: NEES of the MAP refined from the chosen branch against the
    #: truth (None: chose none).
    nees_fused: float | None


def _likelihood_draws(n: int, seed: int) -> list[Draw]:
    """n problems like the demo's (triangle_set), vertices perturbed with detector-like
    covariances, a reference drawn from the configured prior about the truth; each judged
    by the pipeline's own choice, with the prior only judging and with it fused."""
    rng = np.random.default_rng(seed)
    P = triangle_set(n, seed=seed)
    judge = Pipeline(CAM, X, selection=replace(SEL, fuse_prior=False))
    fuse = Pipeline(CAM, X, selection=SEL)
    out = []
    for i in range(n):
        C = _anisotropic(rng)
        px = _pixels(P.m[i]) + np.array([rng.multivariate_normal(np.zeros(2), c) for c in C])
        det = types.SimpleNamespace(normalized=_normalised(px), tracked=False, vertex_cov=C)
        T = make_T(P.R[i], P.t[i])
        prior_T = _noisy_prior(T, rng)
        cands = judge._candidates(det)
        k_true = _nearest([c.T_cam_tool for c in cands if c.shift == 0], P.R[i])
        true = [c for c in cands if c.shift == 0][k_true]
        scores = po.score_branches(
            [c.T_cam_tool for c in cands], _infos(cands, C), prior_T, SEL.prior.cov
        )
        choices = [pl._choose(cands, det, prior_T, 0) for pl in (judge, fuse)]
        for ch in choices:
            if ch.candidate is not None and not ch.merged:
                assert ch.ratio is None or ch.ratio >= SEL.min_branch_ratio  # decided
        chosen = [None if ch.candidate is None else ch.candidate is true for ch in choices]
        nees, ch = None, choices[1]
        if ch.candidate is not None:  # the fused pipeline's MAP, as _estimate makes it
            fit = ch.fit
            if fit is None:
                o = _order(ch.candidate.shift)
                fit = po.refine(X, px[o], C[o], CAM, ch.candidate.T_cam_tool, prior_T, SEL.prior)
            e = po.difference(fit.T_cam_tool, T)
            nees = float(e @ np.linalg.solve(fit.cov, e))
        s = cylinder_distance_of(X, T)
        merged = [ch.merged for ch in choices]
        out.append(Draw(s, scores[cands.index(true)].chi2, chosen, merged, nees))
    return out


@pytest.fixture(scope="module")
def draws() -> list[Draw]:
    return _likelihood_draws(1200, seed=61)


def test_a_decided_branch_is_never_the_wrong_one(draws):
    for p, name in ((0, "prior judges"), (1, "prior fused")):
        decided = [d for d in draws if d.chosen_true[p] is not None]
        wrong = [d for d in decided if not d.chosen_true[p] and not d.merged[p]]
        print(f"\n{name}: {len(decided)} of {len(draws)} decided, {len(wrong)} wrong")
        assert wrong == []
        assert len(decided) > 0.9 * len(draws)  # not vacuous: most problems are decided
    # A fused choice, merged or not, ends in a MAP its own covariance accounts for: a
    # wrong basin's MAP (or two distinct MAPs called one) would be many σ off the truth.
    nees = np.array([d.nees_fused for d in draws if d.nees_fused is not None])
    print(f"fused MAP against the truth: NEES mean {nees.mean():.2f}, max {nees.max():.1f}")
    assert nees.max() <= SEL.max_chi2  # χ²(6) at 1 − 1e-6
    # Fusing decides at least every frame judging alone does (the MAP settles the rest).
    assert all(d.chosen_true[1] is not None for d in draws if d.chosen_true[0] is not None)


def test_the_true_branchs_chi2_is_chi2_6(draws):
    chi2 = np.array([d.chi2_true for d in draws])
    mean, inside = float(chi2.mean()), float(np.mean(chi2 < CHI2_6_95))
    print(f"\nχ² of the true branch: mean {mean:.2f}, {100 * inside:.1f} % below 12.59")
    assert 4.5 <= mean <= 8.0
    assert 0.90 <= inside <= 0.98


def test_a_vague_prior_leaves_distinct_branches_undecided_not_merged():
    # A prior of σ 3 cm / 15° cannot tell apart two branches tens of degrees apart that
    # vision pins down (view tilt > 20°): refined with it, each stays in its own basin,
    # so the frame is undecided where their evidence is close; never "merged", never
    # the wrong branch.
    sel = replace(SEL, prior_sigma_m=0.03, prior_sigma_rad=math.radians(15.0))
    pl = Pipeline(CAM, X, selection=sel)
    rng = np.random.default_rng(65)
    P = triangle_set(400, seed=65)
    outcomes = {"right": 0, "prior_undecided": 0}
    for i in range(len(P.m)):
        T = make_T(P.R[i], P.t[i])
        if _view_tilt(T) < math.radians(20.0):
            continue
        C = _anisotropic(rng)
        px = _pixels(P.m[i]) + np.array([rng.multivariate_normal(np.zeros(2), c) for c in C])
        det = types.SimpleNamespace(normalized=_normalised(px), tracked=True, vertex_cov=C)
        cands = pl._candidates(det)
        prior_T = po.perturb(T, rng.normal(0.0, 1.0, 6) * np.sqrt(np.diag(sel.prior.cov)))
        ch = pl._choose(cands, det, prior_T, 0)
        assert not ch.merged, i
        if ch.candidate is None:
            assert ch.how == "prior_undecided", (i, ch.how)
            outcomes[ch.how] += 1
        else:
            assert ch.candidate is cands[_nearest([c.T_cam_tool for c in cands], P.R[i])], i
            outcomes["right"] += 1
    print("\nvague prior, view tilt > 20°:", outcomes)
    assert min(outcomes.values()) > 0  # both happen: the test sees each


# ---- 3. the pipeline near fronto-parallel


@dataclass
class Frame:
    image: np.ndarray
    T: np.ndarray  # truth T_cam_tool
    prior: np.ndarray  # the prior T_cam_tool, the truth moved by the configured σ


def _render(Ts: np.ndarray, seed: int) -> list[Frame]:
    rng = np.random.default_rng(seed)
    out = []
    for i, T in enumerate(Ts):
        fx = rd.Effects(noise_sigma=2.0, seed=seed * 1000 + i)
        out.append(
            Frame(rd.render(rd.Scene(CAM, T_cam_tool=T, effects=fx)), T, _noisy_prior(T, rng))
        )
    return out


def _facing(rng: np.random.Generator, n: int, tilt_deg: tuple[float, float]) -> np.ndarray:
    """n poses at 0.4–0.6 m, anywhere in the middle of the view, tilted ``tilt_deg``."""
    z = rng.uniform(0.4, 0.6, n)
    pos = np.c_[rng.uniform(-0.15, 0.15, n) * z, rng.uniform(-0.15, 0.15, n) * z, z]
    tilt = np.radians(rng.uniform(*tilt_deg, n))
    return tj.facing_pose(
        pos, tilt, rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n), X.mean(0)
    )


@pytest.fixture(scope="module")
def fronto() -> list[Frame]:
    return _render(_facing(np.random.default_rng(71), 14, (3.0, 8.0)), seed=71)


def _rig(sel: SelectionConfig = SEL) -> Pipeline:
    """A pipeline whose prior is T_cam_tool itself (identity extrinsics)."""
    return Pipeline(CAM, X, selection=sel, T_base_cam=np.eye(4), T_tcp_tool=np.eye(4))


def _right_branch(res, T: np.ndarray) -> bool:
    """The chosen pose came from the candidate nearest the truth (or from two branches
    that merged into one pose) and is within WRONG_ROT of it."""
    seeded = res.chosen_index == _nearest(res.all_candidates, T[:3, :3])
    err = rotation_angle(res.T_cam_tool[:3, :3].T @ T[:3, :3])
    return bool((seeded or res.quality.get("branches_merged")) and err < WRONG_ROT)


def test_near_fronto_parallel_the_fused_prior_gives_the_right_pose(fronto):
    for i, f in enumerate(fronto):
        res = _rig().process(f.image, 0, i, f.prior)
        assert res.status == Status.OK and res.selected_by == "prior", (i, res.quality)
        q = res.quality
        assert q.get("branches_merged") or q["branch_ratio"] >= SEL.min_branch_ratio
        assert _right_branch(res, f.T), i
        e = po.difference(res.T_cam_tool, f.T)
        assert np.all(np.abs(e[3:]) <= 3.0 * SEL.prior_sigma_rad), (i, np.degrees(e[3:]))


def test_near_fronto_parallel_the_judging_prior_is_never_wrong(fronto):
    sel = replace(SEL, fuse_prior=False)
    chosen = 0
    for i, f in enumerate(fronto):
        res = _rig(sel).process(f.image, 0, i, f.prior)
        if res.status == Status.AMBIGUOUS:
            assert res.quality["reason"] in ("prior_far", "prior_undecided")
            continue
        assert res.status.chosen and res.selected_by == "prior", (i, res.status)
        # Without fusion the pose is the candidate itself: it must be the nearest one.
        assert res.chosen_index == _nearest(res.all_candidates, f.T[:3, :3]), i
        chosen += 1
    assert chosen >= len(fronto) // 2  # the claim is tested, not vacuous


def test_across_the_cylinder_a_judged_pose_is_degraded_and_its_covariance_honest():
    # A pass across the danger cylinder, the prior judging only: where the estimate and
    # the prior lie on either side (or near it), vision's own covariance is far too
    # small (NEES in the hundreds); the published one must cover the prior's σ and the
    # offset between the two, and the pose must not be called ok.
    Ts, _ = tj.danger_cylinder_pass(30, depth=0.5, s_range=(-0.4, 0.6))
    frames = _render(Ts, seed=5)
    sel = replace(SEL, fuse_prior=False)
    near, inside = 0, 0
    for i, f in enumerate(frames):
        res = _rig(sel).process(f.image, 0, i, f.prior)
        if not res.status.chosen:
            continue
        s_est = res.quality["cylinder_distance"]
        s_ref = res.quality["cylinder_distance_reference"]
        if not (min(abs(s_est), abs(s_ref)) < sel.min_cylinder_distance or s_est * s_ref < 0):
            continue
        near += 1
        assert res.status == Status.DEGRADED and res.quality["reason"] == "near_singular", i
        C = res.covariance
        assert np.linalg.eigvalsh(C - SEL.prior.cov).min() >= -1e-12 * np.abs(C).max(), i
        e = po.difference(res.T_cam_tool, f.T)
        inside += bool(e @ np.linalg.solve(C, e) <= CHI2_6_95)
    assert near >= 4  # the claim is tested, not vacuous
    assert inside >= 0.8 * near, (inside, near)


# ---- 4. continuity: the constant-velocity model


def _smooth_path(n: int, fps: float) -> np.ndarray:
    """T_cam_tool (n, 4, 4): a smooth motion (≈ 0.1 m/s, 0.5 rad/s) at a 24–36° tilt,
    clear of fronto-parallel and of the danger cylinder."""
    t = np.arange(n) / fps
    w = 2 * np.pi * 0.4
    pos = np.c_[0.06 * np.sin(w * t + 0.3), 0.04 * np.cos(w * t), 0.5 + 0.04 * np.sin(w * t)]
    tilt = np.radians(30.0 + 6.0 * np.sin(w * t))
    return tj.facing_pose(pos, tilt, 0.5 + 0.6 * t, 0.2 + 0.8 * t, X.mean(0))


def test_continuity_follows_smooth_motion_and_refuses_a_jump():
    fps, n_prior, n_smooth, n_jump = 30.0, 3, 10, 12
    n = n_prior + n_smooth + n_jump
    Ts = _smooth_path(n, fps)
    # From frame n_prior + n_smooth on the mark is 5 cm and 20° from where it was going.
    jump = np.r_[0.05, 0.0, 0.0, 0.0, math.radians(20.0), 0.0]
    Ts[n_prior + n_smooth :] = [po.perturb(T, jump) for T in Ts[n_prior + n_smooth :]]
    frames = _render(Ts, seed=81)
    t_ns = tj.frame_times_ns(n, fps)
    pl = _rig()
    max_age_ns = SEL.continuity_max_age_s * 1e9
    last_pose_ns, reasons = None, []
    for i, f in enumerate(frames):
        res = pl.process(f.image, int(t_ns[i]), i, f.prior if i < n_prior else None)
        if i < n_prior + n_smooth:  # the prior, then continuity: always the right pose
            assert res.status == Status.OK, (i, res.quality)
            assert res.selected_by == ("prior" if i < n_prior else "continuity")
            assert _right_branch(res, f.T), i
        elif last_pose_ns is not None and t_ns[i] - last_pose_ns > max_age_ns:
            assert res.status == Status.AMBIGUOUS and res.quality["reason"] == "no_prior", i
        elif res.status.chosen:  # following the jump is fine only if it is right
            assert res.selected_by == "continuity" and _right_branch(res, f.T), i
        else:
            assert res.status == Status.AMBIGUOUS, (i, res.status)
            assert res.quality["reason"] in ("continuity_far", "continuity_undecided"), i
        if res.status.chosen:
            last_pose_ns = int(t_ns[i])
        reasons.append(res.quality.get("reason"))
    after = reasons[n_prior + n_smooth :]
    print("\nafter the jump:", after)
    assert after[0] == "continuity_far"  # the jump itself is far beyond the model
    assert "no_prior" in after  # and once the last pose is too old, no reference at all


def _history(pl: Pipeline, poses: list[tuple[float, np.ndarray]]) -> None:
    C = np.diag(np.r_[[1e-8] * 3, [1e-6] * 3])
    pl._history = [(round(t * 1e9), T, C) for t, T in poses]


@pytest.mark.parametrize("motion", ["translation", "rotation", "both"])
def test_the_prediction_is_exact_at_constant_velocity(motion):
    T0 = _facing(np.random.default_rng(91), 1, (25.0, 25.0))[0]
    v = np.r_[0.12, -0.05, 0.08] if motion != "rotation" else np.zeros(3)
    w = np.r_[0.3, 1.1, -0.7] if motion != "translation" else np.zeros(3)  # rad/s, fixed axes

    def at(t: float) -> np.ndarray:
        return po.perturb(T0, np.r_[v * t, w * t])

    pl = _rig()
    sel = pl.sel
    # Unequal intervals: the prediction extrapolates 0.7 of the last interval, then 2.3.
    t0, t1 = 0.010, 0.043
    _history(pl, [(t0, at(t0)), (t1, at(t1))])
    for t2 in (t1 + 0.7 * (t1 - t0), t1 + 2.3 * (t1 - t0)):
        T_pred, cov = pl._prediction(round(t2 * 1e9))
        assert np.abs(T_pred - at(t2)).max() < 1e-9, motion
        C1 = pl._history[-1][2]
        assert np.linalg.eigvalsh(cov - C1).min() > 0  # older means less sure
    # Beyond the age limit there is no prediction.
    assert pl._prediction(round((t1 + sel.continuity_max_age_s + 1e-3) * 1e9)) is None


def test_the_predictions_covariance_is_its_error_spread():
    # Two noisy poses at constant velocity: the prediction's error, over many draws, has
    # the covariance the prediction states (motion noise off: SelectionConfig's σ tiny).
    rng = np.random.default_rng(7)
    T0 = _facing(rng, 1, (25.0, 25.0))[0]
    v, w = np.r_[0.1, -0.05, 0.02], np.r_[0.4, -0.2, 0.3]

    def at(t: float) -> np.ndarray:
        return po.perturb(T0, np.r_[v * t, w * t])

    tiny = dict(motion_sigma_accel=1e-9, motion_sigma_angular_accel=1e-9)
    pl = _rig(SelectionConfig(**tiny))
    C = np.diag(np.r_[[1e-8] * 3, [1e-6] * 3])
    t0, t1, t2 = 0.0, 0.02, 0.05  # k = 1.5
    errs = []
    for _ in range(3000):
        e0, e1 = rng.multivariate_normal(np.zeros(6), C, size=2)
        pl._history = [(0, po.perturb(at(t0), e0), C), (round(t1 * 1e9), po.perturb(at(t1), e1), C)]
        T_pred, cov = pl._prediction(round(t2 * 1e9))
        errs.append(po.difference(T_pred, at(t2)))
    emp = np.cov(np.array(errs).T)
    # (1 + k)² C + k² C = 8.5 C; the old C + k² (C + C) = 5.5 C would fail.
    np.testing.assert_allclose(np.diag(emp) / np.diag(cov), 1.0, atol=0.1)


# ---- 5. the covariance of a fused pose


@pytest.fixture(scope="module")
def varied(fronto) -> list[Frame]:
    """Fronto-parallel frames, a pass across the danger cylinder and steep tilts."""
    cyl, _ = tj.danger_cylinder_pass(6, depth=0.5)
    steep = _facing(np.random.default_rng(101), 4, (50.0, 60.0))
    return fronto + _render(cyl, seed=102) + _render(steep, seed=103)


def test_a_fused_covariance_is_never_larger_than_the_priors_or_visions(varied):
    pl = _rig()
    seen = {}
    detect = pl.detector.detect

    def detect_and_keep(image, t_ns=None):
        seen["det"] = detect(image, t_ns)
        return seen["det"]

    pl.detector.detect = detect_and_keep
    finite = 0
    for i, f in enumerate(varied):
        pl.reset()
        res = pl.process(f.image, 0, i, f.prior)
        assert res.status.chosen and res.selected_by == "prior", (i, res.quality)
        cov = res.covariance
        # The prior's σ per axis, and the published largest σ of each block.
        assert np.all(np.sqrt(np.diag(cov)) <= PRIOR_SIGMA * (1 + 1e-9)), i
        assert res.quality["sigma_position_m"] <= SEL.prior_sigma_m * (1 + 1e-9)
        assert res.quality["sigma_rotation_rad"] <= SEL.prior_sigma_rad * (1 + 1e-9)
        # Vision's alone, at the published pose in its labelling: cov_vision − cov ⪰ 0,
        # i.e. Hv ⪯ cov⁻¹: the eigenvalues of Lᵀ Hv L (L L ᵀ = cov) are at most 1. This
        # form needs no inverse of Hv, singular or nearly on the cylinder.
        det = seen["det"]
        shift = next(
            s for s in range(3) if np.array_equal(det.vertices[_order(s)], res.vertices_px)
        )
        W = po.vertex_whitening(det.vertex_cov[_order(shift)])
        Hv = po.vision_information(X, W, CAM, res.T_cam_tool)
        L = np.linalg.cholesky(cov)
        assert np.linalg.eigvalsh(L.T @ Hv @ L).max() <= 1.0 + 1e-6, i
        cov_v = po.covariance_from_information(Hv)
        if np.all(np.isfinite(cov_v)) and np.linalg.cond(Hv) < 1e10:
            finite += 1
            gap = np.linalg.eigvalsh(cov_v - cov)
            assert gap.min() >= -1e-9 * gap.max(), (i, gap)
    assert finite >= len(varied) // 2

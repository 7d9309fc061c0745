"""The mark's pose from two or more calibrated cameras (issue 18): the vertices
triangulated, the tool fitted to them, then the pose refined against every view at once.

1. **Triangulation** (seed 000 §6): a point w seen at undistorted normalised (x, y) by a
   camera with ``T_cam_ref`` = (R, t) satisfies x (r₃·w + t₃) = r₁·w + t₁ and
   y (r₃·w + t₃) = r₂·w + t₂ — two linear equations per view,
   (r₁ − x r₃)·w = x t₃ − t₁, (r₂ − y r₃)·w = y t₃ − t₂. Two views give the seed's 4 × 3
   system P w = S, solved by least squares (its w = P⁺ S); more views add rows. The seed's
   entries (its eq. 48–49) are these rows multiplied out through K; the garbled
   extraction is not followed, the equations above are re-derived and tested. The linear
   solution minimises an algebraic error weighted by each view's depth, so it is then
   refined by Gauss–Newton on the reprojection error in ideal pixels (f · normalised).
2. **Rigid fit**: the three triangulated vertices → ``T_ref_tool`` by the least-squares
   rotation and translation to the tool points (Kabsch/Umeyama, no scale, det fixed to +1).
3. **Joint refinement** (:func:`refine_joint`): the tool pose minimising the reprojection
   of the three tool points in every view at once, each vertex whitened by its own
   detection covariance — :func:`tracker.posterior.refine` generalised to several
   cameras, in its 6-vector convention (δp along the reference frame's axes, then ω about
   them through the tool origin), with its closed-form Jacobian
   (:func:`tracker.posterior.image_jacobian`) per view turned into the reference frame.
   Its 6×6 covariance is (JᵀJ)⁻¹ of the whitened Jacobian: with two views it is finite
   where either view alone would be on its danger cylinder.

Pixels: each view's vertices are given in its distorted image (``tracker.detect``'s
``vertices``); they are undistorted with the view's camera and the residuals are in
ideal (undistorted) pixels, where ``Detection.vertex_cov`` is (px²). Frames: ``ref`` is
the rig's reference (camera 0 of ``tracker calibrate stereo``, or the robot base);
``T_ref_cam`` (4×4) maps a camera's points into it. Metres, radians.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from tracker import posterior
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.transforms import inv, make_T

#: Gauss–Newton on one point: stop when a step moves it by less than this (m): a
#: nanometre, far below what a pixel resolves at any working distance.
_POINT_TOL_M = 1e-9
_POINT_ITER = 10


@dataclass(frozen=True, eq=False)
class View:
    """One camera's sight of the mark.

    camera: its intrinsics. T_ref_cam: (4, 4) the camera in the reference frame (m).
    vertices_px: (3, 2) P0, P1, P2 in its distorted image (px). vertex_cov_px:
    (3, 2, 2) their covariance in undistorted pixels (px², ``Detection.vertex_cov``);
    None: isotropic ``sigma_px`` of :func:`view_whitening`.
    """

    camera: CameraModel
    T_ref_cam: F64
    vertices_px: F64
    vertex_cov_px: F64 | None = None


@dataclass(frozen=True)
class Triangulation:
    """The vertices triangulated and the tool fitted to them.

    points_ref: (3, 3) the vertices in the reference frame (m), in the tool's labels.
    T_ref_tool: (4, 4) the rigid fit of the tool points to them. ray_angle_rad: (3,) per
    vertex the widest angle between two views' rays (rad): depth is as well conditioned
    as this is far from 0. residuals_px: (views, 3) each refined vertex's reprojection
    distance in each view (ideal px). rigid_rms_m: RMS distance of the fitted tool
    points from the triangulated ones (m). shifts: per view the cyclic relabelling of
    its vertices used (vertex i of the tool is the view's vertex (i + shift) % 3).
    """

    points_ref: F64
    T_ref_tool: F64
    ray_angle_rad: F64
    residuals_px: F64
    rigid_rms_m: float
    shifts: tuple[int, ...]


@dataclass(frozen=True)
class JointResult:
    """The pose refined against every view.

    T_ref_tool: (4, 4). cov: (6, 6) in :mod:`tracker.posterior`'s convention about the
    reference frame's axes (m², rad²); inf everywhere if singular. chi2: the whitened
    reprojection χ² at the estimate (dof 6·views − 6). residuals_px: (views, 3) each
    vertex's reprojection distance (ideal px). iterations, converged: as
    :class:`tracker.posterior.MapResult`'s.
    """

    T_ref_tool: F64
    cov: F64
    chi2: float
    residuals_px: F64
    iterations: int
    converged: bool


# ---- one point


def linear_point(xn: ArrayLike, T_cam_ref: ArrayLike) -> F64:
    """The least-squares point (3,) in the reference frame (m) from its undistorted
    normalised coordinates xn (n, 2) in n ≥ 2 views with poses T_cam_ref (n, 4, 4): the
    seed's P w = S, two rows per view (module docstring). ValueError for fewer than two
    views or rays that do not fix a point (parallel)."""
    xn = np.asarray(xn, dtype=np.float64).reshape(-1, 2)
    T = np.asarray(T_cam_ref, dtype=np.float64).reshape(-1, 4, 4)
    if len(xn) < 2 or len(xn) != len(T):
        raise ValueError(f"triangulation: {len(xn)} views, need at least 2 (and one pose each)")
    R, t = T[:, :3, :3], T[:, :3, 3]
    x, y = xn[:, 0:1], xn[:, 1:2]
    P = np.concatenate([R[:, 0] - x * R[:, 2], R[:, 1] - y * R[:, 2]])
    S = np.concatenate([x[:, 0] * t[:, 2] - t[:, 0], y[:, 0] * t[:, 2] - t[:, 1]])
    w, _, rank, sv = np.linalg.lstsq(P, S, rcond=None)
    if rank < 3 or sv[-1] < 1e-9 * sv[0]:
        raise ValueError("triangulation: the rays are parallel (no baseline between the views)")
    return w


def refine_point(
    w: ArrayLike, xn: ArrayLike, T_cam_ref: ArrayLike, f_px: ArrayLike
) -> tuple[F64, F64]:
    """Gauss–Newton on the reprojection error of the point w (3,) (m, reference frame)
    against its normalised coordinates xn (n, 2) in views T_cam_ref (n, 4, 4) with focal
    lengths f_px (n, 2) (fx, fy, px): the refined point and its residuals (n, 2) in ideal
    pixels (inf if the start is behind a view). A step that would raise the error or put
    the point behind a view is not taken, and the refinement stops there."""
    W, r = refine_points(np.asarray(w, dtype=np.float64)[None], np.asarray(xn)[None],
                         T_cam_ref, f_px)  # fmt: skip
    return W[0], r[0]


def refine_points(
    W: ArrayLike, xn: ArrayLike, T_cam_ref: ArrayLike, f_px: ArrayLike
) -> tuple[F64, F64]:
    """:func:`refine_point` of m points at once: W (m, 3), xn (m, n, 2) → (m, 3) and
    residuals (m, n, 2); each point stops on its own (a few NumPy calls per iteration
    for all of them: the per-frame path triangulates three)."""
    W = np.array(W, dtype=np.float64).reshape(-1, 3)
    xn = np.asarray(xn, dtype=np.float64).reshape(len(W), -1, 2)
    T = np.asarray(T_cam_ref, dtype=np.float64).reshape(-1, 4, 4)
    f = np.asarray(f_px, dtype=np.float64).reshape(-1, 2)
    R, t = T[:, :3, :3], T[:, :3, 3]

    def residuals(P: F64) -> tuple[F64, F64, F64]:
        """Residuals (m, n, 2), points in each camera (m, n, 3), in front of every view (m,)."""
        c = np.einsum("vij,mj->mvi", R, P) + t
        front = np.all(c[..., 2] > 0, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = f * (c[..., :2] / c[..., 2:3] - xn)
        return r, c, front

    r, c, front = residuals(W)
    r[~front] = np.inf
    active = front.copy()
    for _ in range(_POINT_ITER):
        if not active.any():
            break
        iz = 1.0 / c[..., 2]
        # d(x, y)/dP_cam = [[1, 0, −x], [0, 1, −y]] / z, then through R into the reference.
        N = np.zeros((*c.shape[:2], 2, 3))
        N[..., 0, 0] = N[..., 1, 1] = iz
        N[..., 0, 2] = -c[..., 0] * iz * iz
        N[..., 1, 2] = -c[..., 1] * iz * iz
        J = (f[None, :, :, None] * N @ R[None]).reshape(len(W), -1, 3)  # (m, 2n, 3)
        H = J.transpose(0, 2, 1) @ J
        g = (J.transpose(0, 2, 1) @ r.reshape(len(W), -1, 1))[..., 0]
        H[~active] = np.eye(3)  # a finished point: any solvable system, its step unused
        g[~active] = 0.0
        try:  # the normal equations: 3×3 each, a fraction of lstsq's cost
            step = -np.linalg.solve(H, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        r_new, c_new, front_new = residuals(W + step)
        better = front_new & (np.sum(r_new**2, axis=(1, 2)) <= np.sum(r**2, axis=(1, 2)))
        take = active & better
        W[take], r[take], c[take] = W[take] + step[take], r_new[take], c_new[take]
        active = take & (np.sum(step**2, axis=1) >= _POINT_TOL_M**2)
    return W, r


# ---- the tool fitted to three (or more) points


def rigid_fit(X_tool: ArrayLike, P_ref: ArrayLike) -> tuple[F64, float]:
    """T_ref_tool (4, 4) minimising Σ |T X_i − P_i|² over rotations and translations
    (Kabsch/Umeyama without scale, a reflection turned into the nearest rotation), and
    the RMS distance left (m). X_tool, P_ref: (n, 3), n ≥ 3, not collinear."""
    X = np.asarray(X_tool, dtype=np.float64)
    P = np.asarray(P_ref, dtype=np.float64)
    cx, cp = X.mean(axis=0), P.mean(axis=0)
    H = (X - cx).T @ (P - cp)  # Σ x pᵀ
    U, _, Vt = np.linalg.svd(H)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = make_T(R, cp - R @ cx)
    rms = math.sqrt(float(np.mean(np.sum((X @ R.T + T[:3, 3] - P) ** 2, axis=1))))
    return T, rms


# ---- the views


def _ideal(view: View) -> tuple[F64, F64]:
    """The view's vertices undistorted: normalised (3, 2) and ideal pixels (3, 2)."""
    xn = view.camera.undistort(np.asarray(view.vertices_px, dtype=np.float64))
    K = view.camera.K
    return xn, xn * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def view_whitening(view: View, sigma_px: float = 0.5) -> F64:
    """W (3, 2, 2) with Wᵢ Σᵢ Wᵢᵀ = I for the view's vertex covariances
    (:func:`tracker.posterior.vertex_whitening`); isotropic ``sigma_px`` (px) without
    them. ValueError if they are not symmetric positive definite."""
    if view.vertex_cov_px is None:
        return np.tile(np.eye(2) / sigma_px, (3, 1, 1))
    return posterior.vertex_whitening(view.vertex_cov_px)


def _shifted(a: F64, s: int) -> F64:
    return a[[(i + s) % 3 for i in range(3)]]


def triangulate(
    X_tool: ArrayLike,
    views: Sequence[View],
    whitenings: Sequence[F64] | None = None,
    keep_labels_chi2: float | None = None,
) -> Triangulation:
    """The vertices of the tool points X_tool (3, 3) triangulated from ≥ 2 views and the
    tool fitted to them (module docstring, steps 1–2).

    The views' labels need not agree (an acquisition's are the detector's guess): every
    cyclic relabelling of each view after the first, and of the triangulated points
    against the tool, is tried, and the one whose fitted tool reprojects closest (χ²
    whitened by ``whitenings``, per view W (3, 2, 2), default :func:`view_whitening`) is
    kept — a wrong pairing of vertices triangulates points that neither fit the triangle
    nor reproject. With ``keep_labels_chi2``, the labels as given are kept whenever
    their χ² is within it: the seed's triangle is nearly equilateral (sides 47, 47,
    50 mm), and under heavy noise another labelling can fit a little better by chance,
    a pose 120° off. ValueError with fewer than two views or parallel rays.
    """
    X = np.asarray(X_tool, dtype=np.float64)
    if len(views) < 2:
        raise ValueError(f"triangulation: {len(views)} views, need at least 2")
    T_cam_ref = np.array([inv(v.T_ref_cam) for v in views])
    ideal = [_ideal(v) for v in views]
    Ws = [view_whitening(v) for v in views] if whitenings is None else list(whitenings)
    f = np.array([[v.camera.K[0, 0], v.camera.K[1, 1]] for v in views])

    def points(shifts: tuple[int, ...], refine: bool) -> tuple[F64, F64]:
        """The three points (3, 3) for the views' labels ``shifts`` and their
        reprojection distances (3, views) (ideal px)."""
        xn = np.stack([_shifted(ideal[k][0], sh) for k, sh in enumerate(shifts)], axis=1)
        P = np.array([linear_point(xn[i], T_cam_ref) for i in range(3)])  # xn: (3, views, 2)
        if refine:
            P, r = refine_points(P, xn, T_cam_ref, f)
        else:
            c = np.einsum("vij,mj->mvi", T_cam_ref[:, :3, :3], P) + T_cam_ref[:, :3, 3]
            r = f * (c[..., :2] / c[..., 2:3] - xn)
        return P, np.hypot(r[..., 0], r[..., 1])

    def fit(shifts: tuple[int, ...], s_tool: int, P: F64, res: F64) -> tuple[float, Triangulation]:
        # Tool vertex i is triangulated point (i + s_tool) % 3: relabel every view alike.
        Pt = _shifted(P, s_tool)
        T, rms = rigid_fit(X, Pt)
        labels = tuple((sh + s_tool) % 3 for sh in shifts)
        cost = _reprojection_chi2(X, T, views, T_cam_ref, ideal, Ws, labels)
        residuals = _shifted(res, s_tool).T  # (views, 3)
        return cost, Triangulation(Pt, T, _ray_angles(Pt, views), residuals, rms, labels)

    n = len(views)
    given = fit((0,) * n, 0, *points((0,) * n, refine=True))
    if keep_labels_chi2 is not None and given[0] <= keep_labels_chi2:
        return given[1]  # the common case: one labelling triangulated, not 3ⁿ
    # The search on the linear points (a wrong pairing is off by pixels, not by what
    # refinement changes); the winner's points refined.
    best = given
    for rest in itertools.product(range(3), repeat=n - 1):
        shifts = (0, *rest)
        P, res = points(shifts, refine=False)
        for s_tool in range(3):
            if any(shifts) or s_tool:
                cand = fit(shifts, s_tool, P, res)
                if cand[0] < best[0]:
                    best = cand
    if best is given:
        return given[1]
    labels = best[1].shifts
    s_tool = labels[0]  # shifts[0] is 0, so the first view's label is s_tool
    shifts = tuple((sh - s_tool) % 3 for sh in labels)
    return fit(shifts, s_tool, *points(shifts, refine=True))[1]


def _reprojection_chi2(X, T_ref_tool, views, T_cam_ref, ideal, Ws, shifts) -> float:
    """The whitened χ² of the tool points placed by T_ref_tool against every view's
    vertices in its labels ``shifts``; inf if a point is behind a camera."""
    total = 0.0
    for k, v in enumerate(views):
        c = (X @ T_ref_tool[:3, :3].T + T_ref_tool[:3, 3]) @ T_cam_ref[k, :3, :3].T
        c = c + T_cam_ref[k, :3, 3]
        if not np.all(c[:, 2] > 0):
            return math.inf
        K = v.camera.K
        u = c[:, :2] / c[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        s = shifts[k]
        e = u - _shifted(ideal[k][1], s)
        W = _shifted(np.asarray(Ws[k], dtype=np.float64), s)
        total += float(np.sum((W @ e[:, :, None]) ** 2))
    return total


def _ray_angles(P_ref: F64, views: Sequence[View]) -> F64:
    """Per point (3,) the widest angle (rad) between two views' rays to it."""
    centres = np.array([v.T_ref_cam[:3, 3] for v in views])
    out = np.zeros(len(P_ref))
    for i, p in enumerate(P_ref):
        d = p - centres
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cos = np.clip(d @ d.T, -1.0, 1.0)
        out[i] = float(np.arccos(cos.min()))
    return out


# ---- every view at once


def refine_joint(
    X_tool: ArrayLike,
    views: Sequence[View],
    T0_ref_tool: ArrayLike,
    whitenings: Sequence[F64] | None = None,
    shifts: Sequence[int] | None = None,
    max_iter: int = 10,
) -> JointResult:
    """The pose T_ref_tool of the tool points X_tool (3, 3) minimising their whitened
    reprojection error in every view, from T0_ref_tool (4, 4) (the triangulation's),
    by Gauss–Newton with Marquardt's damping as :func:`tracker.posterior.refine_whitened`
    does for one view; its covariance (6, 6) in that module's convention about the
    reference frame. whitenings: per view W (3, 2, 2) (:func:`view_whitening`, default);
    shifts: per view the relabelling (:attr:`Triangulation.shifts`, default none).
    ValueError if T0 puts a point behind a camera."""
    X = np.asarray(X_tool, dtype=np.float64)
    n = len(views)
    shifts = tuple(shifts) if shifts is not None else (0,) * n
    Ws = [view_whitening(v) for v in views] if whitenings is None else list(whitenings)
    prepared = []
    for v, s, W in zip(views, shifts, Ws, strict=True):
        T_cam_ref = inv(v.T_ref_cam)
        pinhole = CameraModel(K=v.camera.K, width=v.camera.width, height=v.camera.height)
        B = np.zeros((6, 6))
        B[:3, :3] = B[3:, 3:] = T_cam_ref[:3, :3]
        # W (3, 2, 2) as one block-diagonal (6, 6), in the view's relabelled order.
        Wb = np.zeros((6, 6))
        W = _shifted(np.asarray(W, dtype=np.float64), s)
        for i in range(3):
            Wb[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = W[i]
        prepared.append((T_cam_ref, pinhole, B, Wb, _shifted(_ideal(v)[1], s)))

    def linearise(T: F64) -> tuple[F64, F64, F64] | None:
        """Whitened residuals (6n,), Jacobian (6n, 6) and pixel distances (n, 3) at T."""
        r, J, dist = [], [], []
        for T_cam_ref, pinhole, B, Wb, m in prepared:
            T_cam_tool = T_cam_ref @ T
            if not np.all(X @ T_cam_tool[2, :3] + T_cam_tool[2, 3] > 0):
                return None
            px, Jc = posterior.image_jacobian(X, T_cam_tool, pinhole)
            e = px - m
            r.append(Wb @ e.ravel())
            J.append(Wb @ Jc @ B)  # δ in the camera = B δ in the reference frame
            dist.append(np.hypot(e[:, 0], e[:, 1]))
        return np.concatenate(r), np.concatenate(J), np.array(dist)

    T0 = np.asarray(T0_ref_tool, dtype=np.float64)
    if (first := linearise(T0)) is None:
        raise ValueError("refine_joint: T0 puts a tool point at or behind a camera")
    T, (_, J, dist), cost, iterations, converged = posterior.damped_gauss_newton(
        T0, first, linearise, posterior.perturb, max_iter
    )
    cov = posterior.covariance_from_information(J.T @ J, checked=True)
    return JointResult(T, cov, 2.0 * cost, dist, iterations, converged)

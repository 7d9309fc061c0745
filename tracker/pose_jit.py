"""numba kernel for the pipeline's common frame (issue 16): a tracked detection, the
robot prior fused, a branch the linearised evidence decides and a MAP one Gauss–Newton
step away. P3P, the front test, the vertex whitening, the branch scores, the choice, the
MAP's covariance, the singularity record and the σ's in one call, where the general path
(:meth:`tracker.pipeline.Pipeline.process`) makes some 300 Python calls.

No second copy of the maths: every step is a kernel or helper the general path runs
too (:mod:`tracker.p3p_jit`, :mod:`tracker.posterior_jit`, :mod:`tracker.singularity_jit`),
called here in the order the pipeline calls them, so the numbers are the same bit for
bit (``tests/tracker/test_pose_jit.py``). What is written here is only the choice's
arithmetic on those numbers (the order of the branches, the ratio, the gates), which
mirrors ``Pipeline._choose`` and ``Pipeline._map``; any frame outside the common case
returns a code saying why, and the caller runs the general path, which decides it.

Layouts (normalised by the caller, so nothing recompiles): float64 C-contiguous, K and D
read-only as :class:`~tracker.camera.CameraModel` holds them, flags bool.
"""

from __future__ import annotations

import math

import numpy as np

from tracker import _p3p_scalar as _s
from tracker import jit
from tracker import p3p_jit as pk
from tracker import posterior_jit as pj
from tracker import singularity_jit as sj
from tracker._types import F64

#: The kernel's answers: the frame is done, or why the general path must take it.
DONE = 0
NO_CANDIDATE = 1  # no front-facing P3P solution (the general path says "no_pose")
NUMERIC = 2  # a whitening, information or covariance the general path handles its way
NOT_DECISIVE = 3  # the evidence did not decide: the MAP from several starts decides
LONG_STEP = 4  # the MAP is more than one linear step from the branch: iterate

#: exp() of more than this would overflow (``Pipeline._choose``'s bound on the ratio).
MAX_LOG_RATIO = 700.0

#: Where each scalar output sits in ``scal``.
N_CANDIDATES, CHOSEN, RATIO, CHI2, S_REF, SIGMA_P, SIGMA_R, RMS = range(8)
N_SCALARS = 8


@jit.kernel
def compose_into(A: F64, B: F64, out: F64) -> None:
    """out (4, 4) = A B, each entry summed over k in order: the pipeline's product of
    poses on the kernel path, so that the common frame and the general one agree to
    the bit (NumPy's matmul may sum otherwise)."""
    for a in range(4):
        for b in range(4):
            out[a, b] = (
                A[a, 0] * B[0, b] + A[a, 1] * B[1, b] + A[a, 2] * B[2, b] + A[a, 3] * B[3, b]
            )


@jit.kernel
def map_prior(rig: F64, T_base_tcp: F64, out: F64) -> None:
    """out (4, 4) = T_cam_base T_base_tcp T_tcp_tool, the prior T_cam_tool of a TCP
    report T_base_tcp (4, 4), rig (3, 4, 4) holding T_cam_base, T_tcp_tool, T_base_cam."""
    tmp = np.empty((4, 4))
    compose_into(rig[0], T_base_tcp, tmp)
    compose_into(tmp, rig[1], out)


@jit.kernel
def tracked_prior_kernel(  # noqa: C901 (the common frame, in one piece)
    X: F64,
    m: F64,
    vertex_cov: F64,
    residuals: F64,
    K: F64,
    D: F64,
    front: F64,
    front_dot_centre: float,
    front_only: bool,
    rig: F64,
    T_base_tcp: F64,
    prior_info: F64,
    max_chi2: float,
    min_ratio: float,
    max_step_m2: float,
    max_step_rad2: float,
    cands: F64,
    T_out: F64,
    cov: F64,
    quality: F64,
    scal: F64,
    frames: F64,
) -> int:
    """The pose of a tracked frame with the robot prior fused.

    X (3, 3) tool points (m, tool frame); m (3, 2) the vertices' normalised image
    coordinates and vertex_cov (3, 2, 2) their covariance (undistorted px²), in the
    tracked labels; residuals (3,) the edge fits' RMS (px); K (3, 3), D (5,) the pinhole
    the covariances are in; front (3,), front_dot_centre, front_only the printed face's
    test; rig (3, 4, 4) T_cam_base, T_tcp_tool, T_base_cam and T_base_tcp (4, 4) the
    robot's report, which :func:`map_prior` turns into the prior T_cam_tool; prior_info
    (6, 6) its information; max_chi2, min_ratio the selection's gates; max_step_m2,
    max_step_rad2 the squared bounds of a linear MAP step (m², rad²).

    Written: frames (2, 4, 4): the prior T_cam_tool, always (the general path takes it
    when the kernel declines), and the MAP pose in the base frame; cands (4, 4, 4) the
    front-facing P3P poses T_cam_tool (the first ``scal[N_CANDIDATES]``); T_out (4, 4)
    the MAP pose; cov (6, 6) its covariance (posterior convention); quality (8,)
    ``singularity`` record (as ``analyze_into``); scal (8,) the scalars at
    :data:`N_CANDIDATES` … :data:`RMS` (ratio NaN with one candidate). Returns
    :data:`DONE`, or the code of why not (outputs then partial).
    """
    prior_T = frames[0]
    map_prior(rig, T_base_tcp, prior_T)
    R = np.zeros((_s.MAX_SOLUTIONS, 3, 3))
    t = np.zeros((_s.MAX_SOLUTIONS, 3))
    f0, f1, f2 = front[0], front[1], front[2]
    n = 0
    for k in range(pk.solve_one(X, m, R, t)):
        Rk, tk = R[k], t[k]
        # The printed face must look at the camera (Pipeline._candidates).
        n0 = Rk[0, 0] * f0 + Rk[0, 1] * f1 + Rk[0, 2] * f2
        n1 = Rk[1, 0] * f0 + Rk[1, 1] * f1 + Rk[1, 2] * f2
        n2 = Rk[2, 0] * f0 + Rk[2, 1] * f1 + Rk[2, 2] * f2
        if front_only and front_dot_centre + (n0 * tk[0] + n1 * tk[1] + n2 * tk[2]) >= 0:
            continue
        for a in range(3):
            for b in range(3):
                cands[n, a, b] = Rk[a, b]
            cands[n, a, 3] = tk[a]
            cands[n, 3, a] = 0.0
        cands[n, 3, 3] = 1.0
        n += 1
    scal[N_CANDIDATES] = n
    if n == 0:
        return NO_CANDIDATE
    W = np.empty((n, 3, 2, 2))
    if pj.whitening_kernel(vertex_cov, W[0]) != 0:
        return NUMERIC
    for i in range(1, n):
        W[i] = W[0]
    T = cands[:n]
    Hv = np.empty((n, 6, 6))
    log_ev, chi2 = np.empty(n), np.empty(n)
    step, bcov = np.empty((n, 6)), np.empty((n, 6, 6))
    if pj.candidates_kernel(X, W, K, D, T, prior_T, prior_info, Hv, log_ev, chi2, step, bcov):
        return NUMERIC
    # The likeliest, ties to the first (Python's stable sort), and the runner-up.
    k0 = 0
    for k in range(n):
        if not math.isfinite(log_ev[k]):
            return NUMERIC
        if log_ev[k] > log_ev[k0]:
            k0 = k
    ratio = math.nan
    if n > 1:
        second = -math.inf
        for k in range(n):
            if k != k0 and log_ev[k] > second:
                second = log_ev[k]
        ratio = math.exp(min(log_ev[k0] - second, MAX_LOG_RATIO))
    if not (chi2[k0] <= max_chi2 and (n == 1 or ratio >= min_ratio)):
        return NOT_DECISIVE
    s = step[k0]
    if not (
        s[0] ** 2 + s[1] ** 2 + s[2] ** 2 <= max_step_m2
        and s[3] ** 2 + s[4] ** 2 + s[5] ** 2 <= max_step_rad2
    ):
        return LONG_STEP
    pj.perturb_kernel(T[k0], s, T_out)
    compose_into(rig[2], T_out, frames[1])
    H = np.empty((6, 6))
    if pj.posterior_cov_kernel(X, W[0], K, D, T_out, prior_T, prior_info, H, cov) != 0:
        return NUMERIC
    others = np.empty((n - 1, 4, 4))
    j = 0
    for k in range(n):
        if k != k0:
            others[j] = T[k]
            j += 1
    sj.analyze_into(X, T_out, others, quality)
    scal[CHOSEN] = k0
    scal[RATIO] = ratio
    scal[CHI2] = chi2[k0]
    scal[S_REF] = sj.cylinder_distance_of(X, prior_T)
    scal[SIGMA_P], scal[SIGMA_R] = pj.sigmas_kernel(cov)
    ss = 0.0  # as sum() over a list: left to right
    for i in range(residuals.shape[0]):
        ss += residuals[i] * residuals[i]
    scal[RMS] = math.sqrt(ss / residuals.shape[0])
    return DONE


@jit.kernel
def _camera_in_base(T_base_tool: F64, T_cam_tool: F64, R: F64) -> None:
    """R (3, 3) = R_base_tool R_cam_toolᵀ, the camera's rotation in the base frame."""
    for a in range(3):
        for b in range(3):
            R[a, b] = (
                T_base_tool[a, 0] * T_cam_tool[b, 0]
                + T_base_tool[a, 1] * T_cam_tool[b, 1]
                + T_base_tool[a, 2] * T_cam_tool[b, 2]
            )


@jit.kernel
def published_cov_kernel(C: F64, T_base_tool: F64, T_cam_tool: F64, rotate: bool, out: F64) -> int:
    """out (6, 6) = the published covariance of C (6, 6): turned by blockdiag(R, R),
    R = R_base_tool R_cam_toolᵀ (the camera's rotation in the base frame, from the two
    (4, 4) poses) when ``rotate``, made exactly symmetric; 0, or 1 if C is not finite, 2
    if out is not positive definite (``schema._published_covariance``'s tests)."""
    for a in range(6):
        for b in range(6):
            if not math.isfinite(C[a, b]):
                return 1
    if rotate:
        R = np.empty((3, 3))
        _camera_in_base(T_base_tool, T_cam_tool, R)
        tmp = np.empty((6, 6))
        for bi in range(2):  # tmp = B C: each 3-row block of C turned by R
            for a in range(3):
                for b in range(6):
                    t = 0.0
                    for k in range(3):
                        t += R[a, k] * C[3 * bi + k, b]
                    tmp[3 * bi + a, b] = t
        for a in range(6):  # out = tmp Bᵀ
            for bj in range(2):
                for b in range(3):
                    t = 0.0
                    for k in range(3):
                        t += tmp[a, 3 * bj + k] * R[b, k]
                    out[a, 3 * bj + b] = t
    else:
        out[:, :] = C
    for a in range(6):
        for b in range(a):
            m = 0.5 * (out[a, b] + out[b, a])
            out[a, b] = m
            out[b, a] = m
    L = np.empty((6, 6))
    return 0 if pj._cholesky(out, L, 6) else 2


@jit.kernel
def rigid_ok(T: F64, last_row_tol: float, rotation_tol: float, max_translation: float) -> bool:
    """True when T (4, 4) passes :func:`tracker.checks.rigid_problem` (its tests, on the
    same floats in the same order); the caller asks ``rigid_problem`` why when not."""
    for a in range(4):
        for b in range(4):
            if not math.isfinite(T[a, b]):
                return False
    last = (0.0, 0.0, 0.0, 1.0)
    for b in range(4):
        if abs(T[3, b] - last[b]) > last_row_tol:
            return False
    worst = 0.0
    for i in range(3):
        for j in range(i, 3):
            d = T[0, i] * T[0, j] + T[1, i] * T[1, j] + T[2, i] * T[2, j]
            worst = max(worst, abs(d - (1.0 if i == j else 0.0)))
    if not worst <= rotation_tol:
        return False
    a, b, c = T[0, 0], T[0, 1], T[0, 2]
    d, e, f = T[1, 0], T[1, 1], T[1, 2]
    g, h, k = T[2, 0], T[2, 1], T[2, 2]
    if a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g) <= 0.0:
        return False
    return max(abs(T[0, 3]), abs(T[1, 3]), abs(T[2, 3])) <= max_translation


def warm_up() -> None:
    """Compile or load the kernel, on the dtypes and layouts the pipeline passes."""
    from tracker.marks import TOOL_TRIANGLE

    K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
    K.flags.writeable = False
    D = np.zeros(5)
    D.flags.writeable = False
    X = np.array(TOOL_TRIANGLE, dtype=np.float64)
    T = np.eye(4)
    T[2, 3] = 0.5
    P = X @ T[:3, :3].T + T[:3, 3]
    m = np.ascontiguousarray(P[:, :2] / P[:, 2:])
    C = np.ascontiguousarray(np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)))
    rig = np.ascontiguousarray(np.broadcast_to(np.eye(4), (3, 4, 4)))
    rigid_ok(T, 1e-9, 1e-5, 1e3)
    published_cov_kernel(np.eye(6), T, T, True, np.empty((6, 6)))
    compose_into(T, T, np.empty((4, 4)))
    map_prior(rig, T, np.empty((4, 4)))
    tracked_prior_kernel(
        X, m, C, np.full(3, 0.1), K, D, np.array([0.0, 0.0, -1.0]), 0.0, True, rig, T,
        np.eye(6) * 1e4, 30.0, 100.0, 1e-6, 1e-5, np.empty((4, 4, 4)), np.empty((4, 4)),
        np.empty((6, 6)), np.empty(8), np.empty(N_SCALARS), np.empty((2, 4, 4)),
    )  # fmt: skip

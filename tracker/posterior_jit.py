"""numba kernels for :mod:`tracker.posterior` (issue 16): the branch scores, the MAP's
Levenberg–Marquardt loop, the covariances and the convention's small maps, each one call
on float64 arrays and scalars with its outputs passed in.

The NumPy path stays the reference and the fallback; :mod:`tracker.posterior` calls the
functions here (same signatures and return types) when :func:`tracker.jit.enabled`. The
scalar maths both paths share — the projection and its Jacobian rows
(``posterior._point_terms``), exp/log of SO(3), J_l⁻¹, the 3×3 products, the closed-form
eigenvalue — is compiled from :mod:`tracker.posterior` as it is. New here: the 6×6 linear
algebra (numba's ``np.linalg`` needs SciPy's LAPACK), by Cholesky, since every matrix
inverted or solved is symmetric positive definite (JᵀJ + prior information, JᵀJ + λ
diag): inverse, solve and log-det from one factor. It agrees with NumPy's LU to about
cond(H)·1e-16 relative.

Where a factorisation fails (a matrix not positive definite in floating point), the
kernel says so and the caller does what the NumPy path does: the NumPy path itself for
that call (an inverse, a score), a damped retry inside the LM loop (as its
``LinAlgError``). LU can still solve an indefinite-by-rounding matrix that Cholesky
refuses, so on such input only (never in the tests' or the pipeline's problems) the two
may take a different step.

Layouts (normalised here, so nothing recompiles): float64 C-contiguous, writable, except
the camera's K (3, 3) and D (5,), read-only as :class:`~tracker.camera.CameraModel`
always holds them; counts int64, flags bool.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from tracker import jit
from tracker import posterior as po
from tracker._types import F64
from tracker.camera import CameraModel

for _fn in (
    po._point_terms,
    po._jl_inv,
    po._log_so3,
    po._exp_so3,
    po._matmul,
    po._matmul_t,
    po._largest_eigenvalue,
):
    jit.helper(_fn)


def log_so3_near_pi(M: tuple) -> tuple:
    """Rotation vector (rad) of a rotation M (nested tuples) whose angle is near π, in
    scalars: the angle from atan2 of the skew part's norm (sin θ) and the trace (cos θ),
    accurate to π itself; the axis a from the symmetric part c I + (1 − c) a aᵀ (its
    column with the largest diagonal, less c), its sign from the skew part 2 sin θ a.
    What ``posterior._log_so3`` runs beyond 3.1 rad within the kernels."""
    w0, w1, w2 = M[2][1] - M[1][2], M[0][2] - M[2][0], M[1][0] - M[0][1]
    s = 0.5 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    c = 0.5 * (M[0][0] + M[1][1] + M[2][2] - 1.0)
    theta = math.atan2(s, c)
    k = 0
    if M[1][1] > M[k][k]:
        k = 1
    if M[2][2] > M[k][k]:
        k = 2
    a0 = 0.5 * (M[0][k] + M[k][0]) - (c if k == 0 else 0.0)
    a1 = 0.5 * (M[1][k] + M[k][1]) - (c if k == 1 else 0.0)
    a2 = 0.5 * (M[2][k] + M[k][2]) - (c if k == 2 else 0.0)
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    f = theta / n
    if a0 * w0 + a1 * w1 + a2 * w2 < 0.0:
        f = -f
    return (f * a0, f * a1, f * a2)


jit.helper_for(po._log_so3_near_pi, log_so3_near_pi)


# ---- 6×6 symmetric positive definite algebra


#: A pivot below this fraction of its diagonal entry is rounding (the matrix singular to
#: working precision, as JᵀJ of a rank-deficient J): "not positive definite", and the
#: caller takes the NumPy path's answer, which LU may give as an inverse or as singular.
_PIVOT_TOL = 1e-14


@jit.helper
def _cholesky(A: F64, L: F64, n: int) -> bool:
    """L (n, n) lower with L Lᵀ = A (its lower triangle read); False unless every pivot
    is finite, > 0 and not lost to rounding (:data:`_PIVOT_TOL`)."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0 and s >= _PIVOT_TOL * A[j, j] and s < math.inf):
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j):
            L[i, j] = 0.0
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    return True


@jit.helper
def _cho_inverse(L: F64, n: int, out: F64, tmp: F64) -> bool:
    """out (n, n) = (L Lᵀ)⁻¹ = L⁻ᵀ L⁻¹, exactly symmetric; tmp (n, n) scratch. False if
    an entry overflowed."""
    for j in range(n):  # tmp = L⁻¹, lower
        tmp[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            t = 0.0
            for k in range(j, i):
                t -= L[i, k] * tmp[k, j]
            tmp[i, j] = t / L[i, i]
    ok = True
    for i in range(n):
        for j in range(i + 1):
            t = 0.0
            for k in range(i, n):
                t += tmp[k, i] * tmp[k, j]
            out[i, j] = t
            out[j, i] = t
            ok = ok and abs(t) < math.inf
    return ok


@jit.helper
def _logdet(L: F64, n: int) -> float:
    """log det(L Lᵀ)."""
    s = 0.0
    for j in range(n):
        s += math.log(L[j, j])
    return 2.0 * s


@jit.helper
def _cho_solve(L: F64, n: int, b: F64, x: F64) -> None:
    """x (n,) with L Lᵀ x = b (x may be b)."""
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * x[k]
        x[i] = t / L[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= L[k, i] * x[k]
        x[i] = t / L[i, i]


@jit.helper
def _rotation(T: F64) -> tuple:
    """The rotation block of T (4, 4) as nested tuples, and its translation."""
    R = (
        (T[0, 0], T[0, 1], T[0, 2]),
        (T[1, 0], T[1, 1], T[1, 2]),
        (T[2, 0], T[2, 1], T[2, 2]),
    )
    return R, (T[0, 3], T[1, 3], T[2, 3])


@jit.helper
def _camera(K: F64, D: F64) -> tuple:
    """(fx, fy, cx, cy, k1, k2, p1, p2, k3): ``posterior._point_terms``' camera."""
    return (K[0, 0], K[1, 1], K[0, 2], K[1, 2], D[0], D[1], D[2], D[3], D[4])


@jit.helper
def _vision_info(X: F64, W: F64, cam: tuple, T: F64, A: F64, H: F64) -> bool:
    """H (6, 6) = AᵀA, A (6, 6) the whitened image Jacobian W J at T (4, 4) for the
    whitening W (3, 2, 2) (every entry: ``vision_informations``' W @ rows); False if a
    point is at or behind the camera."""
    R, p = _rotation(T)
    for i in range(3):
        Z, _, _, ru, rv = po._point_terms(cam, R, p, X[i, 0], X[i, 1], X[i, 2])
        if not Z > 0.0:
            return False
        w00, w01, w10, w11 = W[i, 0, 0], W[i, 0, 1], W[i, 1, 0], W[i, 1, 1]
        ku, kv = 2 * i, 2 * i + 1
        for a in range(6):
            A[ku, a] = w00 * ru[a] + w01 * rv[a]
            A[kv, a] = w10 * ru[a] + w11 * rv[a]
    for a in range(6):
        for b in range(a + 1):
            t = 0.0
            for k in range(6):
                t += A[k, a] * A[k, b]
            H[a, b] = t
            H[b, a] = t
    return True


# ---- the kernels


@jit.kernel
def whitening_kernel(C: F64, W: F64) -> int:
    """W (3, 2, 2) = inverse Cholesky factors of C (3, 2, 2): 0, or 1 if C is not finite,
    2 if a Cᵢ is not positive definite (W then partly written)."""
    for i in range(3):
        for a in range(2):
            for b in range(2):
                if not math.isfinite(C[i, a, b]):
                    return 1
    for i in range(3):
        c00, c10, c11 = C[i, 0, 0], C[i, 1, 0], C[i, 1, 1]
        if not c00 > 0.0:
            return 2
        l00 = math.sqrt(c00)
        l10 = c10 / l00
        s = c11 - l10 * l10
        if not s > 0.0:
            return 2
        l11 = math.sqrt(s)
        W[i, 0, 0] = 1.0 / l00
        W[i, 0, 1] = 0.0
        W[i, 1, 0] = -l10 / (l00 * l11)
        W[i, 1, 1] = 1.0 / l11
    return 0


@jit.kernel
def informations_kernel(X: F64, W: F64, K: F64, D: F64, T: F64, out: F64) -> bool:
    """out (n, 6, 6): the vision information at each T (n, 4, 4), whitening W (n, 3, 2, 2);
    False if a pose puts a point at or behind the camera."""
    cam = _camera(K, D)
    A = np.empty((6, 6))
    for i in range(T.shape[0]):  # noqa: SIM110 (numba compiles no generator in all())
        if not _vision_info(X, W[i], cam, T[i], A, out[i]):
            return False
    return True


@jit.helper
def _score(T: F64, Hv: F64, Rr: tuple, pr: tuple, P: F64, work: F64, step: F64, cov: F64) -> tuple:
    """(ok, log_evidence, chi2) of the branch T (4, 4) with vision information Hv (6, 6)
    against the reference (Rr, pr) of information P (6, 6), ``score_branches``' maths;
    step (6,) and cov (6, 6) written; ok False if H = Hv + P is not positive definite.
    work: (4, 6, 6) scratch."""
    L, tmp, H = work[0], work[1], work[2]
    r, g = work[3, 0], work[3, 1]
    R, p = _rotation(T)
    phi = po._log_so3(po._matmul_t(R, Rr))
    for k in range(3):
        r[k] = p[k] - pr[k]
        r[3 + k] = phi[k]
    for a in range(6):
        for b in range(6):
            H[a, b] = Hv[a, b] + P[a, b]
    if not (_cholesky(H, L, 6) and _cho_inverse(L, 6, cov, tmp)):
        return False, 0.0, 0.0
    rg = 0.0
    for b in range(6):  # g = r P (P symmetric: P r)
        t = 0.0
        for a in range(6):
            t += r[a] * P[a, b]
        g[b] = t
        rg += r[b] * t
    gHg = 0.0
    for a in range(6):
        t = 0.0
        for b in range(6):
            t += cov[a, b] * g[b]
        step[a] = -t
        gHg += g[a] * t
    c = rg - gHg
    return True, -0.5 * c - 0.5 * _logdet(L, 6), max(c, 0.0)


@jit.kernel
def score_kernel(
    T: F64,
    Hv: F64,
    ref_T: F64,
    P: F64,
    log_ev: F64,
    chi2: F64,
    step: F64,
    cov: F64,
) -> bool:
    """``score_branches`` of n branches T (n, 4, 4) with vision information Hv (n, 6, 6)
    against ref_T (4, 4) of information P (6, 6): log_ev (n,), chi2 (n,), step (n, 6),
    cov (n, 6, 6) written. False if an H = Hv + P is not positive definite (the outputs
    then partly written)."""
    work = np.empty((4, 6, 6))
    Rr, pr = _rotation(ref_T)
    for i in range(T.shape[0]):
        ok, log_ev[i], chi2[i] = _score(T[i], Hv[i], Rr, pr, P, work, step[i], cov[i])
        if not ok:
            return False
    return True


@jit.kernel
def candidates_kernel(
    X: F64,
    W: F64,
    K: F64,
    D: F64,
    T: F64,
    ref_T: F64,
    P: F64,
    Hv: F64,
    log_ev: F64,
    chi2: F64,
    step: F64,
    cov: F64,
) -> int:
    """:func:`informations_kernel` and :func:`score_kernel` in one call: Hv (n, 6, 6) and
    the scores written; 0, or 1 if a pose puts a point behind the camera, 2 if an H is
    not positive definite."""
    cam = _camera(K, D)
    work = np.empty((4, 6, 6))
    Rr, pr = _rotation(ref_T)
    for i in range(T.shape[0]):
        if not _vision_info(X, W[i], cam, T[i], work[0], Hv[i]):
            return 1
        ok, log_ev[i], chi2[i] = _score(T[i], Hv[i], Rr, pr, P, work, step[i], cov[i])
        if not ok:
            return 2
    return 0


@jit.kernel
def spd_inverse_kernel(A: F64, out: F64) -> bool:
    """out (6, 6) = A⁻¹ of a symmetric positive definite A (6, 6), exactly symmetric;
    False if A is not (or the inverse overflowed)."""
    L = np.empty((6, 6))
    tmp = np.empty((6, 6))
    return _cholesky(A, L, 6) and _cho_inverse(L, 6, out, tmp)


@jit.kernel
def posterior_cov_kernel(
    X: F64, W: F64, K: F64, D: F64, T: F64, prior_T: F64, prior_info: F64, H: F64, cov: F64
) -> int:
    """cov (6, 6) = (Hv + Jrᵀ P Jr)⁻¹ at T (4, 4), ``posterior_covariance``: 0, or 1 if T
    puts a point behind the camera, 2 if H (written) is not positive definite."""
    A = np.empty((6, 6))
    L = np.empty((6, 6))
    tmp = np.empty((6, 6))
    if not _vision_info(X, W, _camera(K, D), T, A, H):
        return 1
    R, _ = _rotation(T)
    Rp, _ = _rotation(prior_T)
    phi = po._log_so3(po._matmul_t(R, Rp))
    Jl = po._jl_inv(phi[0], phi[1], phi[2])
    for a in range(6):  # A = Jr, [[I, 0], [0, J_l⁻¹(φ)]]
        for b in range(6):
            A[a, b] = 1.0 if a == b and a < 3 else 0.0
    for a in range(3):
        for b in range(3):
            A[3 + a, 3 + b] = Jl[a][b]
    for a in range(6):  # tmp = Jrᵀ P
        for b in range(6):
            t = 0.0
            for k in range(6):
                t += A[k, a] * prior_info[k, b]
            tmp[a, b] = t
    for a in range(6):  # H += tmp Jr
        for b in range(6):
            t = 0.0
            for k in range(6):
                t += tmp[a, k] * A[k, b]
            H[a, b] += t
    if not (_cholesky(H, L, 6) and _cho_inverse(L, 6, cov, tmp)):
        return 2
    return 0


@jit.kernel
def perturb_kernel(T: F64, d: F64, out: F64) -> None:
    """out (4, 4) = ``perturb(T, d)``."""
    R, p = _rotation(T)
    Rn = po._matmul(po._exp_so3(d[3], d[4], d[5]), R)
    for a in range(3):
        for b in range(3):
            out[a, b] = Rn[a][b]
        out[a, 3] = p[a] + d[a]
        out[3, a] = 0.0
    out[3, 3] = 1.0


@jit.kernel
def difference_kernel(T: F64, T_ref: F64, out: F64) -> None:
    """out (6,) = ``difference(T, T_ref)``."""
    R, p = _rotation(T)
    Rr, pr = _rotation(T_ref)
    phi = po._log_so3(po._matmul_t(R, Rr))
    for k in range(3):
        out[k] = p[k] - pr[k]
        out[3 + k] = phi[k]


@jit.kernel
def sigmas_kernel(C: F64) -> tuple:
    """``sigmas(C)`` of a covariance C (6, 6)."""
    for a in range(6):
        for b in range(6):
            if not math.isfinite(C[a, b]):
                return math.inf, math.inf
    Cp = ((C[0, 0], C[0, 1], C[0, 2]), (C[1, 0], C[1, 1], C[1, 2]), (C[2, 0], C[2, 1], C[2, 2]))
    Cr = ((C[3, 3], C[3, 4], C[3, 5]), (C[4, 3], C[4, 4], C[4, 5]), (C[5, 3], C[5, 4], C[5, 5]))
    return (
        math.sqrt(max(po._largest_eigenvalue(Cp), 0.0)),
        math.sqrt(max(po._largest_eigenvalue(Cr), 0.0)),
    )


@jit.helper
def _linearise(
    X: F64,
    m: F64,
    W: F64,
    cam: tuple,
    R: tuple,
    p: tuple,
    has_prior: bool,
    Rp: tuple,
    pp: tuple,
    wp: float,
    wr: float,
    r: F64,
    J: F64,
) -> bool:
    """``refine_whitened``'s whitened residuals r (6 or 12,) and Jacobian J (6 or 12, 6)
    at (R, p), its ``linearise``; False if a point is at or behind the camera."""
    for i in range(3):  # Wᵢ = [[w00, 0], [w10, w11]] (the inverse Cholesky factor)
        Z, u, v, ru, rv = po._point_terms(cam, R, p, X[i, 0], X[i, 1], X[i, 2])
        if not Z > 0.0:
            return False
        w00, w10, w11 = W[i, 0, 0], W[i, 1, 0], W[i, 1, 1]
        eu, ev = u - m[i, 0], v - m[i, 1]
        r[2 * i] = w00 * eu
        r[2 * i + 1] = w10 * eu + w11 * ev
        for a in range(6):
            J[2 * i, a] = w00 * ru[a]
            J[2 * i + 1, a] = w10 * ru[a] + w11 * rv[a]
    if has_prior:
        phi = po._log_so3(po._matmul_t(R, Rp))
        Jl = po._jl_inv(phi[0], phi[1], phi[2])
        for k in range(3):
            r[6 + k] = wp * (p[k] - pp[k])
            r[9 + k] = wr * phi[k]
            for a in range(6):
                J[6 + k, a] = wp if a == k else 0.0
                J[9 + k, a] = wr * Jl[k][a - 3] if a >= 3 else 0.0
    return True


@jit.kernel
def refine_kernel(  # noqa: C901 (the LM loop of refine_whitened, in one piece)
    X: F64,
    m: F64,
    W: F64,
    K: F64,
    D: F64,
    T0: F64,
    prior_T: F64,
    wp: float,
    wr: float,
    has_prior: bool,
    max_iter: int,
    T_out: F64,
    H: F64,
    cov: F64,
    out: F64,
) -> int:
    """``refine_whitened``: T_out (4, 4), H (6, 6) = JᵀJ and its inverse cov at the end,
    out (5,) = (cost, chi2_image, chi2_prior, iterations, converged). 0, or 1 if T0 puts
    a point behind the camera, 2 if H is not positive definite (cov not written)."""
    cam = _camera(K, D)
    nr = 12 if has_prior else 6
    r = np.empty(12)
    J = np.empty((12, 6))
    r2 = np.empty(12)
    J2 = np.empty((12, 6))
    A = np.empty((6, 6))
    L = np.empty((6, 6))
    d = np.empty(6)
    Rp, pp = _rotation(prior_T)
    R, p = _rotation(T0)
    if not _linearise(X, m, W, cam, R, p, has_prior, Rp, pp, wp, wr, r, J):
        return 1
    cost = 0.0
    for k in range(nr):
        cost += r[k] * r[k]
    cost *= 0.5
    lam = po._LAMBDA0
    iterations = 0
    converged = False
    while iterations < max_iter and not converged:
        iterations += 1
        for a in range(6):  # H = JᵀJ, d = −Jᵀr (solved in place below)
            for b in range(a + 1):
                t = 0.0
                for k in range(nr):
                    t += J[k, a] * J[k, b]
                H[a, b] = t
                H[b, a] = t
            t = 0.0
            for k in range(nr):
                t += J[k, a] * r[k]
            d[a] = -t
        for a in range(6):
            for b in range(6):
                A[a, b] = H[a, b]
            A[a, a] += lam * H[a, a]
        if not _cholesky(A, L, 6):
            lam *= 10.0
            continue
        _cho_solve(L, 6, d, d)
        decrement = 0.0
        for a in range(6):
            t = 0.0
            for b in range(6):
                t += d[b] * H[b, a]
            decrement += t * d[a]
        if decrement <= po.STEP_TOL:
            converged = True
            break
        R_new = po._matmul(po._exp_so3(d[3], d[4], d[5]), R)
        p_new = (p[0] + d[0], p[1] + d[1], p[2] + d[2])
        cost_new = math.inf
        if _linearise(X, m, W, cam, R_new, p_new, has_prior, Rp, pp, wp, wr, r2, J2):
            cost_new = 0.0
            for k in range(nr):
                cost_new += r2[k] * r2[k]
            cost_new *= 0.5
        if cost_new <= cost:
            R, p, cost = R_new, p_new, cost_new
            for k in range(nr):
                r[k] = r2[k]
                for a in range(6):
                    J[k, a] = J2[k, a]
            lam = max(lam / 10.0, po._LAMBDA_MIN)
            converged = decrement <= po._SMALL_STEP
        else:
            lam *= 10.0
    for a in range(3):
        for b in range(3):
            T_out[a, b] = R[a][b]
        T_out[a, 3] = p[a]
        T_out[3, a] = 0.0
    T_out[3, 3] = 1.0
    for a in range(6):
        for b in range(a + 1):
            t = 0.0
            for k in range(nr):
                t += J[k, a] * J[k, b]
            H[a, b] = t
            H[b, a] = t
    c_img = 0.0
    for k in range(6):
        c_img += r[k] * r[k]
    c_pri = 0.0
    for k in range(6, nr):
        c_pri += r[k] * r[k]
    out[0] = cost
    out[1] = c_img
    out[2] = c_pri
    out[3] = iterations
    out[4] = 1.0 if converged else 0.0
    if not (_cholesky(H, L, 6) and _cho_inverse(L, 6, cov, A)):
        return 2
    return 0


# ---- posterior's functions on the kernels (same signatures and return types)

_c = jit.array_arg
_EYE4 = np.eye(4)


def vertex_whitening(vertex_cov_px: ArrayLike) -> F64:
    """:func:`tracker.posterior.vertex_whitening` on :func:`whitening_kernel`."""
    C = _c(vertex_cov_px, dtype=np.float64)
    if C.shape != (3, 2, 2):
        raise ValueError(f"vertex_cov_px: expected finite (3, 2, 2), got {C.tolist()}")
    W = np.empty((3, 2, 2))
    status = whitening_kernel(C, W)
    if status == 1:
        raise ValueError(f"vertex_cov_px: expected finite (3, 2, 2), got {C.tolist()}")
    if status == 2:
        raise ValueError(f"vertex_cov_px is not positive definite: {C.tolist()}")
    return W


def vision_informations(X: ArrayLike, Ws: ArrayLike, camera: CameraModel, Ts: list[F64]) -> F64:
    """:func:`tracker.posterior.vision_informations` on :func:`informations_kernel`."""
    T = _c(Ts, dtype=np.float64)
    out = np.empty((len(T), 6, 6))
    W = _c(Ws, dtype=np.float64)
    if W.shape != (len(T), 3, 2, 2):  # one whitening for every pose, as NumPy broadcasts
        W = _c(np.broadcast_to(W, (len(T), 3, 2, 2)))
    if not informations_kernel(_c(X, dtype=np.float64), W, camera.K, camera.D, T, out):
        raise ValueError("vision_information: T puts a tool point at or behind the camera")
    return out


def score_branches(
    Ts: list[F64],
    vision_infos: list[F64] | F64,
    ref_T: F64,
    ref_cov: F64,
    ref_info: F64 | None = None,
) -> list[po.BranchScore]:
    """:func:`tracker.posterior.score_branches` on :func:`score_kernel` (its NumPy body
    where an H is not positive definite)."""
    n = len(Ts)
    if not n:
        return []
    if ref_info is None:
        P = np.empty((6, 6))
        if not spd_inverse_kernel(_c(ref_cov, dtype=np.float64), P):
            return _numpy(po.score_branches, Ts, vision_infos, ref_T, ref_cov, ref_info)
    else:
        P = _c(ref_info, dtype=np.float64)
    log_ev, chi2 = np.empty(n), np.empty(n)
    step, cov = np.empty((n, 6)), np.empty((n, 6, 6))
    T = _c(Ts, dtype=np.float64)
    Hv = _c(vision_infos, dtype=np.float64)
    if not score_kernel(T, Hv, _c(ref_T, dtype=np.float64), P, log_ev, chi2, step, cov):
        return _numpy(po.score_branches, Ts, vision_infos, ref_T, ref_cov, ref_info)
    return [
        po.BranchScore(log_evidence=le, chi2=c, vision_info=vi, step=st, cov=C)
        for le, c, vi, st, C in zip(
            log_ev.tolist(), chi2.tolist(), vision_infos, step, cov, strict=True
        )
    ]


def score_candidates(
    X: ArrayLike,
    Ws: ArrayLike,
    camera: CameraModel,
    Ts: list[F64],
    ref_T: F64,
    ref_cov: F64,
    ref_info: F64 | None = None,
) -> list[po.BranchScore]:
    """:func:`vision_informations` then :func:`score_branches`, in one kernel
    (:func:`candidates_kernel`): what the pipeline's choice would call, were it to take
    both at once. ValueError as :func:`vision_informations`."""
    n = len(Ts)
    if not n:
        return []
    if ref_info is None:
        P = np.empty((6, 6))
        if not spd_inverse_kernel(_c(ref_cov, dtype=np.float64), P):
            infos = vision_informations(X, Ws, camera, Ts)
            return _numpy(po.score_branches, Ts, infos, ref_T, ref_cov, ref_info)
    else:
        P = _c(ref_info, dtype=np.float64)
    T = _c(Ts, dtype=np.float64)
    W = _c(Ws, dtype=np.float64)
    if W.shape != (n, 3, 2, 2):
        W = _c(np.broadcast_to(W, (n, 3, 2, 2)))
    Hv, log_ev, chi2 = np.empty((n, 6, 6)), np.empty(n), np.empty(n)
    step, cov = np.empty((n, 6)), np.empty((n, 6, 6))
    status = candidates_kernel(
        _c(X, dtype=np.float64), W, camera.K, camera.D, T, _c(ref_T, dtype=np.float64), P,
        Hv, log_ev, chi2, step, cov,
    )  # fmt: skip
    if status == 1:
        raise ValueError("vision_information: T puts a tool point at or behind the camera")
    if status == 2:
        return _numpy(po.score_branches, Ts, Hv, ref_T, ref_cov, ref_info)
    return [
        po.BranchScore(log_evidence=le, chi2=c, vision_info=vi, step=st, cov=C)
        for le, c, vi, st, C in zip(log_ev.tolist(), chi2.tolist(), Hv, step, cov, strict=True)
    ]


def posterior_covariance(
    X: ArrayLike, W: ArrayLike, camera: CameraModel, T: F64, prior_T: F64, prior_info: F64
) -> F64:
    """:func:`tracker.posterior.posterior_covariance` on :func:`posterior_cov_kernel`."""
    H, cov = np.empty((6, 6)), np.empty((6, 6))
    status = posterior_cov_kernel(
        _c(X, dtype=np.float64), _c(W, dtype=np.float64), camera.K, camera.D,
        _c(T, dtype=np.float64), _c(prior_T, dtype=np.float64),
        _c(prior_info, dtype=np.float64), H, cov,
    )  # fmt: skip
    if status == 1:
        raise ValueError("vision_information: T puts a tool point at or behind the camera")
    if status == 2:
        return _numpy(po.covariance_from_information, H, checked=False)
    return cov


def perturb(T: ArrayLike, delta: ArrayLike) -> F64:
    """:func:`tracker.posterior.perturb` on :func:`perturb_kernel`."""
    out = np.empty((4, 4))
    perturb_kernel(_c(T, dtype=np.float64), _c(delta, dtype=np.float64), out)
    return out


def difference(T: ArrayLike, T_ref: ArrayLike) -> F64:
    """:func:`tracker.posterior.difference` on :func:`difference_kernel`."""
    out = np.empty(6)
    difference_kernel(_c(T, dtype=np.float64), _c(T_ref, dtype=np.float64), out)
    return out


def covariance_from_information(info: ArrayLike, checked: bool = True) -> F64:
    """:func:`tracker.posterior.covariance_from_information` on :func:`spd_inverse_kernel`
    (its NumPy body for a matrix that is not positive definite)."""
    A = _c(info, dtype=np.float64)
    out = np.empty((6, 6))
    if A.shape == (6, 6) and spd_inverse_kernel(A, out):
        return out
    return _numpy(po.covariance_from_information, info, checked)


def sigmas(cov: ArrayLike) -> tuple[float, float]:
    """:func:`tracker.posterior.sigmas` on :func:`sigmas_kernel`."""
    return sigmas_kernel(_c(cov, dtype=np.float64))


def refine_whitened(
    X: F64,
    m_px: F64,
    W: F64,
    camera: CameraModel,
    T0: F64,
    prior_T: F64 | None = None,
    prior: po.PriorModel | None = None,
    max_iter: int = 10,
) -> po.MapResult:
    """:func:`tracker.posterior.refine_whitened` on :func:`refine_kernel`."""
    has = prior is not None
    T, H, cov, out = np.empty((4, 4)), np.empty((6, 6)), np.empty((6, 6)), np.empty(5)
    status = refine_kernel(
        _c(X, dtype=np.float64), _c(m_px, dtype=np.float64), _c(W, dtype=np.float64),
        camera.K, camera.D, _c(T0, dtype=np.float64),
        _c(prior_T, dtype=np.float64) if has else _EYE4,
        1.0 / prior.sigma_m if has else 1.0, 1.0 / prior.sigma_rad if has else 1.0,
        has, int(max_iter), T, H, cov, out,
    )  # fmt: skip
    if status == 1:
        raise ValueError("refine: T0 puts a tool point at or behind the camera (z ≤ 0)")
    if status == 2:
        cov = _numpy(po.covariance_from_information, H, checked=False)
    cost, chi2_image, chi2_prior, iterations, converged = out.tolist()
    return po.MapResult(
        T_cam_tool=T, cov=cov, cost=cost, chi2_image=chi2_image,
        chi2_prior=chi2_prior if has else None, iterations=int(iterations),
        converged=converged == 1.0,
    )  # fmt: skip


def _numpy(fn, *args):
    """``fn`` (a :mod:`tracker.posterior` function) on its NumPy path."""
    with jit.numpy_path():
        return fn(*args)


def warm_up() -> None:
    """Compile or load every kernel, on the dtypes and layouts the wrappers pass."""
    from tracker.marks import TOOL_TRIANGLE

    K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
    cam = CameraModel(K=K, D=np.array([-0.08, 0.02, 0.0, 0.0, 0.0]), width=640, height=480)
    X = np.array(TOOL_TRIANGLE, dtype=np.float64)
    T = np.eye(4)
    T[2, 3] = 0.5
    C = np.broadcast_to(np.eye(2) * 0.01, (3, 2, 2)).copy()
    W = vertex_whitening(C)
    infos = vision_informations(X, W[None], cam, [T])
    score_branches([T], infos, T, np.eye(6) * 1e-4)
    score_branches([T], infos, T, np.eye(6) * 1e-4, np.eye(6) * 1e4)
    score_candidates(X, W[None], cam, [T], T, np.eye(6) * 1e-4, np.eye(6) * 1e4)
    posterior_covariance(X, W, cam, T, T, np.eye(6) * 1e4)
    perturb(T, np.zeros(6))
    difference(T, T)
    covariance_from_information(infos[0] + np.eye(6))
    sigmas(np.eye(6))
    m = np.full((3, 2), 300.0)
    prior = po.PriorModel(0.002, 0.01)
    refine_whitened(X, m, W, cam, T, None, None, 1)
    refine_whitened(X, m, W, cam, T, T, prior, 1)

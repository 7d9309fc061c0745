"""numba kernels for :mod:`tracker.singularity`: ``analyze`` and ``cylinder_distance_of``.

The maths is :mod:`tracker.singularity`'s own plain-float helpers (``_place``,
``_circle3``, ``_cylinder3``, ``_interaction_rows``, ``_kappa3``, ``_shape3``) and
:func:`tracker.transforms.angle_between`, compiled as they are; :func:`analyze_into`
repeats only ``analyze``'s few lines of orchestration. What the NumPy path leaves to
LAPACK, the interaction matrix's singular values, is done here by one-sided Jacobi
(numba's ``np.linalg`` needs SciPy's LAPACK, which this project does not depend on):
:func:`_jacobi_columns`. It orthogonalises the columns by plane rotations, so the
singular values are the column norms and the smallest one keeps an absolute accuracy of
a few ε·σ_max, as LAPACK's does (the eigenvalues of LᵀL would square the condition
number and lose the small one).

Layouts (normalised by the callers in :mod:`tracker.singularity`, so nothing
recompiles): float64 C-contiguous everywhere; poses as their top 3 (or all 4) rows.
"""

from __future__ import annotations

import math

import numpy as np

from tracker import jit
from tracker import singularity as _s
from tracker.transforms import angle_between

for _fn in (
    _s._place,
    _s._circle3,
    _s._cylinder3,
    _s._interaction_rows,
    _s._kappa3,
    _s._shape3,
    angle_between,
):
    jit.helper(_fn)

#: A pair of columns counts as orthogonal when |a·b| ≤ this × |a| |b| (a few ε: the
#: rotation that would follow changes the norms by less than rounding does).
JACOBI_TOL = 1e-15
#: Sweeps over all column pairs before giving up (a 6×6 converges in 4–8; quadratic
#: convergence once the off-diagonal is small, so the cap only bounds degenerate input).
JACOBI_MAX_SWEEPS = 40


@jit.helper
def _jacobi_columns(A):
    """Orthogonalise the columns of A (m, n) in place by one-sided Jacobi (Hestenes)
    rotations; afterwards the column norms are A's singular values (unsorted). Returns
    the sweeps taken, or -1 if JACOBI_MAX_SWEEPS did not converge (or A is not finite)."""
    m, n = A.shape
    for sweep in range(JACOBI_MAX_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(m):
                    alpha += A[i, p] * A[i, p]
                    beta += A[i, q] * A[i, q]
                    gamma += A[i, p] * A[i, q]
                if not abs(gamma) > JACOBI_TOL * math.sqrt(alpha * beta):
                    continue  # orthogonal already (or a zero column, or NaN)
                rotated = True
                # The rotation that zeroes the pair's inner product (Rutishauser's form:
                # the smaller angle, |t| ≤ 1, no cancellation).
                zeta = (beta - alpha) / (2.0 * gamma)
                if abs(zeta) > 1e150:
                    tan = 0.5 / zeta  # 1 + ζ² would overflow; the limit of the formula
                else:
                    tan = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cos = 1.0 / math.sqrt(1.0 + tan * tan)
                sin = cos * tan
                for i in range(m):
                    ap = A[i, p]
                    aq = A[i, q]
                    A[i, p] = cos * ap - sin * aq
                    A[i, q] = sin * ap + cos * aq
        if not rotated:
            for i in range(m):
                for j in range(n):
                    if not math.isfinite(A[i, j]):
                        return -1
            return sweep + 1
    return -1


def singular_values_into(A, out):
    """The singular values of A (m, n), largest first, into out (n,); A is overwritten
    (its columns orthogonalised). Returns :func:`_jacobi_columns`' sweep count."""
    sweeps = _jacobi_columns(A)
    m, n = A.shape
    for j in range(n):
        ss = 0.0
        for i in range(m):
            ss += A[i, j] * A[i, j]
        out[j] = math.sqrt(ss)
    out[:] = np.sort(out)[::-1]
    return sweeps


@jit.helper
def _sv_range(L):
    """(largest, smallest) singular value of L (m, n), which is overwritten. An entry
    ±inf (a point at Z ~ 1e-300 overflows): NaN, NaN; a NaN raises
    ``np.linalg.LinAlgError`` — both as NumPy's SVD does."""
    m, n = L.shape
    probe = 0.0
    for r in range(m):
        for c in range(n):
            probe += L[r, c] * 0.0  # NaN iff some entry is not finite
    if math.isnan(probe):
        for r in range(m):
            for c in range(n):
                if math.isnan(L[r, c]):
                    raise np.linalg.LinAlgError("SVD did not converge")
        hi = lo = math.nan
    else:
        _jacobi_columns(L)  # converges on finite input well inside its sweep cap
        hi = 0.0
        lo = math.inf
        for c in range(n):
            ss = 0.0
            for r in range(m):
                ss += L[r, c] * L[r, c]
            sv = math.sqrt(ss)
            hi = max(hi, sv)
            lo = min(lo, sv)
    return hi, lo


@jit.helper
def _analyze(X, R, t, Rs, ts, out):
    """``singularity.analyze`` of the pose (R, t) of the points X (3, 3) with the other P3P
    solutions (Rs[j], ts[j]), j < k (k ≥ 0): out (8,) ← cylinder_distance,
    interaction_cond, interaction_min_sv, jacobian_kappa, collinearity, gap_rotation,
    gap_translation, n_solutions (as a float). R, Rs[j] are read in their top-left 3×3
    (so a 4×4 pose serves as its own R), t and ts[j] in their first 3 entries.
    An interaction matrix with a NaN raises ``np.linalg.LinAlgError``, as NumPy's SVD does."""
    P = (_s._place(R, t, X[0]), _s._place(R, t, X[1]), _s._place(R, t, X[2]))
    circle = _s._circle3(P)
    front = P[0][2] > 0 and P[1][2] > 0 and P[2][2] > 0
    cond = math.inf
    min_sv = 0.0
    s = 0.0
    if circle[0] and front:
        L = np.empty((6, 6))
        for j in range(3):
            a, b = _s._interaction_rows(P[j][0], P[j][1], P[j][2], circle[2])
            for c in range(6):
                L[2 * j, c] = a[c]
                L[2 * j + 1, c] = b[c]
        hi, lo = _sv_range(L)
        cond = hi / lo if lo > 0 else math.inf
        min_sv = lo / hi
        s = _s._cylinder3(P, circle)
    kappa = _s._kappa3(P)
    shape = 0.0
    if front:
        shape = _s._shape3(
            P[0][0] / P[0][2], P[0][1] / P[0][2], P[1][0] / P[1][2], P[1][1] / P[1][2],
            P[2][0] / P[2][2], P[2][1] / P[2][2],
        )  # fmt: skip
    gap_r = math.inf
    gap_t = math.inf
    for j in range(Rs.shape[0]):
        # min(gap, new) as Python's: a NaN never replaces the running value
        g = angle_between(R, Rs[j])
        if g < gap_r:
            gap_r = g
        dx = t[0] - ts[j, 0]
        dy = t[1] - ts[j, 1]
        dz = t[2] - ts[j, 2]
        g = math.sqrt(dx * dx + dy * dy + dz * dz)  # math.dist on the NumPy path
        if g < gap_t:
            gap_t = g
    out[0] = s
    out[1] = cond
    out[2] = min_sv
    out[3] = kappa
    out[4] = shape
    out[5] = gap_r
    out[6] = gap_t
    out[7] = 1.0 + Rs.shape[0]


def analyze_into(X, T, others, out):
    """:func:`_analyze` of the pose T (3 or 4, 4) with the others (k, 3 or 4, 4)."""
    _analyze(X, T, T[:, 3], others, others[:, :, 3], out)


def analyze_rt_into(X, R, t, out):
    """:func:`_analyze` of the pose (R[0], t[0]) with the others (R[j], t[j]), 0 < j:
    R (1 + k, 3, 3), t (1 + k, 3)."""
    _analyze(X, R[0], t[0], R[1:], t[1:], out)


def cylinder_distance_of(X, T):
    """``singularity.cylinder_distance_of``: X (3, 3), T (3 or 4, 4) → float."""
    t = (T[0, 3], T[1, 3], T[2, 3])
    return _s._cylinder3((_s._place(T, t, X[0]), _s._place(T, t, X[1]), _s._place(T, t, X[2])))


singular_values_into = jit.kernel(singular_values_into)
analyze_into = jit.kernel(analyze_into)
analyze_rt_into = jit.kernel(analyze_rt_into)
cylinder_distance_of = jit.kernel(cylinder_distance_of)


def warm_up() -> None:
    """Compile or load the kernels, on the dtypes and layouts tracker.singularity passes
    (float64 C-contiguous; a pose (3, 4) or (4, 4) and the others (k, 3 | 4, 4) are the
    same array types)."""
    X = np.array([[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]])
    T = np.eye(4)
    T[2, 3] = 0.5
    analyze_into(X, T, np.stack([T, T]), np.empty(8))
    analyze_rt_into(X, np.stack([T[:3, :3]] * 2), np.stack([T[:3, 3]] * 2), np.empty(8))
    cylinder_distance_of(X, T)
    singular_values_into(np.eye(6), np.empty(6))

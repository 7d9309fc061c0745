"""Perspective-three-point: every pose of a known triangle that explains three image rays.

Problem: object points X_i (tool frame, metres) and their normalised image coordinates
m_i (undistorted, z = 1). A solution (R, t) maps the tool frame into the camera frame,
``x_cam = R @ X_i + t``, with every point in front of the camera (z > 0). Three points
have up to four such solutions and, for a planar mark seen from the front, always at
least two; this module returns them all and leaves the choice to the caller.

Two solvers share one interface:

* ``"lambda"`` (the default): the depth equations are written as two homogeneous conics
  in the depths Λ = (λ1, λ2, λ3); a degenerate member of their pencil (a line pair,
  found from a cubic) cuts each line with a second conic, which leaves quadratics only.
  This is the Lambda Twist construction (Persson & Nordberg, ECCV 2018), derived and
  implemented here from the geometry, followed by Gauss–Newton on the depths.
* ``"fischler-bolles"``: the seed paper's quartic in u = d1/d0 (seed 001 eq. 5), the
  reference the paper describes; kept for comparison.

Both are vectorised over N problems; :func:`solve` is the single-problem front end and
:func:`solve_floats` the same on plain lists, for a per-frame caller.
Degenerate input (collinear or coincident points, coincident rays, non-finite values)
gives no solution, never NaN and never an exception.

With numba (:mod:`tracker.jit`), the default method runs compiled: the single-problem
solver of :mod:`tracker._p3p_scalar`, per frame and looped over a batch
(:mod:`tracker.p3p_jit`). Without it, or within ``jit.numpy_path()``, the code here and
the scalar solver in plain Python; the tests hold the two to the same solutions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tracker import _p3p_scalar, jit
from tracker._types import F64

METHODS = ("lambda", "fischler-bolles")
#: Acceptance of a returned solution. The scalar path checks each point's angle to its
#: ray (RAY_TOL, radians); the batch path checks the depth equations' residual at unit
#: scale (RESIDUAL_TOL), which bounds that angle far below RAY_TOL and costs less.
RAY_TOL = _p3p_scalar.RAY_TOL
RESIDUAL_TOL = 1e-7
#: Two solutions closer than this (relative depth difference) are the same solution.
DUP_TOL = _p3p_scalar.DUP_TOL


def solve(X: ArrayLike, m: ArrayLike, method: str = "default") -> list[tuple[F64, F64]]:
    """Every valid pose for one problem.

    X: (3, 3) object points, one per row, tool frame, metres.
    m: (3, 2) normalised image coordinates of the same points (undistorted, z = 1).
    Returns a list of (R (3, 3), t (3,)) with ``x_cam = R @ X_i + t``; proper rotations,
    all three depths > 0, no duplicates; [] for degenerate or non-finite input.
    """
    X = np.asarray(X, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    if X.shape != (3, 3) or m.shape != (3, 2):
        raise ValueError(f"p3p.solve: X must be (3, 3) and m (3, 2), got {X.shape} and {m.shape}")
    if method in ("default", "lambda"):
        if jit.enabled():
            R = np.zeros((4, 3, 3))
            t = np.zeros((4, 3))
            k = _kernels().solve_one(jit.array_arg(X), jit.array_arg(m), R, t)
            return [(R[i], t[i]) for i in range(k)]
        sols = _p3p_scalar.solve(X.tolist(), m.tolist())
        return [(np.array(R), np.array(t)) for R, t in sols]
    R, t, valid = solve_batch(X[None], m[None], method=method)
    return [(R[0, k], t[0, k]) for k in range(4) if valid[0, k]]


def solve_floats(X: list, m: list) -> list[tuple]:
    """:func:`solve` (default method) on nested lists of floats, returning plain sequences.

    X: 3 points (x, y, z), m: 3 normalised (x, y); returns [(R as 3 rows, t)], each row
    and t three floats (tuples from the kernel, lists from the Python path).
    For a caller that solves one problem per frame and wants no array round trips.
    Python floats (or NumPy float64) only: another element type compiles another kernel.
    """
    if jit.enabled():
        # One flat tuple: the cheapest argument to build here and for numba to unbox.
        (a, b, c), (d, e, f) = X, m
        return (_p3p_jit or _kernels()).solve_frame((*a, *b, *c, *d, *e, *f))
    return _p3p_scalar.solve(X, m)


_p3p_jit = None


def _kernels():
    """:mod:`tracker.p3p_jit`, imported at the first call that runs a kernel (it imports
    numba, which a process on the NumPy path never needs)."""
    global _p3p_jit
    if _p3p_jit is None:
        from tracker import p3p_jit

        _p3p_jit = p3p_jit
    return _p3p_jit


#: Problems per internal chunk: small enough that the temporaries stay in a core's L2
#: cache, large enough to spread NumPy's per-call cost. Measured, interleaved, on 20 000
#: problems: 2048 → 0.96 M/s, 3072 → 1.04–1.08, 4096 → 1.10–1.13, 5120 → 0.87, 8192 → 0.69.
CHUNK = 4096


def solve_batch(X: ArrayLike, m: ArrayLike, method: str = "default") -> tuple[F64, F64, NDArray]:
    """Every valid pose for N problems at once.

    X: (N, 3, 3) or (3, 3) (the same triangle for all) object points, rows are points.
    m: (N, 3, 2) normalised image coordinates.
    Returns R (N, 4, 3, 3), t (N, 4, 3), valid (N, 4) bool; slot k of problem i is a
    solution where valid[i, k] (in no particular order); invalid slots hold zeros.
    """
    m = np.asarray(m, dtype=np.float64)
    if m.ndim != 3 or m.shape[1:] != (3, 2):
        raise ValueError(f"p3p.solve_batch: m must be (N, 3, 2), got {m.shape}")
    n = m.shape[0]
    X = np.asarray(X, dtype=np.float64)
    if X.shape not in ((3, 3), (n, 3, 3)):
        raise ValueError(f"p3p.solve_batch: X must be (3, 3) or ({n}, 3, 3), got {X.shape}")
    if method == "default":
        method = "lambda"
    if method not in METHODS:
        raise ValueError(f"p3p: unknown method {method!r}; choose from {', '.join(METHODS)}")
    if method == "lambda" and jit.enabled():
        return _solve_batch_jit(X, m)
    # Internally every quantity is a component array over problems (structure of arrays):
    # y and Xs are (3 points, 3 coordinates, N), depth candidates (3, 4, N).
    # Results are written in component layout, (3, 3, 4, N) etc., and returned as
    # transposed views: no scatter of (3, 3) blocks and no copy.
    # Chunks write straight into the output: slot k of problem i is column k·N + i.
    R = np.zeros((3, 3, 4, n))
    t = np.zeros((3, 4, n))
    valid = np.zeros((4, n), dtype=bool)
    out = (R.reshape(9, 4 * n), t.reshape(3, 4 * n), valid)
    for i in range(0, n, CHUNK):
        j = min(i + CHUNK, n)
        _solve_chunk(X if X.ndim == 2 else X[i:j], m[i:j], method, out, i)
    return R.transpose(3, 2, 0, 1), t.transpose(2, 1, 0), valid.T


def _solve_batch_jit(X: F64, m: F64) -> tuple[F64, F64, NDArray]:
    """:func:`solve_batch`'s default method, compiled: the scalar solver per problem.
    Solutions fill slots 0 … count − 1 of each problem (one layout for the kernel:
    X (K, 3, 3), K = 1 for one triangle, C-contiguous float64)."""
    n = m.shape[0]
    R = np.zeros((n, 4, 3, 3))
    t = np.zeros((n, 4, 3))
    count = np.zeros(n, dtype=np.int64)
    Xk = jit.array_arg(X[None] if X.ndim == 2 else X)
    _kernels().solve_many(Xk, jit.array_arg(m), R, t, count)
    return R, t, np.arange(4) < count[:, None]


def _solve_chunk(X: F64, m: F64, method: str, out: tuple, offset: int) -> None:
    """Solve problems m (n, 3, 2), problems offset … offset + n − 1 of the output
    out = (R (9, 4N), t (3, 4N), valid (4, N)), whose slots hold zeros and False."""
    n = m.shape[0]
    R9, t3, valid_out = out
    n_total = valid_out.shape[1]
    valid = np.zeros((4, n), dtype=bool)
    # One triangle for all problems (the tool mark) stays plain numbers: its side lengths,
    # frame and centroid enter the arithmetic as scalars (and its zeros drop out).
    shared = X.ndim == 2
    Xs = X if shared else np.ascontiguousarray(X.transpose(1, 2, 0))
    with np.errstate(all="ignore"):
        y = np.empty((3, 3, n))
        y[:, :2] = m.transpose(1, 2, 0)
        y[:, 2] = 1.0
        y /= np.sqrt(y[:, 0] ** 2 + y[:, 1] ** 2 + y[:, 2] ** 2)[:, None]
        geom, scale = _geometry(y, Xs)
        frame_w = _frame(Xs[0], Xs[1], Xs[2])
        # The object centroid in the object frame's axes: t = centroid_cam − Fc · g.
        cX = (Xs[0] + Xs[1] + Xs[2]) / 3.0
        g = tuple(_dot(f, cX) for f in frame_w)
        if shared:
            frame_w = tuple(tuple(float(c) for c in f) for f in frame_w)
            g = tuple(float(c) for c in g)
        lam = _lambda_depths(*geom) if method == "lambda" else _fischler_bolles_depths(*geom)
        # Only candidates that can be in front of the camera go on (about 1.7 of the 4
        # slots), so the rest of the work runs on a compacted list: candidate k of
        # problem i.
        if method == "lambda":  # unscaled: the three depths only need one sign
            # (products of unscaled depths are far from under- or overflow; NaN fails)
            same = (lam[0] * lam[1] > 0.0) & (lam[0] * lam[2] > 0.0)
        else:
            same = np.all(lam > 0.0, axis=0)
        k_idx, i_idx = np.nonzero(same)
        flat = k_idx * n + i_idx  # candidate k of problem i sits at k·n + i
        # np.take gathers rows about twice as fast as fancy indexing.
        if shared:
            geom_c = (*np.take(np.stack(geom[:3]), i_idx, axis=1), *geom[3:])
        else:
            geom_c = tuple(np.take(np.stack(geom), i_idx, axis=1))
        lam_c = np.take(lam.reshape(3, 4 * n), flat, axis=1)
        if method == "lambda":
            lam_c = _refine_depths(_scale_depths(lam_c, *geom_c[:3]), *geom_c)
        # Depths that satisfy the three distance equations put the triangle, congruent,
        # on the rays: the aligned pose then reprojects exactly. Checking the equations
        # (at unit scale) is that reprojection check, without building every pose first.
        # Few candidates fail it, so they are carried along and dropped once, at the end.
        ok = (
            (lam_c[0] > 0.0)
            & (lam_c[1] > 0.0)
            & (lam_c[2] > 0.0)
            & (_residual(lam_c, *geom_c) <= RESIDUAL_TOL)
        )
        if shared:
            lam_c *= scale
            Fw, g_c = frame_w, g
        else:
            lam_c *= np.take(scale, i_idx)
            obj = np.take(np.stack([*frame_w[0], *frame_w[1], *frame_w[2], *g]), i_idx, axis=1)
            Fw, g_c = (obj[0:3], obj[3:6], obj[6:9]), obj[9:12]
        y_c = np.take(y.reshape(9, n), i_idx, axis=1).reshape(3, 3, -1)
        R_c, t_c = _pose_from_depths(y_c, Fw, g_c, lam_c)
        ok &= np.isfinite(R_c.reshape(9, -1)).all(axis=0) & np.isfinite(t_c).all(axis=0)
        # A candidate equal to an earlier valid one of the same problem is a duplicate.
        # Slots that are not valid candidates never take part, so their depth is not set
        # (its garbage may be inf or NaN: hence inside the errstate).
        depth = np.empty((3, 4 * n))
        for r in range(3):
            depth[r][flat] = lam_c[r]
        depth = depth.reshape(3, 4, n)
        valid.reshape(-1)[flat] = ok
        for k in range(1, 4):
            d0, d1, d2 = depth[0, k], depth[1, k], depth[2, k]
            tol = DUP_TOL * np.maximum(np.maximum(d0, d1), d2)
            for j in range(k):
                diff = np.maximum(
                    np.maximum(np.abs(d0 - depth[0, j]), np.abs(d1 - depth[1, j])),
                    np.abs(d2 - depth[2, j]),
                )
                valid[k] &= ~((diff <= tol) & valid[j])
    # Every candidate is written; the few that are not valid are zeroed again after.
    # (row by row: a 2-D fancy assignment is slower).
    valid_out[:, offset : offset + n] = valid
    R_c9 = R_c.reshape(9, -1)
    dst = k_idx * n_total + (i_idx + offset)
    drop = dst[~valid.reshape(-1)[flat]]
    for r in range(9):
        R9[r][dst] = R_c9[r]
    for r in range(3):
        t3[r][dst] = t_c[r]
    if drop.size:
        for r in range(9):
            R9[r][drop] = 0.0
        for r in range(3):
            t3[r][drop] = 0.0


# --------------------------------------------------------------------------- helpers


def _dot(a, b):
    """Dot product over the leading (coordinate) axis of component arrays (3, ...)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b) -> tuple[F64, F64, F64]:
    """Cross product of 3-vectors given as components (three arrays, or a (3, ...) array)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a) -> tuple[F64, F64, F64]:
    s = 1.0 / np.sqrt(_dot(a, a))
    return (a[0] * s, a[1] * s, a[2] * s)


def _solve_homogeneous_quadratic(A: F64, B: F64, C: F64) -> tuple[F64, F64, F64, F64]:
    """Two directions (p, q) with A p² + 2B pq + C q² = 0.

    A negative discriminant is clamped to zero (the tangent case: one double direction);
    the final checks reject directions that are not solutions. Written without division
    so no direction is lost when A or C vanishes.
    """
    disc = np.sqrt(np.maximum(B * B - A * C, 0.0))
    k = -(B + np.copysign(disc, B))
    # Roots p/q = k/A and C/k, as directions (k, A) and (C, k). With k = 0 they are the
    # axes (up to scale) unless A or C is exactly 0 too: a zero direction, which the final
    # checks reject (exact zeros come only from constructed, degenerate input).
    return k, A, C, k


def _real_cubic_roots(c3: F64, c2: F64, c1: F64, c0: F64) -> tuple[F64, NDArray]:
    """Real roots (3, N) of c3 x³ + c2 x² + c1 x + c0 and a mask (3, N) of which exist."""
    b, c, d = c2 / c3, c1 / c3, c0 / c3
    p = c - b * b / 3.0
    q = (2.0 * b * b - 9.0 * c) * b / 27.0 + d
    delta = q * q / 4.0 + p * p * p / 27.0
    one = delta > 0.0
    # One real root: Cardano, the larger-magnitude cube root first for stability.
    u = np.cbrt(-q / 2.0 - np.copysign(np.sqrt(np.abs(delta)), q))
    y1 = u - p / (3.0 * u)  # u = 0 only for a triple root (p = q = 0): lost, not wrong
    # Three real roots (p < 0): the trigonometric form (p ≥ 0 rows are not used).
    pn = np.minimum(p, -1e-300)
    r = 2.0 * np.sqrt(-pn / 3.0)
    phi = np.arccos(np.clip(1.5 * q / pn * np.sqrt(-3.0 / pn), -1.0, 1.0)) / 3.0
    # cos(φ − 2πk/3) for k = 0, 1, 2 from cos φ and sin φ (φ ∈ [0, π/3]: sin φ ≥ 0).
    cph = np.cos(phi)
    sph = np.sqrt(np.maximum(1.0 - cph * cph, 0.0)) * (np.sqrt(3.0) / 2.0)
    x = np.empty((3, *cph.shape))
    x[0] = np.where(one, y1, r * cph)
    x[1] = r * (-0.5 * cph + sph)
    x[2] = r * (-0.5 * cph - sph)
    x -= b / 3.0
    for _ in range(_p3p_scalar.CUBIC_NEWTON):  # polish the closed-form roots
        f = ((x + b) * x + c) * x + d
        df = (3.0 * x + 2.0 * b) * x + c
        x = x - f / df  # df = 0 exactly: a double root, dropped by the isfinite below
    exists = np.ones(x.shape, dtype=bool)
    exists[1:] = ~one
    return x, exists & np.isfinite(x)


# ------------------------------------------------------------------ Lambda Twist


_sym_adj = _p3p_scalar._adj
_sym_minors = _p3p_scalar._minors
_sym_inner = _p3p_scalar._inner
_sym_form = _p3p_scalar._form


def _geometry(y: F64, X: F64) -> tuple[tuple[F64, ...], F64]:
    """Ray cosines and squared side lengths at unit scale, and the scale factor.

    Returns (c12, c13, c23, a12, a13, a23) with cij = yi·yj and aij = |Xi − Xj|² / Σ a,
    so that depths are of order 1 whatever the units, and √Σa to scale depths back.
    The depth equations are λi² + λj² − 2 cij λi λj = aij.
    """
    c12, c13, c23 = _dot(y[0], y[1]), _dot(y[0], y[2]), _dot(y[1], y[2])
    d12, d13, d23 = X[0] - X[1], X[0] - X[2], X[1] - X[2]
    a12, a13, a23 = _dot(d12, d12), _dot(d13, d13), _dot(d23, d23)
    scale = a12 + a13 + a23
    a = (a12 / scale, a13 / scale, a23 / scale)
    if X.ndim == 2:  # one triangle (X is (3, 3)): plain floats
        return (c12, c13, c23, *map(float, a)), float(np.sqrt(scale))
    return (c12, c13, c23, *a), np.sqrt(scale)


def _residual(lam: F64, c12, c13, c23, a12, a13, a23) -> F64:
    """Largest absolute residual of the three depth equations (unit scale)."""
    l1, l2, l3 = lam
    r1 = np.abs(l1 * (l1 - 2.0 * c12 * l2) + l2 * l2 - a12)
    r2 = np.abs(l1 * (l1 - 2.0 * c13 * l3) + l3 * l3 - a13)
    r3 = np.abs(l2 * (l2 - 2.0 * c23 * l3) + l3 * l3 - a23)
    return np.maximum(np.maximum(r1, r2), r3)


def _lambda_depths(c12, c13, c23, a12, a13, a23) -> F64:
    """Depth candidates Λ (3, 4, N) at unit scale, unchecked and unrefined."""
    n = c12.shape[0]
    z = 0.0

    # The depth equations λi² + λj² − 2 cij λi λj = aij, with the aij eliminated pairwise,
    # are two homogeneous conics Λᵀ D1 Λ = 0 and Λᵀ D2 Λ = 0 (components 00 01 02 11 12 22).
    D1 = (a23, -a23 * c12, z, a23 - a12, a12 * c23, -a12)
    D2 = (a23, z, -a23 * c13, -a13, a13 * c23, a23 - a13)
    adj1, adj2 = _sym_adj(D1), _sym_adj(D2)
    det1 = D1[0] * adj1[0] + D1[1] * adj1[1] + D1[2] * adj1[2]
    det2 = D2[0] * adj2[0] + D2[1] * adj2[1] + D2[2] * adj2[2]
    # det(α D1 + β D2) = det1 α³ + ⟨adj1, D2⟩ α²β + ⟨adj2, D1⟩ αβ² + det2 β³. Solve for
    # whichever of β/α or α/β keeps the leading coefficient the larger one.
    k1, k2 = _sym_inner(adj1, D2), _sym_inner(adj2, D1)
    flip = np.abs(det1) > np.abs(det2)
    roots, exists = _real_cubic_roots(
        np.where(flip, det1, det2),
        np.where(flip, k1, k2),
        np.where(flip, k2, k1),
        np.where(flip, det2, det1),
    )
    # A root x is (α, β) = (x, 1) when flipped, else (1, x).

    # Any real root gives a real line pair through every real solution; numerically take
    # the most clearly indefinite member. For rank 2, the non-zero eigenvalues satisfy
    # σa σb = Σ principal minors and σa + σb = trace; score = −σaσb / (σa² + σb²) ≤ ½.
    # Both are polynomials in (α, β): minors = α² m11 + αβ m12 + β² m22, trace = α t1 + β t2.
    m11, m22 = _sym_minors(D1), _sym_minors(D2)
    m12 = (
        D1[0] * D2[3] + D2[0] * D1[3] - 2.0 * D1[1] * D2[1]
        + D1[0] * D2[5] + D2[0] * D1[5] - 2.0 * D1[2] * D2[2]
        + D1[3] * D2[5] + D2[3] * D1[5] - 2.0 * D1[4] * D2[4]
    )  # fmt: skip
    t1, t2 = D1[0] + D1[3] + D1[5], D2[0] + D2[3] + D2[5]
    # In x: minors = x² ma + x m12 + mb, trace = x ta + tb.
    ma, mb = np.where(flip, m11, m22), np.where(flip, m22, m11)
    ta, tb = np.where(flip, t1, t2), np.where(flip, t2, t1)
    minors = roots * (roots * ma + m12) + mb
    trace = roots * ta + tb
    score = -minors / (trace * trace - 2.0 * minors)
    score = np.where(exists & np.isfinite(score), score, -np.inf)
    first = score[1] > score[0]
    x = np.where(
        score[2] > np.maximum(score[0], score[1]),
        roots[2],
        np.where(first, roots[1], roots[0]),
    )
    alpha, beta = np.where(flip, x, 1.0), np.where(flip, 1.0, x)
    D0 = tuple(alpha * D1[i] + beta * D2[i] for i in range(6))
    # On the lines, D1 and D2 are proportional; cut with the larger of the two.
    use_d1 = np.abs(beta) >= np.abs(alpha)
    G = tuple(np.where(use_d1, D1[i], D2[i]) for i in range(6))

    # Null vector e of D0 (where the two lines meet): for rank 2, adj(D0) = μ e eᵀ, so its
    # column with the largest diagonal entry is the best-conditioned copy of e.
    A = _sym_adj(D0)
    d0, d1, d2 = np.abs(A[0]), np.abs(A[3]), np.abs(A[5])
    pick0 = (d0 >= d1) & (d0 >= d2)
    pick1 = ~pick0 & (d1 >= d2)
    # e need not be unit: every later step is homogeneous in it.
    e = (
        np.where(pick0, A[0], np.where(pick1, A[1], A[2])),
        np.where(pick0, A[1], np.where(pick1, A[3], A[4])),
        np.where(pick0, A[2], np.where(pick1, A[4], A[5])),
    )
    # The lines are cut out of a plane that does not contain e: the coordinate plane of
    # the two axes e is least along (its largest component is the picked one). On that
    # plane, w = p û + q v̂ and D0's form is just three of its entries.
    pick2 = ~(pick0 | pick1)
    p1, q1, p2, q2 = _solve_homogeneous_quadratic(
        np.where(pick0, D0[3], D0[0]),
        np.where(pick0, D0[4], np.where(pick1, D0[2], D0[1])),
        np.where(pick2, D0[3], D0[5]),
    )
    Ge = (
        G[0] * e[0] + G[1] * e[1] + G[2] * e[2],
        G[1] * e[0] + G[3] * e[1] + G[4] * e[2],
        G[2] * e[0] + G[4] * e[1] + G[5] * e[2],
    )
    Gee = _dot(e, Ge)
    # Unscaled: every depth of a valid candidate has the same sign (scale and sign are
    # fixed later, on the candidates that survive, by the caller's _scale_depths).
    lam = np.empty((3, 4, n))
    for j, (p, q) in enumerate(((p1, q1), (p2, q2))):
        w = (
            np.where(pick0, 0.0, p),
            np.where(pick0, p, np.where(pick1, 0.0, q)),
            np.where(pick2, 0.0, q),
        )
        s1, t1, s2, t2 = _solve_homogeneous_quadratic(Gee, _dot(w, Ge), _sym_form(G, w, w))
        for k, (a, b) in enumerate(((s1, t1), (s2, t2))):
            for i in range(3):
                np.multiply(a, e[i], out=lam[i, 2 * j + k])
                lam[i, 2 * j + k] += b * w[i]
    return lam


def _scale_depths(d: F64, c12, c13, c23) -> F64:
    """Directions d (3, M) of depth space scaled onto the solutions' sphere, sign fixed.

    The scale comes from a positive-definite quadric:
    Σ_{i<j} |λi yi − λj yj|² = Σ aij = 1 at unit scale.
    """
    d0, d1, d2 = d
    q = 2.0 * (d0 * (d0 - c12 * d1 - c13 * d2) + d1 * (d1 - c23 * d2) + d2 * d2)
    return d * np.copysign(1.0 / np.sqrt(q), d0)


def _refine_depths(lam: F64, c12, c13, c23, a12, a13, a23) -> F64:
    """Gauss–Newton on the three depth equations; lam (3, ...), coefficients (...)."""
    l1, l2, l3 = lam
    for _ in range(_p3p_scalar.GN_STEPS):
        n1, n2, n3, det = _p3p_scalar.gn_step(l1, l2, l3, c12, c13, c23, a12, a13, a23)
        inv = np.zeros_like(det)
        np.divide(1.0, det, out=inv, where=np.abs(det) > 1e-14)
        l1, l2, l3 = l1 - n1 * inv, l2 - n2 * inv, l3 - n3 * inv
    out = np.empty((3, *np.shape(l1)))
    out[0], out[1], out[2] = l1, l2, l3
    return out


# ------------------------------------------------------------- Fischler–Bolles


def fischler_bolles_quartic(A, B, C, ca, cb, cg) -> F64:
    """Coefficients (..., 5), highest power first, of the seed's quartic in u = d1/d0.

    Seed 001 §2.2: a = |P1P2|, b = |P2P0|, c = |P0P1| (A = a², B = b², C = c²),
    cos α = e1·e2, cos β = e2·e0, cos γ = e0·e1. With d1 = u d0, d2 = v d0 the law of
    cosines gives v = N(u) / Dn(u), N = (A−B−C) u² − 2(A−B) cos γ u + (A−B+C),
    Dn = 2C(cos β − u cos α), and the B/C equation becomes
    C N² − 2C cos β N Dn + (C − B(1 + u² − 2u cos γ)) Dn² = 0; divided by −C this is
    exactly the seed's D4 u⁴ + … + D0 (checked in the tests).
    """
    n2, n1, n0 = A - B - C, -2.0 * (A - B) * cg, A - B + C
    e1, e0 = -2.0 * C * ca, 2.0 * C * cb  # Dn = e1 u + e0
    w2, w1, w0 = -B, 2.0 * B * cg, C - B  # W = C − B(1 + u² − 2u cos γ)
    N2 = [n2 * n2, 2 * n2 * n1, n1 * n1 + 2 * n2 * n0, 2 * n1 * n0, n0 * n0]
    ND = [0.0, n2 * e1, n2 * e0 + n1 * e1, n1 * e0 + n0 * e1, n0 * e0]
    E = [e1 * e1, 2 * e1 * e0, e0 * e0]
    WE = [
        w2 * E[0],
        w2 * E[1] + w1 * E[0],
        w2 * E[2] + w1 * E[1] + w0 * E[0],
        w1 * E[2] + w0 * E[1],
        w0 * E[2],
    ]
    q = [C * N2[i] - 2.0 * C * cb * ND[i] + WE[i] for i in range(5)]
    return np.stack(np.broadcast_arrays(*q), axis=-1) / np.asarray(-C)[..., None]


def _fischler_bolles_depths(c12, c13, c23, a12, a13, a23) -> F64:
    """Depth candidates (3, 4, N) from the seed's quartic; roots by companion matrix."""
    n = c12.shape[0]
    # The seed's names: P0, P1, P2 are our points 1, 2, 3.
    A, B, C = a23, a13, a12
    ca, cb, cg = c23, c13, c12
    coef = fischler_bolles_quartic(A, B, C, ca, cb, cg)
    good = np.all(np.isfinite(coef), axis=1) & (
        np.abs(coef[:, 0]) > 1e-12 * np.abs(coef).max(axis=1)
    )
    monic = np.where(good[:, None], coef / np.where(good, coef[:, 0], 1.0)[:, None], 0.0)
    comp = np.zeros((n, 4, 4))
    comp[:, 0, :] = -monic[:, 1:]
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    ev = np.linalg.eigvals(np.where(good[:, None, None], comp, np.eye(4))).T  # (4, N)
    real = (np.abs(ev.imag) <= 1e-6 * (1.0 + np.abs(ev.real))) & good
    u = ev.real
    mc = monic.T[:, None]  # (5, 1, N)
    for _ in range(2):  # Newton polish on the quartic
        f = (((mc[0] * u + mc[1]) * u + mc[2]) * u + mc[3]) * u + mc[4]
        df = ((4 * mc[0] * u + 3 * mc[1]) * u + 2 * mc[2]) * u + mc[3]
        u = np.where(df != 0.0, u - f / np.where(df != 0.0, df, 1.0), u)
    v = ((A - B + C) - 2 * (A - B) * cg * u + (A - B - C) * u * u) / (2 * C * (cb - ca * u))
    d0 = np.sqrt(C / (1.0 + u * u - 2.0 * u * cg))
    return np.where(real, np.stack([d0, u * d0, v * d0]), np.nan)


# ------------------------------------------------------------------ pose, checks


def _frame(a, b, c) -> tuple[tuple[F64, F64, F64], ...]:
    """Orthonormal axes (x, y, z) of the triangle a, b, c; each axis as three components."""
    ab = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    ac = (c[0] - a[0], c[1] - a[1], c[2] - a[2])
    x = _unit(ab)
    z = _unit(_cross(ab, ac))
    return x, _cross(z, x), z


def _pose_from_depths(y: F64, Fw, g, lam: F64) -> tuple[F64, F64]:
    """R (3, 3, M) and t (3, M) that carry the object triangle onto λ_i y_i.

    y: rays (3 points, 3 coordinates, M); Fw: the object triangle's frame (x, y, z axes,
    each three components of shape (M,)); g: its centroid in those axes (3 × (M,));
    lam: depths (3, M).
    """
    P = lam[:, None] * y  # (3 points, 3 coordinates, M)
    Fc = _frame(P[0], P[1], P[2])
    # R = Fc Fwᵀ: R_ij = Σ_k Fc_k[i] Fw_k[j]
    R = np.empty((3, 3, lam.shape[1]))
    for i in range(3):
        for j in range(3):
            R[i, j] = _combination((Fc[0][i], Fc[1][i], Fc[2][i]), (Fw[0][j], Fw[1][j], Fw[2][j]))
    cP = (P[0] + P[1] + P[2]) * (1.0 / 3.0)
    t = np.empty((3, lam.shape[1]))
    for i in range(3):
        t[i] = cP[i] - _combination((Fc[0][i], Fc[1][i], Fc[2][i]), g)
    return R, t


def _combination(arrays, coefs):
    """Σ arrays[k] · coefs[k]; coefficients that are plain 0.0 or ±1.0 cost nothing."""
    out = None
    for a, c in zip(arrays, coefs, strict=True):
        if isinstance(c, float):
            if c == 0.0:
                continue
            term = a if c == 1.0 else -a if c == -1.0 else a * c
        else:
            term = a * c
        out = term if out is None else out + term
    return np.zeros_like(arrays[0]) if out is None else out

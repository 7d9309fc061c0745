"""The default P3P solver for a single problem, in plain Python floats.

Same construction as the vectorised solver in :mod:`tracker.p3p` (see there for the
maths); a tracker solves one problem per frame, where NumPy's per-call overhead would
cost more than the arithmetic. The tests check both give the same solutions.

The same code is the numba kernel (:mod:`tracker.p3p_jit` compiles it as it is), so the
solver keeps to what both run: scalars and tuples, a fixed number of candidates, no
lists, no exceptions (every division is guarded, every failure is a count of 0), and
results written into the caller's containers (nested lists in :func:`solve`, arrays in
the kernels). Python's max/min are spelled out where NaN may reach them, so both
runs keep Python's answer for NaN.
"""

from __future__ import annotations

import math

import numpy as np

RAY_TOL = 1e-6
DUP_TOL = 1e-7
_TOL2 = RAY_TOL * RAY_TOL
#: Gauss–Newton steps on the depths: the closed form is already good to ~1e-8, one
#: step squares that (measured: a second step changes no result of the benchmark).
GN_STEPS = 1
#: Newton steps polishing the cubic's closed-form roots (one: no miss on 60 000 problems).
CUBIC_NEWTON = 1
#: Most solutions of one problem: the slots of :func:`solve_into`'s outputs.
MAX_SOLUTIONS = 4


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(a):
    """(a / |a|, True), or (a, False) when |a| is not positive and finite."""
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if not (n > 0.0 and n < math.inf):
        return a, False
    return (a[0] / n, a[1] / n, a[2] / n), True


# Symmetric 3×3 matrices as their six components (s00, s01, s02, s11, s12, s22). These
# helpers are plain arithmetic, so they serve floats here and NumPy arrays in p3p.py.


def _form(S, a, b):
    """aᵀ S b."""
    s00, s01, s02, s11, s12, s22 = S
    return (
        a[0] * (s00 * b[0] + s01 * b[1] + s02 * b[2])
        + a[1] * (s01 * b[0] + s11 * b[1] + s12 * b[2])
        + a[2] * (s02 * b[0] + s12 * b[1] + s22 * b[2])
    )


def _adj(S):
    """Adjugate."""
    s00, s01, s02, s11, s12, s22 = S
    return (
        s11 * s22 - s12 * s12,
        s02 * s12 - s01 * s22,
        s01 * s12 - s02 * s11,
        s00 * s22 - s02 * s02,
        s01 * s02 - s00 * s12,
        s00 * s11 - s01 * s01,
    )


def _minors(S):
    """Sum of the principal 2×2 minors."""
    s00, s01, s02, s11, s12, s22 = S
    return s11 * s22 - s12 * s12 + s00 * s22 - s02 * s02 + s00 * s11 - s01 * s01


def _inner(P, S):
    """Σ_ij P_ij S_ij."""
    return P[0] * S[0] + P[3] * S[3] + P[5] * S[5] + 2.0 * (P[1] * S[1] + P[2] * S[2] + P[4] * S[4])


def gn_step(l1, l2, l3, c12, c13, c23, a12, a13, a23):
    """One Gauss–Newton step on the depth equations λi² + λj² − 2 cij λi λj = aij.

    Returns (n1, n2, n3, det): the step is −(n1, n2, n3) / det (Cramer's rule on the
    halved Jacobian [[j11, j12, 0], [j21, 0, j23], [0, j32, j33]]). Plain arithmetic, so
    it runs on floats here and on NumPy arrays in p3p.py.
    """
    g1 = 0.5 * (l1 * l1 + l2 * l2 - a12) - c12 * l1 * l2
    g2 = 0.5 * (l1 * l1 + l3 * l3 - a13) - c13 * l1 * l3
    g3 = 0.5 * (l2 * l2 + l3 * l3 - a23) - c23 * l2 * l3
    j11, j12 = l1 - c12 * l2, l2 - c12 * l1
    j21, j23 = l1 - c13 * l3, l3 - c13 * l1
    j32, j33 = l2 - c23 * l3, l3 - c23 * l2
    det = -j11 * j23 * j32 - j12 * j21 * j33
    n1 = -g1 * j23 * j32 - j12 * (g2 * j33 - j23 * g3)
    n2 = j11 * (g2 * j33 - j23 * g3) - g1 * j21 * j33
    n3 = -j11 * g2 * j32 - j12 * j21 * g3 + g1 * j21 * j32
    return n1, n2, n3, det


def _quadratic(A, B, C):
    """Two directions (p, q) with A p² + 2B pq + C q² = 0 (discriminant clamped at 0)."""
    h = B * B - A * C
    disc = math.sqrt(0.0 if h < 0.0 else h)  # max(h, 0.0), NaN kept as Python's max does
    k = -(B + (disc if B >= 0.0 else -disc))
    if k == 0.0:
        return ((1.0, 0.0) if A == 0.0 else (0.0, 1.0)), ((0.0, 1.0) if C == 0.0 else (1.0, 0.0))
    return (k, A), (C, k)


def _cubic_roots(c3, c2, c1, c0):
    """Real roots of c3 x³ + c2 x² + c1 x + c0 as (count, x0, x1, x2): the first count
    are the finite ones (0 when c3 = 0: not a cubic)."""
    if c3 == 0.0:
        return 0, 0.0, 0.0, 0.0
    b, c, d = c2 / c3, c1 / c3, c0 / c3
    p = c - b * b / 3.0
    q = (2.0 * b * b - 9.0 * c) * b / 27.0 + d
    delta = q * q / 4.0 + p * p * p / 27.0
    if delta > 0.0:
        w = -q / 2.0 - math.copysign(math.sqrt(delta), q)
        u = math.copysign(abs(w) ** (1.0 / 3.0), w)
        ny, y0, y1, y2 = 1, (u - p / (3.0 * u) if u != 0.0 else 0.0), 0.0, 0.0
    else:
        pn = p if p < 0.0 else -1.0
        r = 2.0 * math.sqrt(-pn / 3.0)
        # Clamped to [-1, 1] as max(-1, min(1, ·)) would (NaN becomes 1).
        arg = 1.5 * q / pn * math.sqrt(-3.0 / pn)
        arg = arg if arg < 1.0 else 1.0
        arg = arg if arg > -1.0 else -1.0
        phi = math.acos(arg) / 3.0
        ny = 3
        y0 = r * math.cos(phi)
        y1 = r * math.cos(phi - 2.0 * math.pi / 3.0)
        y2 = r * math.cos(phi - 2.0 * (2.0 * math.pi / 3.0))
    n, x0, x1, x2 = 0, 0.0, 0.0, 0.0
    for j in range(ny):
        x = (y0 if j == 0 else y1 if j == 1 else y2) - b / 3.0
        for _ in range(CUBIC_NEWTON):
            df = (3.0 * x + 2.0 * b) * x + c
            if df != 0.0:
                x -= (((x + b) * x + c) * x + d) / df
        if math.isfinite(x):
            if n == 0:
                x0 = x
            elif n == 1:
                x1 = x
            else:
                x2 = x
            n += 1
    return n, x0, x1, x2


def _ray(u, v):
    """Unit ray through the normalised image point (u, v)."""
    s = 1.0 / math.sqrt(u * u + v * v + 1.0)
    return (u * s, v * s, s)


def _on_ray(r0, r1, r2, t, X, y):
    """Whether R X + t (R by rows) is in front of the camera and within RAY_TOL of ray y."""
    px = r0[0] * X[0] + r0[1] * X[1] + r0[2] * X[2] + t[0]
    py = r1[0] * X[0] + r1[1] * X[1] + r1[2] * X[2] + t[1]
    pz = r2[0] * X[0] + r2[1] * X[1] + r2[2] * X[2] + t[2]
    ox = py * y[2] - pz * y[1]
    oy = pz * y[0] - px * y[2]
    oz = px * y[1] - py * y[0]
    return pz > 0.0 and ox * ox + oy * oy + oz * oz <= _TOL2 * (px * px + py * py + pz * pz)


def _same_depths(l1, l2, l3, o, tol):
    return abs(l1 - o[0]) <= tol and abs(l2 - o[1]) <= tol and abs(l3 - o[2]) <= tol


def _put(R, t, k, r0, r1, r2, tk):
    """Solution k into the output slots R[k][i][j], t[k][i]."""
    Rk, t_k = R[k], t[k]
    Rk[0][0], Rk[0][1], Rk[0][2] = r0
    Rk[1][0], Rk[1][1], Rk[1][2] = r1
    Rk[2][0], Rk[2][1], Rk[2][2] = r2
    t_k[0], t_k[1], t_k[2] = tk


def _clear(R, t, n):
    z = (0.0, 0.0, 0.0)
    for k in range(n):
        _put(R, t, k, z, z, z, z)


def solve(X, m):
    """All poses for one problem. X: 3 points (x, y, z) tool frame; m: 3 (x, y) normalised.

    Returns a list of (R as 3 row lists, t list). Raises nothing for degenerate input
    (returns []).
    """
    R = [[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]] for _ in range(MAX_SOLUTIONS)]
    t = [[0.0, 0.0, 0.0] for _ in range(MAX_SOLUTIONS)]
    n = solve_into(X, m, R, t)
    return [(R[k], t[k]) for k in range(n)]


def solve_into(X, m, R, t):
    """All poses for one problem into the caller's slots; returns how many.

    X: the 3 object points, X[i][j] (tool frame, metres); m: their normalised image
    coordinates, m[i][j]. R: 4 slots of 3 × 3, R[k][i][j]; t: 4 slots of 3, t[k][i]
    (nested lists, or float64 arrays (4, 3, 3) and (4, 3)). Solution k < count goes to
    slot k, with x_cam = R X + t; the other slots are left as they were (a failure part-way
    — a degenerate candidate — clears the slots it wrote and returns 0).
    """
    y1 = _ray(m[0][0], m[0][1])
    y2 = _ray(m[1][0], m[1][1])
    y3 = _ray(m[2][0], m[2][1])
    X1 = (X[0][0], X[0][1], X[0][2])
    X2 = (X[1][0], X[1][1], X[1][2])
    X3 = (X[2][0], X[2][1], X[2][2])
    c12, c13, c23 = _dot(y1, y2), _dot(y1, y3), _dot(y2, y3)
    d12 = (X1[0] - X2[0], X1[1] - X2[1], X1[2] - X2[2])
    d13 = (X1[0] - X3[0], X1[1] - X3[1], X1[2] - X3[2])
    d23 = (X2[0] - X3[0], X2[1] - X3[1], X2[2] - X3[2])
    a12, a13, a23 = _dot(d12, d12), _dot(d13, d13), _dot(d23, d23)
    scale = a12 + a13 + a23
    if not scale > 0.0:
        return 0
    a12, a13, a23 = a12 / scale, a13 / scale, a23 / scale
    # The object triangle's frame and centroid (collinear points: no frame, no pose).
    wx, ok_x = _unit((-d12[0], -d12[1], -d12[2]))
    wz, ok_z = _unit(_cross(d12, d13))
    if not (ok_x and ok_z):
        return 0
    wy = _cross(wz, wx)
    cX0 = (X1[0] + X2[0] + X3[0]) / 3.0
    cX1 = (X1[1] + X2[1] + X3[1]) / 3.0
    cX2 = (X1[2] + X2[2] + X3[2]) / 3.0
    root = math.sqrt(scale)

    D1 = (a23, -a23 * c12, 0.0, a23 - a12, a12 * c23, -a12)
    D2 = (a23, 0.0, -a23 * c13, -a13, a13 * c23, a23 - a13)
    adj1, adj2 = _adj(D1), _adj(D2)
    det1 = D1[0] * adj1[0] + D1[1] * adj1[1] + D1[2] * adj1[2]
    det2 = D2[0] * adj2[0] + D2[1] * adj2[1] + D2[2] * adj2[2]
    k1, k2 = _inner(adj1, D2), _inner(adj2, D1)
    # A root x is (α, β) = (x, 1) when flipped, else (1, x).
    flip = abs(det1) > abs(det2)
    if flip:
        n_roots, x0, x1, x2 = _cubic_roots(det1, k1, k2, det2)
    else:
        n_roots, x0, x1, x2 = _cubic_roots(det2, k2, k1, det1)
    D0, use_d1, best_score = D1, False, -math.inf
    for j in range(n_roots):
        x = x0 if j == 0 else x1 if j == 1 else x2
        alpha, beta = (x, 1.0) if flip else (1.0, x)
        D = (
            alpha * D1[0] + beta * D2[0],
            alpha * D1[1] + beta * D2[1],
            alpha * D1[2] + beta * D2[2],
            alpha * D1[3] + beta * D2[3],
            alpha * D1[4] + beta * D2[4],
            alpha * D1[5] + beta * D2[5],
        )
        minors = _minors(D)
        tr = D[0] + D[3] + D[5]
        den = tr * tr - 2.0 * minors
        score = -minors / den if den != 0.0 else -math.inf
        if score > best_score:
            D0, use_d1, best_score = D, abs(beta) >= abs(alpha), score
    if not best_score > -math.inf:
        return 0
    G = D1 if use_d1 else D2

    # The null vector of D0: the longest cross product of two of its rows.
    q0, q1, q2 = (D0[0], D0[1], D0[2]), (D0[1], D0[3], D0[4]), (D0[2], D0[4], D0[5])
    e = _cross(q0, q1)
    ee = _dot(e, e)
    c = _cross(q0, q2)
    cc = _dot(c, c)
    if cc > ee:
        e, ee = c, cc
    c = _cross(q1, q2)
    if _dot(c, c) > ee:
        e = c
    e, ok = _unit(e)
    if not ok:
        return 0
    # The axis e is least along (the first of equals) spans, with e, the plane cut.
    ae0, ae1, ae2 = abs(e[0]), abs(e[1]), abs(e[2])
    least, a_least = 0, ae0
    if ae1 < a_least:
        least, a_least = 1, ae1
    if ae2 < a_least:
        least = 2
    axis = (1.0 if least == 0 else 0.0, 1.0 if least == 1 else 0.0, 1.0 if least == 2 else 0.0)
    u, ok = _unit(_cross(e, axis))
    if not ok:
        return 0
    v = _cross(e, u)
    S = (2.0, -c12, -c13, 2.0, -c23, 2.0)
    Gee = _form(G, e, e)
    count = 0
    seen0 = seen1 = seen2 = (0.0, 0.0, 0.0)  # accepted depths (unit scale), for duplicates
    for p, q in _quadratic(_form(D0, u, u), _form(D0, u, v), _form(D0, v, v)):
        w = (p * u[0] + q * v[0], p * u[1] + q * v[1], p * u[2] + q * v[2])
        for a, b in _quadratic(Gee, _form(G, e, w), _form(G, w, w)):
            d = (a * e[0] + b * w[0], a * e[1] + b * w[1], a * e[2] + b * w[2])
            nn = _form(S, d, d)
            if not nn > 0.0:
                continue
            s = math.copysign(1.0 / math.sqrt(nn), d[0] + d[1] + d[2])
            l1, l2, l3 = d[0] * s, d[1] * s, d[2] * s
            if l1 <= 0.0 or l2 <= 0.0 or l3 <= 0.0:
                continue
            for _ in range(GN_STEPS):
                n1, n2, n3, det = gn_step(l1, l2, l3, c12, c13, c23, a12, a13, a23)
                if abs(det) <= 1e-14:
                    break
                l1, l2, l3 = l1 - n1 / det, l2 - n2 / det, l3 - n3 / det
            if not (l1 > 0.0 and l2 > 0.0 and l3 > 0.0 and l1 + l2 + l3 < math.inf):
                continue
            top = l1 if l1 > l2 else l2
            tol = DUP_TOL * (top if top > l3 else l3)
            if (
                (count > 0 and _same_depths(l1, l2, l3, seen0, tol))
                or (count > 1 and _same_depths(l1, l2, l3, seen1, tol))
                or (count > 2 and _same_depths(l1, l2, l3, seen2, tol))
            ):
                continue
            L1, L2, L3 = l1 * root, l2 * root, l3 * root
            P1 = (L1 * y1[0], L1 * y1[1], L1 * y1[2])
            P2 = (L2 * y2[0], L2 * y2[1], L2 * y2[2])
            P3 = (L3 * y3[0], L3 * y3[1], L3 * y3[2])
            e12 = (P2[0] - P1[0], P2[1] - P1[1], P2[2] - P1[2])
            e13 = (P3[0] - P1[0], P3[1] - P1[1], P3[2] - P1[2])
            cx, ok_x = _unit(e12)
            cz, ok_z = _unit(_cross(e12, e13))
            if not (ok_x and ok_z):
                _clear(R, t, count)
                return 0
            cy = _cross(cz, cx)
            # R = [cx cy cz] [wx wy wz]ᵀ, by rows
            r0 = (
                cx[0] * wx[0] + cy[0] * wy[0] + cz[0] * wz[0],
                cx[0] * wx[1] + cy[0] * wy[1] + cz[0] * wz[1],
                cx[0] * wx[2] + cy[0] * wy[2] + cz[0] * wz[2],
            )
            r1 = (
                cx[1] * wx[0] + cy[1] * wy[0] + cz[1] * wz[0],
                cx[1] * wx[1] + cy[1] * wy[1] + cz[1] * wz[1],
                cx[1] * wx[2] + cy[1] * wy[2] + cz[1] * wz[2],
            )
            r2 = (
                cx[2] * wx[0] + cy[2] * wy[0] + cz[2] * wz[0],
                cx[2] * wx[1] + cy[2] * wy[1] + cz[2] * wz[1],
                cx[2] * wx[2] + cy[2] * wy[2] + cz[2] * wz[2],
            )
            tk = (
                (P1[0] + P2[0] + P3[0]) / 3.0 - (r0[0] * cX0 + r0[1] * cX1 + r0[2] * cX2),
                (P1[1] + P2[1] + P3[1]) / 3.0 - (r1[0] * cX0 + r1[1] * cX1 + r1[2] * cX2),
                (P1[2] + P2[2] + P3[2]) / 3.0 - (r2[0] * cX0 + r2[1] * cX1 + r2[2] * cX2),
            )
            if (
                _on_ray(r0, r1, r2, tk, X1, y1)
                and _on_ray(r0, r1, r2, tk, X2, y2)
                and _on_ray(r0, r1, r2, tk, X3, y3)
            ):
                _put(R, t, count, r0, r1, r2, tk)
                if count == 0:
                    seen0 = (l1, l2, l3)
                elif count == 1:
                    seen1 = (l1, l2, l3)
                else:
                    seen2 = (l1, l2, l3)
                count += 1
    return count


def solve_many(X, m, R, t, count):
    """:func:`solve_into` for N problems (the batch kernel's body).

    X: (K, 3, 3) object points, K = 1 (one triangle for all) or N; m: (N, 3, 2).
    Writes R (N, 4, 3, 3) and t (N, 4, 3), which hold zeros on entry (unused slots stay
    zero), and count (N,), the solutions of each problem (in slots 0 … count − 1).
    """
    shared = X.shape[0] == 1
    for i in range(m.shape[0]):
        count[i] = solve_into(X[0] if shared else X[i], m[i], R[i], t[i])


def solve_frame(v):
    """:func:`solve_into` for a per-frame caller (the per-frame kernel's body).

    v: the 15 numbers of one problem in one flat tuple, X by rows then m by rows (one
    tuple is the cheapest argument numba types and unboxes); returns
    [(R as 3 row tuples, t tuple)].
    """
    X = ((v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8]))
    m = ((v[9], v[10]), (v[11], v[12]), (v[13], v[14]))
    R = np.zeros((MAX_SOLUTIONS, 3, 3))
    t = np.zeros((MAX_SOLUTIONS, 3))
    out = []
    for k in range(solve_into(X, m, R, t)):
        Rk, tk = R[k], t[k]
        out.append(
            (
                (
                    (Rk[0][0], Rk[0][1], Rk[0][2]),
                    (Rk[1][0], Rk[1][1], Rk[1][2]),
                    (Rk[2][0], Rk[2][1], Rk[2][2]),
                ),
                (tk[0], tk[1], tk[2]),
            )
        )
    return out

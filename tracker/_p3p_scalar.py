"""The default P3P solver for a single problem, in plain Python floats.

Same construction as the vectorised solver in :mod:`tracker.p3p` (see there for the
maths); a tracker solves one problem per frame, where NumPy's per-call overhead would
cost more than the arithmetic. The tests check both give the same solutions.
"""

from __future__ import annotations

import math

RAY_TOL = 1e-6
DUP_TOL = 1e-7
_TOL2 = RAY_TOL * RAY_TOL
#: Gauss–Newton steps on the depths: the closed form is already good to ~1e-8, one
#: step squares that (measured: a second step changes no result of the benchmark).
GN_STEPS = 1
#: Newton steps polishing the cubic's closed-form roots (one: no miss on 60 000 problems).
CUBIC_NEWTON = 1


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _unit(a):
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if not n > 0.0 or not math.isfinite(n):
        raise ZeroDivisionError
    return (a[0] / n, a[1] / n, a[2] / n)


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
    disc = math.sqrt(max(B * B - A * C, 0.0))
    k = -(B + (disc if B >= 0.0 else -disc))
    if k == 0.0:
        return ((1.0, 0.0) if A == 0.0 else (0.0, 1.0)), ((0.0, 1.0) if C == 0.0 else (1.0, 0.0))
    return (k, A), (C, k)


def _cubic_roots(c3, c2, c1, c0):
    b, c, d = c2 / c3, c1 / c3, c0 / c3
    p = c - b * b / 3.0
    q = (2.0 * b * b - 9.0 * c) * b / 27.0 + d
    delta = q * q / 4.0 + p * p * p / 27.0
    if delta > 0.0:
        w = -q / 2.0 - math.copysign(math.sqrt(delta), q)
        u = math.copysign(abs(w) ** (1.0 / 3.0), w)
        ys = [u - p / (3.0 * u) if u != 0.0 else 0.0]
    else:
        pn = p if p < 0.0 else -1.0
        r = 2.0 * math.sqrt(-pn / 3.0)
        arg = max(-1.0, min(1.0, 1.5 * q / pn * math.sqrt(-3.0 / pn)))
        phi = math.acos(arg) / 3.0
        ys = [r * math.cos(phi - k * (2.0 * math.pi / 3.0)) for k in range(3)]
    roots = []
    for yv in ys:
        x = yv - b / 3.0
        for _ in range(CUBIC_NEWTON):
            df = (3.0 * x + 2.0 * b) * x + c
            if df != 0.0:
                x -= (((x + b) * x + c) * x + d) / df
        if math.isfinite(x):
            roots.append(x)
    return roots


def solve(X, m):
    """All poses for one problem. X: 3 points (x, y, z) tool frame; m: 3 (x, y) normalised.

    Returns a list of (R as 3 row tuples, t tuple). Raises nothing for degenerate input
    (returns []).
    """
    try:
        return _solve(X, m)
    except (ZeroDivisionError, ValueError, OverflowError):
        return []


def _solve(X, m):
    y = []
    for u, v in m:
        s = 1.0 / math.sqrt(u * u + v * v + 1.0)
        y.append((u * s, v * s, s))
    y1, y2, y3 = y
    X1, X2, X3 = X
    c12, c13, c23 = _dot(y1, y2), _dot(y1, y3), _dot(y2, y3)
    d12 = (X1[0] - X2[0], X1[1] - X2[1], X1[2] - X2[2])
    d13 = (X1[0] - X3[0], X1[1] - X3[1], X1[2] - X3[2])
    d23 = (X2[0] - X3[0], X2[1] - X3[1], X2[2] - X3[2])
    a12, a13, a23 = _dot(d12, d12), _dot(d13, d13), _dot(d23, d23)
    scale = a12 + a13 + a23
    a12, a13, a23 = a12 / scale, a13 / scale, a23 / scale

    D1 = (a23, -a23 * c12, 0.0, a23 - a12, a12 * c23, -a12)
    D2 = (a23, 0.0, -a23 * c13, -a13, a13 * c23, a23 - a13)
    adj1, adj2 = _adj(D1), _adj(D2)
    det1 = D1[0] * adj1[0] + D1[1] * adj1[1] + D1[2] * adj1[2]
    det2 = D2[0] * adj2[0] + D2[1] * adj2[1] + D2[2] * adj2[2]
    k1, k2 = _inner(adj1, D2), _inner(adj2, D1)
    if abs(det1) > abs(det2):
        pencil = [(r, 1.0) for r in _cubic_roots(det1, k1, k2, det2)]
    else:
        pencil = [(1.0, r) for r in _cubic_roots(det2, k2, k1, det1)]
    best, best_score = None, -math.inf
    for alpha, beta in pencil:
        D = tuple(alpha * D1[i] + beta * D2[i] for i in range(6))
        minors = _minors(D)
        tr = D[0] + D[3] + D[5]
        den = tr * tr - 2.0 * minors
        score = -minors / den if den != 0.0 else -math.inf
        if score > best_score:
            best, best_score = (D, abs(beta) >= abs(alpha)), score
    if best is None:
        return []
    D0, use_d1 = best
    G = D1 if use_d1 else D2

    r0, r1, r2 = (D0[0], D0[1], D0[2]), (D0[1], D0[3], D0[4]), (D0[2], D0[4], D0[5])
    e = max((_cross(r0, r1), _cross(r0, r2), _cross(r1, r2)), key=lambda c: _dot(c, c))
    e = _unit(e)
    k = min(range(3), key=lambda i: abs(e[i]))
    axis = tuple(1.0 if i == k else 0.0 for i in range(3))
    u = _unit(_cross(e, axis))
    v = _cross(e, u)
    S = (2.0, -c12, -c13, 2.0, -c23, 2.0)
    Gee = _form(G, e, e)
    depths = []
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
            depths.append((l1, l2, l3))

    root = math.sqrt(scale)
    wx = _unit((-d12[0], -d12[1], -d12[2]))
    wz = _unit(_cross(d12, d13))
    wy = _cross(wz, wx)
    cX0, cX1, cX2 = ((X1[i] + X2[i] + X3[i]) / 3.0 for i in range(3))
    out, seen = [], []
    for lam in depths:
        l1, l2, l3 = lam
        if not (l1 > 0.0 and l2 > 0.0 and l3 > 0.0 and l1 + l2 + l3 < math.inf):
            continue
        tol = DUP_TOL * max(lam)
        if any(
            abs(l1 - o[0]) <= tol and abs(l2 - o[1]) <= tol and abs(l3 - o[2]) <= tol for o in seen
        ):
            continue
        l1, l2, l3 = l1 * root, l2 * root, l3 * root
        P1 = (l1 * y1[0], l1 * y1[1], l1 * y1[2])
        P2 = (l2 * y2[0], l2 * y2[1], l2 * y2[2])
        P3 = (l3 * y3[0], l3 * y3[1], l3 * y3[2])
        e12 = (P2[0] - P1[0], P2[1] - P1[1], P2[2] - P1[2])
        e13 = (P3[0] - P1[0], P3[1] - P1[1], P3[2] - P1[2])
        cx = _unit(e12)
        cz = _unit(_cross(e12, e13))
        cy = _cross(cz, cx)
        # R = [cx cy cz] [wx wy wz]ᵀ
        R = [[cx[i] * wx[j] + cy[i] * wy[j] + cz[i] * wz[j] for j in (0, 1, 2)] for i in (0, 1, 2)]
        r0, r1, r2 = R
        t = [
            (P1[0] + P2[0] + P3[0]) / 3.0 - (r0[0] * cX0 + r0[1] * cX1 + r0[2] * cX2),
            (P1[1] + P2[1] + P3[1]) / 3.0 - (r1[0] * cX0 + r1[1] * cX1 + r1[2] * cX2),
            (P1[2] + P2[2] + P3[2]) / 3.0 - (r2[0] * cX0 + r2[1] * cX1 + r2[2] * cX2),
        ]
        good = True
        for Xi, yi in ((X1, y1), (X2, y2), (X3, y3)):
            px = r0[0] * Xi[0] + r0[1] * Xi[1] + r0[2] * Xi[2] + t[0]
            py = r1[0] * Xi[0] + r1[1] * Xi[1] + r1[2] * Xi[2] + t[1]
            pz = r2[0] * Xi[0] + r2[1] * Xi[1] + r2[2] * Xi[2] + t[2]
            ox = py * yi[2] - pz * yi[1]
            oy = pz * yi[0] - px * yi[2]
            oz = px * yi[1] - py * yi[0]
            if not (
                pz > 0.0 and ox * ox + oy * oy + oz * oz <= _TOL2 * (px * px + py * py + pz * pz)
            ):
                good = False
                break
        if good:
            seen.append(lam)
            out.append((R, t))
    return out

"""Line and vertex algebra of the triangle, and the total-least-squares line fit.

A line is (a, b, c) with a x + b y + c = 0 and (a, b) a unit normal; the three lines of
a triangle are indexed like its vertices, line i opposite vertex i, and oriented with
the inside positive. Coordinates are pixels (x right, y down), plain floats: the
detector handles three lines a frame, too few to pay for NumPy calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np

from tracker._types import F64

Point = tuple[float, float]
Line = tuple[float, float, float]
#: A float, or an array of them (the moment helpers work elementwise on either).
Num = TypeVar("Num", float, F64)

#: Two lines whose normals' cross product is below this are parallel: no vertex.
_PARALLEL = 1e-12


def lines_from_vertices(v: Sequence[Point]) -> list[Line] | None:
    """The three lines of the triangle ``v`` (three (x, y)), line i through the two
    vertices other than i, inside positive. None if two vertices coincide."""
    out = []
    for i in range(3):
        p, q, r = v[(i + 1) % 3], v[(i + 2) % 3], v[i]
        dx, dy = q[0] - p[0], q[1] - p[1]
        n = math.hypot(dx, dy)
        if not n > 0:
            return None
        a, b = -dy / n, dx / n
        c = -(a * p[0] + b * p[1])
        if a * r[0] + b * r[1] + c < 0:
            a, b, c = -a, -b, -c
        out.append((a, b, c))
    return out


def vertices_from_lines(L: Sequence[Sequence[float]]) -> list[Point] | None:
    """The three vertices (x, y) of three lines, vertex i where the other two meet.
    None if two lines are parallel."""
    out = []
    for i in range(3):
        a1, b1, c1 = L[(i + 1) % 3]
        a2, b2, c2 = L[(i + 2) % 3]
        z = a1 * b2 - b1 * a2
        if abs(z) < _PARALLEL:
            return None
        out.append(((b1 * c2 - c1 * b2) / z, (c1 * a2 - a1 * c2) / z))
    return out


def signed_area(v: F64) -> float:
    """Signed area of the triangle ``v`` (3, 2), px²: positive when v0 → v1 → v2 turns
    from +x towards +y (clockwise on screen, y being down)."""
    a, b = v[1] - v[0], v[2] - v[0]
    return 0.5 * float(a[0] * b[1] - a[1] * b[0])


# ------------------------------------------------------------------ the TLS fit
#
# One fit, fed two ways. Raw moments — count n and sums Σx, Σy, Σx², Σy², Σxy — are
# cheap for many point sets at once (one reduceat over groups, one cumsum over every
# prefix of a chain); central moments, from the points in two passes, do not cancel.


def point_moments(x: F64, y: F64) -> F64:
    """Each point's contribution (6, N) to the raw moments: rows 1, x, y, x², y², xy.
    Summed over a group (``np.add.reduceat``) or a prefix (``np.cumsum``) they are the
    moments that :func:`covariance` and :func:`tls_from_moments` take."""
    return np.stack((np.ones_like(x), x, y, x * x, y * y, x * y))


def covariance(n: Num, sx: Num, sy: Num, sxx: Num, syy: Num, sxy: Num) -> tuple[Num, ...]:
    """Centroid and covariance (mx, my, vxx, vyy, vxy) of points from their raw moments
    (px, px²). Elementwise: plain floats or arrays of moments alike."""
    mx, my = sx / n, sy / n
    return mx, my, sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my


def central_moments(x: F64, y: F64) -> tuple[float, float, float, float, float]:
    """Centroid and scatter (mx, my, Σ(x − mx)², Σ(y − my)², Σ(x − mx)(y − my)) of the
    points (x, y) (N,), px and px²."""
    mx, my = x.mean(), y.mean()
    dx, dy = x - mx, y - my
    return (
        float(mx),
        float(my),
        float((dx * dx).sum()),
        float((dy * dy).sum()),
        float((dx * dy).sum()),
    )


def tls_mean_square(vxx: Num, vyy: Num, vxy: Num) -> Num:
    """The smaller eigenvalue of the second central moments (vxx, vyy, vxy): for the
    covariance, the mean squared distance (px²) of the points to their total-least-squares
    line; for the scatter, the sum. Elementwise, like :func:`covariance` (the acquisition
    evaluates it at every breakpoint of a chain at once). Rounding can make it slightly
    negative for collinear points."""
    h = 0.5 * (vxx - vyy)
    return 0.5 * (vxx + vyy) - (h * h + vxy * vxy) ** 0.5


def tls_line(mx: float, my: float, vxx: float, vyy: float, vxy: float) -> Line:
    """The total-least-squares line (a, b, c) of points with centroid (mx, my) and second
    central moments (vxx, vyy, vxy), in any common scale (covariance or scatter): through
    the centroid along their major axis; (a, b) unit with b ≥ 0."""
    theta = 0.5 * math.atan2(2.0 * vxy, vxx - vyy)  # direction of the line
    a, b = -math.sin(theta), math.cos(theta)
    return a, b, -(a * mx + b * my)


def tls_from_moments(
    n: float, sx: float, sy: float, sxx: float, syy: float, sxy: float
) -> tuple[float, float, float, float]:
    """The total-least-squares line (a, b, c) of n > 0 points from their raw moments, and
    the RMS distance of the points to it (px). Plain floats."""
    mx, my, vxx, vyy, vxy = covariance(n, sx, sy, sxx, syy, sxy)
    a, b, c = tls_line(mx, my, vxx, vyy, vxy)
    return a, b, c, math.sqrt(max(tls_mean_square(vxx, vyy, vxy), 0.0))


def tls_lines(moments: F64) -> tuple[F64, F64] | None:
    """TLS lines (m, 3) and RMS residuals (m,) of m point groups whose raw moments are the
    columns of ``moments`` (6, m); None if a group is empty."""
    lines, rms = [], []
    for group in zip(*moments.tolist(), strict=True):
        if group[0] <= 0:
            return None
        a, b, c, r = tls_from_moments(*group)
        lines.append((a, b, c))
        rms.append(r)
    return np.array(lines), np.array(rms)

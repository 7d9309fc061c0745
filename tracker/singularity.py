"""How well a 3-point pose is determined (Michel & Rives, INRIA RR-1850; seed 002,
see ``docs/references.md``).

The pose of three points seen by one camera is singular in two cases (their theorem 3):
the points are collinear, or the optical centre lies on the *danger cylinder* — the
circular cylinder through the three points with its axis normal to their plane. Near
either, image noise is amplified without bound and P3P solutions merge, so a tracker must
say so rather than publish a confident pose.

Measures, all dimensionless:

* ``cylinder_distance`` s = (r − ρ) / ρ: r the distance of the optical centre from the
  cylinder's axis, ρ the circumradius; 0 on the cylinder, < 0 inside, > 0 outside.
* ``interaction_cond`` / ``interaction_min_sv``: of the 6×6 interaction matrix (seed 002
  eq. 6), the stacked optic-flow rows of the three points, with its translation columns
  multiplied by ρ so the matrix is unitless and invariant to the mark's scale;
  ``min_sv`` is its smallest singular value divided by the largest (= 1 / cond).
* ``jacobian_kappa``: |det J| / ∏ ‖rows of J‖ for J the Jacobian of the three distance
  equations in the depths, a cheap online proxy (κ ≈ 0.7 |s| for the seed's mark at
  0.3–0.6 m in our tests; ≈ 0.2 |s| has been reported for other triangles).
* ``collinearity``: shape of the image triangle, 36/√3 · area / perimeter², 1 for an
  equilateral triangle, 0 for collinear points.
* ``gap_rotation`` (rad) / ``gap_translation`` (m): to the nearest other P3P solution;
  small gaps mean two solutions are about to merge (and any choice is fragile).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from tracker._types import F64
from tracker.transforms import angle_between

_SHAPE_NORM = 36.0 / math.sqrt(3.0)


@dataclass(frozen=True, slots=True)
class PoseQuality:
    """Conditioning of one 3-point pose; see the module docstring for each field."""

    cylinder_distance: float
    interaction_cond: float
    interaction_min_sv: float
    jacobian_kappa: float
    collinearity: float
    gap_rotation: float
    gap_translation: float
    n_solutions: int

    def as_dict(self) -> dict[str, float | int | None]:
        """JSON-ready mapping; infinities (no other solution) become None."""
        out = {}
        for f in _FIELDS:
            v = getattr(self, f)
            out[f] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out


_FIELDS = tuple(f.name for f in fields(PoseQuality))


def circumcircle(P: ArrayLike) -> tuple[F64, float, F64]:
    """Centre (3,), radius, and unit normal (3,) of the circle through three points (3, 3).

    Collinear points give an infinite radius (and a non-finite centre).
    """
    c = _circle3(np.asarray(P, dtype=np.float64).tolist())
    if c is None:
        return np.full(3, np.nan), math.inf, np.array([0.0, 0.0, 1.0])
    return np.array(c[0]), c[1], np.array(c[2])


def cylinder_distance(P_cam: ArrayLike) -> float:
    """Signed, normalised distance s of the optical centre (origin) from the danger
    cylinder of the three points P_cam (3, 3), camera frame (metres); 0 if collinear."""
    return _cylinder3(np.asarray(P_cam, dtype=np.float64).tolist())


def interaction_matrix(P_cam: ArrayLike, length: float = 1.0) -> F64:
    """The 6×6 interaction matrix of three points (seed 002 eq. 6), rows (ẋ_i, ẏ_i).

    P_cam: (3, 3) points in the camera frame (metres). Columns: camera velocity screw
    (v_x, v_y, v_z, ω_x, ω_y, ω_z); the translation columns are multiplied by ``length``
    (pass the circumradius for a unitless, scale-invariant matrix).
    """
    rows = []
    for X, Y, Z in np.asarray(P_cam, dtype=np.float64).tolist():
        x, y = X / Z, Y / Z
        rows.append([-length / Z, 0.0, length * x / Z, x * y, -(1.0 + x * x), y])
        rows.append([0.0, -length / Z, length * y / Z, 1.0 + y * y, -x * y, -x])
    return np.array(rows)


def depth_jacobian_kappa(P_cam: ArrayLike) -> float:
    """|det J| / ∏‖rows‖ of the Jacobian of the distance equations in the depths."""
    P = np.asarray(P_cam, dtype=np.float64).tolist()
    lam = [math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) for p in P]
    if not min(lam) > 0:
        return 0.0
    y = [[c / n for c in p] for p, n in zip(P, lam, strict=True)]
    c12, c13, c23 = (
        sum(a * b for a, b in zip(y[i], y[j], strict=True)) for i, j in ((0, 1), (0, 2), (1, 2))
    )
    l1, l2, l3 = lam
    J = [[l1 - c12 * l2, l2 - c12 * l1, 0.0], [l1 - c13 * l3, 0.0, l3 - c13 * l1],
         [0.0, l2 - c23 * l3, l3 - c23 * l2]]  # fmt: skip
    det = (J[0][0] * (J[1][1] * J[2][2] - J[1][2] * J[2][1])
           - J[0][1] * (J[1][0] * J[2][2] - J[1][2] * J[2][0])
           + J[0][2] * (J[1][0] * J[2][1] - J[1][1] * J[2][0]))  # fmt: skip
    norms = math.prod(math.sqrt(sum(v * v for v in row)) for row in J)
    return abs(det) / norms if norms > 0 else 0.0


def triangle_shape(m: ArrayLike) -> float:
    """36/√3 · area / perimeter² of a triangle (3, 2): 1 equilateral, 0 collinear."""
    (x0, y0), (x1, y1), (x2, y2) = np.asarray(m, dtype=np.float64).tolist()
    area = 0.5 * abs((x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0))
    per = math.hypot(x1 - x0, y1 - y0) + math.hypot(x2 - x0, y2 - y0) + math.hypot(x2 - x1, y2 - y1)
    return float(_SHAPE_NORM * area / (per * per)) if per > 0 else 0.0


def _circle3(P):
    """Circumcentre, radius and unit normal of three points given as lists (plain floats)."""
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = P
    ax, ay, az = x1 - x0, y1 - y0, z1 - z0
    bx, by, bz = x2 - x0, y2 - y0, z2 - z0
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    nn = nx * nx + ny * ny + nz * nz
    if not nn > 0.0 or not math.isfinite(nn):
        return None
    aa, bb = ax * ax + ay * ay + az * az, bx * bx + by * by + bz * bz
    # c = (n × a |b|² + b × n |a|²) / (2 |n|²)
    cx = ((ny * az - nz * ay) * bb + (by * nz - bz * ny) * aa) / (2 * nn)
    cy = ((nz * ax - nx * az) * bb + (bz * nx - bx * nz) * aa) / (2 * nn)
    cz = ((nx * ay - ny * ax) * bb + (bx * ny - by * nx) * aa) / (2 * nn)
    rho = math.sqrt(cx * cx + cy * cy + cz * cz)
    s = 1.0 / math.sqrt(nn)
    return (x0 + cx, y0 + cy, z0 + cz), rho, (nx * s, ny * s, nz * s)


def _cylinder3(P, c=None) -> float:
    """cylinder_distance for three points as lists; ``c`` their _circle3 if known."""
    c = _circle3(P) if c is None else c
    if c is None:
        return 0.0
    (cx, cy, cz), rho, (nx, ny, nz) = c
    dn = -(cx * nx + cy * ny + cz * nz)
    rx, ry, rz = -cx - dn * nx, -cy - dn * ny, -cz - dn * nz
    return (math.sqrt(rx * rx + ry * ry + rz * rz) - rho) / rho


def cylinder_distance_of(X: ArrayLike, T_cam_obj: ArrayLike) -> float:
    """cylinder_distance of points X (3, 3) placed by T_cam_obj (4, 4) (plain floats)."""
    T = np.asarray(T_cam_obj, dtype=np.float64).tolist()
    P = [
        [sum(T[i][k] * p[k] for k in range(3)) + T[i][3] for i in range(3)]
        for p in np.asarray(X).tolist()
    ]
    return _cylinder3(P)


def analyze(
    X: ArrayLike,
    R: ArrayLike,
    t: ArrayLike,
    others: Sequence[tuple[ArrayLike, ArrayLike]] = (),
) -> PoseQuality:
    """Quality record of the pose (R, t) (tool → camera) of the tool points X (3, 3).

    others: the other P3P solutions of the same problem (not including (R, t)).
    Plain float arithmetic for three points; NumPy only for the 6×6 SVD.
    """
    Xl = np.asarray(X, dtype=np.float64).tolist()
    Rl = np.asarray(R, dtype=np.float64).tolist()
    tl = np.asarray(t, dtype=np.float64).ravel().tolist()
    P = [[sum(Rl[i][k] * p[k] for k in range(3)) + tl[i] for i in range(3)] for p in Xl]
    circle = _circle3(P)
    front = all(p[2] > 0 for p in P)
    if circle is not None and front:
        sv = np.linalg.svd(interaction_matrix(P, circle[1]), compute_uv=False).tolist()
        cond = sv[0] / sv[-1] if sv[-1] > 0 else math.inf
        min_sv = sv[-1] / sv[0]
        s = _cylinder3(P, circle)
    else:
        cond, min_sv, s = math.inf, 0.0, 0.0
    kappa = depth_jacobian_kappa(P)
    shape = triangle_shape([[p[0] / p[2], p[1] / p[2]] for p in P]) if front else 0.0
    gap_r = gap_t = math.inf
    for Ro, to in others:
        Rol = np.asarray(Ro, dtype=np.float64).tolist()
        tol = np.asarray(to, dtype=np.float64).ravel().tolist()
        gap_r = min(gap_r, angle_between(Rl, Rol))
        gap_t = min(gap_t, math.dist(tl, tol))
    return PoseQuality(
        cylinder_distance=s,
        interaction_cond=cond,
        interaction_min_sv=min_sv,
        jacobian_kappa=kappa,
        collinearity=shape,
        gap_rotation=gap_r,
        gap_translation=gap_t,
        n_solutions=1 + len(others),
    )

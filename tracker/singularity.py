"""How well a 3-point pose is determined (Michel & Rives, INRIA RR-1850; seed 002).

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
  equations in the depths, a cheap online proxy (κ ≈ 0.2 |s| measured, notes/p3p.md).
* ``collinearity``: shape of the image triangle, 36/√3 · area / perimeter², 1 for an
  equilateral triangle, 0 for collinear points.
* ``gap_rotation`` (rad) / ``gap_translation`` (m): to the nearest other P3P solution;
  small gaps mean two solutions are about to merge (and any choice is fragile).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tracker.transforms import rotation_angle

F64 = NDArray[np.float64]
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
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(self).items()
        }


def circumcircle(P: ArrayLike) -> tuple[F64, float, F64]:
    """Centre (3,), radius, and unit normal (3,) of the circle through three points (3, 3).

    Collinear points give an infinite radius (and a non-finite centre).
    """
    P = np.asarray(P, dtype=np.float64)
    a, b = P[1] - P[0], P[2] - P[0]
    n = np.cross(a, b)
    nn = float(n @ n)
    if nn == 0.0 or not math.isfinite(nn):
        return np.full(3, np.nan), math.inf, np.array([0.0, 0.0, 1.0])
    # Standard formula for the circumcentre relative to P0.
    c = (np.cross(n, a) * (b @ b) + np.cross(b, n) * (a @ a)) / (2.0 * nn)
    return P[0] + c, float(np.linalg.norm(c)), n / math.sqrt(nn)


def cylinder_distance(P_cam: ArrayLike) -> float:
    """Signed, normalised distance s of the optical centre (origin) from the danger
    cylinder of the three points P_cam (3, 3), camera frame (metres)."""
    centre, rho, n = circumcircle(P_cam)
    if not math.isfinite(rho):
        return 0.0  # collinear: every viewpoint is singular
    d = -centre
    radial = d - (d @ n) * n
    return (float(np.linalg.norm(radial)) - rho) / rho


def interaction_matrix(P_cam: ArrayLike, length: float = 1.0) -> F64:
    """The 6×6 interaction matrix of three points (seed 002 eq. 6), rows (ẋ_i, ẏ_i).

    P_cam: (3, 3) points in the camera frame (metres). Columns: camera velocity screw
    (v_x, v_y, v_z, ω_x, ω_y, ω_z); the translation columns are multiplied by ``length``
    (pass the circumradius for a unitless, scale-invariant matrix).
    """
    P = np.asarray(P_cam, dtype=np.float64)
    L = np.zeros((6, 6))
    for i, (X, Y, Z) in enumerate(P):
        x, y = X / Z, Y / Z
        L[2 * i] = [-length / Z, 0.0, length * x / Z, x * y, -(1.0 + x * x), y]
        L[2 * i + 1] = [0.0, -length / Z, length * y / Z, 1.0 + y * y, -x * y, -x]
    return L


def depth_jacobian_kappa(P_cam: ArrayLike) -> float:
    """|det J| / ∏‖rows‖ of the Jacobian of the distance equations in the depths."""
    P = np.asarray(P_cam, dtype=np.float64)
    lam = np.linalg.norm(P, axis=1)
    y = P / lam[:, None]
    c12, c13, c23 = y[0] @ y[1], y[0] @ y[2], y[1] @ y[2]
    l1, l2, l3 = lam
    J = np.array(
        [
            [l1 - c12 * l2, l2 - c12 * l1, 0.0],
            [l1 - c13 * l3, 0.0, l3 - c13 * l1],
            [0.0, l2 - c23 * l3, l3 - c23 * l2],
        ]
    )
    norms = np.prod(np.linalg.norm(J, axis=1))
    return float(abs(np.linalg.det(J)) / norms) if norms > 0 else 0.0


def triangle_shape(m: ArrayLike) -> float:
    """36/√3 · area / perimeter² of a triangle (3, 2): 1 equilateral, 0 collinear."""
    m = np.asarray(m, dtype=np.float64)
    a, b = m[1] - m[0], m[2] - m[0]
    area = 0.5 * abs(a[0] * b[1] - a[1] * b[0])
    per = np.linalg.norm(a) + np.linalg.norm(b) + np.linalg.norm(m[2] - m[1])
    return float(_SHAPE_NORM * area / (per * per)) if per > 0 else 0.0


def analyze(
    X: ArrayLike,
    R: ArrayLike,
    t: ArrayLike,
    others: Sequence[tuple[ArrayLike, ArrayLike]] = (),
) -> PoseQuality:
    """Quality record of the pose (R, t) (tool → camera) of the tool points X (3, 3).

    others: the other P3P solutions of the same problem (not including (R, t)).
    """
    X = np.asarray(X, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    P = X @ R.T + t
    _, rho, _ = circumcircle(P)
    if math.isfinite(rho) and np.all(P[:, 2] > 0):
        sv = np.linalg.svd(interaction_matrix(P, rho), compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        min_sv = float(sv[-1] / sv[0])
    else:
        cond, min_sv = math.inf, 0.0
    m = P[:, :2] / P[:, 2:3]
    gap_r = gap_t = math.inf
    for Ro, to in others:
        gap_r = min(gap_r, float(rotation_angle(R.T @ np.asarray(Ro))))
        gap_t = min(gap_t, float(np.linalg.norm(np.asarray(to) - t)))
    return PoseQuality(
        cylinder_distance=cylinder_distance(P),
        interaction_cond=cond,
        interaction_min_sv=min_sv,
        jacobian_kappa=depth_jacobian_kappa(P),
        collinearity=triangle_shape(m),
        gap_rotation=gap_r,
        gap_translation=gap_t,
        n_solutions=1 + len(others),
    )

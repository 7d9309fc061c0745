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

With numba (:func:`tracker.jit.enabled`), :func:`analyze`, :func:`analyze_pose` and
:func:`cylinder_distance_of` run as kernels of :mod:`tracker.singularity_jit`, which
compile the plain-float helpers below as they are (and compute the singular values by
one-sided Jacobi instead of LAPACK); the tests hold both paths to the same record.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from tracker import jit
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
    _, c, rho, n = _circle3(np.asarray(P, dtype=np.float64).tolist())
    return np.array(c), rho, np.array(n)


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
        rows.extend(_interaction_rows(X, Y, Z, length))
    return np.array(rows)


def depth_jacobian_kappa(P_cam: ArrayLike) -> float:
    """|det J| / ∏‖rows‖ of the Jacobian of the distance equations in the depths."""
    return _kappa3(np.asarray(P_cam, dtype=np.float64).tolist())


def triangle_shape(m: ArrayLike) -> float:
    """36/√3 · area / perimeter² of a triangle (3, 2): 1 equilateral, 0 collinear."""
    (x0, y0), (x1, y1), (x2, y2) = np.asarray(m, dtype=np.float64).tolist()
    return _shape3(x0, y0, x1, y1, x2, y2)


# The plain-float helpers below are shared with the compiled path (tracker.singularity_jit
# registers them with numba): scalars and tuples only, no lists, no generators.


def _interaction_rows(X, Y, Z, length):
    """The two rows (ẋ, ẏ) of the interaction matrix of one point (X, Y, Z), camera frame;
    translation columns times ``length``. Two tuples of 6 floats."""
    x, y = X / Z, Y / Z
    return (
        (-length / Z, 0.0, length * x / Z, x * y, -(1.0 + x * x), y),
        (0.0, -length / Z, length * y / Z, 1.0 + y * y, -x * y, -x),
    )


def _kappa3(P):
    """depth_jacobian_kappa of three points P (3 sequences of 3 floats)."""
    p1, p2, p3 = P
    l1 = math.sqrt(p1[0] * p1[0] + p1[1] * p1[1] + p1[2] * p1[2])
    l2 = math.sqrt(p2[0] * p2[0] + p2[1] * p2[1] + p2[2] * p2[2])
    l3 = math.sqrt(p3[0] * p3[0] + p3[1] * p3[1] + p3[2] * p3[2])
    # Python's min(), NaN included (a NaN after the first is passed over).
    lo = l1
    if l2 < lo:
        lo = l2
    if l3 < lo:
        lo = l3
    if not lo > 0:
        return 0.0
    y1 = (p1[0] / l1, p1[1] / l1, p1[2] / l1)
    y2 = (p2[0] / l2, p2[1] / l2, p2[2] / l2)
    y3 = (p3[0] / l3, p3[1] / l3, p3[2] / l3)
    c12 = y1[0] * y2[0] + y1[1] * y2[1] + y1[2] * y2[2]
    c13 = y1[0] * y3[0] + y1[1] * y3[1] + y1[2] * y3[2]
    c23 = y2[0] * y3[0] + y2[1] * y3[1] + y2[2] * y3[2]
    J = ((l1 - c12 * l2, l2 - c12 * l1, 0.0), (l1 - c13 * l3, 0.0, l3 - c13 * l1),
         (0.0, l2 - c23 * l3, l3 - c23 * l2))  # fmt: skip
    det = (J[0][0] * (J[1][1] * J[2][2] - J[1][2] * J[2][1])
           - J[0][1] * (J[1][0] * J[2][2] - J[1][2] * J[2][0])
           + J[0][2] * (J[1][0] * J[2][1] - J[1][1] * J[2][0]))  # fmt: skip
    norms = 1.0
    for row in J:
        norms *= math.sqrt(row[0] * row[0] + row[1] * row[1] + row[2] * row[2])
    return abs(det) / norms if norms > 0 else 0.0


def _shape3(x0, y0, x1, y1, x2, y2):
    """triangle_shape of the image triangle (x0, y0), (x1, y1), (x2, y2)."""
    area = 0.5 * abs((x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0))
    per = math.hypot(x1 - x0, y1 - y0) + math.hypot(x2 - x0, y2 - y0) + math.hypot(x2 - x1, y2 - y1)
    return float(_SHAPE_NORM * area / (per * per)) if per > 0 else 0.0


def _place(R, t, p):
    """R p + t for a point p (3 floats), R indexed R[i][k] (its first 3 columns), t[i]:
    a tuple of 3 floats."""
    return (
        R[0][0] * p[0] + R[0][1] * p[1] + R[0][2] * p[2] + t[0],
        R[1][0] * p[0] + R[1][1] * p[1] + R[1][2] * p[2] + t[1],
        R[2][0] * p[0] + R[2][1] * p[1] + R[2][2] * p[2] + t[2],
    )


def _circle3(P):
    """(ok, centre, radius, unit normal) of the circle through three points P (3
    sequences of 3 floats), centre and normal as tuples. Collinear or non-finite points:
    ok False, centre NaN, radius inf, normal +z (one tuple type either way, for numba)."""
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = P
    ax, ay, az = x1 - x0, y1 - y0, z1 - z0
    bx, by, bz = x2 - x0, y2 - y0, z2 - z0
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    nn = nx * nx + ny * ny + nz * nz
    if not nn > 0.0 or not math.isfinite(nn):
        return False, (math.nan, math.nan, math.nan), math.inf, (0.0, 0.0, 1.0)
    aa, bb = ax * ax + ay * ay + az * az, bx * bx + by * by + bz * bz
    # c = (n × a |b|² + b × n |a|²) / (2 |n|²)
    cx = ((ny * az - nz * ay) * bb + (by * nz - bz * ny) * aa) / (2 * nn)
    cy = ((nz * ax - nx * az) * bb + (bz * nx - bx * nz) * aa) / (2 * nn)
    cz = ((nx * ay - ny * ax) * bb + (bx * ny - by * nx) * aa) / (2 * nn)
    rho = math.sqrt(cx * cx + cy * cy + cz * cz)
    s = 1.0 / math.sqrt(nn)
    return True, (x0 + cx, y0 + cy, z0 + cz), rho, (nx * s, ny * s, nz * s)


def _cylinder3(P, c=None) -> float:
    """cylinder_distance for three points P (3 sequences of 3 floats); ``c`` their
    _circle3 if known."""
    c = _circle3(P) if c is None else c
    if not c[0]:
        return 0.0
    _, (cx, cy, cz), rho, (nx, ny, nz) = c
    dn = -(cx * nx + cy * ny + cz * nz)
    rx, ry, rz = -cx - dn * nx, -cy - dn * ny, -cz - dn * nz
    return (math.sqrt(rx * rx + ry * ry + rz * rz) - rho) / rho


def cylinder_distance_of(X: ArrayLike, T_cam_obj: ArrayLike) -> float:
    """cylinder_distance of points X (3, 3) placed by T_cam_obj (4, 4) (plain floats;
    compiled with numba when :func:`tracker.jit.enabled`)."""
    if jit.enabled():
        return _kernels().cylinder_distance_of(
            jit.array_arg(X),
            jit.array_arg(T_cam_obj),
        )
    T = np.asarray(T_cam_obj, dtype=np.float64).tolist()
    t = (T[0][3], T[1][3], T[2][3])
    X0, X1, X2 = np.asarray(X, dtype=np.float64).tolist()
    return _cylinder3((_place(T, t, X0), _place(T, t, X1), _place(T, t, X2)))


def analyze(
    X: ArrayLike,
    R: ArrayLike,
    t: ArrayLike,
    others: Sequence[tuple[ArrayLike, ArrayLike]] = (),
) -> PoseQuality:
    """Quality record of the pose (R, t) (tool → camera) of the tool points X (3, 3).

    others: the other P3P solutions of the same problem (not including (R, t)).
    Plain float arithmetic for three points; NumPy only for the 6×6 SVD. With numba
    (:func:`tracker.jit.enabled`), one kernel (:func:`analyze_pose` with the poses
    stacked).
    """
    if jit.enabled():
        # The pose and the others stacked: two array constructions (cheaper than filling
        # slices of one), one kernel call.
        Rs = np.array([R, *(o[0] for o in others)], dtype=np.float64)
        try:
            ts = np.array([t, *(o[1] for o in others)], dtype=np.float64).reshape(-1, 3)
        except ValueError:  # translations of mixed shapes, (3,) and (3, 1)
            ts = np.array([np.ravel(t), *(np.ravel(o[1]) for o in others)], dtype=np.float64)
        out = np.empty(8)
        _kernels().analyze_rt_into(jit.array_arg(X), Rs, ts, out)
        return quality_of(out)
    Xl = np.asarray(X, dtype=np.float64).tolist()
    Rl = np.asarray(R, dtype=np.float64).tolist()
    tl = np.asarray(t, dtype=np.float64).ravel().tolist()
    P = (_place(Rl, tl, Xl[0]), _place(Rl, tl, Xl[1]), _place(Rl, tl, Xl[2]))
    ok, _, rho, _ = circle = _circle3(P)
    front = P[0][2] > 0 and P[1][2] > 0 and P[2][2] > 0
    if ok and front:
        sv = np.linalg.svd(interaction_matrix(P, rho), compute_uv=False).tolist()
        cond = sv[0] / sv[-1] if sv[-1] > 0 else math.inf
        min_sv = sv[-1] / sv[0]
        s = _cylinder3(P, circle)
    else:
        cond, min_sv, s = math.inf, 0.0, 0.0
    kappa = _kappa3(P)
    shape = 0.0
    if front:
        (X0, Y0, Z0), (X1, Y1, Z1), (X2, Y2, Z2) = P
        shape = _shape3(X0 / Z0, Y0 / Z0, X1 / Z1, Y1 / Z1, X2 / Z2, Y2 / Z2)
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


def analyze_pose(
    X: ArrayLike, T_cam_obj: ArrayLike, others: ArrayLike | None = None
) -> PoseQuality:
    """:func:`analyze` of the pose T_cam_obj ((4, 4) or its top (3, 4) rows) of points X
    (3, 3), with the other P3P solutions stacked in ``others`` ((k, 4, 4) or (k, 3, 4),
    k ≥ 0; None for none): the same record, for a caller that holds 4×4 poses (no
    splitting into R and t, no list of pairs; the cheapest call into the kernel).
    """
    T = np.asarray(T_cam_obj, dtype=np.float64)
    Ts = np.empty((0, 3, 4)) if others is None else np.asarray(others, dtype=np.float64)
    if jit.enabled():
        return _analyze_kernel(X, T, Ts)
    return analyze(X, T[:3, :3], T[:3, 3], [(Tj[:3, :3], Tj[:3, 3]) for Tj in Ts])


def _analyze_kernel(X: ArrayLike, T: F64, others: F64) -> PoseQuality:
    """The compiled analyze on T (3 or 4, 4) and others (k, 3 or 4, 4), float64."""
    out = np.empty(8)
    _kernels().analyze_into(
        jit.array_arg(X),
        jit.array_arg(T),
        jit.array_arg(others),
        out,
    )
    return quality_of(out)


def quality_dict(out: F64) -> dict[str, float | int | None]:
    """``quality_of(out).as_dict()`` without the record (the common frame's path)."""
    values = out.tolist()
    d = {k: v if math.isfinite(v) else None for k, v in zip(_FIELDS[:-1], values[:-1], strict=True)}
    d["n_solutions"] = int(values[-1])
    return d


def quality_of(out: F64) -> PoseQuality:
    """The PoseQuality of a kernel's out (8,) (``singularity_jit.analyze_into``'s order)."""
    s, cond, min_sv, kappa, shape, gap_r, gap_t, n = out.tolist()
    return PoseQuality(s, cond, min_sv, kappa, shape, gap_r, gap_t, int(n))


#: :mod:`tracker.singularity_jit`, imported at the first call that runs a kernel.
_kernels = jit.lazy_module("tracker.singularity_jit")

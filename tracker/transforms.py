"""Rigid transforms as 4×4 homogeneous matrices.

Naming: ``T_a_b`` maps points expressed in frame ``b`` into frame ``a``
(``p_a = T_a_b @ p_b``), so ``T_a_c = T_a_b @ T_b_c``. Translations are in metres,
angles in radians. Quaternions are (x, y, z, w), unit norm, w ≥ 0.

Most functions accept a single matrix or a stack (..., 4, 4) / (..., 3, 3); ``apply``
and ``quat_xyzw`` take one transform / rotation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tracker import checks
from tracker._types import F64


def make_T(R: ArrayLike, t: ArrayLike) -> F64:
    """Build T (..., 4, 4) from a rotation R (..., 3, 3) and a translation t (..., 3)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv(T: ArrayLike) -> F64:
    """Inverse of a rigid transform (..., 4, 4): T_b_a from T_a_b, exact (no general inverse)."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def compose(*Ts: ArrayLike) -> F64:
    """Product T_0 @ T_1 @ … (each (..., 4, 4)); ``compose(T_a_b, T_b_c) == T_a_c``."""
    if not Ts:
        return np.eye(4)
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def apply(T: ArrayLike, points: ArrayLike) -> F64:
    """Map points (..., 3) given in frame b through T_a_b (4, 4) into frame a."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def skew(v: ArrayLike) -> F64:
    """Cross-product matrix [v]× (..., 3, 3) of v (..., 3)."""
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def R_from_rotvec(rv: ArrayLike) -> F64:
    """Rotation (..., 3, 3) from a rotation vector (..., 3) (axis × angle, radians)."""
    rv = np.asarray(rv, dtype=np.float64)
    theta = np.linalg.norm(rv, axis=-1)[..., None, None]
    K = skew(rv)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # Taylor terms below 1e-8 rad, where (1 − cos θ)/θ² loses every digit to cancellation.
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def rotvec_from_R(R: ArrayLike) -> F64:
    """Rotation vector (..., 3) of a rotation (..., 3, 3); angle in [0, π]."""
    return _rotvec_from_quat(quat_from_R(R))


def T_from_rotvec(rv: ArrayLike, t: ArrayLike) -> F64:
    """T (..., 4, 4) from a rotation vector (..., 3) and a translation (..., 3)."""
    return make_T(R_from_rotvec(rv), t)


def interpolate(T_ref_obj_start: ArrayLike, T_ref_obj_end: ArrayLike, f: ArrayLike) -> F64:
    """Poses ``T_ref_obj`` a fraction f (scalar or (N,); 0 = start, 1 = end, beyond = the
    same motion extrapolated) of the way between two poses (4, 4) of the same frames:
    translation linearly, rotation along the geodesic. Returns (4, 4) or (N, 4, 4)."""
    T0 = np.asarray(T_ref_obj_start, dtype=np.float64)
    T1 = np.asarray(T_ref_obj_end, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    dR = rotvec_from_R(T0[:3, :3].T @ T1[:3, :3])
    R = T0[:3, :3] @ R_from_rotvec(f[..., None] * dR)
    p = (1 - f)[..., None] * T0[:3, 3] + f[..., None] * T1[:3, 3]
    return make_T(R, p)


def interpolate_one(T_ref_obj_start: F64, T_ref_obj_end: F64, f: float) -> F64:
    """:func:`interpolate` for one pair of poses and a scalar f, in plain floats (a per-
    frame path: the robot prior). The rotation by slerp of the two quaternions, which is
    the same geodesic."""
    x0, y0, z0, w0 = quat_xyzw(T_ref_obj_start[:3, :3])
    x1, y1, z1, w1 = quat_xyzw(T_ref_obj_end[:3, :3])
    d = x0 * x1 + y0 * y1 + z0 * z1 + w0 * w1
    if d < 0.0:  # the shorter way round
        x1, y1, z1, w1, d = -x1, -y1, -z1, -w1, -d
    if d > 0.9999995:  # below ~0.1°: slerp's sin(θ) would lose digits, lerp does not
        a, b = 1.0 - f, f
    else:
        theta = math.acos(min(d, 1.0))
        s = math.sin(theta)
        a, b = math.sin((1.0 - f) * theta) / s, math.sin(f * theta) / s
    x, y, z, w = a * x0 + b * x1, a * y0 + b * y1, a * z0 + b * z1, a * w0 + b * w1
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    t0, t1 = T_ref_obj_start[:3, 3].tolist(), T_ref_obj_end[:3, 3].tolist()
    t = [(1.0 - f) * p + f * q for p, q in zip(t0, t1, strict=True)]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), t[0]],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), t[1]],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def quat_from_R(R: ArrayLike) -> F64:
    """Unit quaternion (..., 4) as (x, y, z, w), w ≥ 0, of a rotation (..., 3, 3).

    Shepperd's method: branch on the largest of (w², x², y², z²) so no division by a
    small number happens.
    """
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty((*R.shape[:-2], 4))
    r21, r12 = R[..., 2, 1], R[..., 1, 2]
    r02, r20 = R[..., 0, 2], R[..., 2, 0]
    r10, r01 = R[..., 1, 0], R[..., 0, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2.0
        s1 = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 2.0
        s2 = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 0.0)) * 2.0
        s3 = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 0.0)) * 2.0
        branches = [
            np.stack([(r21 - r12) / s0, (r02 - r20) / s0, (r10 - r01) / s0, 0.25 * s0], -1),
            np.stack([0.25 * s1, (r01 + r10) / s1, (r02 + r20) / s1, (r21 - r12) / s1], -1),
            np.stack([(r01 + r10) / s2, 0.25 * s2, (r12 + r21) / s2, (r02 - r20) / s2], -1),
            np.stack([(r02 + r20) / s3, (r12 + r21) / s3, 0.25 * s3, (r10 - r01) / s3], -1),
        ]
    for i, br in enumerate(branches):
        q = np.where((k == i)[..., None], br, q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_xyzw(R: ArrayLike) -> list[float]:
    """quat_from_R for one rotation, in plain floats (a hot path: one per message)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=np.float64).tolist()
    tr = m00 + m11 + m22
    if tr >= max(m00, m11, m22):
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 - m00 + m11 - m22, 0.0))
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 - m00 - m11 + m22, 0.0))
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    n = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[3] < 0 else 1.0
    return [sign * v / n for v in q]


def R_from_quat(q: ArrayLike) -> F64:
    """Rotation (..., 3, 3) from a quaternion (..., 4) in (x, y, z, w) order (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _rotvec_from_quat(q: F64) -> F64:
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    small = s < 1e-12
    # angle / sin(angle/2) → 2 as the angle → 0.
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, s))
    return v * scale[..., None]


def rotation_angle(R: ArrayLike) -> F64:
    """Angle (radians, [0, π]) of a rotation (..., 3, 3), accurate near 0 and near π."""
    R = np.asarray(R, dtype=np.float64)
    c = (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0
    w = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    s = np.linalg.norm(w, axis=-1) / 2.0
    return np.arctan2(s, c)


def angle_between(Ra: Sequence, Rb: Sequence) -> float:
    """Angle (rad) of Raᵀ Rb for two 3×3 rotations as nested lists, in plain floats (the
    per-frame path). The trace formula: exact enough for gates and gaps, not for angles
    below ~1e-7 rad — use :func:`rotation_angle` there. Compiled into a kernel of
    :mod:`tracker.singularity_jit` as well (so loops, not a generator; Ra, Rb may be
    arrays with more columns or rows: only the top-left 3×3 is read)."""
    tr = 0.0
    for i in range(3):
        for k in range(3):
            tr += Ra[k][i] * Rb[k][i]
    return math.acos(max(-1.0, min(1.0, 0.5 * (tr - 1.0))))


def pose_error(T_a: ArrayLike, T_b: ArrayLike) -> tuple[F64, F64]:
    """Distance between two poses of the same frame: (translation m, rotation rad).

    Both inputs (..., 4, 4) map the same child frame into the same parent frame; the
    rotation error is the angle of R_aᵀ R_b.
    """
    T_a = np.asarray(T_a, dtype=np.float64)
    T_b = np.asarray(T_b, dtype=np.float64)
    dt = np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    dR = np.swapaxes(T_a[..., :3, :3], -1, -2) @ T_b[..., :3, :3]
    return dt, rotation_angle(dR)


def rigid_problem(value: object) -> str | None:
    """Why ``value`` is not a 4×4 rigid transform (nested lists or array), or None if it
    is: :func:`tracker.checks.rigid_problem` (finite, orthonormal with det +1 to 1e-5,
    last row 0 0 0 1, translation within ±1 km), for files, configs and messages."""
    return checks.rigid_problem(value)


def is_rotation(R: ArrayLike, tol: float = 1e-6) -> NDArray[np.bool_]:
    """True where R (..., 3, 3) is finite, orthonormal to ``tol`` and has det +1."""
    R = np.asarray(R, dtype=np.float64)
    finite = np.all(np.isfinite(R), axis=(-1, -2))
    Rs = np.where(finite[..., None, None], R, 0.0)
    ortho = np.max(np.abs(np.swapaxes(Rs, -1, -2) @ Rs - np.eye(3)), axis=(-1, -2)) <= tol
    return finite & ortho & (np.linalg.det(Rs) > 0.0)

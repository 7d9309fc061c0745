"""Pose from four coplanar points (the base rectangle), after Kamata et al. (seed 001 §2.1).

The camera-to-object transform is split through two intermediate frames,
``T_cam_obj = T_cam_B @ T_B_A @ T_A_obj``:

* {A} puts the points in *standard position*: P0 at the origin, P1 on +x, P2 in the
  x–y plane with y > 0 (so every point has z = 0).
* {B} is a virtual camera at the real camera's centre, turned so that P0 images on its
  optical axis and P1 on its +x image axis (the *ideal position*).

In that setting T_B_A = [R | (0, 0, Z0)] with R[1, 0] = 0, and the projections of P1, P2,
P3 give exactly five linear equations in (R00, R01, R11, R20, R21) / Z0 — a unique
solution, which is why the seed chose this method. The seed prints the elimination of
that system in closed form (its b1…b9, c_ij); here it is solved as the 5×5 system it is,
then the rotation is projected onto SO(3) (exact data gives a rotation already).
Then refined by Levenberg–Marquardt on the reprojection error (OpenCV), by default.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike

from tracker._types import F64
from tracker.transforms import apply, make_T


def _standard_frame(X: F64) -> F64:
    """T_A_obj (4, 4): P0 → origin, P1 → +x axis, P2 → upper half of the x–y plane."""
    x = X[1] - X[0]
    z = np.cross(x, X[2] - X[0])
    x = x / np.linalg.norm(x)
    z = z / np.linalg.norm(z)
    R = np.stack([x, np.cross(z, x), z])  # rows: A's axes in object coordinates
    return make_T(R, -R @ X[0])


def _ideal_camera(rays: F64) -> F64:
    """R_cam_B (3, 3): B's optical axis along ray 0, ray 1 in B's x–z half plane x > 0."""
    zb = rays[0] / np.linalg.norm(rays[0])
    xb = rays[1] - (rays[1] @ zb) * zb
    xb = xb / np.linalg.norm(xb)
    return np.stack([xb, np.cross(zb, xb), zb], axis=1)


def solve(X: ArrayLike, m: ArrayLike, refine: bool = True) -> F64 | None:
    """T_cam_obj (4, 4) from four coplanar object points and their images, or None.

    X: (4, 3) object points (metres), coplanar, no three collinear, in the object frame
       (e.g. the robot base frame for the base rectangle).
    m: (4, 2) normalised image coordinates (undistorted, z = 1).
    refine: polish with LM on the reprojection error. The closed form uses P0's ray as
       exact and only five of the eight equations, so with noisy corners it can be off
       by degrees (0.3 px noise on the seed's rectangle at 1 m: up to 0.19 rad); leave
       it on for real detections.
    Returns None for degenerate input (non-coplanar, collinear, behind the camera).
    """
    X = np.asarray(X, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    if X.shape != (4, 3) or m.shape != (4, 2):
        raise ValueError(f"p4p.solve: X must be (4, 3) and m (4, 2), got {X.shape} and {m.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(m))):
        return None
    with np.errstate(all="ignore"):
        T_A_obj = _standard_frame(X)
        XA = apply(T_A_obj, X)
        size = np.max(np.abs(XA[:, :2]))
        if not np.all(np.isfinite(XA)) or abs(XA[3, 2]) > 1e-6 * size or XA[1, 0] <= 0:
            return None
        rays = np.hstack([m, np.ones((4, 1))])
        R_cam_B = _ideal_camera(rays)
        rb = rays @ R_cam_B  # rays in B (rows)
        if np.any(rb[:, 2] <= 0):
            return None
        u, v = rb[:, 0] / rb[:, 2], rb[:, 1] / rb[:, 2]
        x, y = XA[:, 0], XA[:, 1]
        # Unknowns q = (a, b, c, d, e) = (R00, R01, R11, R20, R21) / Z0; point i projects as
        #   u_i (d x_i + e y_i + 1) = a x_i + b y_i,   v_i (d x_i + e y_i + 1) = c y_i.
        # P0 (the origin) is on the axis by construction; P1 has y = 0 and v = 0.
        rows = [[x[1], 0.0, 0.0, -u[1] * x[1], 0.0]]
        rhs = [u[1]]
        for i in (2, 3):
            rows.append([x[i], y[i], 0.0, -u[i] * x[i], -u[i] * y[i]])
            rows.append([0.0, 0.0, y[i], -v[i] * x[i], -v[i] * y[i]])
            rhs += [u[i], v[i]]
        A = np.array(rows)
        if not np.all(np.isfinite(A)) or np.linalg.cond(A) > 1e12:
            return None
        a, b, c, d, e = np.linalg.solve(A, np.array(rhs))
        Z0 = 1.0 / np.hypot(a, d)
        c1 = np.array([a, 0.0, d]) * Z0
        c2 = np.array([b, c, e]) * Z0
        # Nearest rotation to [c1 c2 c1×c2] (exact data: already one).
        U, _, Vt = np.linalg.svd(np.stack([c1, c2, np.cross(c1, c2)], axis=1))
        R_BA = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        T_B_A = make_T(R_BA, [0.0, 0.0, Z0])
        T_cam_obj = make_T(R_cam_B, np.zeros(3)) @ T_B_A @ T_A_obj
    if not np.all(np.isfinite(T_cam_obj)):
        return None
    Pc = apply(T_cam_obj, X)
    if np.any(Pc[:, 2] <= 0):
        return None
    if refine:
        rvec, _ = cv2.Rodrigues(T_cam_obj[:3, :3])
        rvec, tvec = cv2.solvePnPRefineLM(
            X, m, np.eye(3), None, rvec, T_cam_obj[:3, 3].reshape(3, 1).copy()
        )
        T_cam_obj = make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
    return T_cam_obj

"""The camera's pose from the base rectangle's corners (seed 001 §2.1): per image the
seed's P4P (Kamata's A/B frames, :mod:`tracker.p4p`) refined on the reprojection error,
``cv2.solvePnP(SOLVEPNP_IPPE)`` beside it as an independent check; then all images
combined: a robust centre of the per-image poses, the images far from it dropped, and
one refinement over the corners of all the others.

Frames: ``T_cam_base`` (4, 4) maps base-frame points (the rectangle's, metres) into the
camera frame (x right, y down, z forward); ``T_base_cam`` is its inverse, what the
config holds. Corners are image pixels (with the lens's distortion), OpenCV's convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker import p4p
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.transforms import R_from_rotvec, apply, make_T, pose_error, rotvec_from_R

#: A view is an outlier when its corners miss the robust centre's projection by more than
#: this many times the views' median (RMS px), plus a floor that keeps hundredths of a
#: pixel of scatter from counting. In pixels, not metres: a shift the image pins down
#: (across the view) weighs more than one it hardly sees (the depth of a small target).
OUTLIER_FACTOR = 4.0
OUTLIER_FLOOR_PX = 0.1
_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


@dataclass(frozen=True)
class ViewPose:
    """One image's pose of the rectangle.

    T_cam_base: (4, 4) the seed's P4P, refined on the reprojection error.
    T_p4p: (4, 4) the seed's closed form before refinement.
    T_ippe: (4, 4) OpenCV's IPPE (the better of its two planar solutions).
    residual_px: (4,) reprojection error of each corner under ``T_cam_base``, px.
    """

    T_cam_base: F64
    T_p4p: F64
    T_ippe: F64
    residual_px: F64

    @property
    def disagreement(self) -> tuple[float, float]:
        """(m, rad) between the refined P4P and IPPE."""
        dt, dr = pose_error(self.T_cam_base, self.T_ippe)
        return float(dt), float(dr)

    @property
    def closed_form_disagreement(self) -> tuple[float, float]:
        """(m, rad) between the two closed forms (P4P unrefined, IPPE)."""
        dt, dr = pose_error(self.T_p4p, self.T_ippe)
        return float(dt), float(dr)


@dataclass(frozen=True)
class Combined:
    """All images' pose.

    T_cam_base: (4, 4) refined over the corners of every inlier view at once.
    inlier: (N,) bool, the views used.
    deviation_m, deviation_rad: (N,) each view's distance from the robust centre.
    residual_px: (N, 4) every corner's reprojection error under ``T_cam_base``, px.
    """

    T_cam_base: F64
    inlier: NDArray[np.bool_]
    deviation_m: F64
    deviation_rad: F64
    residual_px: F64

    @property
    def rms_px(self) -> float:
        """RMS reprojection error of the inlier views' corners, px."""
        r = self.residual_px[self.inlier]
        return float(np.sqrt(np.mean(r**2)))


def viewing_angle(T_cam_base: F64) -> float:
    """The angle (rad) between the rectangle's normal (its frame's z) and the line of
    sight to its centre: 0 face-on. Face-on, the tilt of a small target shows only as a
    hair of foreshortening, so its rotation is poorly determined there."""
    n, t = T_cam_base[:3, 2], T_cam_base[:3, 3]
    return math.acos(min(1.0, abs(float(n @ t)) / float(np.linalg.norm(t))))


def _rt(T: F64) -> tuple[F64, F64]:
    return cv2.Rodrigues(T[:3, :3])[0], T[:3, 3].reshape(3, 1).copy()


def _T(rvec: F64, tvec: F64) -> F64:
    return make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())


def refine(T_cam_base: F64, rect: F64, corners: F64, camera: CameraModel) -> F64:
    """T_cam_base (4, 4) polished by Levenberg–Marquardt (``cv2.solvePnPRefineLM``) on the
    pixel reprojection error of object points ``rect`` (n, 3) imaged at ``corners`` (n, 2)
    (n = 4 per view; stacked views work the same)."""
    rvec, tvec = _rt(T_cam_base)
    rvec, tvec = cv2.solvePnPRefineLM(
        rect.astype(np.float64), corners.astype(np.float64), camera.K, camera.D,
        rvec, tvec, _LM,
    )  # fmt: skip
    return _T(rvec, tvec)


def reprojection(T_cam_base: F64, rect: F64, corners: F64, camera: CameraModel) -> F64:
    """Distance (n,) in px between ``corners`` (n, 2) and ``rect`` (n, 3) projected."""
    return np.linalg.norm(camera.project(apply(T_cam_base, rect)) - corners, axis=1)


def ippe(rect: F64, corners: F64, camera: CameraModel) -> F64 | None:
    """OpenCV's planar solver (IPPE), T_cam_base (4, 4), or None if it fails."""
    ok, rvec, tvec = cv2.solvePnP(
        rect.astype(np.float64), corners.astype(np.float64), camera.K, camera.D,
        flags=cv2.SOLVEPNP_IPPE,
    )  # fmt: skip
    if not ok:
        return None
    return _T(rvec, tvec)


def solve_view(corners: F64, camera: CameraModel, rect: F64) -> ViewPose | None:
    """The pose from one image's corners (4, 2) px of ``rect`` (4, 3) m (P0…P3), or None
    if either solver finds none (degenerate corners)."""
    m = camera.undistort(corners)
    T0 = p4p.solve(rect, m, refine=False)
    T_ippe = ippe(rect, corners, camera)
    if T0 is None or T_ippe is None:
        return None
    T = refine(T0, rect, corners, camera)
    return ViewPose(T, T0, T_ippe, reprojection(T, rect, corners, camera))


def _weiszfeld(x: F64, iterations: int = 50) -> F64:
    """Geometric median (d,) of points x (n, d)."""
    c = np.median(x, axis=0)
    for _ in range(iterations):
        d = np.maximum(np.linalg.norm(x - c, axis=1), 1e-12)
        c_new = (x / d[:, None]).sum(axis=0) / (1.0 / d).sum()
        if np.linalg.norm(c_new - c) < 1e-12:
            return c_new
        c = c_new
    return c


def robust_centre(Ts: F64) -> F64:
    """A robust mean (4, 4) of poses Ts (N, 4, 4): the geometric median of the
    translations, and of the rotations on the tangent space at their medoid (the
    rotation closest to all the others), iterated to the geodesic median."""
    R = Ts[:, :3, :3]
    n = len(Ts)
    if n == 1:
        return Ts[0].copy()
    dist = np.array([[_angle(R[i].T @ R[j]) for j in range(n)] for i in range(n)])
    Rc = R[int(dist.sum(axis=1).argmin())]
    for _ in range(10):
        v = np.array([rotvec_from_R(Rc.T @ Ri) for Ri in R])
        step = _weiszfeld(v)
        Rc = Rc @ R_from_rotvec(step)
        if np.linalg.norm(step) < 1e-12:
            break
    return make_T(Rc, _weiszfeld(Ts[:, :3, 3]))


def _angle(R: F64) -> float:
    return math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0))))


def combine(views: list[ViewPose], corners: F64, camera: CameraModel, rect: F64) -> Combined:
    """All views' pose: views whose corners miss the robust centre's projection by more
    than :data:`OUTLIER_FACTOR` × the median + :data:`OUTLIER_FLOOR_PX` (RMS px; needs
    three views or more) are dropped, then one LM refinement over the corners (N, 4, 2)
    of the rest. ``views`` (N) and ``corners`` are of the same images, in order."""
    Ts = np.array([v.T_cam_base for v in views])
    centre = robust_centre(Ts)
    dt, dr = pose_error(centre[None], Ts)
    miss = np.array([np.sqrt(np.mean(reprojection(centre, rect, c, camera) ** 2)) for c in corners])
    inlier = np.ones(len(views), dtype=bool)
    if len(views) >= 3:
        inlier = miss <= OUTLIER_FACTOR * np.median(miss) + OUTLIER_FLOOR_PX
    k = np.flatnonzero(inlier)
    X = np.tile(rect, (len(k), 1))
    T = refine(centre, X, corners[k].reshape(-1, 2), camera)
    residual = np.array([reprojection(T, rect, c, camera) for c in corners])
    return Combined(T, inlier, np.asarray(dt), np.asarray(dr), residual)

"""Two cameras' relative pose from checkerboard views both saw (seed 000 §6 needs it for
triangulation), with ``cv2.stereoCalibrate``: first with each camera's intrinsics held
(from its own views), where pairs that do not fit are found and dropped; then, unless
the intrinsics are to be kept, everything refined together (both cameras' 9 parameters
and the relative pose). The joint step matters: one board pose per pair instead of one
per image ties each camera's views to the other's; on rendered pairs (10 pairs, four
sets) it takes the relative pose from up to 0.64 mm / 0.14° off to at most 0.14 mm /
0.044° (docs/calibration-intrinsics.md).

``T_cam0_cam1`` (4×4) maps points in camera 1's frame into camera 0's (metres):
x_cam0 = T_cam0_cam1 @ x_cam1. OpenCV's (R, T) is the inverse, camera 0 → camera 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from tracker._types import F64
from tracker.calib.intrinsics import Dropped
from tracker.camera import CameraModel
from tracker.transforms import inv, make_T, rotation_angle


@dataclass(frozen=True)
class StereoCalibration:
    """The result of :func:`calibrate`.

    T_cam0_cam1: (4, 4) camera 1 in camera 0's frame (m). rms: RMS reprojection error (px)
    over both cameras' corners of the used pairs. used: indices of the pairs used.
    view_rms: (pairs, 2) each pair's RMS in camera 0 and camera 1 (px) — of the final
    calibration for used pairs, of the one it was dropped from for dropped pairs.
    cam0, cam1: the intrinsics (refined with the pose, or as given).
    """

    T_cam0_cam1: F64
    rms: float
    used: tuple[int, ...]
    view_rms: F64
    cam0: CameraModel
    cam1: CameraModel
    dropped: tuple[Dropped, ...] = field(default=())


def _fit(objects, images0, images1, cam0: CameraModel, cam1: CameraModel, fixed: bool = True):
    obj = [np.asarray(o, np.float32).reshape(-1, 1, 3) for o in objects]
    i0 = [np.asarray(p, np.float32).reshape(-1, 1, 2) for p in images0]
    i1 = [np.asarray(p, np.float32).reshape(-1, 1, 2) for p in images1]
    out = cv2.stereoCalibrateExtended(
        obj, i0, i1, cam0.K.copy(), cam0.D.copy(), cam1.K.copy(), cam1.D.copy(),
        (cam0.width, cam0.height), np.eye(3), np.zeros((3, 1)),
        flags=cv2.CALIB_FIX_INTRINSIC if fixed else cv2.CALIB_USE_INTRINSIC_GUESS,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10),
    )  # fmt: skip
    rms, R, T, per_view = out[0], out[5], out[6], out[11]
    models = [
        CameraModel(K, np.ravel(D)[:5], c.width, c.height, c.name)
        for K, D, c in ((out[1], out[2], cam0), (out[3], out[4], cam1))
    ]
    return float(rms), make_T(R, np.ravel(T)), np.asarray(per_view).reshape(-1, 2), models


def calibrate(
    objects: Sequence[F64],
    images0: Sequence[F64],
    images1: Sequence[F64],
    cam0: CameraModel,
    cam1: CameraModel,
    keep_intrinsics: bool = False,
    ratio: float = 3.0,
    floor: float = 0.15,
    min_views: int = 3,
) -> StereoCalibration:
    """Camera 1's pose in camera 0's frame from board views seen by both.

    objects: per pair (N_i, 3) board points (m), numbered alike in both images;
    images0, images1: per pair (N_i, 2) pixels in each camera; cam0, cam1: each camera's
    intrinsics, the start of the joint refinement (kept as they are with
    ``keep_intrinsics``). With the intrinsics held, a pair whose worse RMS is
    above ``ratio`` × the median and ``floor`` px is dropped (the worst first, one at a
    time, recalibrating each time) while more than ``min_views`` remain. Raises
    ValueError with fewer than ``min_views`` pairs.
    """
    n = len(objects)
    if not n == len(images0) == len(images1) or n < min_views:
        raise ValueError(f"stereo: {n} pairs, need at least {min_views}")
    used = list(range(n))
    view_rms = np.full((n, 2), np.nan)
    dropped: list[Dropped] = []
    while True:
        rms, T_cam1_cam0, per_view, models = _fit(
            [objects[i] for i in used], [images0[i] for i in used],
            [images1[i] for i in used], cam0, cam1,
        )  # fmt: skip
        worse = per_view.max(axis=1)
        med = float(np.median(worse))
        w = int(np.argmax(worse))
        if not (worse[w] > ratio * med and worse[w] > floor) or len(used) <= min_views:
            break
        dropped.append(Dropped(used[w], float(worse[w]), med))
        view_rms[used[w]] = per_view[w]
        del used[w]
    if not keep_intrinsics:
        rms, T_cam1_cam0, per_view, models = _fit(
            [objects[i] for i in used], [images0[i] for i in used],
            [images1[i] for i in used], cam0, cam1, fixed=False,
        )  # fmt: skip
    view_rms[used] = per_view
    return StereoCalibration(
        inv(T_cam1_cam0), rms, tuple(used), view_rms, models[0], models[1], tuple(dropped)
    )


def rotation_deg(T: F64) -> float:
    """The rotation angle of a transform (4, 4), in degrees."""
    return float(np.degrees(rotation_angle(T[:3, :3])))

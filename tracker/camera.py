"""Pinhole camera with plumb-bob (Brown–Conrady) distortion, OpenCV's conventions.

Frames and units: camera frame x right, y down, z forward (metres); pixels with the
centre of the top-left pixel at (0, 0). Distortion coefficients in OpenCV's order
(k1, k2, p1, p2, k3). "Normalised" coordinates are undistorted x/z, y/z; "ideal"
pixels are the normalised coordinates through K, where a point would be imaged without
distortion (straight lines stay straight there).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import ArrayLike

from tracker._types import F64
from tracker.checks import camera_problem

# Fixed-point undistortion in OpenCV converges linearly. Stopping at a step of 1e-12
# leaves ~1e-15 of error (measured, k1 = −0.31 over the whole image); an unreachable
# 1e-14 would run all 100 iterations, 4–8× slower.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


#: The longest image side handled (px). The per-pixel tables of a model (``ideal_pixel_map``:
#: 16 bytes a pixel) of a larger image do not fit in memory: 10⁹ × 480 px would be 7 TiB.
MAX_IMAGE_PX = 16384


def image_size_problem(width: int, height: int) -> str | None:
    """Why ``width`` × ``height`` (px) is not an image size this tracker handles, or None."""
    for key, v in (("image_width", width), ("image_height", height)):
        if not 1 <= v <= MAX_IMAGE_PX:
            return f"{key}: {v} px, expected 1–{MAX_IMAGE_PX}"
    return None


@dataclass(frozen=True, eq=False)  # arrays inside: identity, not element-wise, equality
class CameraModel:
    """Intrinsics of one camera.

    K: (3, 3) camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels (no skew).
    D: (5,) distortion (k1, k2, p1, p2, k3), dimensionless (fewer are padded with 0).
    width, height: image size in pixels. name: camera_name of the calibration.

    ValueError at construction unless :func:`tracker.checks.camera_problem` accepts
    them: finite, focal lengths 1–1e7 px, principal point in the image, sides of
    1–16384 px, coefficients within ±1000.
    """

    K: F64
    D: F64 = field(default_factory=lambda: np.zeros(5))
    width: int = 640
    height: int = 480
    name: str = "camera"

    def __post_init__(self) -> None:
        # Every limit of tracker.checks.camera_problem: finite, positive focal lengths,
        # the principal point in the image, no skew (OpenCV's projection and
        # undistortion ignore it; so must we, or disagree), a bounded image.
        problem = camera_problem(self.K, self.D, self.width, self.height)
        if problem is not None:
            raise ValueError(f"camera {self.name!r}: {problem}")
        K = np.array(self.K, dtype=np.float64).reshape(3, 3)
        D = np.zeros(5)
        d = np.asarray(self.D, dtype=np.float64).ravel()
        D[: d.size] = d
        K.setflags(write=False)
        D.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)
        # Plain floats for the per-point paths: NumPy scalars cost several times more.
        object.__setattr__(
            self, "_intrinsics", (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
        )
        object.__setattr__(self, "_coefficients", tuple(float(c) for c in D))

    @classmethod
    def ideal(cls, f: float, width: int, height: int, name: str = "camera") -> CameraModel:
        """Distortion-free camera, square pixels of focal length f px, centred principal point."""
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0, 0, 1.0]])
        return cls(K=K, width=width, height=height, name=name)

    @property
    def has_distortion(self) -> bool:
        """Any non-zero distortion coefficient."""
        return bool(np.any(self.D != 0.0))

    def distort(self, xn: ArrayLike) -> F64:
        """Normalised coordinates (..., 2) → distorted normalised coordinates (..., 2)."""
        xn = np.asarray(xn, dtype=np.float64)
        x, y = xn[..., 0], xn[..., 1]
        k1, k2, p1, p2, k3 = self.D
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def distort_point(self, x: float, y: float) -> tuple[float, float]:
        """:meth:`distort` of one normalised point, in plain floats (no NumPy call)."""
        return distort_point(x, y, self._coefficients)

    def normalized_to_pixels(self, xn: ArrayLike) -> F64:
        """Normalised undistorted coordinates (..., 2) → pixels (..., 2), distortion applied."""
        d = self.distort(xn) if self.has_distortion else np.asarray(xn, dtype=np.float64)
        K = self.K
        u = K[0, 0] * d[..., 0] + K[0, 2]
        v = K[1, 1] * d[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def project(self, points_cam: ArrayLike) -> F64:
        """Project points (..., 3) in the camera frame (metres, z > 0) to pixels (..., 2).

        z = 0 gives non-finite pixels and z < 0 a mirrored, meaningless one: callers that
        may see points behind the camera check z first.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = p[..., :2] / p[..., 2:3]
        return self.normalized_to_pixels(xn)

    def undistort(self, pixels: ArrayLike) -> F64:
        """Pixels (..., 2) → normalised undistorted coordinates (..., 2) (x/z, y/z)."""
        px = np.asarray(pixels, dtype=np.float64)
        shape = px.shape
        if px.size == 0:
            return px.reshape(shape).copy()
        if not self.has_distortion:
            K = self.K
            y = (px[..., 1] - K[1, 2]) / K[1, 1]
            x = (px[..., 0] - K[0, 2]) / K[0, 0]
            return np.stack([x, y], axis=-1)
        crit = _UNDISTORT_CRITERIA
        out = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.D, criteria=crit)
        return out.reshape(shape).astype(np.float64, copy=False)

    def rays(self, pixels: ArrayLike) -> F64:
        """Pixels (..., 2) → unit bearing vectors (..., 3) in the camera frame."""
        xn = self.undistort(pixels)
        r = np.concatenate([xn, np.ones((*xn.shape[:-1], 1))], axis=-1)
        return r / np.linalg.norm(r, axis=-1, keepdims=True)

    # ---- ideal pixels: where the detector fits its lines

    def ideal_to_pixels(self, points: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
        """Ideal (undistorted) pixels → pixels, distortion applied, for a few points in plain
        floats: the per-frame path of the detector, which has three vertices to map.

        Agrees with ``normalized_to_pixels(ideal_to_normalized(points))`` to rounding.
        """
        return [ideal_to_pixel(u, v, self._intrinsics, self._coefficients) for u, v in points]

    def ideal_to_normalized(
        self, points: Iterable[tuple[float, float]]
    ) -> list[tuple[float, float]]:
        """Ideal (undistorted) pixels → normalised coordinates (x/z, y/z), plain floats."""
        fx, fy, cx, cy = self._intrinsics
        return [((u - cx) / fx, (v - cy) / fy) for u, v in points]

    @cached_property
    def ideal_pixel_map(self) -> F64:
        """Ideal pixel position (height·width, 2) of every pixel centre, row-major: row
        ``v·width + u`` holds pixel (u, v) undistorted. Read-only, computed once per model
        (the model is immutable); ~16 bytes a pixel.

        Linear interpolation between neighbouring centres is within 2e-4 px of the
        exact undistortion even at the corners of a k1 = −0.35 lens (its second
        derivative is below 1.3e-3 px/px² there), so the detector's edge points use it
        instead of an iterative undistortion per frame.
        """
        fx, fy, cx, cy = self._intrinsics
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        xn = self.undistort(np.stack([u, v], axis=-1).reshape(-1, 2).astype(np.float64))
        m = np.stack([fx * xn[:, 0] + cx, fy * xn[:, 1] + cy], axis=1)
        m.setflags(write=False)
        return m


# ---- one point in plain floats: the detector's per-frame path (compiled as they are by
# its kernels, tracker.detect.edges_jit, so both of its paths map alike)


def distort_point(
    x: float, y: float, coefficients: tuple[float, float, float, float, float]
) -> tuple[float, float]:
    """A normalised point (x, y) distorted by (k1, k2, p1, p2, k3): :meth:`CameraModel.distort`
    of one point."""
    k1, k2, p1, p2, k3 = coefficients
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def ideal_to_pixel(
    u: float,
    v: float,
    intrinsics: tuple[float, float, float, float],
    coefficients: tuple[float, float, float, float, float],
) -> tuple[float, float]:
    """An ideal (undistorted) pixel (u, v) → its pixel, for intrinsics (fx, fy, cx, cy)
    and distortion (k1, k2, p1, p2, k3): :meth:`CameraModel.ideal_to_pixels` of one."""
    fx, fy, cx, cy = intrinsics
    xd, yd = distort_point((u - cx) / fx, (v - cy) / fy, coefficients)
    return fx * xd + cx, fy * yd + cy

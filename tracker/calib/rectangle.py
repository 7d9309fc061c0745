"""The base rectangle in an image (seed 001 §3): its four sides as lines, its corners
labelled P0…P3 as the robot frame names them.

The seed finds the sides, not the corners: an edge map, the Hough transform, the four
dominant lines, their intersections. Here:

1. *Where*: pixels of the mark's colour (their projection on its chroma direction, so
   the light's gain does not matter) form blobs; a blob whose hull is a convex
   quadrilateral, darker than the plate around it (ink on paper), is a candidate. This
   only says where to look — a cluttered image has longer lines than a 6 cm rectangle at
   1 m, so "the four dominant lines" of the whole image would be the clutter's.
2. *The seed's lines*: Canny edges of the grey image in a band around the candidate's
   outline, ``cv2.HoughLines``, and for each side of the quadrilateral the strongest
   line along it. (``method="contour"``: least-squares lines through the colour blob's
   outline instead, for comparison — ``tracker.bench.extrinsics`` measures both.)
3. *Sub-pixel sides*: Hough's lines are quantised (0.5 px, 0.5°), so each side is
   measured again, one profile per image row (or column, for a side nearer horizontal)
   across it: the edge's position on a row is the length of its inside part,
   ``Σ (v − outside) / (inside − outside)`` over the row's pixels — exact for
   area-sampled pixels and a straight edge, kept by a symmetric blur, and free of the
   pixel-phase bias of profiles interpolated along the normal (0.03 px, measured). The
   edge points are undistorted and a line is fitted to them where lines are straight
   (ideal pixels); a second pass follows that line back through the lens.
4. *Labels*: the intersections, in the winding a camera on the rectangle's front (+z)
   sees, labelled by the seed's rule: the rectangle's +x points right in the image and
   its +y up ("the upper point corresponds to P2 or P3, the rightest to P1 or P3"), so
   the camera must not be rolled by 45° or more about its axis relative to the base.

Pixels follow OpenCV (the top-left pixel's centre is (0, 0)); "ideal" pixels are
undistorted pixels through K (:mod:`tracker.camera`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.marks import BASE_MARK_BGR, BASE_RECTANGLE, front_orientation

METHODS = ("hough", "contour")
#: The rectangle's printed face looks along the base frame's +z (the camera is above it).
FRONT = np.array([0.0, 0.0, 1.0])
#: The smallest blob worth a look (px²) and the shortest side (px) that gives a pose.
MIN_AREA_PX = 120.0
MIN_SIDE_PX = 8.0
#: A blob pixel scores above this fraction of the mark colour's own chroma.
MASK_FRACTION = 0.4
#: At most this many candidate blobs (largest first) are measured per image.
MAX_CANDIDATES = 8
#: A side is accepted with its edge points this close to its line (RMS, ideal px).
MAX_FIT_RMS_PX = 0.5
#: A profile's half-length across its side: this fraction of the shortest side (3–10 px).
WINDOW_FRACTION = 0.2
#: Profiles keep this far (px) from the other sides, clear of the blurred corners.
CLEARANCE_PX = 2.0
#: Corners further than this from a view of the W × H rectangle are not it (see
#: :func:`shape_error`). Loose: far away a view is nearly affine, and a tilt then mimics
#: another aspect ratio — measured with 2 grey levels of noise and JPEG, the true
#: rectangle reaches 0.03 at 0.6 m and 0.09 at 1.5–2 m (640×480, f = 800 px), a 5 cm
#: square taken for it 0.3 or more at 0.6 m.
MAX_SHAPE_ERROR = 0.25
#: The plate must be this much lighter than the rectangle (grey levels), around a
#: candidate and on every profile.
MIN_CONTRAST = 12.0


@dataclass(frozen=True)
class Rectangle:
    """One rectangle found in an image.

    corners: (4, 2) pixels (with the lens's distortion, as in the image) of P0…P3.
    ideal: (4, 2) the same corners in ideal (undistorted) pixels.
    lines: (4, 3) the sides in ideal pixels, (a, b, c) with a u + b v + c = 0, a² + b² = 1,
        in the order P0P1, P1P3, P3P2, P2P0.
    coarse: (4, 3) the detector's lines before the sub-pixel pass, in image pixels, same
        form and order (Hough's, or the contour fit's).
    edge_points: four arrays (n_i, 2), the sub-pixel edge points of each side, pixels.
    fit_rms: RMS distance (ideal px) of the edge points from their lines.
    x_angle_deg: the rectangle's +x axis (P0→P1) in the image, degrees from image right,
        counter-clockwise as seen (y up); the labelling rule holds for |angle| < 45.
    shape_error: how far the corners are from a view of the rectangle (:func:`shape_error`).
    others: how many other blobs also passed (the one nearest the rectangle's shape, by
        :func:`shape_error`, was taken).
    """

    corners: F64
    ideal: F64
    lines: F64
    coarse: F64
    edge_points: tuple[F64, ...]
    fit_rms: float
    x_angle_deg: float
    shape_error: float
    others: int = 0


@dataclass(frozen=True)
class NotFound:
    """Why no rectangle was found (one line)."""

    reason: str


@dataclass(frozen=True)
class _Candidate:
    quad: F64  # (4, 2) convex outline of a colour blob, image px, cyclic order
    contour: NDArray[np.int32]  # (n, 1, 2) the blob's outline
    area: float


# ------------------------------------------------------------------------ geometry


def _line_through(p: F64, q: F64) -> F64:
    """(a, b, c), a² + b² = 1, of the line through points p and q (2,)."""
    d = q - p
    n = np.array([-d[1], d[0]]) / np.hypot(d[0], d[1])
    return np.array([n[0], n[1], -n @ p])


def _intersect(l1: F64, l2: F64) -> F64 | None:
    """The point (2,) where two lines (a, b, c) cross, or None if they are parallel."""
    h = np.cross(l1, l2)
    if abs(h[2]) < 1e-12 * max(1.0, abs(h[0]) + abs(h[1])):
        return None
    return h[:2] / h[2]


def corners_of(lines: F64) -> F64 | None:
    """Corners (4, 2): side i meets side i + 1 at corner i + 1 (corner 0 = sides 3, 0)."""
    out = []
    for i in range(4):
        p = _intersect(lines[i - 1], lines[i])
        if p is None:
            return None
        out.append(p)
    return np.array(out)


def _signed_area(quad: F64) -> float:
    x, y = quad[:, 0], quad[:, 1]
    return 0.5 * float(x @ np.roll(y, -1) - np.roll(x, -1) @ y)


def _is_convex(quad: F64) -> bool:
    d = np.roll(quad, -1, axis=0) - quad
    cross = d[:, 0] * np.roll(d[:, 1], -1) - d[:, 1] * np.roll(d[:, 0], -1)
    return bool(np.all(cross > 0) or np.all(cross < 0))


def fit_line(points: F64) -> tuple[F64, F64]:
    """Total-least-squares line (a, b, c) through points (n, 2), n ≥ 2, robust: points
    beyond 3.5 robust σ (at least 0.05 px) are dropped and the line refitted, twice.
    Returns the line and the mask (n,) of the points kept."""
    keep = np.ones(len(points), dtype=bool)
    line = np.zeros(3)
    for _ in range(3):
        p = points[keep]
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        n = vt[-1]
        line = np.array([n[0], n[1], -n @ c])
        r = np.abs(points @ line[:2] + line[2])
        sigma = 1.4826 * np.median(r[keep])
        new = r <= max(3.5 * sigma, 0.05)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    return line, keep


# ------------------------------------------------------------------------ stage 1


def _chroma_score(image: NDArray[np.uint8], color_bgr) -> tuple[NDArray[np.float32], float]:
    """The image's score (H, W) along the mark colour's chroma, and the colour's own."""
    c = np.asarray(color_bgr, dtype=np.float64)
    chroma = c - c.mean()
    norm = float(np.linalg.norm(chroma))
    if norm < 1e-6:
        raise ValueError(f"rectangle colour {list(color_bgr)} is grey: it has no chroma")
    d = (chroma / norm).astype(np.float32).reshape(1, 3)
    return cv2.transform(image, d), norm


def _quadrilateral(hull: NDArray[np.int32]) -> F64 | None:
    """The largest quadrilateral (4, 2) with corners on the hull, cyclic order, or None if
    the hull is no quadrilateral (the quadrilateral misses a fifth of its area, as for a
    disc or an ellipse; or it has a corner flatter than 160°).

    Largest: for a pair of corners i, j the other two are the hull points farthest from
    line ij on either side, so all pairs at once is one (n, n, n) array of cross
    products. (A polygon approximation cuts the corners of a thin, steeply seen
    rectangle whose outline JPEG has rounded.)"""
    P = cv2.approxPolyDP(hull, 0.5, True).reshape(-1, 2).astype(np.float64)
    if len(P) < 4:
        return None
    d = P[None, :, :] - P[:, None, :]  # d[i, j] = P_j − P_i
    cross = d[:, :, None, 0] * d[:, None, :, 1] - d[:, :, None, 1] * d[:, None, :, 0]
    hi, lo = cross.max(axis=2), cross.min(axis=2)
    i, j = np.unravel_index(np.argmax(hi - lo), hi.shape)
    a, b = int(np.argmax(cross[i, j])), int(np.argmin(cross[i, j]))
    quad = P[[i, a, j, b]]
    if abs(_signed_area(quad)) < 0.8 * cv2.contourArea(hull.astype(np.float32)):
        return None
    e = np.roll(quad, -1, axis=0) - quad
    cos = -(e * np.roll(e, 1, axis=0)).sum(axis=1) / (
        np.linalg.norm(e, axis=1) * np.linalg.norm(np.roll(e, 1, axis=0), axis=1) + 1e-12
    )
    if np.any(cos < math.cos(math.radians(160))):
        return None
    return quad


def _candidates(image: NDArray[np.uint8], color_bgr) -> list[_Candidate]:
    """Colour blobs whose hull is a convex quadrilateral, largest first."""
    score, own = _chroma_score(image, color_bgr)
    mask = (score > MASK_FRACTION * own).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        area = cv2.contourArea(c)
        if area < MIN_AREA_PX:
            continue
        hull = cv2.convexHull(c)
        hull_area = cv2.contourArea(hull)
        if hull_area <= 0 or area / hull_area < 0.85:
            continue
        quad = _quadrilateral(hull)
        if quad is None:
            continue
        sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
        if sides.min() < MIN_SIDE_PX or not _is_convex(quad):
            continue
        out.append(_refined(_Candidate(quad, c, area), sides.min()))
    out.sort(key=lambda k: -k.area)
    return out[:MAX_CANDIDATES]


# ------------------------------------------------------------------------ stage 2


def _band(shape: tuple[int, int], quad: F64, width: int) -> NDArray[np.uint8]:
    """A mask (H, W) of the pixels within ``width`` px of the quadrilateral's outline."""
    band = np.zeros(shape, np.uint8)
    pts = np.rint(quad).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(band, [pts], True, 255, 2 * width + 1)
    return band


def _contrast(grey: NDArray[np.float32], quad: F64, width: int) -> float:
    """Grey level outside the outline minus inside (the plate against the mark)."""
    inner = np.zeros(grey.shape, np.uint8)
    cv2.fillConvexPoly(inner, np.rint(quad).astype(np.int32), 1)
    outer = cv2.dilate(inner, np.ones((2 * width + 1, 2 * width + 1), np.uint8)) - inner
    inner = cv2.erode(inner, np.ones((2 * width + 1, 2 * width + 1), np.uint8))
    if not inner.any() or not outer.any():
        return 0.0
    return float(np.median(grey[outer > 0]) - np.median(grey[inner > 0]))


def _roi(grey: NDArray[np.float32], quad: F64, pad: int) -> tuple[NDArray[np.float32], F64, F64]:
    """The image around the quadrilateral, ``pad`` px wider; the quadrilateral in it, and
    the ROI's origin (x0, y0) in the image."""
    x0, y0 = np.maximum(np.floor(quad.min(axis=0)).astype(int) - pad, 0)
    x1, y1 = np.ceil(quad.max(axis=0)).astype(int) + pad
    origin = np.array([x0, y0], dtype=np.float64)
    return grey[y0 : y1 + 1, x0 : x1 + 1], quad - origin, origin


def _band_width(quad: F64) -> int:
    sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
    return int(max(3, round(0.12 * sides.min())))


def plate_contrast(grey: NDArray[np.float32], quad: F64) -> float:
    """Grey level (H, W) just outside a quadrilateral (4, 2), px, minus just inside: ink
    on paper is darker than the paper, so the printed rectangle scores > 0 on its plate
    (a light patch of the same hue in the clutter, < 0)."""
    width = _band_width(quad)
    roi, local, _ = _roi(grey, quad, 2 * width + 2)
    return _contrast(roi, local, width)


def _hough_lines(grey: NDArray[np.float32], cand: _Candidate, contrast: float) -> F64 | None:
    """The seed's lines (4, 3) for the candidate's sides: Canny edges in a band around its
    outline, ``cv2.HoughLines``, the strongest line along each side; None if a side has
    none. ``contrast``: the plate's over the rectangle (grey levels), for Canny's
    thresholds."""
    quad = cand.quad
    sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
    width = _band_width(quad)
    roi, local, (x0, y0) = _roi(grey, quad, 2 * width + 2)
    hi = max(10.0, 0.5 * contrast)
    smooth = cv2.GaussianBlur(np.clip(roi, 0, 255).astype(np.uint8), (0, 0), 1.0)
    edges = cv2.Canny(smooth, 0.5 * hi, hi, L2gradient=True)
    edges &= _band(roi.shape, local, width)
    votes = int(max(6, 0.4 * sides.min()))
    found = cv2.HoughLines(edges, 0.5, np.pi / 360, votes)
    if found is None:
        return None
    rho, theta = found[:, 0, 0].astype(np.float64), found[:, 0, 1].astype(np.float64)
    normals = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    out = []
    for i in range(4):
        a, b = local[i], local[(i + 1) % 4]
        side = _line_through(a, b)
        # Along the side: the normals parallel (either sign), the side's middle on the line.
        aligned = np.abs(normals @ side[:2]) > math.cos(math.radians(8.0))
        near = np.abs(normals @ ((a + b) / 2) - rho) <= width + 1.0
        hits = np.flatnonzero(aligned & near)  # HoughLines sorts by votes
        if hits.size == 0:
            return None
        k = hits[0]
        # Back to image pixels: x·n = ρ in the ROI is x·n = ρ + (x0, y0)·n in the image.
        n = normals[k]
        out.append(np.array([n[0], n[1], -(rho[k] + n @ [x0, y0])]))
    return np.array(out)


def _refined(cand: _Candidate, shortest: float) -> _Candidate:
    """The candidate with its corners where lines through its outline meet: the hull's
    own points are inside the true corners, by pixels where JPEG rounded them."""
    lines = _contour_lines(cand)
    quad = None if lines is None else corners_of(lines)
    if quad is None or not _is_convex(quad) or np.abs(quad - cand.quad).max() > 0.5 * shortest:
        return cand
    return _Candidate(quad, cand.contour, cand.area)


def _contour_lines(cand: _Candidate) -> F64 | None:
    """Least-squares lines (4, 3) through the blob outline's points nearest each side."""
    pts = cand.contour.reshape(-1, 2).astype(np.float64)
    quad = cand.quad
    dist = np.stack(
        [
            np.abs(pts @ ln[:2] + ln[2])
            for ln in (_line_through(quad[i], quad[(i + 1) % 4]) for i in range(4))
        ],
        axis=1,
    )
    nearest = dist.argmin(axis=1)
    # Not the points near a corner: they belong to both sides.
    corner_d = np.min(np.linalg.norm(pts[:, None] - quad[None], axis=2), axis=1)
    sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
    away = corner_d > 0.15 * sides.min()
    out = []
    for i in range(4):
        p = pts[(nearest == i) & away]
        if len(p) < 3:
            return None
        out.append(fit_line(p)[0])
    return np.array(out)


# ------------------------------------------------------------------------ stage 3


def _crossings(
    img: NDArray[np.float32], path: F64, inside_low: bool, half: float, inward: F64
) -> tuple[F64, F64]:  # fmt: skip
    """Edge points of a side that runs more along y than x, one per pixel row: (n, 2)
    (x, y) and their contrast (n,) (outside minus inside level).

    path: (M, 2) the side's predicted course (x, y), ~1 px steps; inside_low: the inside
    is at lower x. half: the profile's half-length along x (px). inward: (3, 3) the other
    sides' lines, positive inside: a profile's inner end must be inside all three and its
    middle inside the two adjacent ones (rows 0 and 2), each by :data:`CLEARANCE_PX`, so
    it crosses this side only (its outer half is outside this side, so outside the
    rectangle: only plate).

    The position on a row is ``∫ (v − outside) / (inside − outside) dx`` over the row's
    pixels, the length of the inside part: each pixel is the area average over its
    square, so the sum over a row is exact for a straight edge (and a symmetric blur
    keeps it), without the phase bias of interpolated samples.
    """
    H, W = img.shape
    path = path[np.argsort(path[:, 1])]
    rows = np.arange(math.ceil(path[0, 1]), math.floor(path[-1, 1]) + 1)
    rows = rows[(rows >= 0) & (rows < H)]
    n = math.ceil(half)
    if rows.size == 0:
        return np.empty((0, 2)), np.empty(0)
    xc = np.interp(rows, path[:, 1], path[:, 0])
    cols = np.rint(xc).astype(np.int64)[:, None] + np.arange(-n, n + 1)
    ok = (cols[:, 0] >= 0) & (cols[:, -1] < W)
    rows, cols = rows[ok], cols[ok]
    v = img[rows[:, None], cols].astype(np.float64)
    if not inside_low:
        v = v[:, ::-1]
    w = 3 if n >= 5 else 2
    inside, outside = v[:, :w].mean(axis=1), v[:, -w:].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        length = ((v - outside[:, None]) / (inside - outside)[:, None]).sum(axis=1)
    x = cols[:, 0] - 0.5 + length if inside_low else cols[:, -1] + 0.5 - length
    start = np.where(inside_low, cols[:, 0] - 0.5, cols[:, -1] + 0.5)
    y = rows.astype(np.float64)
    d_start = inward[:, 0, None] * start + inward[:, 1, None] * y + inward[:, 2, None]
    d_mid = inward[[0, 2], 0, None] * xc[ok] + inward[[0, 2], 1, None] * y + inward[[0, 2], 2, None]
    clear = np.all(d_start >= CLEARANCE_PX, axis=0) & np.all(d_mid >= CLEARANCE_PX, axis=0)
    return np.stack([x, y], axis=1)[clear], (outside - inside)[clear]


def _measure_side(
    grey: NDArray[np.float32], path: F64, k: int, quad: F64, r: float
) -> F64:  # fmt: skip
    """Sub-pixel edge points (n, 2), image px, of side k of ``quad`` (4, 2) (corners in
    image px, side k from corner k to k + 1) along its predicted course ``path`` (M, 2).
    Profiles run along the image axis nearer the side's normal, ±r px along the normal."""
    lines = np.array([_line_through(quad[i], quad[(i + 1) % 4]) for i in range(4)])
    centre = quad.mean(axis=0)
    lines *= np.sign(lines[:, :2] @ centre + lines[:, 2])[:, None]  # positive inside
    inward = lines[[(k - 1) % 4, (k + 2) % 4, (k + 1) % 4]]
    n = -lines[k, :2]  # outward
    across_x = abs(n[0]) >= abs(n[1])
    if across_x:
        pts, contrast = _crossings(grey, path, n[0] > 0, r / abs(n[0]), inward)
    else:  # the same on the transposed image, x and y swapped
        swapped = inward[:, [1, 0, 2]]
        pts, contrast = _crossings(grey.T, path[:, ::-1], n[1] > 0, r / abs(n[1]), swapped)
        pts = pts[:, ::-1]
    if len(pts) == 0:
        return pts
    med = np.median(contrast)
    ok = (
        np.all(np.isfinite(pts), axis=1)
        & (contrast >= MIN_CONTRAST)
        & (np.abs(contrast - med) < 0.5 * abs(med))
        & (np.abs(pts @ lines[k, :2] + lines[k, 2]) < r - 1.0)
    )
    return pts[ok]


def _path(camera: CameraModel, a: F64, b: F64, ideal: bool) -> F64:
    """(M, 2) image pixels along the side a → b, ~1 px apart: a straight segment in
    image pixels, or (``ideal``) a straight one in ideal pixels through the lens."""
    s = np.linspace(0.0, 1.0, max(2, int(np.hypot(*(b - a))) + 1))
    p = a + s[:, None] * (b - a)
    return to_image(camera, p) if ideal else p


def to_ideal(camera: CameraModel, px: F64) -> F64:
    """Image pixels (n, 2) → ideal (undistorted) pixels (n, 2)."""
    xn = camera.undistort(px)
    K = camera.K
    return np.stack([K[0, 0] * xn[:, 0] + K[0, 2], K[1, 1] * xn[:, 1] + K[1, 2]], axis=1)


def to_image(camera: CameraModel, ideal: F64) -> F64:
    """Ideal (undistorted) pixels (n, 2) → image pixels (n, 2), the lens applied."""
    K = camera.K
    xn = np.stack([(ideal[:, 0] - K[0, 2]) / K[0, 0], (ideal[:, 1] - K[1, 2]) / K[1, 1]], axis=1)
    return camera.normalized_to_pixels(xn)


def _subpixel(
    grey: NDArray[np.float32], camera: CameraModel, coarse: F64
) -> tuple[F64, tuple[F64, ...], float] | None:
    """Ideal-pixel lines (4, 3), the edge points (image px) of each side and the fit's
    RMS (ideal px), from the coarse lines (4, 3) in image pixels; None if a side fails.
    Two passes: along the coarse lines, then along the fitted ones through the lens."""
    quad = corners_of(coarse)
    if quad is None or not _is_convex(quad):
        return None
    img_quad, ideal = quad, False
    lines, points, rms = coarse, [], 0.0
    for _ in range(2):
        sides = np.linalg.norm(np.roll(img_quad, -1, axis=0) - img_quad, axis=1)
        r = float(np.clip(WINDOW_FRACTION * sides.min(), 3.0, 10.0))
        new_lines, points, sq, n = [], [], 0.0, 0
        for k in range(4):
            path = _path(camera, quad[k], quad[(k + 1) % 4], ideal)
            px = _measure_side(grey, path, k, img_quad, r)
            if len(px) < 4:
                return None
            line, keep = fit_line(to_ideal(camera, px))
            res = to_ideal(camera, px[keep]) @ line[:2] + line[2]
            sq, n = sq + float(res @ res), n + int(keep.sum())
            new_lines.append(line)
            points.append(px[keep])
        lines = np.array(new_lines)
        quad = corners_of(lines)
        if quad is None or not _is_convex(quad):
            return None
        img_quad, ideal = to_image(camera, quad), True
        rms = math.sqrt(sq / max(n, 1))
    return lines, tuple(points), rms


# ------------------------------------------------------------------------ stage 4


def label(quad: F64, rect: F64 = BASE_RECTANGLE) -> tuple[NDArray[np.intp], float]:
    """The seed's labelling of a convex quadrilateral's corners (4, 2) in image pixels (any
    cyclic order): indices ``idx`` (4,) with ``quad[idx[k]]`` the image of ``rect[k]``,
    and the angle (degrees, counter-clockwise as seen) of the rectangle's +x axis in the
    image.

    ``rect``: (4, 3) P0…P3 at (∓W/2, ∓H/2, 0) (:data:`tracker.marks.BASE_RECTANGLE`'s
    order). Of the four labellings in the winding a camera in front (+z) sees, the one
    whose +x points most to the right and +y most up in the image.
    """
    cyc = [0, 1, 3, 2]  # P0 → P1 → P3 → P2 goes round the rectangle
    want = front_orientation(rect[[0, 1, 2]], FRONT)
    order = np.arange(4) if np.sign(_signed_area(quad)) == np.sign(want) else np.arange(4)[::-1]
    sx = np.sign(rect[:, 0])
    sy = np.sign(rect[:, 1])
    best, best_score = None, -np.inf
    for k in range(4):
        idx = np.empty(4, dtype=np.intp)
        for j in range(4):
            idx[cyc[j]] = order[(j + k) % 4]
        p = quad[idx]
        score = float(sx @ p[:, 0] - sy @ p[:, 1])  # image y grows downwards
        if score > best_score:
            best, best_score = idx, score
    assert best is not None
    p = quad[best]
    x_dir = (p[1] - p[0]) + (p[3] - p[2])
    return best, math.degrees(math.atan2(-x_dir[1], x_dir[0]))


# ------------------------------------------------------------------------ the whole


def find(
    image: NDArray[np.uint8],
    camera: CameraModel,
    rect: F64 = BASE_RECTANGLE,
    color_bgr=BASE_MARK_BGR,
    method: str = "hough",
) -> Rectangle | NotFound:
    """The base rectangle in a BGR image (H, W, 3) uint8 taken by ``camera``.

    rect: (4, 3) its corners P0…P3 in the base frame (metres): their signs label the
    corners, their size is checked (:func:`shape_error`). color_bgr: the printed
    rectangle's colour (any brightness of it).
    method: "hough" (the seed's) or "contour" (lines through the colour blob's outline).
    Of several blobs that pass, the one nearest the rectangle's shape is taken (a larger
    quadrilateral of that colour in the clutter would win on edge strength).
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"rectangle.find: expected (H, W, 3) uint8, got {image.shape} {image.dtype}"
        )
    if method not in METHODS:
        raise ValueError(f"rectangle.find: method {method!r} (one of {', '.join(METHODS)})")
    cands = _candidates(image, color_bgr)
    if not cands:
        return NotFound("no quadrilateral blob of the rectangle's colour")
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    found: list[Rectangle] = []
    on_plate = misshapen = 0
    for cand in cands:
        contrast = plate_contrast(grey, cand.quad)
        if contrast < MIN_CONTRAST:
            continue
        on_plate += 1
        coarse = _hough_lines(grey, cand, contrast) if method == "hough" else _contour_lines(cand)
        sub = None if coarse is None else _subpixel(grey, camera, coarse)
        if sub is None or sub[2] > MAX_FIT_RMS_PX:
            continue
        r = _labelled(camera, rect, coarse, *sub)
        if r.shape_error > MAX_SHAPE_ERROR:
            misshapen += 1
            continue
        found.append(r)
    if not found:
        return NotFound(_why(method, rect, on_plate, misshapen))
    found.sort(key=lambda r: r.shape_error)
    return replace(found[0], others=len(found) - 1)


def _why(method: str, rect: F64, on_plate: int, misshapen: int) -> str:
    what = "Hough lines" if method == "hough" else "contour lines"
    if misshapen:
        w, h = 2 * np.abs(rect[:, :2]).max(axis=0)
        return (
            f"a quadrilateral with four {what}, but not the shape of a {w:g} × {h:g} m "
            "rectangle seen by this camera (check --rect and the intrinsics)"
        )
    if on_plate:
        return f"blobs of the rectangle's colour, none with four {what} along its sides"
    return "blobs of the rectangle's colour, none darker than a plate around it"


def shape_error(ideal: F64, rect: F64, camera: CameraModel) -> float:
    """How far labelled corners (4, 2), ideal px, are from the image of ``rect`` (4, 3)
    (z = 0) through ``camera``'s K: the homography H from the rectangle's plane to
    normalised coordinates of a true view is [r1 r2 t] up to scale, so its first two
    columns are orthogonal and of equal length. Returns the larger of |cos| between them
    and the relative difference of their lengths (0 for an exact view)."""
    K = camera.K
    xn = (ideal - K[:2, 2]) / [K[0, 0], K[1, 1]]
    # The homography of four points exactly (h33 = 1): eight linear equations.
    A, b = [], []
    for (x, y), (u, v) in zip(rect[:, :2], xn, strict=True):
        A += [[x, y, 1, 0, 0, 0, -u * x, -u * y], [0, 0, 0, x, y, 1, -v * x, -v * y]]
        b += [u, v]
    try:
        H = np.append(np.linalg.solve(np.array(A), np.array(b)), 1.0).reshape(3, 3)
    except np.linalg.LinAlgError:
        return math.inf
    h1, h2 = H[:, 0], H[:, 1]
    n1, n2 = np.linalg.norm(h1), np.linalg.norm(h2)
    return float(max(abs(h1 @ h2) / (n1 * n2), abs(n1 / n2 - 1.0)))


def _labelled(
    camera: CameraModel, rect: F64, coarse: F64, lines: F64, points: tuple[F64, ...], rms: float
) -> Rectangle:
    """The found sides (in the quadrilateral's cyclic order) with the seed's labels."""
    ideal = corners_of(lines)
    assert ideal is not None  # _subpixel checked
    idx, angle = label(ideal, rect)

    # Line i runs from cyclic corner i to i + 1: the side between two labelled corners.
    def side(a: int, b: int) -> int:
        i, j = int(idx[a]), int(idx[b])
        return i if (i + 1) % 4 == j else j

    order = [side(0, 1), side(1, 3), side(3, 2), side(2, 0)]
    return Rectangle(
        corners=to_image(camera, ideal[idx]),
        ideal=ideal[idx],
        lines=lines[order],
        coarse=coarse[order],
        edge_points=tuple(points[k] for k in order),
        fit_rms=rms,
        x_angle_deg=angle,
        shape_error=shape_error(ideal[idx], rect, camera),
    )

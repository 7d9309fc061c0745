"""Acquisition without a track: candidate blobs, and three lines to ±½ px for each.

Seed 001 §4 finds the tool triangle by walking columns from a pixel inside the mark,
taking the upper and lower boundary of the mark on each column (table 1), splitting the
two boundary chains into left/right lines and fusing the pair with the most similar
slopes (table 2); the three lines intersect in the vertices. Here a coarse mask (the
score above a fraction of the mark's, at 1/acquire_scale resolution) finds candidate
blobs; each is scanned at full resolution along columns *and* rows (table 1 on both
axes, so a vertical or horizontal edge is always seen by one of them); each axis's two
chains are split at their best breakpoint and the more collinear pair fused (table 2);
the axis whose split is cleanest wins. The subpixel edge pass starts from there.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker import jit
from tracker._types import F64
from tracker.detect.config import DetectorConfig
from tracker.detect.lines import (
    Line,
    central_moments,
    covariance,
    point_moments,
    signed_area,
    tls_line,
    tls_mean_square,
    vertices_from_lines,
)
from tracker.detect.score import MarkScore

Box = tuple[int, int, int, int]

#: Area of an equilateral triangle per side² (√3/4, rounded as tuned).
_EQUILATERAL_AREA = 0.43
#: A coarse blob has at least this fraction of an equilateral min_side_px triangle's area.
_MIN_BLOB_AREA_FRACTION = 0.5
#: ... and spans at least this many coarse pixels each way.
_MIN_BLOB_SPAN = 2
#: Full-resolution crop margin beyond a blob's coarse box, px on top of one coarse pixel:
#: the mark's boundary lies inside the crop.
_CROP_MARGIN_PX = 2
#: A column (row) of the blob shorter than this fraction of min_side_px is near a vertex,
#: too short to trust its ends (the seed's MIN_LEN).
_MIN_RUN_OF_SIDE = 0.25
#: The scanned triangle's area is at least this × min_side_px² (an equilateral one has
#: 0.43; foreshortening thins it).
_MIN_AREA_OF_SIDE2 = 0.25
#: Fewest points on each side of a chain's breakpoint, and so 2× fewest on a chain.
_MIN_PART = 3
#: The mark's boundary lies half a pixel beyond the centre of its last pixel.
_HALF_PX = 0.5


def mark_mask(img: NDArray, score: MarkScore, config: DetectorConfig) -> NDArray[np.uint8]:
    """Mark pixels (1) of an (h, w, 3) BGR or (h, w) grey uint8 image, (h, w) of 0/1.

    Colour: chroma ratio above mask_fraction of the mark's, so free of illumination gain.
    Grey: Otsu's threshold, the dark or bright side by grey_polarity.
    """
    if config.mode == "color":
        w = score.direction - config.mask_fraction * score.mark_ratio
        s = cv2.transform(img.astype(np.float32), w.astype(np.float32).reshape(1, 3))
        return (s > 0).astype(np.uint8)
    _, m = cv2.threshold(img, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return (1 - m).astype(np.uint8) if config.grey_polarity == "dark" else m


def shrink(img: NDArray, s: int) -> NDArray:
    """The image (H, W[, C]) uint8 averaged over s × s blocks, (H // s, W // s[, C]).

    Halved while s is even: OpenCV's area resize by 2 is vectorised and by other factors
    not (measured: 4× in two halvings 0.20 ms against 0.69 ms at once, 640×480 BGR). The
    rounding to uint8 between the steps moves a level by at most 1."""
    while s % 2 == 0 and s > 1:
        h, w = img.shape[:2]
        img = cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        s //= 2
    if s > 1:
        h, w = img.shape[:2]
        img = cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)
    return img


def candidate_boxes(img: NDArray, score: MarkScore, config: DetectorConfig) -> list[Box]:
    """Bounding boxes (x0, y0, x1, y1), full-resolution px, of the coarse mask's blobs
    that may be the mark, largest first, at most max_candidates."""
    s = config.acquire_scale
    small = shrink(img, s)
    mask = mark_mask(small, score, config)
    n, _, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    min_area = _MIN_BLOB_AREA_FRACTION * (config.min_side_px / s) ** 2 * _EQUILATERAL_AREA
    candidates = []
    for k in range(1, n):
        x, y, w, h, area = st[k]
        if area < min_area or w < _MIN_BLOB_SPAN or h < _MIN_BLOB_SPAN:
            continue
        if x == 0 or y == 0 or x + w >= small.shape[1] or y + h >= small.shape[0]:
            continue  # touches the border: partly outside
        fill = area / float(w * h)
        if fill < config.min_blob_fill or fill > config.max_blob_fill:
            continue  # not a triangle (see DetectorConfig.min_blob_fill)
        candidates.append((area, (x * s, y * s, (x + w) * s, (y + h) * s)))
    candidates.sort(key=lambda c: -c[0])
    return [box for _, box in candidates[: config.max_candidates]]


def scan_triangle(img: NDArray, box: Box, score: MarkScore, config: DetectorConfig) -> F64 | None:
    """Tables 1 and 2 on the full-resolution mask in ``box``: the triangle's vertices
    (3, 2), image px, to about ±½ px; None if the blob is not a clean triangle."""
    H, W = img.shape[:2]
    pad = config.acquire_scale + _CROP_MARGIN_PX
    x0, y0 = max(0, box[0] - pad), max(0, box[1] - pad)
    x1, y1 = min(W, box[2] + pad), min(H, box[3] + pad)
    mask = mark_mask(img[y0:y1, x0:x1], score, config)
    # Keep the largest blob only (the candidate), as the seed's walk from one pixel does.
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    blob = lab == 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
    best = None
    min_len = float(config.min_side_px * _MIN_RUN_OF_SIDE)
    for transpose in (False, True):
        res = _chains(blob, transpose, min_len)
        if res is None:
            continue
        lines, quality = res
        if best is None or quality > best[1]:
            best = (lines, quality, transpose)
    if best is None:
        return None
    lines, _, transpose = best
    if transpose:  # swap back x and y: a x + b y + c → b x + a y + c (in m's frame)
        lines = lines[:, [1, 0, 2]]
    v = vertices_from_lines(lines.tolist())
    if v is None:
        return None
    v = np.array(v) + np.array([x0, y0], dtype=np.float64)
    if abs(signed_area(v)) < _MIN_AREA_OF_SIDE2 * config.min_side_px**2:
        return None
    return v


def _chains(blob: NDArray[np.bool_], transpose: bool, min_len: float) -> tuple[F64, float] | None:
    """:func:`chains_to_lines` of the blob (h, w) C-contiguous, or of its transpose; by
    the kernel when :func:`tracker.jit.enabled` (the same lines to the last bit)."""
    if not jit.enabled():
        return chains_to_lines(blob.T if transpose else blob, min_len)
    from tracker.detect import edges_jit  # numba's import is paid only when used

    lines = np.empty((3, 3))
    quality = edges_jit.chains_to_lines(blob, transpose, min_len, lines)
    return None if math.isnan(quality) else (lines, quality)


def chains_to_lines(m: NDArray[np.bool_], min_len: float) -> tuple[F64, float] | None:
    """Seed tables 1–2 on a mask (h, w): per column the upper and lower boundary (U, D),
    each chain split at its best breakpoint, the more collinear chain fused. Returns three
    lines (3, 3) in the mask's frame (x = column, y = row, px) and a quality (rad: how much
    straighter the fused chain is than the split one)."""
    cols = np.nonzero(m.any(axis=0))[0]
    if cols.size < 2 * _MIN_PART:
        return None
    sub = m[:, cols]
    top = np.argmax(sub, axis=0)
    bottom = sub.shape[0] - 1 - np.argmax(sub[::-1], axis=0)
    run = bottom - top + 1
    ok = run >= min_len
    if ok.sum() < 2 * _MIN_PART:
        return None
    x = cols[ok].astype(np.float64)
    U = top[ok] - _HALF_PX  # boundary between the last outside and first inside pixel
    D = bottom[ok] + _HALF_PX
    splits = []
    for chain in (U, D):
        split = best_split(x, chain)
        if split is None:
            return None
        splits.append(split)
    # Table 2, steps 5–6: fuse the chain whose two halves have the most similar slopes.
    angles = []
    for la, lb, _ in splits:
        cosang = abs(la[0] * lb[0] + la[1] * lb[1])
        angles.append(math.acos(min(1.0, cosang)))
    fuse = int(np.argmin(angles))
    other = 1 - fuse
    lines = [splits[fuse][2], splits[other][0], splits[other][1]]
    return np.array(lines), angles[other] - angles[fuse]


def best_split(x: F64, y: F64) -> tuple[Line, Line, Line] | None:
    """Split a chain of points (x, y) (N,), ordered along x, at the breakpoint k that
    minimises the summed squared TLS residuals of [:k] and [k:]. Returns the TLS lines
    of the two parts and of the whole chain; None for fewer than 6 points."""
    n = x.size
    if n < 2 * _MIN_PART:
        return None
    # Prefix moments: the moments of [lo:hi] are cum[:, hi] − cum[:, lo].
    cum = np.zeros((6, n + 1))
    np.cumsum(point_moments(x, y), axis=1, out=cum[:, 1:])
    ks = np.arange(_MIN_PART, n - _MIN_PART + 1)
    left = cum[:, ks]
    right = cum[:, n:] - left
    cost = left[0] * tls_mean_square(*covariance(*left)[2:]) + right[0] * tls_mean_square(
        *covariance(*right)[2:]
    )
    k = int(ks[np.argmin(cost)])
    # The lines from the points themselves: central moments do not cancel, and the
    # edge pass's first windows (rounded positions) follow these lines to the last bit.
    head, tail, whole = ((x[:k], y[:k]), (x[k:], y[k:]), (x, y))
    return (
        tls_line(*central_moments(*head)),
        tls_line(*central_moments(*tail)),
        tls_line(*central_moments(*whole)),
    )

"""The tracked edge pass compiled (numba, :mod:`tracker.jit`): TriangleDetector's edge
passes, the lines' intersection, the settle test, the corner check and the acceptance
tests with the score in one call.

The same steps as :meth:`TriangleDetector._passes <tracker.detect.detector.TriangleDetector>`
with :func:`tracker.detect.edges.fit_edges` and :func:`~tracker.detect.edges.corners_ok`
— the NumPy path stays the reference — in loops over plain scalars and arrays allocated
once per pass: no NumPy call per step, no small array per edge or pixel. The plain-float
set-up both paths share (the scan plan, the line and vertex algebra, the settle test, the
lens, the edge projection, the vertex covariance) is the same Python function, compiled
here as it is. The rest follows the NumPy path's arithmetic in its order, so the two
agree to the last bit in practice, not merely to a tolerance:

- colour scores are float32, as ``cv2.transform`` makes them, evaluated in the order its
  x86 build does (two fused multiply-adds; within one float32 ulp of it elsewhere), and
  so are the level means, the contrast and the level derived from them;
- sums are NumPy's pairwise summation (a reduction over an axis sums 8 partial sums;
  ``np.add.reduceat`` starts from a segment's first element).

Where CPython and numba round differently the results differ in the last bit: numba
evaluates ``x ** 0.5`` as sqrt and ``x ** 2`` as x·x where CPython calls pow(), and its
hypot is the C library's (CPython's own differs by an ulp for ~0.5 % of arguments). That
leaves the RMS residuals and so the vertex covariance within ~1e-9 relative; the pixels
read, the crossings and the vertices are the same unless a value lands within an ulp of
a rounding boundary.

Inputs are normalised before the kernels, so each compiles once: the image as
(H·W, channels) uint8 C-contiguous and read-only (one channel in grey mode, three in
colour), float64 arrays, int64 sizes. Pixels and lines are image px; edge points and
fitted lines ideal px when there is a lens map (the NumPy path's units).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from tracker import camera as _camera
from tracker import jit
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.detect import edges as _edges
from tracker.detect import lines as _lines
from tracker.detect import score as _score
from tracker.detect.acquire import _HALF_PX as _ACQ_HALF_PX
from tracker.detect.acquire import _MIN_PART as _ACQ_MIN_PART
from tracker.detect.config import DetectorConfig
from tracker.detect.edges import (
    _CORNER_STEP,
    _LEVEL_DITHER,
    _LEVEL_SAMPLES,
    _LEVEL_T,
    _MARK_DEPTH_OF_INRADIUS,
    _MAX_CORNER_DEPTH,
    _MIN_EDGE_POINTS,
    _MIN_SIN_HALF,
    _RAMP_10_90,
    _SATURATED,
    _SLOPE_SIGNIFICANCE,
    EdgeFit,
    EdgeScan,
    Refined,
)
from tracker.detect.lines import Line, Point
from tracker.detect.reasons import Reason
from tracker.detect.score import MarkScore

# The plain-float helpers both paths use, compiled as they are.
_covariance = jit.kernel(_lines.covariance)
_tls_line = jit.kernel(_lines.tls_line)
_tls_mean_square = jit.kernel(_lines.tls_mean_square)
_edge_projection = jit.kernel(_score.edge_projection)
_plan_edge = jit.kernel(_edges._plan_edge)
_settled_px = jit.kernel(_edges._settled_px)
_vertex_covariance = jit.kernel(_edges._vertex_covariance)
_lines_from_vertices = jit.kernel(_lines.lines_from_vertices)
_vertices_from_lines = jit.kernel(_lines.vertices_from_lines)
_distort_point = jit.kernel(_camera.distort_point)

_T = np.ascontiguousarray(_LEVEL_T[0])  # (21,) where the level samples sit along an edge
_DITHER = np.ascontiguousarray(_LEVEL_DITHER)
_N = _LEVEL_SAMPLES
_INV_N = 1.0 / _LEVEL_SAMPLES
_SIGNIFICANCE2 = _SLOPE_SIGNIFICANCE**2
#: numpy's pairwise summation: blocks up to this many are summed in 8 partial sums.
_PW_BLOCK = 128

# Status of a pass (out[...] is filled only for _OK), and of the acceptance tests.
_OK, _OUTSIDE, _EDGE_MISSING, _TOO_SMALL, _SHAPE, _OCCLUDED = range(6)
_BLURRED, _EDGE_FIT, _CONTRAST = 6, 7, 8
_REASONS = {
    _OUTSIDE: Reason.OUTSIDE,
    _EDGE_MISSING: Reason.EDGE_MISSING,
    _TOO_SMALL: Reason.TOO_SMALL,
    _SHAPE: Reason.SHAPE,
    _OCCLUDED: Reason.OCCLUDED,
    _BLURRED: Reason.BLURRED,
    _EDGE_FIT: Reason.EDGE_FIT,
    _CONTRAST: Reason.CONTRAST,
}

# Rows of a pass's output (_ROWS, 3), one column per edge.
_R_N, _R_RMS, _R_WIDTH, _R_COVERAGE, _R_CONTRAST, _R_LEVEL, _R_PLATE = range(7)
_R_CX, _R_CY, _R_SPREAD, _R_SATURATED, _R_LEVEL_SD, _R_TILT_SD = range(7, 13)
_R_LINE = 13  # rows 13–15: the fitted lines' a, b, c
_R_DIRECTION = 16  # the colour projection (B, G, R)
_ROWS = 17

# Columns of the plan (3, _PLAN): EdgeScan's fields, in order.
_PLAN = len(EdgeScan._fields)
# The triangle's geometry (_GEO,): the vertices x0 y0 x1 y1 x2 y2, the lines' a b c (3 × 3),
# the side lengths (3), the mark's and the plate's level depth.
_G_LINES, _G_SIDES, _G_DEPTH, _GEO = 6, 15, 18, 20
# The pass's fixed inputs (_CONSTS,), per score and config.
_C_COLOR, _C_GREY_GAIN, _C_DIRECTION, _C_FALLBACK, _C_INVARIANCE = 0, 1, 2, 5, 8
_C_MIN_HITS, _C_OUTLIER_RMS, _C_OUTLIER_PX, _C_CLEARANCE, _CONSTS = 9, 10, 11, 12, 13


@jit.kernel
def _f32(x: float) -> float:
    """x rounded to float32, kept a float64 (a float32 would change the arithmetic of
    what follows, in numba and in NumPy's scalar rules alike)."""
    return np.float64(np.float32(x))


@jit.kernel
def _bgr_score(b: float, g: float, r: float, m0: float, m1: float, m2: float) -> float:
    """cv2.transform's float32 score of one BGR pixel along (m0, m1, m2) (float32
    values): fma(m2, r, fma(m0, b, m1·g)), each step exact in float64, then rounded."""
    return _f32(m2 * r + _f32(m0 * b + _f32(m1 * g)))


@jit.kernel
def _pairwise_block(a: F64, start: int, n: int, as_f32: bool) -> float:
    """numpy's pairwise sum of a block a[start : start + n], n ≤ _PW_BLOCK."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res = res + a[i]
            if as_f32:
                res = _f32(res)
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = start + 8
    end = start + n - n % 8
    while i < end:
        r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
        r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
        if as_f32:
            r0, r1, r2, r3 = _f32(r0), _f32(r1), _f32(r2), _f32(r3)
            r4, r5, r6, r7 = _f32(r4), _f32(r5), _f32(r6), _f32(r7)
        i += 8
    if as_f32:
        res = _f32(_f32(_f32(r0 + r1) + _f32(r2 + r3)) + _f32(_f32(r4 + r5) + _f32(r6 + r7)))
    else:
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < start + n:
        res = res + a[i]
        if as_f32:
            res = _f32(res)
        i += 1
    return res


@jit.kernel
def _pairwise(a: F64, start: int, n: int, as_f32: bool) -> float:
    """numpy's pairwise sum of a[start : start + n] (float32 arithmetic if as_f32).

    NumPy halves a longer run (the first half a multiple of 8) down to blocks of at most
    _PW_BLOCK and adds the halves' sums; this walks the same tree with a stack, in the
    same order. Not recursive: numba's cache cannot load a kernel that calls a recursive
    one compiled for it (measured: a segfault at the second run)."""
    if n <= _PW_BLOCK:
        return _pairwise_block(a, start, n, as_f32)
    lo, size, half = np.empty(64, np.int64), np.empty(64, np.int64), np.empty(64, np.int64)
    left, right_next = np.empty(64), np.empty(64, np.bool_)
    top, s, m = -1, start, n
    while True:
        while m > _PW_BLOCK:  # down the left halves
            h = m // 2
            h -= h % 8
            top += 1
            lo[top], size[top], half[top], right_next[top] = s, m, h, True
            m = h
        v = _pairwise_block(a, s, m, as_f32)
        while top >= 0:  # up, adding each right half's sum to its left's
            if right_next[top]:
                left[top], right_next[top] = v, False
                s, m = lo[top] + half[top], size[top] - half[top]
                break
            v = left[top] + v
            if as_f32:
                v = _f32(v)
            top -= 1
        if top < 0:
            return v


@jit.kernel
def _segment_sum(a: F64, start: int, n: int) -> float:
    """np.add.reduceat's sum of a segment (n ≥ 1): its first element plus the pairwise
    sum of the rest."""
    return a[start] + _pairwise(a, start + 1, n - 1, False)


@jit.kernel
def _level_pixels(geo: F64, plan: F64, W: int, H: int, level_idx: NDArray[np.int64]) -> bool:
    """edges._level_pixels into level_idx (126,), (edge, side, sample) order; False if
    one is outside the image. geo and plan: as :func:`_edge_pass` takes them."""
    mark_depth, plate_offset = geo[_G_DEPTH], geo[_G_DEPTH + 1]
    mark_dither = mark_depth / plate_offset if mark_depth < plate_offset else 1.0
    for e in range(3):
        p, q = (e + 1) % 3, (e + 2) % 3
        bx, by = geo[2 * p], geo[2 * p + 1]
        dx, dy = geo[2 * q] - bx, geo[2 * q + 1] - by
        nx, ny = plan[e, 3], plan[e, 4]
        for side in range(2):
            for s in range(_N):
                if side == 0:
                    off = mark_depth + mark_dither * _DITHER[s]
                else:
                    off = -plate_offset + -1.0 * _DITHER[s]
                x = np.rint(bx + dx * _T[s] + nx * off)
                y = np.rint(by + dy * _T[s] + ny * off)
                if not (0.0 <= x < W and 0.0 <= y < H):
                    return False
                level_idx[(e * 2 + side) * _N + s] = int(y) * W + int(x)
    return True


@jit.kernel
def _scan_pixels(
    plan: F64,
    W: int,
    H: int,
    w: int,
    index: NDArray[np.int64],
    pos0: F64,
    kk: F64,
    line_edge: NDArray[np.int64],
) -> bool:
    """The scan lines of all three edges, one row per line: the flat pixel indices
    (n, 2w + 1) of its window, the window's first position along the line (n,), the
    line's own coordinate (n,: its column x or row y) and edge (n,). False if a pixel
    is not in the image (NumPy's take would raise)."""
    K = 2 * w + 1
    o = 0
    for e in range(3):
        columns = plan[e, 0] > 0.5
        a, b, c = plan[e, 3], plan[e, 4], plan[e, 5]
        A, B = (a, b) if columns else (b, a)
        s_pos, s_k = (W, 1) if columns else (1, W)
        for li in range(int(plan[e, 2])):
            k = plan[e, 1] + li
            start = np.rint(-(A * k + c) / B) - w
            kk[o] = k
            pos0[o] = start
            line_edge[o] = e
            for j in range(K):
                flat = int(start + j) * s_pos + int(k) * s_k
                if not 0 <= flat < H * W:
                    return False
                index[o, j] = flat
            o += 1
    return True


@jit.kernel
def _colour_scores(
    pix: NDArray[np.uint8],
    level_idx: NDArray[np.int64],
    index: NDArray[np.int64],
    consts: F64,
    metric: F64,
    samples: F64,
    raw: F64,
    plate: F64,
    saturated: F64,
    out: F64,
) -> bool:
    """Colour: the level samples' mean colours (the plate's brightness beside each edge
    (3,), whether a channel clips (3,)), the projection from them (into out), and the
    float32 scores of the level samples (126,) and of the windows (n, K). False if the
    mark's colour does not show beside every edge."""
    mean = np.zeros((3, 2, 3))
    for e in range(3):
        for side in range(2):
            for s in range(_N):
                i = level_idx[(e * 2 + side) * _N + s]
                for ch in range(3):
                    mean[e, side, ch] += pix[i, ch]
    for e in range(3):
        worst = 0.0
        for side in range(2):
            for ch in range(3):
                mean[e, side, ch] *= _INV_N
                worst = max(worst, mean[e, side, ch])
        # its chroma above the plate's
        along = 0.0
        for ch in range(3):
            along += (mean[e, 0, ch] - mean[e, 1, ch]) * consts[_C_DIRECTION + ch]
        if along <= 0.0:
            return False
        plate[e] = mean[e, 1, 0] + mean[e, 1, 1] + mean[e, 1, 2]
        saturated[e] = 1.0 if worst >= _SATURATED else 0.0
    third = 1.0 / 3.0  # the whole triangle's mark and plate
    mb = (mean[0, 0, 0] + mean[1, 0, 0] + mean[2, 0, 0]) * third
    mg = (mean[0, 0, 1] + mean[1, 0, 1] + mean[2, 0, 1]) * third
    mr = (mean[0, 0, 2] + mean[1, 0, 2] + mean[2, 0, 2]) * third
    pb = (mean[0, 1, 0] + mean[1, 1, 0] + mean[2, 1, 0]) * third
    pg = (mean[0, 1, 1] + mean[1, 1, 1] + mean[2, 1, 1]) * third
    pr = (mean[0, 1, 2] + mean[1, 1, 2] + mean[2, 1, 2]) * third
    ok, m0, m1, m2 = _edge_projection(metric, consts[_C_INVARIANCE], mb, mg, mr, pb, pg, pr)
    if ok:
        m0, m1, m2 = _f32(m0), _f32(m1), _f32(m2)
    else:
        m0, m1, m2 = consts[_C_FALLBACK], consts[_C_FALLBACK + 1], consts[_C_FALLBACK + 2]
    out[_R_DIRECTION, 0], out[_R_DIRECTION, 1], out[_R_DIRECTION, 2] = m0, m1, m2
    for i in range(level_idx.shape[0]):
        k = level_idx[i]
        samples[i] = _bgr_score(pix[k, 0], pix[k, 1], pix[k, 2], m0, m1, m2)
    for li in range(index.shape[0]):
        for j in range(index.shape[1]):
            k = index[li, j]
            raw[li, j] = _bgr_score(pix[k, 0], pix[k, 1], pix[k, 2], m0, m1, m2)
    return True


@jit.kernel
def _grey_scores(
    pix: NDArray[np.uint8],
    level_idx: NDArray[np.int64],
    index: NDArray[np.int64],
    gain: float,
    samples: F64,
    raw: F64,
    plate: F64,
    saturated: F64,
) -> None:
    """Grey: :func:`_colour_scores` for one channel, scores the pixels times gain."""
    for e in range(3):
        mark, bright = 0.0, 0.0
        for s in range(_N):
            mark += pix[level_idx[e * 2 * _N + s], 0]
            bright += pix[level_idx[(e * 2 + 1) * _N + s], 0]
        mark, bright = mark / _N, bright / _N
        plate[e] = bright
        saturated[e] = 1.0 if max(mark, bright) >= _SATURATED else 0.0
    for i in range(level_idx.shape[0]):
        samples[i] = pix[level_idx[i], 0] * gain
    for li in range(index.shape[0]):
        for j in range(index.shape[1]):
            raw[li, j] = pix[index[li, j], 0] * gain


@jit.kernel
def _levels(
    samples: F64,
    color: bool,
    squares: F64,
    lv_side: F64,
    sq_side: F64,
    contrast: F64,
    level: F64,
) -> bool:
    """Each side's mean score beside each edge (3, 2) and the sum of its squares (3, 2)
    (squares: (126,) scratch), then the contrast (3,) and the crossing level (3,);
    False if the mark does not score above its plate beside every edge."""
    for i in range(samples.shape[0]):
        sq = samples[i] * samples[i]
        squares[i] = _f32(sq) if color else sq  # float32 squares, summed in float64
    inv_n = _f32(_INV_N) if color else _INV_N  # NumPy multiplies float32 by float32
    for e in range(3):
        for side in range(2):
            start = (e * 2 + side) * _N
            m = _pairwise(samples, start, _N, color) * inv_n
            lv_side[e, side] = _f32(m) if color else m
            sq_side[e, side] = _pairwise(squares, start, _N, False)
        mark, bg = lv_side[e, 0], lv_side[e, 1]
        if color:
            contrast[e] = _f32(mark - bg)
            level[e] = 0.5 * _f32(mark + bg)
        else:
            contrast[e] = mark - bg
            level[e] = 0.5 * (mark + bg)
    return contrast[0] > 0.0 and contrast[1] > 0.0 and contrast[2] > 0.0


@jit.kernel
def _gains(
    raw: F64,
    kk: F64,
    line_edge: NDArray[np.int64],
    plan: F64,
    level: F64,
    contrast: F64,
    color: bool,
    terms: F64,
    gains: F64,
    gain_sd: F64,
) -> None:
    """The level's change along each edge (3,) per px of scan-line coordinate, and its
    standard deviation (3,), from the windows' two ends (edges.fit_edges); terms:
    (5, n) scratch."""
    n, K = raw.shape
    q_max = 0.0
    for e in range(3):
        q = level[e] / contrast[e]
        q_max = max(q_max, q * q)
    by_difference = 4.0 * q_max < 1.0
    for li in range(n):
        e = line_edge[li]
        kc = kk[li] - plan[e, 8]
        if by_difference:
            d = raw[li, K - 1] - raw[li, 0]
            ends = (_f32(d) if color else d) * plan[e, 6]  # mark − plate
            ends2 = ends * ends
        else:
            s2 = raw[li, 0] + raw[li, K - 1]
            ends = _f32(0.5 * _f32(s2)) if color else 0.5 * s2
            ends2 = _f32(ends * ends) if color else ends * ends  # a float32 array's square
        terms[0, li], terms[1, li], terms[2, li] = kc, kc * kc, ends
        terms[3, li], terms[4, li] = kc * ends, ends2
    o = 0
    for e in range(3):
        m = int(plan[e, 2])
        f = level[e] / contrast[e] if by_difference else 1.0
        sk = _segment_sum(terms[0], o, m)
        skk = _segment_sum(terms[1], o, m)
        se = _segment_sum(terms[2], o, m)
        ske = _segment_sum(terms[3], o, m)
        see = _segment_sum(terms[4], o, m)
        o += m
        sxx, sxy, syy = skk - sk * sk / m, ske - sk * se / m, see - se * se / m
        g = sxy / sxx if sxx > 0 else 0.0
        # Only a slope well above its own noise: a fitted slope of noise tilts the line.
        var_g = max(syy - g * sxy, 0.0) / ((m - 2) * sxx) if sxx > 0 else math.inf
        taken = g * g > _SIGNIFICANCE2 * var_g
        gains[e] = f * g if taken else 0.0
        gain_sd[e] = abs(f) * math.sqrt(var_g) if taken else 0.0


@jit.kernel
def _crossings(
    raw: F64,
    index: NDArray[np.int64],
    pos0: F64,
    kk: F64,
    line_edge: NDArray[np.int64],
    plan: F64,
    level: F64,
    gains: F64,
    W: int,
    ideal_map: F64,
    pts: F64,
    pt_edge: NDArray[np.int64],
) -> int:
    """Each scan line's edge point, where it first crosses from outside (d < 0) to
    inside (d ≥ 0) the level that follows the light along its edge, by the pair sums'
    crossing (edges._pair_sum_crossing); into pts (4, n) rows x, y, the score's slope
    across the edge, the point's shift per unit of level, and pt_edge (n,). The count
    of points, or −1 if the lens map has no next pixel."""
    n, K = raw.shape
    lens = ideal_map.shape[0] > 0
    d = np.empty(K)
    hits = 0
    for li in range(n):
        e = line_edge[li]
        sign = plan[e, 6]
        line_level = level[e] * sign + (gains[e] * (kk[li] - plan[e, 8])) * sign
        j = -1
        for t in range(K):
            d[t] = raw[li, t] * sign - line_level
            if j < 0 and t > 0 and d[t - 1] < 0 and d[t] >= 0:
                j = t - 1
        if j < 0:
            continue
        d0, d1 = d[j], d[j + 1]
        mid = d0 + d1  # the sum at j + ½
        ok = K >= 5 and 1 <= j <= K - 3  # all four samples on the scan line
        if ok:
            step = d1 - d[j - 1] if mid >= 0.0 else d[j + 2] - d0
            ok = step > abs(mid)  # the level is between the two sums
        if ok:
            frac, shift = 0.5 - mid / step, 2.0 / step
        else:
            frac, shift = d0 / (d0 - d1), 1.0 / (d1 - d0)
        columns = plan[e, 0] > 0.5
        if lens:
            i0 = index[li, j]
            i1 = i0 + (W if columns else 1)  # the next pixel along the scan line
            if i1 >= ideal_map.shape[0]:
                return -1
            x0, y0 = ideal_map[i0, 0], ideal_map[i0, 1]
            pts[0, hits] = x0 + frac * (ideal_map[i1, 0] - x0)
            pts[1, hits] = y0 + frac * (ideal_map[i1, 1] - y0)
        else:
            along = (pos0[li] + j) + frac
            pts[0, hits] = kk[li] if columns else along
            pts[1, hits] = along if columns else kk[li]
        pts[2, hits] = (d1 - d0) / plan[e, 7]
        pts[3, hits] = shift
        pt_edge[hits] = e
        hits += 1
    return hits


@jit.kernel
def _fit_one(mom: F64, s0: int, m: int) -> tuple[float, ...]:
    """The TLS line (a, b, c) and RMS residual of the points s0 … s0 + m − 1 from their
    raw moments mom (6, N) (lines.tls_from_moments), then their centroid (mx, my) and
    variances (vxx, vyy)."""
    mx, my, vxx, vyy, vxy = _covariance(
        _segment_sum(mom[0], s0, m),
        _segment_sum(mom[1], s0, m),
        _segment_sum(mom[2], s0, m),
        _segment_sum(mom[3], s0, m),
        _segment_sum(mom[4], s0, m),
        _segment_sum(mom[5], s0, m),
    )
    a, b, c = _tls_line(mx, my, vxx, vyy, vxy)
    rms = math.sqrt(max(_tls_mean_square(vxx, vyy, vxy), 0.0))
    return a, b, c, rms, mx, my, vxx, vyy


@jit.kernel
def _fit_lines(
    pts: F64,
    pt_edge: NDArray[np.int64],
    hits: int,
    plan: F64,
    consts: F64,
    mom: F64,
    means: F64,
    out: F64,
) -> bool:
    """edges._fit_three: the three lines from their points (pts, pt_edge: from
    :func:`_crossings`, the first ``hits``), one round of outlier rejection, into out's
    rows _R_N, _R_RMS, _R_CX, _R_CY, _R_SPREAD, _R_LINE…; the kept points' mean slope
    and shift into means (2, 3). mom: (6, n) scratch. False if an edge has too few
    points."""
    count = np.zeros(3, np.int64)
    for i in range(hits):
        count[pt_edge[i]] += 1
    for e in range(3):
        if count[e] < max(_MIN_EDGE_POINTS, consts[_C_MIN_HITS] * plan[e, 2]):
            return False
    for i in range(hits):
        x, y = pts[0, i], pts[1, i]
        mom[0, i], mom[1, i], mom[2, i] = 1.0, x, y
        mom[3, i], mom[4, i], mom[5, i] = x * x, y * y, x * y
    s0 = 0
    for e in range(3):
        m = count[e]
        a, b, c, rms, _, _, _, _ = _fit_one(mom, s0, m)
        limit = max(consts[_C_OUTLIER_RMS] * rms, consts[_C_OUTLIER_PX])
        kept = 0
        for i in range(s0, s0 + m):
            keep = 1.0 if abs(a * pts[0, i] + b * pts[1, i] + c) <= limit else 0.0
            for r in range(6):
                mom[r, i] *= keep
            pts[2, i] *= keep
            pts[3, i] *= keep
            kept += int(keep)
        if kept < _MIN_EDGE_POINTS:
            return False
        out[_R_N, e] = kept
        s0 += m
    s0 = 0
    for e in range(3):
        m = count[e]
        # refitted whether or not a point was dropped: with none, the same sums
        a, b, c, rms, mx, my, vxx, vyy = _fit_one(mom, s0, m)
        if a * plan[e, 3] + b * plan[e, 4] < 0:
            a, b, c = -a, -b, -c  # oriented like the line the pass started from
        out[_R_RMS, e] = rms
        out[_R_CX, e], out[_R_CY, e] = mx, my
        # the points' spread along their line: all their variance but the residuals'
        out[_R_SPREAD, e] = math.sqrt(max(vxx + vyy - rms * rms, 0.0))
        out[_R_LINE, e], out[_R_LINE + 1, e], out[_R_LINE + 2, e] = a, b, c
        means[0, e] = _segment_sum(pts[2], s0, m) / out[_R_N, e]
        means[1, e] = _segment_sum(pts[3], s0, m) / out[_R_N, e]
        s0 += m
    return True


@jit.kernel
def _edge_pass(
    pix: NDArray[np.uint8],
    W: int,
    H: int,
    w: int,
    geo: F64,
    consts: F64,
    metric: F64,
    ideal_map: F64,
    out: F64,
) -> int:
    """One pass of :func:`tracker.detect.edges.fit_edges`; a status (_OK, _OUTSIDE,
    _EDGE_MISSING, _TOO_SMALL), the measurements in ``out`` (_ROWS, 3) when _OK.

    pix: (H·W, 1 or 3) uint8, the image's pixels row-major; w: window_px; geo: (_GEO,)
    the triangle (the _G_ layout); consts: (_CONSTS,) the score's and the config's
    inputs (the _C_ layout; the fallback projection as float32 values); metric: (3, 3)
    the edge projection's metric; ideal_map: (H·W, 2) ideal px, or (0, 2) without a lens.
    """
    color = consts[_C_COLOR] > 0.5
    # the plan: edges._plan's, from the same function
    v = np.empty((3, 2))
    for i in range(3):
        v[i, 0], v[i, 1] = geo[2 * i], geo[2 * i + 1]
    plan = np.empty((3, _PLAN))
    for i in range(3):
        a, b, c = geo[_G_LINES + 3 * i], geo[_G_LINES + 3 * i + 1], geo[_G_LINES + 3 * i + 2]
        status, columns, first, count, inward, cos, mid = _plan_edge(
            i, a, b, c, v, geo[_G_SIDES + i], W, H, w, consts[_C_CLEARANCE]
        )
        if status == _edges._PLAN_TOO_SMALL:
            return _TOO_SMALL
        if status != _edges._PLAN_OK:
            return _OUTSIDE
        plan[i, 0], plan[i, 1], plan[i, 2] = 1.0 if columns else 0.0, first, count
        plan[i, 3], plan[i, 4], plan[i, 5] = a, b, c
        plan[i, 6], plan[i, 7], plan[i, 8] = inward, cos, mid
    level_idx = np.empty(3 * 2 * _N, np.int64)
    if not _level_pixels(geo, plan, W, H, level_idx):
        return _OUTSIDE
    n = int(plan[0, 2] + plan[1, 2] + plan[2, 2])
    K = 2 * w + 1
    index = np.empty((n, K), np.int64)
    pos0, kk, line_edge = np.empty(n), np.empty(n), np.empty(n, np.int64)
    if not _scan_pixels(plan, W, H, w, index, pos0, kk, line_edge):
        return _OUTSIDE

    plate, saturated = np.empty(3), np.empty(3)
    samples, raw = np.empty(3 * 2 * _N), np.empty((n, K))
    if color:
        if not _colour_scores(
            pix, level_idx, index, consts, metric, samples, raw, plate, saturated, out
        ):
            return _EDGE_MISSING
    else:
        _grey_scores(pix, level_idx, index, consts[_C_GREY_GAIN], samples, raw, plate, saturated)
        out[_R_DIRECTION, 0] = out[_R_DIRECTION, 1] = out[_R_DIRECTION, 2] = 0.0

    lv_side, sq_side = np.empty((3, 2)), np.empty((3, 2))
    contrast, level = np.empty(3), np.empty(3)
    if not _levels(samples, color, np.empty_like(samples), lv_side, sq_side, contrast, level):
        return _EDGE_MISSING

    gains, gain_sd = np.empty(3), np.empty(3)
    _gains(raw, kk, line_edge, plan, level, contrast, color, np.empty((5, n)), gains, gain_sd)
    pts, pt_edge = np.empty((4, n)), np.empty(n, np.int64)
    hits = _crossings(
        raw, index, pos0, kk, line_edge, plan, level, gains, W, ideal_map, pts, pt_edge
    )
    if hits < 0:
        return _OUTSIDE
    means = np.empty((2, 3))
    if not _fit_lines(pts, pt_edge, hits, plan, consts, np.empty((6, hits)), means, out):
        return _EDGE_MISSING

    for e in range(3):
        # The level's noise: each side's mean of _N samples (fewer distinct pixels on a
        # short edge), its scatter the pixels' noise; a gain error tilts the level.
        mark, bg = lv_side[e, 0], lv_side[e, 1]
        scatter = (sq_side[e, 0] + sq_side[e, 1]) / _N - mark * mark - bg * bg
        side = geo[_G_SIDES + e]
        distinct = min(float(_N), 1.0 + 0.5 * side * max(abs(plan[e, 3]), abs(plan[e, 4])))
        var = scatter / (4.0 * (_N - 1) * distinct) * _N
        cos = plan[e, 7]
        kept = out[_R_N, e]
        mean_slope, moved = means[0, e], means[1, e]
        out[_R_WIDTH, e] = (
            _RAMP_10_90 * abs(contrast[e]) / mean_slope if mean_slope > 0 else math.inf
        )
        out[_R_COVERAGE, e] = kept / plan[e, 2]
        out[_R_CONTRAST, e], out[_R_LEVEL, e], out[_R_PLATE, e] = contrast[e], level[e], plate[e]
        out[_R_SATURATED, e] = saturated[e]
        out[_R_LEVEL_SD, e] = moved * (cos * math.sqrt(max(var, 0.0)))
        out[_R_TILT_SD, e] = moved * (cos * cos * gain_sd[e])
    return _OK


@jit.kernel
def _corners(
    pix: NDArray[np.uint8],
    W: int,
    H: int,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    x2: float,
    y2: float,
    level: float,
    contrast: float,
    blur: float,
    inset: float,
    outset: float,
    margin: float,
    color: bool,
    m0: float,
    m1: float,
    m2: float,
) -> bool:
    """:func:`tracker.detect.edges.corners_ok` on the pixels pix (H·W, 1 or 3) uint8 of
    the triangle (x0, y0), (x1, y1), (x2, y2) px: its three edges' mean level, contrast
    and blur, the config's corner_inset_px, corner_outset_px, corner_margin, and the
    colour projection (m0, m1, m2; float32 values) or the grey gain m0."""
    if color:
        level, contrast = _f32(level), _f32(contrast)
    v = np.empty((3, 2))
    v[0, 0], v[0, 1], v[1, 0], v[1, 1], v[2, 0], v[2, 1] = x0, y0, x1, y1, x2, y2
    gx = (v[0, 0] + v[1, 0] + v[2, 0]) / 3.0
    gy = (v[0, 1] + v[1, 1] + v[2, 1]) / 3.0
    inside, beyond = math.inf, -math.inf
    at = np.empty(4)
    for i in range(3):
        px, py = v[i, 0], v[i, 1]
        dx, dy = gx - px, gy - py  # towards the centroid: inside the corner
        dist = math.hypot(dx, dy)
        ax, ay = v[(i + 1) % 3, 0] - px, v[(i + 1) % 3, 1] - py
        bx, by = v[(i + 2) % 3, 0] - px, v[(i + 2) % 3, 1] - py
        cosang = (ax * bx + ay * by) / (math.hypot(ax, ay) * math.hypot(bx, by))
        half = 0.5 * math.acos(max(-1.0, min(1.0, cosang)))
        depth = min((inset + blur) / max(math.sin(half), _MIN_SIN_HALF), _MAX_CORNER_DEPTH * dist)
        out = outset + blur
        for u in range(4):
            if u == 0:
                t = depth
            elif u == 1:
                t = depth + _CORNER_STEP
            elif u == 2:
                t = -out
            else:
                t = -out - _CORNER_STEP
            qx, qy = np.rint(px + t * dx / dist), np.rint(py + t * dy / dist)
            if not (0.0 <= qx < W and 0.0 <= qy < H):
                return False
            k = int(qy) * W + int(qx)
            if color:
                at[u] = _bgr_score(pix[k, 0], pix[k, 1], pix[k, 2], m0, m1, m2)
            else:
                at[u] = pix[k, 0] * m0
        for side in range(2):
            s = at[2 * side] + at[2 * side + 1]
            if color:
                s = _f32(_f32(_f32(s) * 0.5) - level) / contrast
                s = _f32(s)
            else:
                s = (s * 0.5 - level) / contrast
            if side == 0:
                inside = min(inside, s)
            else:
                beyond = max(beyond, s)
    return inside > margin and beyond < -margin


@jit.kernel
def _set_up(v: list, L: list, offset: float, geo: F64) -> None:
    """edges.fit_edges' set-up of the triangle v (three (x, y)) and its lines L (three
    (a, b, c)) into geo (_GEO,): the sides, the mark's level depth (the inradius at
    most), the plate's (offset, level_offset_px)."""
    for i in range(3):
        geo[2 * i], geo[2 * i + 1] = v[i][0], v[i][1]
        a, b, c = L[i]
        geo[_G_LINES + 3 * i], geo[_G_LINES + 3 * i + 1], geo[_G_LINES + 3 * i + 2] = a, b, c
        p, q = v[(i + 1) % 3], v[(i + 2) % 3]
        geo[_G_SIDES + i] = math.hypot(q[0] - p[0], q[1] - p[1])
    area2 = abs(
        (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0])
    )
    perimeter = geo[_G_SIDES] + geo[_G_SIDES + 1] + geo[_G_SIDES + 2]
    geo[_G_DEPTH] = min(offset, _MARK_DEPTH_OF_INRADIUS * area2 / perimeter)
    geo[_G_DEPTH + 1] = offset


@jit.kernel
def _ideal_to_pixels(
    points: list,
    intrinsics: tuple[float, float, float, float],
    coefficients: tuple[float, float, float, float, float],
) -> list:
    """CameraModel.ideal_to_pixels (camera.ideal_to_pixel of each point)."""
    fx, fy, cx, cy = intrinsics
    out = []
    for u, v in points:
        xd, yd = _distort_point((u - cx) / fx, (v - cy) / fy, coefficients)
        out.append((fx * xd + cx, fy * yd + cy))
    return out


# The settings the passes and the acceptance tests take (_SETTINGS,), per config.
_S_WINDOW, _S_PASSES, _S_RESCAN, _S_OFFSET, _S_MAX_WIDTH = 0, 1, 2, 3, 4
_S_INSET, _S_OUTSET, _S_MARGIN, _S_VERTEX_SCALE, _S_VERTEX_FLOOR2 = 5, 6, 7, 8, 9
_S_BORDER, _S_MIN_SIDE, _S_MIN_COVERAGE, _S_MAX_RESIDUAL, _S_CONTRAST_RATIO = 10, 11, 12, 13, 14
_S_PLATE, _S_SCORE_RMS, _S_SHARP_WIDTH, _S_SCORE_WIDTH = 15, 16, 17, 18
_SETTINGS = 19
# What the acceptance gives besides the status (_SCALARS,): the largest vertex variance
# (px²), the score, the mean contrast, and 1.0 if a colour channel clipped beside an edge.
_K_WORST, _K_SCORE, _K_CONTRAST, _K_SATURATED, _SCALARS = 0, 1, 2, 3, 4


@jit.kernel
def _accept(v: list, out: F64, color: bool, W: int, H: int, settings: F64, scalars: F64) -> int:
    """TriangleDetector._validate's tests of a clean, whole, sharp triangle, in its
    order, up to the labelling (v: three (x, y) image px; out: the last pass's (_ROWS,
    3)): _OK, or the first test failed; when _OK, the score, the mean contrast and the
    clipping in scalars (the _K_ layout). The contrast is compared as the NumPy path
    holds it: float32 in colour mode."""
    m = settings[_S_BORDER]
    x0, y0 = v[0]
    x1, y1 = v[1]
    x2, y2 = v[2]
    if (
        min(x0, x1, x2) < m
        or min(y0, y1, y2) < m
        or max(x0, x1, x2) > W - 1 - m
        or max(y0, y1, y2) > H - 1 - m
    ):
        return _OUTSIDE
    side = min(math.hypot(x2 - x1, y2 - y1), math.hypot(x0 - x2, y0 - y2))
    side = min(side, math.hypot(x1 - x0, y1 - y0))
    coverage = min(out[_R_COVERAGE, 0], out[_R_COVERAGE, 1], out[_R_COVERAGE, 2])
    rms = max(out[_R_RMS, 0], out[_R_RMS, 1], out[_R_RMS, 2])
    width = max(out[_R_WIDTH, 0], out[_R_WIDTH, 1], out[_R_WIDTH, 2])
    c = out[_R_CONTRAST]
    c0, c1, c2 = (_f32(c[0]), _f32(c[1]), _f32(c[2])) if color else (c[0], c[1], c[2])
    if side < settings[_S_MIN_SIDE]:
        return _TOO_SMALL
    if coverage < settings[_S_MIN_COVERAGE]:
        return _OCCLUDED  # part of an edge missing: occluded, cut
    if width > settings[_S_MAX_WIDTH]:
        return _BLURRED  # blurred beyond use
    if rms > settings[_S_MAX_RESIDUAL]:
        return _EDGE_FIT
    c_min, c_max = min(c0, c1, c2), max(c0, c1, c2)
    if c_min <= 0 or c_min < settings[_S_CONTRAST_RATIO] * c_max:
        return _CONTRAST
    p = out[_R_PLATE]
    if min(p[0], p[1], p[2]) < settings[_S_PLATE] * max(p[0], p[1], p[2]):
        return _OCCLUDED  # something other than the plate beside one of the edges
    scalars[_K_SCORE] = (
        max(0.0, min(1.0, coverage))
        * math.exp(-rms / settings[_S_SCORE_RMS])
        * math.exp(-max(0.0, width - settings[_S_SHARP_WIDTH]) / settings[_S_SCORE_WIDTH])
    )
    scalars[_K_CONTRAST] = (c0 + c1 + c2) / 3.0
    s = out[_R_SATURATED]
    scalars[_K_SATURATED] = 1.0 if s[0] > 0.5 or s[1] > 0.5 or s[2] > 0.5 else 0.0
    return _OK


@jit.kernel
def _refine(
    pix: NDArray[np.uint8],
    W: int,
    H: int,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    x2: float,
    y2: float,
    consts: F64,
    settings: F64,
    metric: F64,
    ideal_map: F64,
    intrinsics: tuple[float, float, float, float],
    coefficients: tuple[float, float, float, float, float],
    out: F64,
    n: NDArray[np.int64],
    vertices: F64,
    lines: F64,
    cov: F64,
    scalars: F64,
) -> int:
    """The edge passes of TriangleDetector._passes from the triangle (x0, y0), (x1, y1),
    (x2, y2), image px, the corner check, then the acceptance tests of _validate up to
    the labelling (:func:`_accept`): a status (_OK, or why not); when _OK, what the last
    pass measured in out (_ROWS, 3) with its points per edge in n (3,), the vertices
    (3, 3, 2): image px, ideal px, and normalised (those by the intrinsics (fx, fy, cx,
    cy), the camera's if any), the fitted lines (3, 3) (rows a, b, c), their
    covariance (3, 2, 2) px² (edges.vertex_covariance), and in scalars (_SCALARS,) its
    largest variance, the score, the mean contrast and the clipping: a tracked frame
    needs no second call.

    consts, metric, ideal_map: as :func:`_edge_pass` takes them; settings: (_SETTINGS,)
    the config's (the _S_ layout); intrinsics (fx, fy, cx, cy): the camera's; with
    coefficients (k1, k2, p1, p2, k3), the lens, when there is an ideal_map."""
    w = int(settings[_S_WINDOW])
    v = [(x0, y0), (x1, y1), (x2, y2)]
    L = _lines_from_vertices(v)
    if L is None:
        return _SHAPE
    lens = ideal_map.shape[0] > 0
    geo = np.empty(_GEO)
    v_ideal = v
    L_fit = L
    for _ in range(int(settings[_S_PASSES])):
        _set_up(v, L, settings[_S_OFFSET], geo)
        status = _edge_pass(pix, W, H, w, geo, consts, metric, ideal_map, out)
        if status != _OK:
            return status
        L_fit = [(out[_R_LINE, e], out[_R_LINE + 1, e], out[_R_LINE + 2, e]) for e in range(3)]
        v_ideal = _vertices_from_lines(L_fit)
        if v_ideal is None:
            return _SHAPE
        v_new = _ideal_to_pixels(v_ideal, intrinsics, coefficients) if lens else v_ideal
        moved = 0.0
        for i in range(3):
            moved = max(moved, max(abs(v[i][0] - v_new[i][0]), abs(v[i][1] - v_new[i][1])))
        v = v_new
        if lens:
            L = _lines_from_vertices(v)  # scan windows follow the chords
            if L is None:
                return _SHAPE
        else:
            L = L_fit
        offset = settings[_S_OFFSET]
        settled = _settled_px(L_fit, out[_R_WIDTH], settings[_S_MAX_WIDTH], offset, w)
        if moved < min(settings[_S_RESCAN], settled):
            break
    level = out[_R_LEVEL, 0] + out[_R_LEVEL, 1] + out[_R_LEVEL, 2]
    contrast = out[_R_CONTRAST, 0] + out[_R_CONTRAST, 1] + out[_R_CONTRAST, 2]
    widest = max(out[_R_WIDTH, 0], out[_R_WIDTH, 1], out[_R_WIDTH, 2])
    color = consts[_C_COLOR] > 0.5
    if color:
        m0, m1, m2 = out[_R_DIRECTION, 0], out[_R_DIRECTION, 1], out[_R_DIRECTION, 2]
    else:
        m0, m1, m2 = consts[_C_GREY_GAIN], 0.0, 0.0
    if not _corners(
        pix, W, H, v[0][0], v[0][1], v[1][0], v[1][1], v[2][0], v[2][1],
        level / 3.0, contrast / 3.0, 0.5 * min(widest, settings[_S_MAX_WIDTH]),
        settings[_S_INSET], settings[_S_OUTSET], settings[_S_MARGIN], color, m0, m1, m2,
    ):  # fmt: skip
        return _OCCLUDED  # a corner cut off
    status = _accept(v, out, color, W, H, settings, scalars)
    if status != _OK:
        return status
    for i in range(3):
        vertices[0, i, 0], vertices[0, i, 1] = v[i][0], v[i][1]
        vertices[1, i, 0], vertices[1, i, 1] = v_ideal[i][0], v_ideal[i][1]
        # CameraModel.ideal_to_normalized (intrinsics are the camera's whenever it has one)
        vertices[2, i, 0] = (v_ideal[i][0] - intrinsics[2]) / intrinsics[0]
        vertices[2, i, 1] = (v_ideal[i][1] - intrinsics[3]) / intrinsics[1]
        n[i] = int(out[_R_N, i])
        for j in range(3):
            lines[i, j] = out[_R_LINE + j, i]
    scalars[_K_WORST] = _vertex_covariance(
        L_fit, out[_R_CX], out[_R_CY], out[_R_RMS], n, out[_R_SPREAD], out[_R_LEVEL_SD],
        out[_R_TILT_SD], settings[_S_VERTEX_SCALE], settings[_S_VERTEX_FLOOR2], cov,
    )  # fmt: skip
    return _OK


# ------------------------------------------------------------------ the acquisition's seed scan
#
# acquire.chains_to_lines (seed 001 tables 1–2) on a blob mask, with the NumPy path's
# arithmetic to the last bit: the edge pass's first scan windows are rounded positions
# along these lines, so a line one ulp off could move a window by a pixel. Prefix moments
# summed in order (np.cumsum), the breakpoint cost elementwise with a correctly rounded
# square root (NumPy's ``** 0.5`` on arrays is sqrt), the first minimum (np.argmin),
# centroids and scatters by NumPy's pairwise summation. (Here, not in a module of its
# own: numba's cache cannot load a kernel that calls the recursive _pairwise of another
# module; measured, it segfaults.)


@jit.helper
def _scatter(x: NDArray, y: NDArray, lo: int, hi: int, tmp: NDArray) -> tuple:
    """lines.central_moments of the points [lo:hi] (NumPy's summation order): centroid
    and scatter (mx, my, Σdx², Σdy², Σdxdy); tmp: scratch of ≥ 3 (hi − lo)."""
    n = hi - lo
    mx = _pairwise(x, lo, n, False) / n
    my = _pairwise(y, lo, n, False) / n
    for i in range(n):
        dx, dy = x[lo + i] - mx, y[lo + i] - my
        tmp[i], tmp[n + i], tmp[2 * n + i] = dx * dx, dy * dy, dx * dy
    return (
        mx,
        my,
        _pairwise(tmp, 0, n, False),
        _pairwise(tmp, n, n, False),
        _pairwise(tmp, 2 * n, n, False),
    )


@jit.helper
def _part_cost(n: float, sx: float, sy: float, sxx: float, syy: float, sxy: float) -> float:
    """n · lines.tls_mean_square(lines.covariance(moments)) as best_split evaluates it on
    arrays (so sqrt, not pow: NumPy's array ``** 0.5``)."""
    mx, my = sx / n, sy / n
    vxx, vyy, vxy = sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my
    h = 0.5 * (vxx - vyy)
    return n * (0.5 * (vxx + vyy) - math.sqrt(h * h + vxy * vxy))


@jit.helper
def _best_split(x: NDArray, y: NDArray, n: int, cum: NDArray, tmp: NDArray) -> tuple:
    """acquire.best_split of the chain (x, y)[:n], n ≥ 2·_ACQ_MIN_PART: the lines (a, b, c)
    of its head, tail and whole. cum: scratch (6, ≥ n + 1); tmp: scratch of ≥ 3 n."""
    cum[:, 0] = 0.0
    # np.cumsum: the first prefix is the first point's own, then one add per point.
    cum[0, 1], cum[1, 1], cum[2, 1] = 1.0, x[0], y[0]
    cum[3, 1], cum[4, 1], cum[5, 1] = x[0] * x[0], y[0] * y[0], x[0] * y[0]
    for i in range(1, n):
        xi, yi = x[i], y[i]
        cum[0, i + 1] = cum[0, i] + 1.0
        cum[1, i + 1] = cum[1, i] + xi
        cum[2, i + 1] = cum[2, i] + yi
        cum[3, i + 1] = cum[3, i] + xi * xi
        cum[4, i + 1] = cum[4, i] + yi * yi
        cum[5, i + 1] = cum[5, i] + xi * yi
    best_k, best = -1, 0.0
    for k in range(_ACQ_MIN_PART, n - _ACQ_MIN_PART + 1):
        cost = _part_cost(
            cum[0, k], cum[1, k], cum[2, k], cum[3, k], cum[4, k], cum[5, k]
        ) + _part_cost(
            cum[0, n] - cum[0, k], cum[1, n] - cum[1, k], cum[2, n] - cum[2, k],
            cum[3, n] - cum[3, k], cum[4, n] - cum[4, k], cum[5, n] - cum[5, k],
        )  # fmt: skip
        if cost != cost:  # np.argmin: the first NaN
            best_k = k
            break
        if best_k < 0 or cost < best:
            best_k, best = k, cost
    k = best_k
    return (
        _tls_line(*_scatter(x, y, 0, k, tmp)),
        _tls_line(*_scatter(x, y, k, n, tmp)),
        _tls_line(*_scatter(x, y, 0, n, tmp)),
    )


@jit.kernel
def chains_to_lines(m: NDArray[np.bool_], transpose: bool, min_len: float, lines: NDArray) -> float:
    """acquire.chains_to_lines of the mask m (h, w) (of m.T when ``transpose``): the
    three lines into lines (3, 3) (rows a, b, c; in the scanned mask's frame) and the
    quality (rad); NaN where the NumPy path returns None (lines then untouched)."""
    h, w = m.shape
    ncols, nrows = (h, w) if transpose else (w, h)
    x, U, D = np.empty(ncols), np.empty(ncols), np.empty(ncols)
    seen = kept = 0
    for c in range(ncols):
        top = bottom = -1
        for r in range(nrows):
            if m[c, r] if transpose else m[r, c]:
                if top < 0:
                    top = r
                bottom = r
        if top < 0:
            continue
        seen += 1
        if bottom - top + 1 >= min_len:
            x[kept], U[kept], D[kept] = float(c), top - _ACQ_HALF_PX, bottom + _ACQ_HALF_PX
            kept += 1
    if seen < 2 * _ACQ_MIN_PART or kept < 2 * _ACQ_MIN_PART:
        return math.nan
    cum, tmp = np.empty((6, kept + 1)), np.empty(3 * kept)
    sU = _best_split(x, U, kept, cum, tmp)
    sD = _best_split(x, D, kept, cum, tmp)
    aU = math.acos(min(1.0, abs(sU[0][0] * sU[1][0] + sU[0][1] * sU[1][1])))
    aD = math.acos(min(1.0, abs(sD[0][0] * sD[1][0] + sD[0][1] * sD[1][1])))
    # Table 2, steps 5–6: fuse the chain whose halves are most alike (np.argmin: U on a tie).
    fused, other, quality = (sU, sD, aD - aU) if aU <= aD else (sD, sU, aU - aD)
    for j in range(3):
        lines[0, j], lines[1, j], lines[2, j] = fused[2][j], other[0][j], other[1][j]
    return quality


# ------------------------------------------------------------------ the callers' side


def _pixels(img: NDArray) -> NDArray[np.uint8]:
    """The image (H, W, 3) or (H, W) uint8 as (H·W, channels) C-contiguous and
    read-only, the one array type the kernels take (a copy only when it is not
    contiguous, e.g. BGRA's BGR; read-only whatever the frame's buffer is)."""
    H, W = img.shape[:2]
    return _read_only(np.ascontiguousarray(img).reshape(H * W, -1))


def _read_only(a: NDArray) -> NDArray:
    """A read-only view of a (numba types writable and read-only arrays apart: either
    kind of input would compile the kernels again)."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


def _constants(config: DetectorConfig, score: MarkScore) -> tuple[F64, F64]:
    """The passes' fixed inputs, (_CONSTS,) and (_SETTINGS,), cached on the score for
    its config."""
    cached = getattr(score, "_jit_constants", None)
    if cached is not None and cached[0] is config:
        return cached[1]
    consts = np.array(
        [
            1.0 if score.color else 0.0,
            float(score._grey_gain),
            *score.direction.tolist(),
            *score._matrix.ravel().tolist(),
            float(score._invariance),
            config.min_hit_fraction,
            config.outlier_rms,
            config.min_outlier_px,
            config.vertex_clearance_px,
        ]
    )
    settings = np.array(
        [
            config.window_px,
            config.max_passes,
            config.rescan_px,
            config.level_offset_px,
            config.max_edge_width_px,
            config.corner_inset_px,
            config.corner_outset_px,
            config.corner_margin,
            config.vertex_fit_scale,
            config.vertex_floor_px**2,
            config.border_px,
            config.min_side_px,
            config.min_coverage,
            config.max_residual_px,
            config.min_contrast_ratio,
            config.plate_consistency,
            config.score_rms_px,
            config.sharp_width_px,
            config.score_width_px,
        ],
        dtype=np.float64,
    )
    score._jit_constants = (config, (consts, settings))
    return consts, settings


_NO_MAP = _read_only(np.zeros((0, 2)))


def fit_edges(
    img: NDArray,
    L: Sequence[Line],
    v: Sequence[Point],
    sides: list[float],
    mark_depth: float,
    config: DetectorConfig,
    score: MarkScore,
    ideal_map: F64 | None,
) -> tuple[list[Line], EdgeFit] | Reason:
    """:func:`tracker.detect.edges.fit_edges` by the kernel, from its set-up (the side
    lengths, the mark's level depth): the same lines and EdgeFit, or the same reason."""
    H, W = img.shape[:2]
    geo = np.array(
        [*v[0], *v[1], *v[2], *L[0], *L[1], *L[2], *sides, mark_depth, config.level_offset_px]
    )
    out = np.empty((_ROWS, 3))
    status = _edge_pass(
        _pixels(img),
        W,
        H,
        int(config.window_px),
        geo,
        _constants(config, score)[0],
        score._edge_metric,
        _NO_MAP if ideal_map is None else _read_only(ideal_map),
        out,
    )
    if status != _OK:
        return _REASONS[status]
    return out[_R_LINE : _R_LINE + 3].T.tolist(), _edge_fit(out, score)


def _edge_fit(out: F64, score: MarkScore) -> EdgeFit:
    """The EdgeFit of a pass's output (_ROWS, 3), with the NumPy path's dtypes."""
    (
        n_f, rms, width, coverage, contrast, level, plate, _, _, spread, sat_f, level_sd,
        tilt_sd, *_,
    ) = out  # fmt: skip
    typed = out[[_R_CONTRAST, _R_LEVEL, _R_DIRECTION]].astype(np.float32)
    n, saturated = n_f.astype(np.int64), sat_f > 0.5
    if score.color:  # the scores are float32 there
        contrast, level, direction = typed[0], typed[1], typed[2:]
    else:
        direction = None
    return EdgeFit(
        n, rms, width, coverage, contrast, level, plate, out[_R_CX : _R_CY + 1].T, spread,
        direction, saturated, level_sd, tilt_sd,
    )  # fmt: skip


_NO_LENS = ((1.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0))


def refine(
    img: NDArray,
    v: Sequence[Point],
    config: DetectorConfig,
    score: MarkScore,
    ideal_map: F64 | None,
    camera: CameraModel | None,
) -> Refined | Reason:
    """TriangleDetector._passes and the acceptance tests of its _validate, up to the
    labelling, by the kernel: from the triangle v (three (x, y), image px) what passed
    (with :func:`vertex_covariance`'s covariance and largest σ), or why not.
    ideal_map: the camera's, when it has distortion."""
    H, W = img.shape[:2]
    out, n = np.empty((_ROWS, 3)), np.empty(3, np.int64)
    vertices, lines, cov = np.empty((3, 3, 2)), np.empty((3, 3)), np.empty((3, 2, 2))
    scalars = np.empty(_SCALARS)
    consts, settings = _constants(config, score)
    intrinsics, coefficients = (_NO_LENS[0] if camera is None else camera._intrinsics), _NO_LENS[1]
    if ideal_map is None:
        lens_map = _NO_MAP
    else:
        lens_map = _read_only(ideal_map)
        coefficients = camera._coefficients
    (x0, y0), (x1, y1), (x2, y2) = v
    status = _refine(
        _pixels(img), W, H, float(x0), float(y0), float(x1), float(y1), float(x2), float(y2),
        consts, settings, score._edge_metric, lens_map, intrinsics, coefficients,
        out, n, vertices, lines, cov, scalars,
    )  # fmt: skip
    if status != _OK:
        return _REASONS[status]
    worst, score_, contrast, saturated = scalars.tolist()
    return Refined(
        vertices[0], None if camera is None else vertices[2], lines, out[_R_RMS], n,
        out[_R_WIDTH], cov, math.sqrt(worst), contrast, score_, saturated > 0.5,
    )  # fmt: skip


def corners_ok(
    img: NDArray, v: Sequence[Point], fit: EdgeFit, score: MarkScore, config: DetectorConfig
) -> bool:
    """:func:`tracker.detect.edges.corners_ok` by the kernel."""
    H, W = img.shape[:2]
    level, contrast = sum(fit.level.tolist()) / 3.0, sum(fit.contrast.tolist()) / 3.0
    blur = 0.5 * min(max(fit.width.tolist()), config.max_edge_width_px)
    if fit.direction is None:
        m0, m1, m2 = float(score._grey_gain), 0.0, 0.0
    else:
        m0, m1, m2 = fit.direction.ravel().tolist()
    x0, y0, x1, y1, x2, y2 = (float(c) for point in v for c in point)
    return _corners(
        _pixels(img), W, H, x0, y0, x1, y1, x2, y2, level, contrast, blur,
        float(config.corner_inset_px), float(config.corner_outset_px), float(config.corner_margin),
        fit.direction is not None, m0, m1, m2,
    )  # fmt: skip


def warm_up() -> None:
    """Compile or load every kernel, on inputs of the run-time types (tracker.jit): a
    small triangle in a blank image (the passes fail; all their code is compiled alike)."""
    size = 16
    pix = _read_only(np.zeros((size * size, 3), np.uint8))
    v = np.array([(3.0, 3.0), (12.0, 3.0), (7.5, 12.0)])
    consts, settings = np.zeros(_CONSTS), np.ones(_SETTINGS)
    out, vertices = np.zeros((_ROWS, 3)), np.empty((3, 3, 2))
    _refine(
        pix, size, size, *v.ravel().tolist(), consts, settings, np.eye(3), _NO_MAP, *_NO_LENS,
        out, np.empty(3, np.int64), vertices, np.empty((3, 3)), np.empty((3, 2, 2)),
        np.empty(_SCALARS),
    )  # fmt: skip
    pts = [tuple(p) for p in v.tolist()]
    L = _lines.lines_from_vertices(pts)
    geo = np.array([*v.ravel(), *np.ravel(L), 9.0, 9.0, 9.0, 1.0, 1.0])
    _edge_pass(pix, size, size, 1, geo, consts, np.eye(3), _NO_MAP, out)
    _corners(pix, size, size, *v.ravel(), 0.0, 1.0, 0.0, 1.0, 1.0, 0.25, True, 1.0, 0.0, 0.0)
    yy, xx = np.mgrid[0:24, 0:24]  # a filled triangle, for the seed scan
    blob = np.ascontiguousarray((yy >= 2) & (yy <= 20) & (xx >= 2) & (xx - 2 <= (yy - 2)))
    for transpose in (False, True):
        chains_to_lines(blob, transpose, 1.0, np.empty((3, 3)))

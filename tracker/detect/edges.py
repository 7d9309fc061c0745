"""The subpixel edge pass: edge points of the three edges near the current lines, their
line fits, and the check that the three corners are really there.

Each edge is read along the scan lines — image columns or rows, whichever is nearer the
edge's normal, so near-vertical edges are as exact as horizontal ones — that cross it
away from the vertices, in a window of ±window_px around its current line. The score is
the pixel's projection on the mark − plate colour difference of this triangle, weighted
for the stream (:meth:`MarkScore.edge_direction`: chroma counts less in JPEG). Along each
scan line it crosses the level halfway between plate and mark, both measured beside
that edge (so gradients in the light across the image do not bias it) and, where the
light changes along the edge, following that change; where the sums of neighbouring
samples cross twice that level (:func:`_pair_sum_crossing`: exact for a pixel-sampled
step at any phase) is the edge point. Total least squares with one round of outlier
rejection fits each edge's points; the fits and the level's own noise, which moves all
the points of an edge together, give the vertices' covariance.

The per-edge set-up is plain float arithmetic (three edges do not pay for NumPy's call
overhead); NumPy does the pixel reads and the crossings, all edges at once — or, when
:func:`tracker.jit.enabled`, the kernels of :mod:`tracker.detect.edges_jit` do the
pass after the same set-up, to the same result. Pixels and lines are in image pixels,
except the edge points and so the fitted lines when there is a lens model: those are
ideal (undistorted) pixels, where edges are straight.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from tracker import jit
from tracker._types import F64
from tracker.detect.config import WINDOW_PX_RANGE, DetectorConfig
from tracker.detect.lines import Line, Point, covariance, point_moments, tls_lines
from tracker.detect.reasons import Reason
from tracker.detect.score import MarkScore

# ---- level samples: the plate's and the mark's score beside each edge
_EDGES = 3
_EDGE_IDS = [float(i) for i in range(_EDGES)]
_SIDES = 2  # inside (the mark), outside (the plate)
#: Samples per edge and side, spread over the middle half of the edge, clear of the
#: corners' blur. The level's noise moves every point of an edge alike, so it does not
#: average out along the edge: with 7 it was most of a line's offset error (at noise
#: σ 2, 0.006 px against the fit's own 0.002); 21 make it 0.0037 px.
_LEVEL_SAMPLES = 21
_LEVEL_T = np.linspace(0.25, 0.75, _LEVEL_SAMPLES)[None, :]
#: Each sample's offset from its edge is dithered over one pixel (golden-ratio steps, so
#: neighbours along the edge differ): rounded to a pixel, an edge along the rows or
#: columns would put every plate sample nearer the edge than every mark sample, or
#: farther, and on a blurred edge that biases the level.
_LEVEL_DITHER = (np.arange(_LEVEL_SAMPLES) * 0.5 * (math.sqrt(5.0) - 1.0)) % 1.0
_LEVEL_DITHER -= _LEVEL_DITHER.mean()
_SIDE_DITHER = np.array([[1.0], [-1.0]]) * _LEVEL_DITHER  # mark inwards, plate outwards
#: The four samples of a crossing's scan line around it, from its last one below.
_AROUND = np.array([-1, 0, 1, 2])
#: A pass has settled when the next would move the vertices by less than this, px ...
_SETTLED_PX = 0.01
#: ... the next moving them by the last move times the level samples' pull: the ramp's
#: slope where they sit against its slope at the edge, for a Gaussian blur of σ =
#: width / 2 (the measured 10–90 % width of a blurred step is ≈ 2σ), times this (the
#: pull measured on rendered edges, defocus σ 1–2 px, is 1.1–1.3 times the Gaussian's).
_LEVEL_PULL = 1.3
#: Level samples, read first in the pass's one pixel gather: 3 × 2 × 21 = 126.
_N_LEVEL = _EDGES * _SIDES * _LEVEL_SAMPLES
#: On a small mark the mark's samples go no deeper than this fraction of the inradius,
#: so that they stay clear of the other two edges.
_MARK_DEPTH_OF_INRADIUS = 0.6

#: A change of the level along an edge is taken when it is this many standard errors
#: from zero.
_SLOPE_SIGNIFICANCE = 3.0

#: A level sample's mean at or above this (0–255) in some channel: the edge is clipped.
_SATURATED = 250.0

# ---- scan lines
#: Scan offsets −w … w of each window width.
_OFFSETS = {w: np.arange(-w, w + 1) for w in range(WINDOW_PX_RANGE[0], WINDOW_PX_RANGE[1] + 1)}
#: Floor of sin φ in the vertex keep-out (w + 1) / sin φ: a sharper corner than 11.5°
#: would keep the whole edge out.
_MIN_SIN_CORNER = 0.2
#: Fewest scan lines an edge may have.
_MIN_SCAN_LINES = 3
#: Fewest points per edge for a line fit with an outlier round.
_MIN_EDGE_POINTS = 4
#: A linear ramp rises from 10 % to 90 % over 0.8 of its length.
_RAMP_10_90 = 0.8

# ---- corners
#: Floor of sin(half the corner angle): a needle corner's sample would run far inside.
_MIN_SIN_HALF = 0.1
#: The corner's mark sample is at most this fraction of the way to the centroid.
_MAX_CORNER_DEPTH = 0.45
#: Each corner sample is a pair of pixels this far apart on the bisector, px.
_CORNER_STEP = 1.0


class EdgeScan(NamedTuple):
    """How one edge is read: consecutive parallel scan lines across it.

    A scan line is an image column (``columns``: the edge is nearer horizontal, the
    position along the line is y) or row (position x); line k of an edge is column or
    row ``first + k``.
    """

    columns: bool
    first: int  #: the first scan line's column (x) or row (y) index
    count: int  #: scan lines
    a: float  #: the edge's current line a x + b y + c = 0, (a, b) unit, inside > 0
    b: float
    c: float
    inward: float  #: +1 if the inside is towards larger position along the scan, else −1
    cos: float  #: |cosine| of scan line and normal: 1 px along the scan is cos px across
    mid: float  #: the edge's midpoint on the scan axis (x on columns, y on rows)


@dataclass(frozen=True)
class EdgeFit:
    """What the edge pass measured; each (3,), edge i opposite vertex i."""

    #: Edge points kept for the line fit.
    n: NDArray[np.int64]
    #: RMS distance of the kept points to their line, px (ideal px with a lens model).
    rms: F64
    #: 10–90 % width of the edge's ramp across it, px (inf: no slope).
    width: F64
    #: Kept points per scan line, 0–1.
    coverage: F64
    #: Mark − plate score beside the edge (> 0), BGR levels.
    contrast: F64
    #: The crossing level: halfway between the mark's and the plate's score.
    level: F64
    #: Brightness of the plate beside the edge: mean B + G + R (grey: the grey level).
    plate: F64
    #: The kept points' centroid (3, 2) and their spread along the line (3,) (standard
    #: deviation, px): with n and rms, how well the line is determined.
    centroid: F64 | None = None
    spread: F64 | None = None
    #: Colour mode: the projection (1, 3) the scores are along (the same for all three
    #: edges); None in grey mode.
    direction: NDArray[np.float32] | None = None
    #: Whether a channel is clipped (near 255) on the mark's or the plate's side: a clipped
    #: ramp's crossing is biased towards the plate, so the edge is less exact than its
    #: residuals say (overexposure).
    saturated: NDArray[np.bool_] | None = None
    #: Standard deviation (3,) of each line's offset from the noise of its crossing
    #: level (px): the level is measured once per edge, so its error moves every point
    #: of the edge alike and the residuals cannot show it.
    level_sd: F64 | None = None
    #: Standard deviation (3,) of each line's angle from the fitted change of the light
    #: along it (rad; 0 where none was fitted).
    tilt_sd: F64 | None = None


class Refined(NamedTuple):
    """A triangle the edge passes fitted and the acceptance tests passed, before the
    labelling: what a Detection holds, in the edges' order (edge i opposite vertex i)."""

    vertices: F64  # (3, 2) image px
    normalized: F64 | None  # (3, 2) undistorted x/z, y/z; None without a camera
    lines: F64  # (3, 3) a, b, c (ideal px with a lens map)
    residuals: F64  # (3,) RMS px
    n_points: NDArray[np.int64]  # (3,)
    edge_width: F64  # (3,) px
    vertex_cov: F64  # (3, 2, 2) px²
    vertex_sigma: float  # px
    contrast: float
    score: float
    saturated: bool


def fit_edges(
    img: NDArray,
    L: Sequence[Line],
    v: Sequence[Point],
    config: DetectorConfig,
    score: MarkScore,
    ideal_map: F64 | None = None,
) -> tuple[list[Line], EdgeFit] | Reason:
    """Edge points of all three edges in one vectorised pass, then one TLS fit per edge.

    img: (H, W, 3) BGR or (H, W) grey uint8; L: three (a, b, c) lines, inside positive,
    and v: three (x, y) vertices, the current triangle in image px; ideal_map: the
    camera's ideal pixel map (height·width, 2) when it has distortion. Returns the three
    fitted lines (ideal px with a lens model, else image px), oriented like L, and what
    was measured; or why not (an edge not there, the window leaving the image).
    """
    H, W = img.shape[:2]
    w = config.window_px
    sides = [
        math.hypot(v[(i + 2) % 3][0] - v[(i + 1) % 3][0], v[(i + 2) % 3][1] - v[(i + 1) % 3][1])
        for i in range(3)
    ]
    area2 = abs(
        (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0])
    )
    # twice the area over the perimeter: the inradius
    mark_depth = min(config.level_offset_px, _MARK_DEPTH_OF_INRADIUS * area2 / sum(sides))
    if jit.enabled():  # the same pass compiled, from this set-up
        return _kernels().fit_edges(img, L, v, sides, mark_depth, config, score, ideal_map)
    plan = _plan(L, v, sides, W, H, config)
    if isinstance(plan, Reason):
        return plan
    level_index = _level_pixels(L, v, mark_depth, config.level_offset_px, W, H)
    if level_index is None:
        return Reason.OUTSIDE

    # Scan lines of all three edges, one row per scan line: pixel (row, col) is read at
    # flat index pos·stride_pos + k·stride_k, k the scan line's own coordinate (its column
    # or row) and pos the position along it (row or column).
    counts = [s.count for s in plan]
    n = sum(counts)
    scan_coef, first = [], []
    o = 0
    for s in plan:
        # The line's position along the scan is −(A k + C) / B: y(x) on columns, x(y) on
        # rows. Per scan line: A, B, C, stride_pos, stride_k.
        scan_coef.append((s.a, s.b, s.c, W, 1.0) if s.columns else (s.b, s.a, s.c, 1.0, W))
        first.append(s.first - o)
        o += s.count
    coef = np.repeat(np.array(scan_coef), counts, axis=0).T  # (5, n)
    k = np.arange(n, dtype=np.float64) + np.repeat(np.array(first, dtype=np.float64), counts)
    pos = np.rint(-(coef[0] * k + coef[2]) / coef[1])[:, None] + _OFFSETS[w]  # (n, 2w + 1)
    index = (pos * coef[3][:, None] + (k * coef[4])[:, None]).astype(np.int64)

    pix = np.take(img.reshape(H * W, -1), np.concatenate([level_index, index.ravel()]), axis=0)
    pix = pix.squeeze()
    by_side = (_EDGES, _SIDES, _LEVEL_SAMPLES)
    if pix.ndim == 2:
        # Colour: the mark's colour must show beside every edge (its chroma above the
        # plate's); the edges are then located along the luma-weighted difference.
        mean_bgr = pix[:_N_LEVEL].reshape(*by_side, 3).sum(axis=2, dtype=np.float64)
        mean_bgr *= 1.0 / _LEVEL_SAMPLES
        delta = mean_bgr[:, 0] - mean_bgr[:, 1]  # (edge, bgr)
        if min((delta @ score.direction).tolist()) <= 0.0:
            return Reason.EDGE_MISSING
        sides_bgr = mean_bgr.sum(axis=0) * (1.0 / _EDGES)  # (side, bgr): the whole triangle
        direction = score.edge_direction(sides_bgr[0], sides_bgr[1])
        scores = score.project(pix, direction)
        plate = mean_bgr[:, 1].sum(axis=1)  # brightness B + G + R
        saturated = mean_bgr.max(axis=(1, 2)) >= _SATURATED
    else:
        direction = None
        scores = score.of(pix)
        grey = pix[:_N_LEVEL].reshape(by_side).sum(axis=2, dtype=np.float64) / _LEVEL_SAMPLES
        plate = grey[:, 1]
        saturated = grey.max(axis=1) >= _SATURATED
    # The plate's brightness is the same all round, unless one "edge" is really an
    # occluder's (checked by the detector).
    samples = scores[:_N_LEVEL].reshape(by_side)
    levels = samples.sum(axis=2) * (1.0 / _LEVEL_SAMPLES)
    squares = (samples * samples).sum(axis=2, dtype=np.float64).tolist()  # pixels' noise
    mark_score, plate_score = levels[:, 0], levels[:, 1]
    contrast = mark_score - plate_score
    contrasts = contrast.tolist()
    if min(contrasts) <= 0.0:
        return Reason.EDGE_MISSING  # the mark must score above its plate beside every edge
    level = 0.5 * (mark_score + plate_score)
    # Signed so that inside is positive and the level 0: per edge the sign, level·sign,
    # the edge's index and its cos, repeated onto its scan lines (contrast > 0: the
    # sign is the scan direction's).
    sign, levels_l = [s.inward for s in plan], level.tolist()
    per_edge = np.array(
        [
            sign,
            [lv * sg for lv, sg in zip(levels_l, sign, strict=True)],
            _EDGE_IDS,
            [s.cos for s in plan],
            [s.mid for s in plan],
        ]
    )
    per_line = np.repeat(per_edge, counts, axis=1)  # (5, n)
    K = 2 * w + 1
    raw = scores[_N_LEVEL:].reshape(n, K)
    # Light that changes along an edge moves the half level with it: its slope along
    # the edge, fitted per edge from the window's two ends on every scan line (mark and
    # plate, or near them); the level samples fix the level at the edge's middle. A gain
    # scales mark, plate and level alike, so the level's slope is the ends' mean's, or
    # q = level / contrast times the slope of their difference. On a blurred edge the
    # ends are on the ramp's tails, and a window sliding across the edge (a line at an
    # angle to it) moves their mean but their difference only to second order: the
    # difference, unless it is the noisier (2q² against ½ per scan line).
    kc = k - per_line[4]
    q = [lv / c for lv, c in zip(levels_l, contrasts, strict=True)]
    if 4.0 * max(x * x for x in q) < 1.0:
        ends = (raw[:, -1] - raw[:, 0]) * per_line[0]  # mark − plate
        factor = q
    else:
        ends = 0.5 * (raw[:, 0] + raw[:, -1])
        factor = [1.0] * _EDGES
    sums = np.add.reduceat(
        np.array((kc, kc * kc, ends, kc * ends, ends * ends)), [0, counts[0], n - counts[2]], axis=1
    ).T.tolist()
    gains, gain_sd = [], []
    for m, (sk, skk, se, ske, see), f in zip(counts, sums, factor, strict=True):
        sxx, sxy, syy = skk - sk * sk / m, ske - sk * se / m, see - se * se / m
        g = sxy / sxx if sxx > 0 else 0.0
        # Only a slope well above its own noise: a fitted slope of noise tilts the line.
        var_g = max(syy - g * sxy, 0.0) / ((m - 2) * sxx) if sxx > 0 else math.inf
        taken = g * g > _SLOPE_SIGNIFICANCE**2 * var_g
        gains.append(f * g if taken else 0.0)
        gain_sd.append(abs(f) * math.sqrt(var_g) if taken else 0.0)
    gain = np.repeat(np.array(gains), counts)
    line_level = (per_line[1] + (gain * kc) * per_line[0])[:, None]
    d = raw * per_line[0][:, None] - line_level
    # First crossing from outside (d < 0) to inside (d ≥ 0) along each scan line.
    cross = (d[:, :-1] < 0) & (d[:, 1:] >= 0)
    j = np.argmax(cross, axis=1)
    hit = np.flatnonzero(cross.ravel()[np.arange(n) * (K - 1) + j])  # lines with a crossing
    j = j[hit]
    before = hit * K + j  # flat index of each crossing's sample before the level
    # The samples before and after it, and one more each way (not used at the ends).
    dm, d0, d1, dp = np.take(d, before[:, None] + _AROUND, mode="clip").T
    frac, shift = _pair_sum_crossing(dm, d0, d1, dp, j, K)
    edge = per_line[2, hit].astype(np.int64)
    # Score per px across the edge: a scan line is within 45° of the normal (cos ≥ 0.7).
    slope = (d1 - d0) / per_line[3, hit]
    if ideal_map is not None:
        # Undistort by the dense map: each point lies between two pixel centres on its
        # scan line, so one linear interpolation along that line is enough.
        i0 = np.take(index, before)
        step = coef[3][hit].astype(np.int64)  # the next pixel along the scan line
        p0, p1 = ideal_map[i0], ideal_map[i0 + step]
        ideal = p0 + frac[:, None] * (p1 - p0)
        x, y = ideal[:, 0], ideal[:, 1]
    else:
        along = np.take(pos, before) + frac  # position along the scan line
        at = k[hit]  # the scan line's own coordinate
        on_column = coef[3][hit] != 1.0
        x = np.where(on_column, at, along)
        y = np.where(on_column, along, at)
    # The level's noise, score: each side's mean of _LEVEL_SAMPLES (fewer distinct pixels
    # on a short edge: they span half of it), the level the mean of the two sides; the
    # samples' scatter is the pixels' noise. A gain error δg tilts the level by δg per
    # scan line, δg·cos per px along the edge. Both times cos: the points' shift is
    # along their scan lines, cos px across the edge per px.
    n_lv = _LEVEL_SAMPLES
    level_sd, tilt = [], []
    for i, (s, sq, lv) in enumerate(zip(plan, squares, levels.tolist(), strict=True)):
        scatter = (sq[0] + sq[1]) / n_lv - lv[0] * lv[0] - lv[1] * lv[1]
        distinct = min(n_lv, 1.0 + 0.5 * sides[i] * max(abs(s.a), abs(s.b)))
        var = scatter / (4.0 * (n_lv - 1) * distinct) * n_lv
        level_sd.append(s.cos * math.sqrt(max(var, 0.0)))
        tilt.append(s.cos * s.cos * gain_sd[i])
    noise = (shift, level_sd, tilt)
    return _fit_three(
        x, y, edge, counts, L, slope, noise, contrast, level, plate, direction, saturated, config
    )


#: The compiled edge pass, imported when first used.
_kernels = jit.lazy_module("tracker.detect.edges_jit")


def _pair_sum_crossing(
    dm: F64, d0: F64, d1: F64, dp: F64, j: NDArray[np.int64], K: int
) -> tuple[F64, F64]:
    """Where each scan line crosses the level, in px from its last sample d0 below it
    (m,), at place j (m,) of the line's K; d1 is the next sample, dm and dp the ones
    before and after those two (level 0, inside positive). The level crossing of the
    sums of neighbouring samples d_i + d_(i+1), which sit at i + ½, linearly
    interpolated; 0–1 from the two samples' linear interpolation where the sums'
    crossing is not among the four (j at the line's ends). Also how far each moves, px
    along its scan line, when the level rises by one (the level's own error moves all
    the points of an edge together).

    Each pixel is its footprint's mean, so a sum of two is the mean over two pixels: the
    edge profile filtered by a 2 px box. That filter's level crossing is the edge's, and
    between its samples it is linear wherever the edge's own ramp fits inside the two
    pixels on either side; so this is exact for a sharp edge at any phase against the
    pixel grid, and for blurred ones to a few thousandths of a pixel. The two samples'
    own linear interpolation is not: on a step that covers a fraction f of a pixel it is
    off by up to 0.086 px, the same on every scan line when the edge runs along the
    rows or columns (a systematic offset of the line, not noise)."""
    mid = d0 + d1  # the sum at j + ½
    # The sums' step across the level: from j − ½ to j + ½ where the sum at j + ½ is
    # above it, else from j + ½ to j + 1½; the crossing is mid / step before j + ½.
    step = np.where(mid >= 0.0, d1 - dm, dp - d0)
    ok = step > np.abs(mid)  # the level is between the two sums
    if K >= 5:
        ok &= (j - 1).view(np.uint64) <= K - 4  # all four samples on the scan line
    else:
        ok[:] = False
    if ok.all():
        return 0.5 - mid / step, 2.0 / step  # the sums have the level twice
    step = np.where(ok, step, 1.0)
    return (
        np.where(ok, 0.5 - mid / step, d0 / (d0 - d1)),
        np.where(ok, 2.0 / step, 1.0 / (d1 - d0)),
    )


def settled_px(lines: Sequence[Line], fit: EdgeFit, config: DetectorConfig) -> float:
    """How far the vertices (px) may have moved in the pass that fitted ``lines`` (three
    (a, b, c)) and ``fit`` for another pass to move them by less than _SETTLED_PX:
    infinite on sharp edges.

    On a blurred edge the samples the pass placed around the line it started from are
    on the ramp's tails: the level samples, level_offset_px from it, and the scan
    window's ends, window_px along the scan, from which the light's change along the
    edge is fitted. So the level, and the line, follow where that line was: a line δ
    off comes out about δ·exp(−o²/2σ²) off (measured: 0.23 δ at defocus σ 2 px, 0.09 δ
    at 1.5 px, 0.008 δ at 1 px, through the level samples)."""
    return _settled_px(
        lines,
        fit.width.tolist(),
        config.max_edge_width_px,
        config.level_offset_px,
        config.window_px,
    )


def _settled_px(
    lines: Sequence[Line],
    widths: Sequence[float],
    max_edge_width_px: float,
    level_offset_px: float,
    window_px: int,
) -> float:
    """:func:`settled_px` of the three lines and their edges' widths (px), in plain
    floats (compiled as is by the edge pass's kernels)."""
    pull = 0.0
    for i in range(3):
        a, b = lines[i][0], lines[i][1]
        sigma = 0.5 * min(widths[i], max_edge_width_px)
        if sigma > 0:
            # the window's ends are window_px along a scan line within 45° of the normal
            o = min(level_offset_px, window_px * max(abs(a), abs(b)))
            pull = max(pull, _LEVEL_PULL * math.exp(-0.5 * (o / sigma) ** 2))
    if pull >= 1.0:
        return 0.0
    return math.inf if pull <= 0.0 else _SETTLED_PX * (1.0 - pull) / pull


def _plan(
    L: Sequence[Line],
    v: Sequence[Point],
    sides: list[float],
    W: int,
    H: int,
    config: DetectorConfig,
) -> list[EdgeScan] | Reason:
    """The scan lines of each edge (side i opposite vertex i, length sides[i] px), or why
    not: an edge with too few clear of its vertices, a window that would leave the image."""
    plan = []
    for i in range(3):
        a, b, c = L[i]
        status, columns, first, count, inward, cos, mid = _plan_edge(
            i, a, b, c, v, sides[i], W, H, config.window_px, config.vertex_clearance_px
        )
        if status != _PLAN_OK:
            return _PLAN_REASONS[status]
        plan.append(EdgeScan(columns, first, count, a, b, c, inward, cos, mid))
    return plan


_PLAN_OK, _PLAN_TOO_SMALL, _PLAN_OUTSIDE = 0, 1, 2
_PLAN_REASONS = {_PLAN_TOO_SMALL: Reason.TOO_SMALL, _PLAN_OUTSIDE: Reason.OUTSIDE}


def _plan_edge(
    i: int,
    a: float,
    b: float,
    c: float,
    v: Sequence[Point],
    side: float,
    W: int,
    H: int,
    w: int,
    clearance: float,
) -> tuple[int, bool, int, int, float, float, float]:
    """Edge i's scan lines (its line a x + b y + c = 0, length side px, of the triangle
    v, three (x, y)): status (_PLAN_OK, _PLAN_TOO_SMALL, _PLAN_OUTSIDE), then EdgeScan's
    columns, first, count, inward, cos, mid. Plain floats, compiled as is by the edge
    pass's kernels (v an array there), so both paths plan alike."""
    p, q = v[(i + 1) % 3], v[(i + 2) % 3]
    columns = abs(b) >= abs(a)  # edge more horizontal than vertical: scan columns
    lo, hi = (p[0], q[0]) if columns else (p[1], q[1])
    if lo > hi:
        lo, hi = hi, lo
    # Keep the window off the neighbouring edges: near a vertex of interior angle
    # φ they are within w px of this edge for (w + 1) / sin φ px along it.
    ux, uy = (q[0] - p[0]) / side, (q[1] - p[1]) / side
    clear = clearance
    for j in ((i + 1) % 3, (i + 2) % 3):
        ox, oy = v[j][0] - v[i][0], v[j][1] - v[i][1]
        sin_phi = abs(ux * oy - uy * ox) / math.hypot(ox, oy)
        clear = max(clear, (w + 1) / max(sin_phi, _MIN_SIN_CORNER))
    clear *= (hi - lo) / side  # along the edge → along the scan axis
    start, stop = math.ceil(lo + clear), math.floor(hi - clear)
    if stop - start + 1 < _MIN_SCAN_LINES:
        return _PLAN_TOO_SMALL, columns, 0, 0, 0.0, 0.0, 0.0
    # The window must stay in the image: its ends are at the line's extremes.
    A, B = (a, b) if columns else (b, a)
    end0, end1 = -(A * start + c) / B, -(A * stop + c) / B
    if round(min(end0, end1)) - w < 0 or round(max(end0, end1)) + w >= (H if columns else W):
        return _PLAN_OUTSIDE, columns, 0, 0, 0.0, 0.0, 0.0
    inward = (1.0 if b > 0 else -1.0) if columns else (1.0 if a > 0 else -1.0)
    cos = abs(b) if columns else abs(a)
    return _PLAN_OK, columns, start, stop - start + 1, inward, cos, 0.5 * (lo + hi)


def _level_pixels(
    L: Sequence[Line],
    v: Sequence[Point],
    mark_depth: float,
    plate_offset: float,
    W: int,
    H: int,
) -> NDArray[np.int64] | None:
    """Flat pixel indices (42,) of the level samples, in (edge, side: mark then plate,
    sample along the edge) order: mark_depth px inside and plate_offset px outside each
    edge. None if one is outside the image."""
    # Per edge: base point p, direction q − p, inward normal (a, b).
    geometry = np.array(
        [
            (
                v[(i + 1) % 3][0],
                v[(i + 1) % 3][1],
                v[(i + 2) % 3][0] - v[(i + 1) % 3][0],
                v[(i + 2) % 3][1] - v[(i + 1) % 3][1],
                L[i][0],
                L[i][1],
            )
            for i in range(3)
        ]
    )
    # (side, sample): along the inward normal; a shallow mark side dithers less
    dither = _SIDE_DITHER
    if mark_depth < plate_offset:
        dither = np.array([[mark_depth / plate_offset], [-1.0]]) * _LEVEL_DITHER
    offsets = np.array([[mark_depth], [-plate_offset]]) + dither
    # (edge, x/y, side, sample)
    pts = np.rint(
        geometry[:, 0:2, None, None]
        + geometry[:, 2:4, None, None] * _LEVEL_T[:, None, :]
        + geometry[:, 4:6, None, None] * offsets
    )
    if pts.min() < 0 or pts[:, 0].max() >= W or pts[:, 1].max() >= H:
        return None
    return (pts[:, 1] * W + pts[:, 0]).astype(np.int64).ravel()


def _fit_three(
    x: F64,
    y: F64,
    edge: NDArray[np.int64],
    counts: list[int],
    L_ref: Sequence[Line],
    slope: F64,
    noise: tuple[F64, list[float], list[float]],
    contrast: F64,
    level: F64,
    plate: F64,
    direction: NDArray[np.float32] | None,
    saturated: NDArray[np.bool_],
    config: DetectorConfig,
) -> tuple[list[Line], EdgeFit] | Reason:
    """Fit lines 0, 1, 2 to their points (x, y) (N,), sorted by edge id ``edge``, with
    one round of outlier rejection; counts: scan lines per edge (≥ 3); slope: (N,)
    score per px across the edge at each point; noise: each point's shift (N,) along its
    scan line per unit of level, px, and per edge the level's standard deviation and
    that of its tilt along the edge (score, score per px) times the scan lines' cos:
    with the mean shift, the fit's level_sd and tilt_sd; the rest is passed on to the fit.
    Lines come oriented like L_ref."""
    n = np.bincount(edge, minlength=3).tolist()
    least = config.min_hit_fraction
    if any(c < max(_MIN_EDGE_POINTS, least * m) for c, m in zip(n, counts, strict=True)):
        return Reason.EDGE_MISSING
    starts = np.array([0, n[0], n[0] + n[1]])  # each edge's points are together
    moments = point_moments(x, y)
    fitted = tls_lines(np.add.reduceat(moments, starts, axis=1))
    if fitted is None:
        return Reason.EDGE_MISSING
    lines, rms = fitted
    res = np.abs(lines[edge, 0] * x + lines[edge, 1] * y + lines[edge, 2])
    keep = res <= np.maximum(config.outlier_rms * rms, config.min_outlier_px)[edge]
    kept = np.bincount(edge, keep, 3)
    if min(kept.tolist()) < _MIN_EDGE_POINTS:
        return Reason.EDGE_MISSING
    sums = np.add.reduceat(moments * keep, starts, axis=1)
    if not keep.all():
        fitted = tls_lines(sums)
        if fitted is None:
            return Reason.EDGE_MISSING
        lines, rms = fitted
    mx, my, vxx, vyy, _ = covariance(*sums)
    # The points' spread along their line: all their variance but the residuals'.
    spread = np.sqrt(np.maximum(vxx + vyy - rms * rms, 0.0))
    out = []
    for i, (a, b, c) in enumerate(lines.tolist()):
        if a * L_ref[i][0] + b * L_ref[i][1] < 0:
            a, b, c = -a, -b, -c
        out.append((a, b, c))
    # Edge width from the mean slope at the crossings, as if the ramp were linear; the
    # level's error moves the kept points by their mean shift (noise).
    shift, level_sd, tilt = noise
    means = np.add.reduceat(np.array((slope, shift)) * keep, starts, axis=1) / kept
    mean_slope, moved = means.tolist()  # kept ≥ 4
    width = np.array(
        [
            _RAMP_10_90 * abs(c) / s if s > 0 else math.inf
            for c, s in zip(contrast.tolist(), mean_slope, strict=True)
        ]
    )
    coverage = kept / np.array(counts)
    fit = EdgeFit(
        kept.astype(np.int64), rms, width, coverage, contrast, level, plate,
        np.array((mx, my)).T, spread, direction, saturated,
        np.array([m * s for m, s in zip(moved, level_sd, strict=True)]),
        np.array([m * t for m, t in zip(moved, tilt, strict=True)]),
    )  # fmt: skip
    return out, fit


def vertex_covariance(
    lines: Sequence[Line], fit: EdgeFit, config: DetectorConfig
) -> tuple[F64, float]:
    """Covariance (3, 2, 2) of the vertices, px², from the three line fits, and the
    largest standard deviation in it (px).

    Each line's offset u px along it from its points' centroid has variance

        f · rms²/n · (1 + u²/spread²) + level_sd² + (tilt_sd · u)² + floor²

    f = config.vertex_fit_scale, floor = config.vertex_floor_px: the fit's own term
    (offset rms/√n at the centroid, angle rms/(√n·spread)), the crossing level's noise,
    shared by all the points of the edge, then what a gain fitted along the edge adds,
    and a floor for what stays systematic. Vertex i moves with lines i+1 and i+2
    through the inverse of their normals; the three edges' errors are independent.
    Plain floats: three 2×2 problems (the kernel path computes it in its edge passes:
    edges_jit._refine)."""
    scale, floor2 = config.vertex_fit_scale, config.vertex_floor_px**2
    centroid = fit.centroid.tolist()
    level = [0.0] * 3 if fit.level_sd is None else fit.level_sd.tolist()
    tilt = [0.0] * 3 if fit.tilt_sd is None else fit.tilt_sd.tolist()
    out = np.empty((3, 2, 2))
    worst = _vertex_covariance(
        lines,
        [c[0] for c in centroid],
        [c[1] for c in centroid],
        fit.rms.tolist(),
        fit.n.tolist(),
        fit.spread.tolist(),
        level,
        tilt,
        scale,
        floor2,
        out,
    )
    return out, math.sqrt(worst)


def _vertex_covariance(
    lines: Sequence[Sequence[float]],
    cx: Sequence[float],
    cy: Sequence[float],
    rms: Sequence[float],
    n: Sequence[int],
    spread: Sequence[float],
    level: Sequence[float],
    tilt: Sequence[float],
    scale: float,
    floor2: float,
    out: F64,
) -> float:
    """:func:`vertex_covariance` of the three lines and their fits' per-edge terms (3,)
    each, into out (3, 2, 2); the largest variance in it (px²). Plain floats (compiled
    as is by the edge pass's kernels)."""
    worst = 0.0
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        a1, b1, c1 = lines[j][0], lines[j][1], lines[j][2]
        a2, b2, c2 = lines[k][0], lines[k][1], lines[k][2]
        det = a1 * b2 - b1 * a2
        x, y = (b1 * c2 - c1 * b2) / det, (c1 * a2 - a1 * c2) / det  # the vertex
        var0 = var1 = 0.0
        for side in range(2):
            e, a, b = (j, a1, b1) if side == 0 else (k, a2, b2)
            u = (x - cx[e]) * -b + (y - cy[e]) * a  # along the line from its centroid
            s2 = max(spread[e] * spread[e], 1e-12)
            fitted = scale * rms[e] * rms[e] / max(n[e], 1) * (1.0 + u * u / s2)
            var = fitted + level[e] ** 2 + (tilt[e] * u) ** 2 + floor2
            if side == 0:
                var0 = var
            else:
                var1 = var
        # inv(A) = [[b2, -b1], [-a2, a1]] / det for A = [[a1, b1], [a2, b2]]
        p, q, r, t = b2 / det, -b1 / det, -a2 / det, a1 / det
        sxx = p * p * var0 + q * q * var1
        syy = r * r * var0 + t * t * var1
        sxy = p * r * var0 + q * t * var1
        h = 0.5 * (sxx - syy)
        worst = max(worst, 0.5 * (sxx + syy) + math.sqrt(h * h + sxy * sxy))
        out[i, 0, 0], out[i, 0, 1], out[i, 1, 0], out[i, 1, 1] = sxx, sxy, sxy, syy
    return worst


def corners_ok(
    img: NDArray, v: Sequence[Point], fit: EdgeFit, score: MarkScore, config: DetectorConfig
) -> bool:
    """Whether each corner of the fitted triangle v (three (x, y), image px) is really
    there: mark just inside it, plate just beyond it. An occluder that cuts a corner
    leaves three good lines (two edges and its own) but an empty corner."""
    if jit.enabled():
        return _kernels().corners_ok(img, v, fit, score, config)
    H, W = img.shape[:2]
    gx, gy = (v[0][0] + v[1][0] + v[2][0]) / 3.0, (v[0][1] + v[1][1] + v[2][1]) / 3.0
    level, contrast = sum(fit.level.tolist()) / 3.0, sum(fit.contrast.tolist()) / 3.0
    # A blurred corner is rounded: move the samples out of its blur (half the ramp).
    blur = 0.5 * min(max(fit.width.tolist()), config.max_edge_width_px)
    rows, cols = [], []  # per corner: two mark samples, then two plate samples
    for i in range(3):
        px, py = v[i]
        dx, dy = gx - px, gy - py  # towards the centroid: inside the corner
        dist = math.hypot(dx, dy)
        # Half the interior angle at this vertex, from the two adjacent edges.
        a = v[(i + 1) % 3][0] - px, v[(i + 1) % 3][1] - py
        b = v[(i + 2) % 3][0] - px, v[(i + 2) % 3][1] - py
        cosang = (a[0] * b[0] + a[1] * b[1]) / (math.hypot(*a) * math.hypot(*b))
        half = 0.5 * math.acos(max(-1.0, min(1.0, cosang)))
        # corner_inset_px off both edges on the bisector (the centroid is near it), and
        # short of the centroid
        depth = min(
            (config.corner_inset_px + blur) / max(math.sin(half), _MIN_SIN_HALF),
            _MAX_CORNER_DEPTH * dist,
        )
        out = config.corner_outset_px + blur
        # Two pixels each, one deeper than the other: a pixel's noise is not a corner.
        for t in (depth, depth + _CORNER_STEP, -out, -out - _CORNER_STEP):
            qx, qy = round(px + t * dx / dist), round(py + t * dy / dist)
            if not (0 <= qx < W and 0 <= qy < H):
                return False
            rows.append(qy)
            cols.append(qx)
    pix = img[rows, cols]
    at = score.of(pix) if fit.direction is None else score.project(pix, fit.direction)
    s = (at.reshape(3, 2, 2).sum(axis=2) * 0.5 - level) / contrast  # mark +½, plate −½
    inside, beyond = s[:, 0], s[:, 1]
    m = config.corner_margin
    return bool(inside.min() > m and beyond.max() < -m)

"""The triangle detector: the seed's scanline edge search, line fits, subpixel vertices.

Seed 001 §4 finds the tool triangle by walking columns from a pixel inside the mark,
taking the upper and lower boundary of the mark on each column (table 1), splitting the
two boundary chains into left/right lines and fusing the pair with the most similar
slopes (table 2); the three lines intersect in the vertices. This module keeps that
structure and makes it exact and fast:

* **Score.** Each pixel's colour is projected onto the mark's chroma direction (the
  mark colour minus its grey component): a linear function of the pixel, so on an edge
  pixel it is linear in the mark's coverage, zero for any neutral colour whatever the
  light, and scaled — not shifted — by illumination gain. Grey mode uses the intensity.
* **Acquisition** (no track): a coarse chroma mask at 1/4 resolution finds candidate
  blobs; each is scanned at full resolution along columns *and* rows (table 1, both
  axes, so a vertical or horizontal edge is always seen by one of them); each axis's two
  chains are split at the best breakpoint and the more collinear pair fused (table 2);
  the axis whose split is cleanest wins. That gives three lines to ±½ px.
* **Subpixel edges.** Along every scan line crossing an edge, within a few pixels of the
  current line, the score crosses the level halfway between the plate and the mark
  (measured beside that edge, so gradients in the light do not bias it); linear
  interpolation of that crossing is the edge point. Each edge is scanned along the image
  axis nearer its normal, so near-vertical edges are as exact as horizontal ones. Total
  least squares with one round of outlier rejection fits each line.
* **Tracking.** With a previous detection, the lines are predicted (constant velocity of
  the vertices) and only scan lines near them are read: the cost is set by the mark's
  size, not the image's.

Coordinates are pixels, OpenCV's convention (pixel centres at integers). Vertices are
labelled P0 (apex: the vertex opposite the base of the configured geometry), P1, P2 in
the order that gives a front view of the configured points a positive image orientation.
A frame gives no detection — not a wrong one — when the mark is partly outside the image,
occluded, too small, too blurred, or when two candidates are equally good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker.marks import TOOL_TRIANGLE, front_orientation

F64 = NDArray[np.float64]

_DEFAULT_POINTS = tuple(map(tuple, TOOL_TRIANGLE.tolist()))


@dataclass(frozen=True)
class DetectorConfig:
    """Detector settings. Lengths in pixels of the full-resolution image."""

    color_bgr: tuple[int, int, int] = (20, 110, 240)
    #: "color" (chroma projection), or "grey" for mono cameras.
    mode: str = "color"
    #: In grey mode: is the mark darker or brighter than its plate?
    grey_polarity: str = "dark"
    #: The mark's three points in the tool frame (m), P0 first; used to label vertices.
    model_points: tuple[tuple[float, float, float], ...] = _DEFAULT_POINTS
    #: The side the mark is seen from, as a tool-frame direction (its printed face).
    front: tuple[float, float, float] = (0.0, 0.0, 1.0)
    #: A pixel is "mark" in the coarse mask when its chroma ratio is above this fraction
    #: of the mark colour's (acquisition only; the subpixel level is measured).
    mask_fraction: float = 0.5
    min_side_px: float = 12.0
    max_edge_width_px: float = 4.0
    max_residual_px: float = 0.35
    min_coverage: float = 0.7
    #: Scan window half-width around the current line, and vertex keep-out, pixels.
    window_px: int = 3
    vertex_clearance_px: float = 2.5
    border_px: int = 2
    acquire_scale: int = 4
    #: A second candidate scoring at least this fraction of the best: ambiguous, none.
    ambiguity_ratio: float = 0.85
    #: The plate beside the three edges must be this uniform (darkest / brightest).
    plate_consistency: float = 0.75

    def __post_init__(self) -> None:
        if self.mode not in ("color", "grey"):
            raise ValueError(f"detector mode: {self.mode!r} (use 'color' or 'grey')")
        if self.grey_polarity not in ("dark", "bright"):
            raise ValueError(f"detector grey_polarity: {self.grey_polarity!r}")
        if np.asarray(self.model_points).shape != (3, 3):
            raise ValueError("detector model_points: expected 3 points (x, y, z)")
        front_orientation(self.model_points, self.front)  # raises if not across the plane
        if not 1 <= self.window_px <= 8:
            raise ValueError(f"detector window_px: {self.window_px} (1–8)")
        if not 1 <= self.acquire_scale <= 16:
            raise ValueError(f"detector acquire_scale: {self.acquire_scale} (1–16)")
        if not self.min_side_px >= 4:
            raise ValueError(f"detector min_side_px: {self.min_side_px} (≥ 4)")


@dataclass(frozen=True)
class Detection:
    """One triangle found in one frame.

    vertices: (3, 2) pixels, rows P0 (apex), P1, P2.
    residuals: (3,) RMS distance of edge points to their line (px; undistorted px when the
    detector has a lens model), edge i opposite Pi.
    n_points: (3,) edge points used per edge. edge_width: (3,) 10–90 % width (px).
    contrast: mark − plate score. score: 0–1. tracked: found from the previous frame's
    prediction (else full-frame acquisition). label_margin: how much better the chosen
    labelling fits the configured shape than the next (0 = any labelling fits).
    """

    vertices: F64
    residuals: F64
    n_points: NDArray[np.int64]
    edge_width: F64
    contrast: float
    score: float
    tracked: bool
    label_margin: float
    #: (3, 3) a x + b y + c = 0, (a, b) unit, inside > 0 (undistorted px with a lens model)
    lines: F64 = field(repr=False)
    #: (3, 2) undistorted normalised coordinates (x/z, y/z) of the vertices, when the
    #: detector has a camera model; P3P takes these.
    normalized: F64 | None = None


# ------------------------------------------------------------------------ geometry


_LEVEL_T = np.linspace(0.25, 0.75, 7)[None, :]
_OFFS = {w: np.arange(-w, w + 1) for w in range(1, 9)}


def _lines_from(v):
    """Three (a, b, c) lines of a triangle given as three (x, y); line i opposite vertex i,
    (a, b) unit, positive inside. None if degenerate."""
    out = []
    for i in range(3):
        p, q, r = v[(i + 1) % 3], v[(i + 2) % 3], v[i]
        dx, dy = q[0] - p[0], q[1] - p[1]
        n = math.hypot(dx, dy)
        if not n > 0:
            return None
        a, b = -dy / n, dx / n
        c = -(a * p[0] + b * p[1])
        if a * r[0] + b * r[1] + c < 0:
            a, b, c = -a, -b, -c
        out.append((a, b, c))
    return out


def _vertices_from(L):
    """Three (x, y) vertices from three lines; None if two are parallel."""
    out = []
    for i in range(3):
        a1, b1, c1 = L[(i + 1) % 3]
        a2, b2, c2 = L[(i + 2) % 3]
        z = a1 * b2 - b1 * a2
        if abs(z) < 1e-12:
            return None
        out.append(((b1 * c2 - c1 * b2) / z, (c1 * a2 - a1 * c2) / z))
    return out


def _signed_area(v: F64) -> float:
    a, b = v[1] - v[0], v[2] - v[0]
    return 0.5 * float(a[0] * b[1] - a[1] * b[0])


def _tls(x: F64, y: F64) -> tuple[F64, float]:
    """Total least squares line (a, b, c) through points, and the RMS residual."""
    n = x.size
    mx, my = x.mean(), y.mean()
    dx, dy = x - mx, y - my
    sxx, syy, sxy = (dx * dx).sum(), (dy * dy).sum(), (dx * dy).sum()
    # Normal = eigenvector of the smaller eigenvalue of the scatter matrix.
    theta = 0.5 * math.atan2(2 * sxy, sxx - syy)  # direction of the line
    a, b = -math.sin(theta), math.cos(theta)
    lam = max(0.0, 0.5 * (sxx + syy) - math.hypot(0.5 * (sxx - syy), sxy))
    return np.array([a, b, -(a * mx + b * my)]), math.sqrt(lam / n)


def _sums(x: F64, y: F64, starts: NDArray, keep: NDArray | None = None):
    """Per-line sums (n, Σx, Σy, Σx², Σy², Σxy), each (3,), for points grouped by line
    (line i's points from starts[i] on): one reduceat, no BLAS."""
    M = np.stack((np.ones_like(x), x, y, x * x, y * y, x * y))
    if keep is not None:
        M *= keep
    return np.add.reduceat(M, starts, axis=1)


def _tls_from_sums(n, sx, sy, sxx, syy, sxy):
    """TLS lines (3, 3) and RMS residuals (3,) from per-line sums (each (3,))."""
    lines, rms = [], []
    for c, x, y, xx, yy, xy in zip(n.tolist(), sx.tolist(), sy.tolist(), sxx.tolist(),
                                    syy.tolist(), sxy.tolist(), strict=True):  # fmt: skip
        if c <= 0:
            return None, None
        mx, my = x / c, y / c
        vxx, vyy, vxy = xx / c - mx * mx, yy / c - my * my, xy / c - mx * my
        theta = 0.5 * math.atan2(2.0 * vxy, vxx - vyy)  # direction of the line
        a, b = -math.sin(theta), math.cos(theta)
        lam = 0.5 * (vxx + vyy) - math.hypot(0.5 * (vxx - vyy), vxy)
        lines.append((a, b, -(a * mx + b * my)))
        rms.append(math.sqrt(max(lam, 0.0)))
    return np.array(lines), np.array(rms)


def _fit_three(x, y, e, n_lines, L_ref, slope, contrast):
    """Fit lines 0, 1, 2 to their points (edge ids e) with one round of outlier rejection.

    Returns (three (a, b, c) lines oriented like L_ref, stats) or None.
    """
    n = np.bincount(e, minlength=3).tolist()
    if any(c < max(4, 0.3 * m) for c, m in zip(n, n_lines.tolist(), strict=True)):
        return None
    starts = np.array([0, n[0], n[0] + n[1]])  # e is sorted: each line's points are together
    lines, rms = _tls_from_sums(*_sums(x, y, starts))
    if lines is None:
        return None
    res = np.abs(lines[e, 0] * x + lines[e, 1] * y + lines[e, 2])
    keep = res <= np.maximum(3.0 * rms, 0.25)[e]
    nk = np.bincount(e, keep, 3)
    if min(nk.tolist()) < 4:
        return None
    if not keep.all():
        lines, rms = _tls_from_sums(*_sums(x, y, starts, keep))
        if lines is None:
            return None
    out = []
    for i, (a, b, c) in enumerate(lines.tolist()):
        if a * L_ref[i][0] + b * L_ref[i][1] < 0:
            a, b, c = -a, -b, -c
        out.append((a, b, c))
    # Edge width from the mean slope at the crossings (10–90 % of a linear ramp).
    mean_slope = (np.bincount(e, slope * keep, 3) / np.maximum(nk, 1)).tolist()
    width = np.array(
        [
            0.8 * abs(c) / s if s > 0 else math.inf
            for c, s in zip(contrast.tolist(), mean_slope, strict=True)
        ]
    )
    stats = {"n": nk.astype(np.int64), "rms": rms, "width": width,
             "coverage": nk / np.maximum(n_lines, 1), "contrast": contrast}  # fmt: skip
    return out, stats


# -------------------------------------------------------------------------- labels


class _Labeler:
    """Orders three image vertices as P0, P1, P2 of the configured geometry."""

    def __init__(self, model_points, front) -> None:
        P = np.asarray(model_points, dtype=np.float64)
        self.orientation = front_orientation(P, front)
        sides = np.array([np.linalg.norm(P[(i + 1) % 3] - P[(i + 2) % 3]) for i in range(3)])
        self.log_sides = np.log(sides / sides.sum())

    def __call__(self, v: F64) -> tuple[F64, float, bool]:
        """Labelled vertices, label margin, and whether a mirrored view fits better."""
        if _signed_area(v) * self.orientation < 0:
            v = v[[0, 2, 1]]
        mirror = v[[0, 2, 1]]

        def costs(u: F64) -> list[tuple[float, F64]]:
            out = []
            for r in range(3):
                w = np.roll(u, -r, axis=0)
                s = np.array([np.linalg.norm(w[(i + 1) % 3] - w[(i + 2) % 3]) for i in range(3)])
                c = float(np.sum((np.log(s / s.sum()) - self.log_sides) ** 2))
                out.append((c, w))
            return sorted(out, key=lambda e: e[0])

        front, back = costs(v), costs(mirror)
        best, second = front[0], front[1]
        mirrored = back[0][0] + 1e-3 < best[0] and back[0][0] < 0.25 * best[0]
        return best[1], second[0] - best[0], mirrored


# ------------------------------------------------------------------------ detector


class TriangleDetector:
    """Finds the tool triangle; keeps the last detection to track it in the next frame.

    Not thread-safe: one instance per camera stream.
    """

    def __init__(self, config: DetectorConfig | None = None, camera=None) -> None:
        """camera: a :class:`tracker.camera.CameraModel`; with lens distortion, edge points
        are undistorted before the line fits (edges are straight only in the undistorted
        image) and detections carry normalised vertex coordinates."""
        self.config = cfg = config or DetectorConfig()
        self.camera = camera
        self._lens = camera is not None and camera.has_distortion
        self._map: F64 | None = None
        if camera is not None:
            K = camera.K
            self._kk = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
            self._dd = tuple(float(d) for d in camera.D)
            if self._lens:  # build the undistortion map now, not in the first frame
                self._ideal_map(camera.height, camera.width)
        c = np.asarray(cfg.color_bgr, dtype=np.float64)
        if cfg.mode == "color":
            chroma = c - c.mean()
            norm = np.linalg.norm(chroma)
            if norm < 20:
                raise ValueError(f"detector color_bgr {cfg.color_bgr}: too grey for colour mode")
            self._u = chroma / norm
            self._mark_ratio = float(self._u @ c / c.sum())
        else:
            self._u = np.full(3, (1.0 if cfg.grey_polarity == "bright" else -1.0) / 3.0)
            self._mark_ratio = 0.0
        self._u32 = self._u.astype(np.float32).reshape(1, 3)
        self._label = _Labeler(cfg.model_points, cfg.front)
        self._last: Detection | None = None
        self._prev_vertices: F64 | None = None
        self._last_t: int | None = None
        self._prev_t: int | None = None

    def reset(self) -> None:
        self._last = self._prev_vertices = None
        self._last_t = self._prev_t = None

    def relabel(self, shift: int) -> None:
        """Rotate the tracked labels by ``shift`` (new Pi = old P(i + shift)): when the
        pose stage finds, from a prior, that the acquisition labelled the mark wrongly."""
        if self._last is None or shift % 3 == 0:
            return
        order = [(i + shift) % 3 for i in range(3)]
        d = self._last
        self._last = replace(
            d,
            vertices=d.vertices[order],
            residuals=d.residuals[order],
            n_points=d.n_points[order],
            edge_width=d.edge_width[order],
            lines=d.lines[order],
            normalized=None if d.normalized is None else d.normalized[order],
            label_margin=math.inf,
        )
        if self._prev_vertices is not None:
            self._prev_vertices = self._prev_vertices[order]

    # ------------------------------------------------------------------ public

    def detect(self, image: NDArray, t_ns: int | None = None) -> Detection | None:
        """Detect in one frame (H, W, 3) BGR or (H, W) grey uint8; None if not found.

        Never raises for a bad image: wrong shapes or types give None.
        """
        img = self._check(image)
        if img is None:
            self.reset()
            return None
        det = None
        if self._last is not None:
            pred = self._predict(t_ns)
            det = self._refine(img, pred, tracked=True)
        if det is None:
            det = self._acquire(img)
        if det is None:
            self.reset()
            return None
        self._prev_vertices = None if self._last is None else self._last.vertices
        self._prev_t, self._last_t = self._last_t, t_ns
        self._last = det
        return det

    # ---------------------------------------------------------------- internals

    def _check(self, image) -> NDArray | None:
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            return None
        cfg = self.config
        if image.ndim not in (2, 3) or min(image.shape[:2]) < max(
            2 * cfg.min_side_px, 4 * cfg.acquire_scale
        ):
            return None
        if image.ndim == 3 and image.shape[2] in (3, 4):
            img = image[:, :, :3]
            if self.config.mode == "grey":
                img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY)
        elif image.ndim == 2:
            if self.config.mode == "color":
                return None  # colour mark, mono image: nothing to find
            img = image
        else:
            return None
        if self.camera is not None and img.shape[:2] != (self.camera.height, self.camera.width):
            return None  # not the image this camera model describes
        return img

    def _score(self, pix: NDArray) -> NDArray:
        """Score of pixels (..., 3) or (...) uint8.

        cv2.transform, not ``@``: a matrix product goes to BLAS, whose worker threads
        then spin on the cores the tracker needs (float32 is ample: 1e-5 px of edge).
        """
        if pix.ndim and pix.shape[-1] == 3 and self.config.mode == "color":
            flat = pix.reshape(-1, 1, 3).astype(np.float32)
            return cv2.transform(flat, self._u32).reshape(pix.shape[:-1])
        return pix * (3.0 * self._u[0])

    def _predict(self, t_ns: int | None) -> F64:
        v = self._last.vertices
        if self._prev_vertices is None:
            return v
        f = 1.0
        if t_ns is not None and self._last_t is not None and self._prev_t is not None:
            dt_prev = self._last_t - self._prev_t
            if dt_prev > 0:
                f = min(3.0, max(0.0, (t_ns - self._last_t) / dt_prev))
        return v + f * (v - self._prev_vertices)

    # ------------------------------------------------------------ subpixel fit

    def _refine(self, img, vertices: F64, tracked: bool) -> Detection | None:
        """Fit the three edges near the triangle ``vertices`` (3, 2); validate.

        The per-edge set-up is plain float arithmetic (three edges do not pay for NumPy's
        call overhead); NumPy does the pixel reads and the crossings, all edges at once.
        """
        cfg = self.config
        H, W = img.shape[:2]
        v = [(float(x), float(y)) for x, y in vertices]
        m = cfg.border_px + cfg.window_px + 1
        for x, y in v:
            if not (m <= x <= W - 1 - m and m <= y <= H - 1 - m):
                return None  # partly outside the image (or about to be), or not finite
        L = _lines_from(v)
        if L is None:
            return None
        stats = None
        for _ in range(3):
            fit = self._fit_lines(img, L, v)
            if fit is None:
                return None
            L_fit, stats = fit  # in undistorted pixels when there is a lens model
            v_ideal = _vertices_from(L_fit)
            if v_ideal is None:
                return None
            v_new = self._distort(v_ideal) if self._lens else v_ideal
            moved = max(
                max(abs(p[0] - q[0]), abs(p[1] - q[1])) for p, q in zip(v, v_new, strict=True)
            )
            v = v_new
            L = L_fit if not self._lens else _lines_from(v)  # scan windows follow the chords
            if L is None:
                return None
            # The crossings do not depend on where the window sits as long as it holds
            # the edge: another pass only helps when the lines moved by a pixel or more.
            if moved < 1.0:
                break
        if not self._corners_ok(img, v, stats):
            return None
        normalized = None
        if self.camera is not None:
            fx, fy, cx, cy = self._kk
            normalized = np.array([((x - cx) / fx, (y - cy) / fy) for x, y in v_ideal])
        return self._validate(np.array(v), np.array(L_fit), stats, tracked, H, W, normalized)

    def _corners_ok(self, img, v, stats) -> bool:
        """Each corner of the fitted triangle must really be there: mark just inside it,
        plate just beyond it. An occluder that cuts a corner leaves three good lines
        (two edges and its own) but an empty corner."""
        H, W = img.shape[:2]
        cx, cy = (v[0][0] + v[1][0] + v[2][0]) / 3.0, (v[0][1] + v[1][1] + v[2][1]) / 3.0
        level, contrast = sum(stats["level"].tolist()) / 3.0, sum(stats["contrast"].tolist()) / 3.0
        pts = []
        for i in range(3):
            px, py = v[i]
            dx, dy = cx - px, cy - py
            dist = math.hypot(dx, dy)
            # Half the interior angle at this vertex, from the two adjacent edges.
            a = v[(i + 1) % 3][0] - px, v[(i + 1) % 3][1] - py
            b = v[(i + 2) % 3][0] - px, v[(i + 2) % 3][1] - py
            cosang = (a[0] * b[0] + a[1] * b[1]) / (math.hypot(*a) * math.hypot(*b))
            half = 0.5 * math.acos(max(-1.0, min(1.0, cosang)))
            depth = min(2.0 / max(math.sin(half), 0.1), 0.45 * dist)  # 2 px off both edges
            for t in (depth, -3.0):  # inside the corner, then beyond it
                qx, qy = round(px + t * dx / dist), round(py + t * dy / dist)
                if not (0 <= qx < W and 0 <= qy < H):
                    return False
                pts.append((qy, qx))
        r, c = zip(*pts, strict=True)
        s = (self._score(img[list(r), list(c)]) - level) / contrast
        inside, beyond = s[0::2], s[1::2]
        return bool(inside.min() > 0.25 and beyond.max() < -0.25)

    def _ideal_map(self, H: int, W: int) -> F64:
        """Undistorted pixel position (H·W, 2) of every pixel centre, computed once.

        Linear interpolation between neighbouring centres is within 2e-4 px of the
        exact undistortion even at the corners of a k1 = −0.35 lens (its second
        derivative is below 1.3e-3 px/px² there), so edge points use it instead of an
        iterative undistortion per frame.
        """
        if self._map is None or self._map.shape[0] != H * W:
            fx, fy, cx, cy = self._kk
            v, u = np.mgrid[0:H, 0:W]
            xn = self.camera.undistort(np.stack([u, v], axis=-1).reshape(-1, 2).astype(np.float64))
            self._map = np.stack([fx * xn[:, 0] + cx, fy * xn[:, 1] + cy], axis=1)
        return self._map

    def _distort(self, v):
        """Undistorted pixels → distorted pixels for a few points, in plain floats."""
        fx, fy, cx, cy = self._kk
        k1, k2, p1, p2, k3 = self._dd
        out = []
        for x, y in v:
            x, y = (x - cx) / fx, (y - cy) / fy
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            out.append((fx * xd + cx, fy * yd + cy))
        return out

    def _fit_lines(self, img, L, v):
        """Edge points of all three edges in one vectorised pass, then one TLS per edge.

        Each edge is read along the scan lines (columns or rows, whichever is nearer its
        normal) that cross it away from the vertices, in a window of ±w px around the
        current line; the plate level is read 3.5 px outside it, the mark's up to 3.5 px
        inside (less on small marks).
        L: three (a, b, c) lines, inside positive; v: three (x, y) vertices.
        """
        cfg = self.config
        H, W = img.shape[:2]
        w = cfg.window_px
        sides = [
            math.hypot(v[(i + 2) % 3][0] - v[(i + 1) % 3][0], v[(i + 2) % 3][1] - v[(i + 1) % 3][1])
            for i in range(3)
        ]
        area2 = abs(
            (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0])
        )
        off_in = min(3.5, 0.6 * area2 / sum(sides))
        setup = []  # per edge: vertical, start, count, a, b, c, inward, cos
        lv_px = []  # per edge: px, py, qx − px, qy − py, a, b
        for i in range(3):
            a, b, c = L[i]
            p, q = v[(i + 1) % 3], v[(i + 2) % 3]
            lv_px.append((p[0], p[1], q[0] - p[0], q[1] - p[1], a, b))
            vertical = abs(b) >= abs(a)  # edge more horizontal than vertical: scan columns
            lo, hi = (p[0], q[0]) if vertical else (p[1], q[1])
            if lo > hi:
                lo, hi = hi, lo
            # Keep the window off the neighbouring edges: near a vertex of interior angle
            # φ they are within w px of this edge for (w + 1) / sin φ px along it.
            ux, uy = (q[0] - p[0]) / sides[i], (q[1] - p[1]) / sides[i]
            clear = cfg.vertex_clearance_px
            for j in ((i + 1) % 3, (i + 2) % 3):
                ox, oy = v[j][0] - v[i][0], v[j][1] - v[i][1]
                sin_phi = abs(ux * oy - uy * ox) / math.hypot(ox, oy)
                clear = max(clear, (w + 1) / max(sin_phi, 0.2))
            clear *= (hi - lo) / sides[i]
            start, stop = math.ceil(lo + clear), math.floor(hi - clear)
            if stop - start < 2:
                return None
            inward = (1.0 if b > 0 else -1.0) if vertical else (1.0 if a > 0 else -1.0)
            setup.append(
                (vertical, start, stop - start + 1, a, b, c, inward, abs(b) if vertical else abs(a))
            )
        # Level samples: 7 points along each edge's middle half, off_in in and 3.5 px out,
        # as (edge, x/y, in/out, 7): base point p, direction q − p, inward normal (a, b).
        G = np.array(lv_px)
        pts = np.rint(
            G[:, 0:2, None, None]
            + G[:, 2:4, None, None] * _LEVEL_T[:, None, :]
            + G[:, 4:6, None, None] * np.array([off_in, -3.5])[:, None]
        )
        if pts.min() < 0 or pts[:, 0].max() >= W or pts[:, 1].max() >= H:
            return None
        ix, iy = pts[:, 0], pts[:, 1]
        # Scan lines of all three edges, one row per scan line: pixel (row, col) is read as
        # flat index pos·mul_pos + k·mul_k (columns: pos is the row; rows: pos is the col).
        counts = [e[2] for e in setup]
        n = sum(counts)
        rows_coef, first = [], []
        o = 0
        for vertical, start, cnt, a, b, c, _, _ in setup:
            # Position along the scan = −(A k + C) / B: y(x) for columns, x(y) for rows.
            rows_coef.append((a, b, c, W, 1.0) if vertical else (b, a, c, 1.0, W))
            first.append(start - o)
            # The window must stay in the image: its ends are at the line's extremes.
            lim = H if vertical else W
            A_, B_, C_ = (a, b, c) if vertical else (b, a, c)
            ends = (-(A_ * start + C_) / B_, -(A_ * (start + cnt - 1) + C_) / B_)
            if round(min(ends)) - w < 0 or round(max(ends)) + w >= lim:
                return None
            o += cnt
        coef = np.repeat(np.array(rows_coef), counts, axis=0).T  # A, B, C, mul_pos, mul_k
        k = np.arange(n, dtype=np.float64) + np.repeat(np.array(first, dtype=np.float64), counts)
        pos = np.rint(-(coef[0] * k + coef[2]) / coef[1])[:, None] + _OFFS[w]
        idx = (pos * coef[3][:, None] + (k * coef[4])[:, None]).astype(np.int64)
        allidx = np.concatenate([(iy * W + ix).astype(np.int64).ravel(), idx.ravel()])
        pix = np.take(img.reshape(H * W, -1), allidx, axis=0).squeeze()
        sc = self._score(pix)
        lv = sc[:42].reshape(3, 2, 7).sum(axis=2) * (1.0 / 7.0)
        # Brightness of the plate beside each edge: the same plate all round, unless one
        # "edge" is really an occluder's.
        bright = pix[:42].sum(axis=1) if pix.ndim == 2 else pix[:42]
        plate = bright.reshape(3, 2, 7)[:, 1].sum(axis=1) * (1.0 / 7.0)
        s_in, s_out = lv[:, 0], lv[:, 1]
        contrast = s_in - s_out
        if min(contrast.tolist()) <= 0.0:
            return None  # the mark must score above its plate beside every edge
        level = 0.5 * (s_in + s_out)
        # Per edge: sign, level·sign and cos, repeated onto the edge's scan lines.
        sign = np.array([e[6] for e in setup]) * np.sign(contrast)
        per_edge = np.stack([sign, level * sign, np.arange(3.0), [e[7] for e in setup]])
        rep = np.repeat(per_edge, counts, axis=1)
        K = 2 * w + 1
        d = sc[42:].reshape(n, K) * rep[0][:, None] - rep[1][:, None]
        # First crossing from outside (d < 0) to inside (d ≥ 0) along each scan line.
        cross = (d[:, :-1] < 0) & (d[:, 1:] >= 0)
        j = np.argmax(cross, axis=1)
        rows = np.flatnonzero(cross.ravel()[np.arange(n) * (K - 1) + j])
        j = j[rows]
        fi = rows * K + j  # flat index of each crossing's first sample
        d0, d1 = np.take(d, fi), np.take(d, fi + 1)
        frac = d0 / (d0 - d1)
        e = rep[2, rows].astype(np.int64)
        slope = (d1 - d0) / np.maximum(rep[3, rows], 1e-6)
        if self._lens:
            # Undistort by the dense map: each point lies between two pixel centres on
            # its scan line, so one linear interpolation along that line is enough.
            i0 = np.take(idx, fi)
            step = coef[3][rows].astype(np.int64)  # the next pixel along the scan line
            m = self._ideal_map(H, W)
            p0, p1 = m[i0], m[i0 + step]
            f = frac[:, None]
            ideal = p0 + f * (p1 - p0)
            x, y = ideal[:, 0], ideal[:, 1]
        else:
            along = np.take(pos, fi) + frac  # position along the scan line
            at = k[rows]  # the scan line's own coordinate
            vr = coef[3][rows] != 1.0
            x = np.where(vr, at, along)
            y = np.where(vr, along, at)
        fit = _fit_three(x, y, e, np.asarray(counts), L, slope, contrast)
        if fit is not None:
            fit[1]["level"] = level
            fit[1]["plate"] = plate
        return fit

    def _validate(self, v: F64, L: F64, stats: dict, tracked: bool, H: int, W: int, normalized):
        """Reject what is not a clean, whole, sharp triangle; label; score."""
        cfg = self.config
        m = cfg.border_px
        if (
            v[:, 0].min() < m
            or v[:, 1].min() < m
            or v[:, 0].max() > W - 1 - m
            or v[:, 1].max() > H - 1 - m
        ):
            return None
        (x0, y0), (x1, y1), (x2, y2) = v.tolist()
        sides = (
            math.hypot(x2 - x1, y2 - y1),
            math.hypot(x0 - x2, y0 - y2),
            math.hypot(x1 - x0, y1 - y0),
        )
        coverage, rms, width = (
            stats["coverage"].tolist(),
            stats["rms"].tolist(),
            stats["width"].tolist(),
        )
        contrast = stats["contrast"].tolist()
        if (
            min(sides) < cfg.min_side_px
            or min(coverage) < cfg.min_coverage  # part of an edge missing: occluded, cut
            or max(rms) > cfg.max_residual_px
            or max(width) > cfg.max_edge_width_px  # blurred beyond use
            or min(contrast) <= 0
            or min(contrast) < 0.5 * max(contrast)
        ):
            return None
        plate = stats["plate"].tolist()
        if min(plate) < cfg.plate_consistency * max(plate):
            return None  # something other than the plate beside one of the edges
        if tracked:
            margin = self._last.label_margin if self._last is not None else math.inf
        else:
            labelled, margin, mirrored = self._label(v)
            if mirrored:
                return None
            order = [int(np.argmin(np.linalg.norm(v - p, axis=1))) for p in labelled]
            L = L[order]
            v = labelled
            if normalized is not None:
                normalized = normalized[order]
            stats = {
                k: (val[order] if isinstance(val, np.ndarray) else val) for k, val in stats.items()
            }
        score = (
            max(0.0, min(1.0, min(coverage)))
            * math.exp(-max(rms) / 0.2)
            * math.exp(-max(0.0, max(width) - 1.5) / 3.0)
        )
        return Detection(
            vertices=v, residuals=stats["rms"], n_points=stats["n"], edge_width=stats["width"],
            contrast=sum(contrast) / 3.0, score=score, tracked=tracked,
            label_margin=float(margin), lines=L, normalized=normalized,
        )  # fmt: skip

    # ------------------------------------------------------------------ acquisition

    def _mask(self, img) -> NDArray[np.uint8]:
        """Coarse mark mask: chroma ratio above a fraction of the mark's (gain-free)."""
        if self.config.mode == "color":
            w = self._u - self.config.mask_fraction * self._mark_ratio
            s = cv2.transform(img.astype(np.float32), w.astype(np.float32).reshape(1, 3))
            return (s > 0).astype(np.uint8)
        _, m = cv2.threshold(img, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        return (1 - m).astype(np.uint8) if self.config.grey_polarity == "dark" else m

    def _acquire(self, img) -> Detection | None:
        cfg = self.config
        H, W = img.shape[:2]
        s = cfg.acquire_scale
        small = cv2.resize(img, (W // s, H // s), interpolation=cv2.INTER_AREA)
        mask = self._mask(small)
        n, _, st, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        min_area = 0.5 * (cfg.min_side_px / s) ** 2 * 0.43
        cands = []
        for k in range(1, n):
            x, y, w, h, area = st[k]
            if area < min_area or w < 2 or h < 2:
                continue
            if x == 0 or y == 0 or x + w >= small.shape[1] or y + h >= small.shape[0]:
                continue  # touches the border: partly outside
            fill = area / float(w * h)
            if fill < 0.2 or fill > 0.75:
                continue  # a triangle fills 1/2 of its box (1/4 … 3/4 with rotation)
            cands.append((area, (x * s, y * s, (x + w) * s, (y + h) * s)))
        cands.sort(key=lambda c: -c[0])
        found = []
        for _, box in cands[:6]:
            v0 = self._scan_triangle(img, box)
            if v0 is None:
                continue
            det = self._refine(img, v0, tracked=False)
            if det is not None:
                found.append(det)
        if not found:
            return None
        found.sort(key=lambda d: -d.score)
        if len(found) > 1 and found[1].score >= cfg.ambiguity_ratio * found[0].score:
            return None  # two equally good triangles: refuse to guess
        return found[0]

    def _scan_triangle(self, img, box) -> F64 | None:
        """Table 1 + table 2 on the full-resolution mask in ``box``: three vertices ±½ px."""
        H, W = img.shape[:2]
        pad = self.config.acquire_scale + 2
        x0, y0 = max(0, box[0] - pad), max(0, box[1] - pad)
        x1, y1 = min(W, box[2] + pad), min(H, box[3] + pad)
        mask = self._mask(img[y0:y1, x0:x1]).astype(bool)
        # Keep the largest blob only (the candidate), as the seed's walk from one pixel does.
        n, lab, st, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        if n < 2:
            return None
        k = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
        mask = lab == k
        best = None
        for transpose in (False, True):
            m = mask.T if transpose else mask
            res = _chains_to_lines(m, self.config.min_side_px / 4)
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
        v = _vertices_from(lines.tolist())
        if v is None:
            return None
        v = np.array(v) + np.array([x0, y0], dtype=np.float64)
        if abs(_signed_area(v)) < 0.25 * self.config.min_side_px**2:
            return None
        return v


def _chains_to_lines(m: NDArray[np.bool_], min_len: float):
    """Seed tables 1–2 on a mask: per column the upper and lower boundary (U, D), each
    chain split at its best breakpoint, the more collinear chain fused. Returns three
    lines (in the mask's x = column, y = row frame) and a quality (angle of the split)."""
    cols = np.nonzero(m.any(axis=0))[0]
    if cols.size < 6:
        return None
    sub = m[:, cols]
    top = np.argmax(sub, axis=0)
    bottom = sub.shape[0] - 1 - np.argmax(sub[::-1], axis=0)
    run = bottom - top + 1
    ok = run >= min_len  # MIN_LEN: columns near a vertex are too short to trust
    if ok.sum() < 6:
        return None
    x = cols[ok].astype(np.float64)
    U = top[ok] - 0.5  # boundary between the last outside and first inside pixel
    D = bottom[ok] + 0.5
    splits = []
    for chain in (U, D):
        k, two, one = _best_split(x, chain)
        if k is None:
            return None
        splits.append((k, two, one))
    # Table 2, step 5–6: fuse the chain whose two halves have the most similar slopes.
    ang = []
    for _, (la, lb), _ in splits:
        cosang = abs(la[0] * lb[0] + la[1] * lb[1])
        ang.append(math.acos(min(1.0, cosang)))
    fuse = int(np.argmin(ang))
    other = 1 - fuse
    lines = [splits[fuse][2], *splits[other][1]]
    return np.stack(lines), ang[other] - ang[fuse]


def _best_split(x: F64, y: F64):
    """Breakpoint k minimising the summed TLS residual of lines through [:k] and [k:]."""
    n = x.size
    if n < 6:
        return None, None, None
    cs = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones(n), x, y, x * x, x * y, y * y)]

    def resid(lo, hi):
        c, sx, sy, sxx, sxy, syy = (q[hi] - q[lo] for q in cs)
        mx, my = sx / c, sy / c
        vxx, vxy, vyy = sxx - c * mx * mx, sxy - c * mx * my, syy - c * my * my
        return 0.5 * (vxx + vyy) - np.sqrt(0.25 * (vxx - vyy) ** 2 + vxy**2)

    ks = np.arange(3, n - 2)
    total = resid(np.zeros_like(ks), ks) + resid(ks, np.full_like(ks, n))
    k = int(ks[np.argmin(total)])
    left, _ = _tls(x[:k], y[:k])
    right, _ = _tls(x[k:], y[k:])
    whole, _ = _tls(x, y)
    return k, (left, right), whole

"""The triangle detector: acquisition, then tracking through the subpixel edge pass.

With a previous detection, the lines are predicted (constant velocity of the vertices)
and only scan lines near them are read: the cost is set by the mark's size, not the
image's. Without one, acquisition (:mod:`tracker.detect.acquire`) finds candidates to
±½ px. Either way the edge pass (:mod:`tracker.detect.edges`) fits the three edges to
hundredths of a pixel, its lines meet in the vertices, and the result is validated.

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

from tracker import jit
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.detect import acquire
from tracker.detect.config import DetectorConfig
from tracker.detect.edges import (
    EdgeFit,
    Refined,
    corners_ok,
    fit_edges,
    settled_px,
    vertex_covariance,
)
from tracker.detect.labels import Labeller
from tracker.detect.lines import Line, Point, lines_from_vertices, vertices_from_lines
from tracker.detect.reasons import Reason
from tracker.detect.score import MarkScore

#: The compiled edge pass, imported when first used (it imports numba).
_edge_kernels = jit.lazy_module("tracker.detect.edges_jit")
#: A usable image is at least this many smallest marks across, each way ...
_MIN_IMAGE_OF_SIDE = 2
#: ... and its coarse acquisition mask at least this many coarse pixels.
_MIN_COARSE_PX = 4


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
    #: A colour channel clipped beside an edge (overexposed): the vertices may be biased
    #: by a few tenths of a pixel, more than the residuals show.
    saturated: bool = False
    #: (3, 2, 2) the vertices' covariance from the line fits, px² (undistorted px with a
    #: lens model); vertex_sigma: the largest standard deviation in it, px.
    vertex_cov: F64 | None = field(default=None, repr=False)
    vertex_sigma: float = 0.0


class TriangleDetector:
    """Finds the tool triangle; keeps the last detection to track it in the next frame.

    Not thread-safe: one instance per camera stream.
    """

    def __init__(
        self, config: DetectorConfig | None = None, camera: CameraModel | None = None
    ) -> None:
        """camera: with lens distortion, edge points are undistorted before the line fits
        (edges are straight only in the undistorted image), and detections carry
        normalised vertex coordinates. Raises ValueError for a colour-mode mark colour
        too close to grey."""
        self.config = cfg = config or DetectorConfig()
        self.camera = camera
        self._score = MarkScore(cfg)
        self._labeller = Labeller(cfg.model_points, cfg.front)
        # Built now, not in the first frame (and shared by detectors of the same model).
        self._ideal_map = (
            camera.ideal_pixel_map if camera is not None and camera.has_distortion else None
        )
        self._last: Detection | None = None
        self._prev_vertices: F64 | None = None
        self._last_t: int | None = None
        self._prev_t: int | None = None
        #: Why the last frame gave no detection (None when it gave one).
        self.last_reason: Reason | None = None

    def reset(self) -> None:
        """Forget the track: the next frame is acquired afresh."""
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
            vertex_cov=None if d.vertex_cov is None else d.vertex_cov[order],
            label_margin=math.inf,
        )
        if self._prev_vertices is not None:
            self._prev_vertices = self._prev_vertices[order]

    def detect(self, image: NDArray, t_ns: int | None = None) -> Detection | None:
        """Detect in one frame (H, W, 3) BGR or (H, W) grey uint8; None if not found.

        t_ns: the frame's capture time (ns), for the prediction of a late or early frame;
        without it frames are taken as evenly spaced. Never raises for a bad image: wrong
        shapes or types give None.
        """
        img = self._check(image)
        if img is None:
            self.reset()
            self.last_reason = Reason.BAD_IMAGE
            return None
        det: Detection | Reason = Reason.NO_BLOB
        if self._last is not None:
            det = self._refine(img, self._predict(t_ns), tracked=True)
        if not isinstance(det, Detection):
            det = self._acquire(img)
        if not isinstance(det, Detection):
            self.reset()
            self.last_reason = det
            return None
        self.last_reason = None
        self._prev_vertices = None if self._last is None else self._last.vertices
        self._prev_t, self._last_t = self._last_t, t_ns
        self._last = det
        return det

    # ---------------------------------------------------------------- internals

    def _check(self, image: object) -> NDArray | None:
        """The image to work on, (H, W, 3) BGR in colour mode or (H, W) grey, or None if
        it is not a usable uint8 frame (of this camera's size, when there is one)."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            return None
        cfg = self.config
        if image.ndim not in (2, 3) or min(image.shape[:2]) < max(
            _MIN_IMAGE_OF_SIDE * cfg.min_side_px, _MIN_COARSE_PX * cfg.acquire_scale
        ):
            return None
        if image.ndim == 3 and image.shape[2] in (3, 4):
            img = image[:, :, :3]
            if cfg.mode == "grey":
                img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY)
        elif image.ndim == 2:
            if cfg.mode == "color":
                return None  # colour mark, mono image: nothing to find
            img = image
        else:
            return None
        if self.camera is not None and img.shape[:2] != (self.camera.height, self.camera.width):
            return None  # not the image this camera model describes
        return img

    def _predict(self, t_ns: int | None) -> list[Point]:
        """The vertices (three (x, y), px) expected in the frame at t_ns: constant velocity
        from the last two detections, over the ratio of frame intervals when times are
        known. Plain floats (the per-frame path)."""
        v = self._last.vertices.tolist()
        if self._prev_vertices is None:
            return [(x, y) for x, y in v]
        f = 1.0
        if t_ns is not None and self._last_t is not None and self._prev_t is not None:
            dt_prev = self._last_t - self._prev_t
            if dt_prev > 0:
                f = min(self.config.max_extrapolation, max(0.0, (t_ns - self._last_t) / dt_prev))
        prev = self._prev_vertices.tolist()
        return [(x + f * (x - p), y + f * (y - q)) for (x, y), (p, q) in zip(v, prev, strict=True)]

    def _acquire(self, img: NDArray) -> Detection | Reason:
        """Full-frame search: the best refined candidate, unless another is nearly as
        good; or why there is none (the largest candidate's reason)."""
        cfg = self.config
        found = []
        why: Reason | None = None
        for box in acquire.candidate_boxes(img, self._score, cfg):
            v0 = acquire.scan_triangle(img, box, self._score, cfg)
            if v0 is None:
                why = why or Reason.SHAPE
                continue
            det = self._refine(img, v0, tracked=False)
            if isinstance(det, Detection):
                found.append(det)
            elif why is None or why is Reason.SHAPE:
                why = det
        if not found:
            return why or Reason.NO_BLOB
        found.sort(key=lambda d: -d.score)
        if len(found) > 1 and found[1].score >= cfg.ambiguity_ratio * found[0].score:
            return Reason.TWO_MARKS  # two equally good triangles: refuse to guess
        return found[0]

    def _refine(
        self, img: NDArray, vertices: F64 | list[Point], tracked: bool
    ) -> Detection | Reason:
        """Fit the three edges near the triangle ``vertices`` (3, 2) (an array, or three
        (x, y) of floats), image px; validate."""
        cfg = self.config
        H, W = img.shape[:2]
        if isinstance(vertices, list):
            v = vertices
        else:
            v = [(x, y) for x, y in np.asarray(vertices, dtype=np.float64).tolist()]
        m = cfg.border_px + cfg.window_px + 1
        for x, y in v:
            if not (m <= x <= W - 1 - m and m <= y <= H - 1 - m):
                return Reason.OUTSIDE  # partly outside the image (or about to be), or NaN
        if jit.enabled():  # the same passes and tests compiled, the covariance with them
            refined = _edge_kernels().refine(img, v, cfg, self._score, self._ideal_map, self.camera)
        else:
            result = self._passes(img, v)
            if isinstance(result, Reason):
                return result
            v_px, v_ideal, L_fit, fit = result
            normalized = None
            if self.camera is not None:
                normalized = np.array(self.camera.ideal_to_normalized(v_ideal))
            refined = self._validate(np.array(v_px), np.array(L_fit), fit, H, W, normalized)
        if isinstance(refined, Reason):
            return refined
        return self._labelled(refined, tracked)

    def _passes(
        self, img: NDArray, v: list[Point]
    ) -> tuple[list[Point], list[Point], list[Line], EdgeFit] | Reason:
        """The edge passes from the triangle v (three (x, y), image px), then the corner
        check: the vertices (image px, and ideal px), the fitted lines and what the last
        pass measured; or why not."""
        cfg = self.config
        L = lines_from_vertices(v)
        if L is None:
            return Reason.SHAPE
        lens = self._ideal_map is not None
        for _ in range(cfg.max_passes):
            result = fit_edges(img, L, v, cfg, self._score, self._ideal_map)
            if isinstance(result, Reason):
                return result
            L_fit, fit = result  # in ideal pixels when there is a lens model
            v_ideal = vertices_from_lines(L_fit)
            if v_ideal is None:
                return Reason.SHAPE
            v_new = self.camera.ideal_to_pixels(v_ideal) if lens else v_ideal
            moved = max(
                max(abs(p[0] - q[0]), abs(p[1] - q[1])) for p, q in zip(v, v_new, strict=True)
            )
            v = v_new
            L = lines_from_vertices(v) if lens else L_fit  # scan windows follow the chords
            if L is None:
                return Reason.SHAPE
            # A blurred edge's pass leans on where the last one put it: settle it further.
            if moved < min(cfg.rescan_px, settled_px(L_fit, fit, cfg)):
                break
        if not corners_ok(img, v, fit, self._score, cfg):
            return Reason.OCCLUDED  # a corner cut off
        return v, v_ideal, L_fit, fit

    def _validate(
        self, v: F64, L: F64, fit: EdgeFit, H: int, W: int, normalized: F64 | None
    ) -> Refined | Reason:
        """Reject what is not a clean, whole, sharp triangle; score it (the NumPy path of
        what edges_jit.refine's kernel tests).

        v: (3, 2) vertices, image px; L: (3, 3) their lines; normalized: (3, 2) or None.
        """
        cfg = self.config
        m = cfg.border_px
        (x0, y0), (x1, y1), (x2, y2) = v.tolist()
        # Plain floats: a NumPy reduction per bound costs more than the comparisons.
        if (
            min(x0, x1, x2) < m
            or min(y0, y1, y2) < m
            or max(x0, x1, x2) > W - 1 - m
            or max(y0, y1, y2) > H - 1 - m
        ):
            return Reason.OUTSIDE
        sides = (
            math.hypot(x2 - x1, y2 - y1),
            math.hypot(x0 - x2, y0 - y2),
            math.hypot(x1 - x0, y1 - y0),
        )
        coverage, rms, width = fit.coverage.tolist(), fit.rms.tolist(), fit.width.tolist()
        contrast = fit.contrast.tolist()
        if min(sides) < cfg.min_side_px:
            return Reason.TOO_SMALL
        if min(coverage) < cfg.min_coverage:
            return Reason.OCCLUDED  # part of an edge missing: occluded, cut
        if max(width) > cfg.max_edge_width_px:
            return Reason.BLURRED  # blurred beyond use
        if max(rms) > cfg.max_residual_px:
            return Reason.EDGE_FIT
        if min(contrast) <= 0 or min(contrast) < cfg.min_contrast_ratio * max(contrast):
            return Reason.CONTRAST
        plate = fit.plate.tolist()
        if min(plate) < cfg.plate_consistency * max(plate):
            return Reason.OCCLUDED  # something other than the plate beside one of the edges
        score = (
            max(0.0, min(1.0, min(coverage)))
            * math.exp(-max(rms) / cfg.score_rms_px)
            * math.exp(-max(0.0, max(width) - cfg.sharp_width_px) / cfg.score_width_px)
        )
        cov, sigma = vertex_covariance(L.tolist(), fit, cfg)
        return Refined(
            v, normalized, L, fit.rms, fit.n, fit.width, cov, sigma, sum(contrast) / 3.0, score,
            fit.saturated is not None and any(fit.saturated.tolist()),
        )  # fmt: skip

    def _labelled(self, r: Refined, tracked: bool) -> Detection | Reason:
        """The Detection of a refined triangle: labelled (a tracked one keeps its labels),
        its vertices' σ checked."""
        if tracked:
            margin = self._last.label_margin if self._last is not None else math.inf
        else:
            labelling = self._labeller.label(r.vertices)
            if labelling.mirrored:
                return Reason.BACK_FACE
            margin = labelling.margin
            o = labelling.order
            # Vertex i's covariance depends on the pair of lines beside it, not on their
            # order: a relabelled triangle's is the same, relabelled.
            r = r._replace(
                vertices=r.vertices[o], lines=r.lines[o], residuals=r.residuals[o],
                n_points=r.n_points[o], edge_width=r.edge_width[o], vertex_cov=r.vertex_cov[o],
                normalized=None if r.normalized is None else r.normalized[o],
            )  # fmt: skip
        if not r.vertex_sigma <= self.config.max_vertex_sigma_px:
            return Reason.EDGE_FIT
        return Detection(
            vertices=r.vertices, residuals=r.residuals, n_points=r.n_points,
            edge_width=r.edge_width, contrast=r.contrast, score=r.score, tracked=tracked,
            label_margin=float(margin), lines=r.lines, normalized=r.normalized,
            saturated=r.saturated, vertex_cov=r.vertex_cov, vertex_sigma=r.vertex_sigma,
        )  # fmt: skip

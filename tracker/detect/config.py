"""The detector's settings: what the mark is, and the tuning of each stage.

Lengths are pixels of the full-resolution image; ratios and fractions are
dimensionless. The defaults suit the tool mark at 640×480 to 1280×720.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.marks import MARK_BGR, MIN_CHROMA, TOOL_FRONT, TOOL_TRIANGLE, front_orientation

_DEFAULT_POINTS = tuple(map(tuple, TOOL_TRIANGLE.tolist()))
_DEFAULT_FRONT = tuple(float(v) for v in TOOL_FRONT)

#: window_px's range: the edge pass precomputes its scan offsets for these widths.
WINDOW_PX_RANGE = (1, 8)
#: edge_chroma_weight for raw frames (YUYV, Bayer, a PNG recording): chroma is as sharp as
#: luma and carries most of the mark's contrast ...
RAW_CHROMA_WEIGHT = 1.0
#: ... and for JPEG-compressed ones (MJPG webcams, video files), whose chroma is half
#: resolution and coarsely quantised (tracker bench robust measures both).
COMPRESSED_CHROMA_WEIGHT = 0.12

#: The plain numeric settings' ranges, checked by DetectorConfig: names, test, the
#: range as said in the error.
_NUMBER_RANGES = (
    (("max_candidates", "max_passes"), lambda v: v >= 1, "≥ 1"),
    (("level_offset_px", "outlier_rms", "score_rms_px", "score_width_px"), lambda v: v > 0, "> 0"),
    (("edge_chroma_weight", "edge_gain_invariance"), lambda v: 0 <= v <= 1, "0–1"),
    (("vertex_fit_scale", "max_extrapolation"), lambda v: v >= 0, "≥ 0"),
    # > 0: a covariance must stay positive definite even on a noise-free frame.
    (("vertex_floor_px",), lambda v: v > 0, "> 0"),
)


@dataclass(frozen=True)
class DetectorConfig:
    """Detector settings. Construct with keywords; the first five say what the mark is."""

    # ---- the mark
    #: The mark's colour, (B, G, R) 0–255; in colour mode it must be far enough from
    #: grey (min_chroma).
    color_bgr: tuple[int, int, int] = MARK_BGR
    #: "color" (chroma projection), or "grey" for mono cameras.
    mode: str = "color"
    #: In grey mode: is the mark "dark"er or "bright"er than its plate?
    grey_polarity: str = "dark"
    #: The mark's three points in the tool frame (m), P0 first; used to label vertices.
    model_points: tuple[tuple[float, float, float], ...] = _DEFAULT_POINTS
    #: The side the mark is seen from, as a tool-frame direction (its printed face).
    front: tuple[float, float, float] = _DEFAULT_FRONT

    # ---- acquisition and validation (fields in their historical order)
    #: A pixel is "mark" in the coarse mask when its chroma ratio is above this fraction
    #: of the mark colour's, 0–1 (acquisition only; the subpixel level is measured).
    mask_fraction: float = 0.5
    #: Shortest side a detection may have, px (≥ 4).
    min_side_px: float = 12.0
    #: Widest 10–90 % edge ramp accepted, px: beyond it the mark is blurred beyond use.
    max_edge_width_px: float = 4.0
    #: Largest RMS distance of an edge's points to its line, px: beyond it the edge is not
    #: straight (an occluder's, a curve). Noise, blur and JPEG raise it to 0.1–0.4 px on
    #: edges that are still well determined: that is max_vertex_sigma_px's test.
    max_residual_px: float = 0.6
    #: Largest standard deviation of a vertex from the three line fits, px (see
    #: edges.vertex_covariance): a short or sparse edge gives a poorly known vertex.
    max_vertex_sigma_px: float = 0.25
    #: Fraction of each edge's scan lines that must give a kept edge point, 0–1: less is
    #: an occluded or cut edge.
    min_coverage: float = 0.7
    #: Half-width of the scan window around the current line, px (1–8).
    window_px: int = 3
    #: Least keep-out of the scan lines from each vertex, along the edge, px (the
    #: vertex angle may ask for more).
    vertex_clearance_px: float = 2.5
    #: Vertices closer than this to the image border are refused, px.
    border_px: int = 2
    #: Downscaling of the coarse acquisition mask, image px per mask px (1–16).
    acquire_scale: int = 4
    #: A second candidate scoring at least this fraction of the best one, 0–1: ambiguous,
    #: no detection.
    ambiguity_ratio: float = 0.85
    #: The plate beside the three edges must be this uniform (darkest / brightest, 0–1).
    plate_consistency: float = 0.75

    # ---- acquisition
    #: Colour mode: least distance of color_bgr from grey, BGR levels (0–255 scale).
    min_chroma: float = MIN_CHROMA
    #: Coarse blobs filling less of their bounding box than this are not a triangle,
    #: 0–1. A triangle fills at most ½ of its box (½ with a side along an axis), less
    #: when foreshortened: 0.34 for the tool mark tilted 60° at its worst rotation.
    min_blob_fill: float = 0.2
    #: ... nor those filling more, 0–1: on the coarse mask the outline's partly covered
    #: pixels add area, 0.5–0.6 for a mark 15 coarse px across, up to 0.9 at 8 px.
    max_blob_fill: float = 0.75
    #: Largest coarse blobs scanned at full resolution per acquisition (≥ 1).
    max_candidates: int = 6

    # ---- subpixel edges
    #: Plate level read this far outside each edge, the mark's up to this far inside, px
    #: (beyond the scan window and the blur of the edge).
    level_offset_px: float = 3.5
    #: Fraction of an edge's scan lines that must cross the level before it is fitted,
    #: 0–1 (the coverage test after the fit is min_coverage).
    min_hit_fraction: float = 0.3
    #: Edge points farther from their first line than this many RMS residuals are
    #: outliers, dropped before the second fit (> 0) ...
    outlier_rms: float = 3.0
    #: ... but never closer than this, px (a near-perfect first fit has a tiny RMS).
    min_outlier_px: float = 0.25
    #: Edge passes per frame at most (≥ 1): each re-centres the scan windows on the lines
    #: of the one before.
    max_passes: int = 3
    #: Another pass only when a vertex moved by this much, px: the crossings do not
    #: depend on where the window sits as long as it holds the edge.
    rescan_px: float = 1.0
    #: Colour mode: weight of chroma against luma in the edge projection, 0–1. 1 weighs
    #: both alike, the best for raw frames; JPEG and MJPG keep chroma at half resolution
    #: and quantise it coarsely, so their chroma edges are smeared and blocky:
    #: COMPRESSED_CHROMA_WEIGHT suits them (at 1 their vertex error doubles; at 0.12 raw
    #: frames lose 10–50 %). 0 is luma only.
    edge_chroma_weight: float = RAW_CHROMA_WEIGHT
    #: Colour mode: how much of the edge projection is made blind to the light's level,
    #: 0–1. At 1 a change of light along an edge cannot move its crossings, but the
    #: projection is then mostly chroma (JPEG's weak part); at 0 the level's change along
    #: each edge is measured instead, from the scan windows' ends. 1 suits raw frames
    #: under uneven light.
    edge_gain_invariance: float = 0.0
    #: Variance factor (≥ 0) on each line fit's own term, rms²/n, in the vertices'
    #: covariance (edges.vertex_covariance; the crossing level's noise is its own term).
    #: Above 1 because the residuals are those of the kept points, about their own
    #: line: a little under the points' noise. Calibrated on rendered recordings (640×480,
    #: the smooth, fronto, cylinder and approach trajectories, seeds 1–2, noise σ 2 and
    #: 0.5, defocus 1 px): with 1.1 and vertex_floor_px 0.0005 the vertices' mean
    #: eᵀΣ⁻¹e / 2 is 0.89–1.02 per recording and 94–96 % fall inside χ²(2) 95 % (seeds
    #: 3–4: 0.87–1.13, 92–97 %). The points of raw frames' edges are independent from one
    #: scan line to the next, JPEG's are not (8 px blocks): there this is optimistic.
    vertex_fit_scale: float = 1.1
    #: Floor of each line's offset standard deviation in that covariance, px (≥ 0): what
    #: stays systematic when the noise goes (the renderer's own coverage error, averaged
    #: along an edge, is about this). Calibrated with vertex_fit_scale.
    vertex_floor_px: float = 0.0005

    # ---- corners
    #: Each corner's mark sample lies this far inside both of its edges, px.
    corner_inset_px: float = 2.0
    #: Each corner's plate sample lies this far beyond the vertex, px.
    corner_outset_px: float = 3.0
    #: Corner samples must be this far past the level, towards mark inside and towards
    #: plate beyond, in units of the mark − plate contrast (0–0.5).
    corner_margin: float = 0.25

    # ---- validation and score
    #: The weakest edge's contrast must be at least this fraction of the strongest's, 0–1.
    min_contrast_ratio: float = 0.5
    #: Score falls by 1/e per this much of the worst edge's RMS residual, px.
    score_rms_px: float = 0.2
    #: Edges up to this 10–90 % width are sharp, px: no score penalty ...
    sharp_width_px: float = 1.5
    #: ... beyond it the score falls by 1/e per this much more width, px.
    score_width_px: float = 3.0

    # ---- tracking
    #: The vertices' constant-velocity prediction extrapolates at most this many
    #: previous frame intervals (a late frame; frame intervals, ≥ 0).
    max_extrapolation: float = 3.0

    def __post_init__(self) -> None:
        if self.mode not in ("color", "grey"):
            raise ValueError(f"detector mode: {self.mode!r} (use 'color' or 'grey')")
        if self.grey_polarity not in ("dark", "bright"):
            raise ValueError(f"detector grey_polarity: {self.grey_polarity!r}")
        if np.asarray(self.model_points).shape != (3, 3):
            raise ValueError("detector model_points: expected 3 points (x, y, z)")
        front_orientation(self.model_points, self.front)  # raises if not across the plane
        lo, hi = WINDOW_PX_RANGE
        if not lo <= self.window_px <= hi:
            raise ValueError(f"detector window_px: {self.window_px} ({lo}–{hi})")
        if not 1 <= self.acquire_scale <= 16:
            raise ValueError(f"detector acquire_scale: {self.acquire_scale} (1–16)")
        if not self.min_side_px >= 4:
            raise ValueError(f"detector min_side_px: {self.min_side_px} (≥ 4)")
        if not 0 <= self.min_blob_fill < self.max_blob_fill:
            raise ValueError(
                f"detector min_blob_fill, max_blob_fill: {self.min_blob_fill}, "
                f"{self.max_blob_fill} (0 ≤ min < max)"
            )
        for names, ok, allowed in _NUMBER_RANGES:
            for name in names:
                if not ok(getattr(self, name)):
                    raise ValueError(f"detector {name}: {getattr(self, name)} ({allowed})")

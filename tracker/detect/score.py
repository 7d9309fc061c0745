"""The mark score of a pixel: how much mark colour it shows, linear in the pixel.

Colour mode projects the pixel (B, G, R) onto the mark's chroma direction (the mark
colour minus its grey component, unit length): a neutral colour scores 0 whatever the
light, a mixed edge pixel scores in proportion to its mark coverage, and a change of
illumination gain scales the score without shifting it. Grey mode scores the intensity,
negated for a mark darker than its plate, so the mark always scores above the plate.

The subpixel edge pass locates edges with a second projection, measured per triangle:
along the mark − plate colour difference in luma and chroma, chroma weighed by
``edge_chroma_weight``. JPEG (an MJPG camera, a video file) keeps chroma at half
resolution (4:2:0) and quantises it coarsely, so its chroma edges are smeared and blocky
while its luma edges are nearly as good as a raw frame's: the weight is low for such
streams, 1 for raw ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker.detect.config import DetectorConfig

#: BGR → (Y, Cb, Cr) of JPEG (ITU-R BT.601 full range), rows Y, Cb, Cr.
_YCC = np.array([[0.114, 0.587, 0.299], [0.5, -0.331264, -0.168736], [-0.081312, -0.418688, 0.5]])


class MarkScore:
    """The score of one configured mark; scores are in BGR levels (0–255 scale)."""

    def __init__(self, config: DetectorConfig) -> None:
        """Raises ValueError for a colour-mode mark too close to grey to have a chroma."""
        self.color = config.mode == "color"
        c = np.asarray(config.color_bgr, dtype=np.float64)
        if self.color:
            chroma = c - c.mean()
            norm = np.linalg.norm(chroma)
            if norm < config.min_chroma:
                raise ValueError(f"detector color_bgr {config.color_bgr}: too grey for colour mode")
            #: (3,) the unit chroma direction in BGR.
            self.direction = chroma / norm
            #: The mark colour's own score per unit brightness (score / (B + G + R)).
            self.mark_ratio = float(self.direction @ c / c.sum())
        else:
            # The mean of the channels, signed: as a BGR direction it scores a grey
            # pixel's intensity (used by the mask of a colour image in grey mode).
            self.direction = np.full(3, (1.0 if config.grey_polarity == "bright" else -1.0) / 3.0)
            self.mark_ratio = 0.0
        #: The same direction as the (1, 3) float32 matrix that cv2.transform takes.
        self._matrix = self.direction.astype(np.float32).reshape(1, 3)
        #: Grey pixels' factor: ±1 (three channels' worth of the signed mean).
        self._grey_gain = 3.0 * self.direction[0]
        w = config.edge_chroma_weight
        #: (3, 3) the edge projection's metric in BGR: luma weight 1, chroma w.
        self._edge_metric = _YCC.T @ np.diag([1.0, w, w]) @ _YCC
        self._invariance = config.edge_gain_invariance
        self._edge_metric_rows = self._edge_metric.tolist()  # plain floats: three of them

    def edge_direction(self, mark: NDArray, plate: NDArray) -> NDArray[np.float32]:
        """The edge pass's projection (1, 3) float32 for the mark's and the plate's mean
        colours (3,) BGR levels beside the edges, unit length (scores stay in BGR levels).

        It is their best linear contrast in the luma/chroma metric (chroma weighed by
        edge_chroma_weight). With edge_gain_invariance = 1 it is the best among the
        projections that score their mean colour (mark + plate) / 2 zero: then a change
        of light along an edge (a gain g(x) on both) scales the score around the
        half-coverage level without moving its crossing — luma alone would move it, the
        mark's luma contrast being small against its level — at the price of leaning on
        chroma; at 0 (the default) the edge pass measures that change instead."""
        ok, x, y, z = edge_projection(
            self._edge_metric_rows, self._invariance, *mark.tolist(), *plate.tolist()
        )
        if not ok:
            return self._matrix
        return np.array([[x, y, z]], dtype=np.float32)

    @staticmethod
    def project(pix: NDArray, matrix: NDArray[np.float32]) -> NDArray[np.float32]:
        """Scores (...) of BGR pixels (..., 3) along ``matrix`` (1, 3) (cv2.transform, as
        in :meth:`of`)."""
        flat = pix.reshape(-1, 1, 3).astype(np.float32)
        return cv2.transform(flat, matrix).reshape(pix.shape[:-1])

    def of(self, pix: NDArray) -> NDArray:
        """Scores of pixels: (..., 3) BGR in colour mode → (...) float32, else grey (...)
        → (...) float64. Any numeric dtype, uint8 usually.

        cv2.transform, not ``@``: a matrix product goes to BLAS, whose worker threads
        then spin on the cores the tracker needs (float32 is ample: 1e-5 px of edge).
        """
        if pix.ndim and pix.shape[-1] == 3 and self.color:
            return self.project(pix, self._matrix)
        return pix * self._grey_gain


def edge_projection(
    metric: Sequence[Sequence[float]] | NDArray,
    invariance: float,
    mb: float,
    mg: float,
    mr: float,
    pb: float,
    pg: float,
    pr: float,
) -> tuple[bool, float, float, float]:
    """:meth:`MarkScore.edge_direction` in plain floats: the unit projection (x, y, z) for
    the mark's (mb, mg, mr) and the plate's (pb, pg, pr) mean BGR levels, in the metric
    (3, 3) (``metric[i][j]``: rows of a list, or an array) with that invariance; ok
    False where there is none (mark and plate alike). Compiled as is by the edge pass's
    kernels (:mod:`tracker.detect.edges_jit`), so both paths project alike."""
    d0, d1, d2 = mb - pb, mg - pg, mr - pr  # mark − plate
    s0, s1, s2 = mb + pb, mg + pg, mr + pr  # twice their mean
    w0, w1, w2 = metric[0], metric[1], metric[2]
    wd0 = w0[0] * d0 + w0[1] * d1 + w0[2] * d2
    wd1 = w1[0] * d0 + w1[1] * d1 + w1[2] * d2
    wd2 = w2[0] * d0 + w2[1] * d1 + w2[2] * d2
    ws0 = w0[0] * s0 + w0[1] * s1 + w0[2] * s2
    ws1 = w1[0] * s0 + w1[1] * s1 + w1[2] * s2
    ws2 = w2[0] * s0 + w2[1] * s1 + w2[2] * s2
    mid_mid = s0 * ws0 + s1 * ws1 + s2 * ws2
    lam = 0.0
    if mid_mid > 0:  # not both black
        lam = invariance * (s0 * wd0 + s1 * wd1 + s2 * wd2) / mid_mid
    x, y, z = wd0 - lam * ws0, wd1 - lam * ws1, wd2 - lam * ws2
    n = math.sqrt(x * x + y * y + z * z)
    if not n > 0:
        return False, 0.0, 0.0, 0.0
    return True, x / n, y / n, z / n

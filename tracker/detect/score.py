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
        W = self._edge_metric_rows
        delta = [m - p for m, p in zip(mark.tolist(), plate.tolist(), strict=True)]
        mid = [m + p for m, p in zip(mark.tolist(), plate.tolist(), strict=True)]
        W_delta = [sum(w * d for w, d in zip(row, delta, strict=True)) for row in W]
        W_mid = [sum(w * m for w, m in zip(row, mid, strict=True)) for row in W]
        mid_mid = sum(a * b for a, b in zip(mid, W_mid, strict=True))
        lam = 0.0
        if mid_mid > 0:  # not both black
            lam = self._invariance * sum(a * b for a, b in zip(mid, W_delta, strict=True)) / mid_mid
        d = [wd - lam * wm for wd, wm in zip(W_delta, W_mid, strict=True)]
        n = math.sqrt(sum(x * x for x in d))
        if not n > 0:
            return self._matrix
        return np.array([[x / n for x in d]], dtype=np.float32)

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

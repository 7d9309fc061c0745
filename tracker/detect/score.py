"""The mark score of a pixel: how much mark colour it shows, linear in the pixel.

Colour mode projects the pixel (B, G, R) onto the mark's chroma direction (the mark
colour minus its grey component, unit length): a neutral colour scores 0 whatever the
light, a mixed edge pixel scores in proportion to its mark coverage, and a change of
illumination gain scales the score without shifting it. Grey mode scores the intensity,
negated for a mark darker than its plate, so the mark always scores above the plate.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker.detect.config import DetectorConfig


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

    def of(self, pix: NDArray) -> NDArray:
        """Scores of pixels: (..., 3) BGR in colour mode → (...) float32, else grey (...)
        → (...) float64. Any numeric dtype, uint8 usually.

        cv2.transform, not ``@``: a matrix product goes to BLAS, whose worker threads
        then spin on the cores the tracker needs (float32 is ample: 1e-5 px of edge).
        """
        if pix.ndim and pix.shape[-1] == 3 and self.color:
            flat = pix.reshape(-1, 1, 3).astype(np.float32)
            return cv2.transform(flat, self._matrix).reshape(pix.shape[:-1])
        return pix * self._grey_gain

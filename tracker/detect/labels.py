"""Which image vertex is P0, P1, P2 of the configured geometry.

From the image alone: the labelling whose side-length proportions best match the
configured points', among the three rotations of the front-view order (a front view
keeps the configured orientation; tilt changes proportions, not the order). Tracking
keeps the labels from frame to frame, so this runs at acquisition only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from tracker._types import F64
from tracker.detect.lines import signed_area
from tracker.marks import front_orientation

#: A mirrored order is what is seen when it fits better by this much (squared log of
#: proportions), so that near-perfect fits, whose ratio is noise, never count ...
_MIRROR_MARGIN = 1e-3
#: ... and by this factor: a mark seen from behind fits mirrored far better, while a
#: tilted front view can fit mirrored a little better by chance.
_MIRROR_RATIO = 0.25


class Labelling(NamedTuple):
    #: (3,) indices into the vertices given: row i of the result is vertices[order[i]].
    order: list[int]
    #: How much better the chosen labelling fits than the next rotation (≥ 0, squared
    #: log of proportions; 0 = any labelling fits, as for an equilateral mark).
    margin: float
    #: A mirrored view fits much better: the mark is seen from behind, or is not it.
    mirrored: bool


def _side_lengths(v: F64) -> F64:
    """(3,) side lengths of the triangle v (3, 2), side i opposite vertex i, px or m."""
    return np.array([np.linalg.norm(v[(i + 1) % 3] - v[(i + 2) % 3]) for i in range(3)])


class Labeller:
    """Orders three image vertices as P0, P1, P2 of the configured geometry."""

    def __init__(self, model_points: Sequence[Sequence[float]], front: Sequence[float]) -> None:
        """model_points: (3, 3) the mark's points in the tool frame (m); front: the
        tool-frame direction the mark is seen from."""
        P = np.asarray(model_points, dtype=np.float64)
        #: The sign of a front view's image orientation (signed_area).
        self.orientation = front_orientation(P, front)
        sides = _side_lengths(P)
        self._log_sides = np.log(sides / sides.sum())

    def label(self, v: F64) -> Labelling:
        """Label the image vertices v (3, 2), px."""
        order = [0, 1, 2]
        if signed_area(v) * self.orientation < 0:
            order = [0, 2, 1]
        mirror = [order[0], order[2], order[1]]
        views, mirrored_views = self._costs(v, order), self._costs(v, mirror)
        (best, chosen), (second, _) = views[0], views[1]
        back = mirrored_views[0][0]
        mirrored = back + _MIRROR_MARGIN < best and back < _MIRROR_RATIO * best
        return Labelling(chosen, second - best, mirrored)

    def _costs(self, v: F64, order: list[int]) -> list[tuple[float, list[int]]]:
        """(cost, order) of the three rotations of ``order``, best first; the cost is the
        squared distance of the log side proportions from the configured ones."""
        out = []
        for r in range(3):
            rotated = order[r:] + order[:r]
            s = _side_lengths(v[rotated])
            c = float(np.sum((np.log(s / s.sum()) - self._log_sides) ** 2))
            out.append((c, rotated))
        return sorted(out, key=lambda e: e[0])

"""The triangle detector: the seed's scanline edge search, line fits, subpixel vertices.

One module per stage, like the frame flows through them:

* :mod:`~tracker.detect.score` — a pixel's mark score, linear in the pixel;
* :mod:`~tracker.detect.acquire` — no track yet: coarse blobs, then the seed's column
  scans and chain split (tables 1–2) give three lines to ±½ px;
* :mod:`~tracker.detect.edges` — the subpixel edge pass: crossings of the level beside
  each edge, their line fits, the corner check;
* :mod:`~tracker.detect.lines` — line and vertex algebra, the total-least-squares fit;
* :mod:`~tracker.detect.labels` — which vertex is P0, P1, P2;
* :mod:`~tracker.detect.detector` — :class:`TriangleDetector`, which holds the track
  and runs the stages; :mod:`~tracker.detect.config` — its settings.
"""

from tracker.detect.config import DetectorConfig
from tracker.detect.detector import Detection, TriangleDetector

__all__ = ["Detection", "DetectorConfig", "TriangleDetector"]

"""The seed's marks (seed 001 §5), in metres, and their default colours (BGR)."""

import numpy as np

#: The tool triangle: apex P0 at the origin, base 5 cm, height 4 cm, in the tool's z = 0
#: plane; its front (the printed face) looks along the tool's +z.
TOOL_TRIANGLE = np.array([[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]])
TOOL_FRONT = np.array([0.0, 0.0, 1.0])
#: The base rectangle: 7.8 × 4.3 cm, corners P0..P3, centred on the base frame.
BASE_RECTANGLE = np.array(
    [[-0.039, -0.0215, 0.0], [0.039, -0.0215, 0.0], [-0.039, 0.0215, 0.0], [0.039, 0.0215, 0.0]]
)
MARK_BGR = (20, 110, 240)  # saturated orange
BASE_MARK_BGR = (150, 70, 25)  # dark blue


def front_orientation(points, front) -> float:
    """+1 or −1: the sign of the image orientation of P0 → P1 → P2 when the mark is seen
    from its front (camera on the ``front`` side, looking back along it; image x right,
    y down). Raises ValueError if ``front`` is not across the triangle's plane."""
    P = np.asarray(points, dtype=np.float64)
    n = np.asarray(front, dtype=np.float64)
    cross = np.cross(P[1] - P[0], P[2] - P[0])
    c = float(cross @ n) / (np.linalg.norm(cross) * np.linalg.norm(n))
    if not abs(c) > 0.9:
        raise ValueError(
            f"front {n.tolist()} is not normal to the mark's plane (|cos| = {abs(c):.2f})"
        )
    # The camera's z is −front; with x right and y down, x × y = z, so the image area
    # has the sign of cross · (−front).
    return -1.0 if c > 0 else 1.0

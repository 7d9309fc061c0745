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


#: Below this chroma (the distance of a BGR colour from its own grey level, in 0–255 units)
#: colour mode cannot tell the mark from a grey plate.
MIN_CHROMA = 20.0
#: A mark is a few centimetres on a tool: a coordinate beyond this is not in metres.
MAX_POINT_M = 1.0


def _is_number(x: object) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)


def points_problem(value: object) -> str | None:
    """Why ``value`` is not three finite, non-collinear points [x, y, z] in metres (nested
    lists or an array), or None if it is. For validating files and configs."""
    if not isinstance(value, list | tuple | np.ndarray):
        return "expected 3 points [x, y, z] in metres"
    rows = np.asarray(value, dtype=object)
    if rows.shape != (3, 3):
        return f"expected 3 points [x, y, z] in metres, got shape {rows.shape}"
    if not all(_is_number(x) for x in rows.ravel()):
        return "expected numbers only"
    try:
        P = rows.astype(np.float64)
    except OverflowError:  # an integer beyond any float
        return "a number too large"
    if not np.all(np.isfinite(P)):
        return "contains NaN or infinity"
    if np.abs(P).max() > MAX_POINT_M:
        return f"a coordinate beyond ±{MAX_POINT_M:g} m (the points are in metres)"
    return shape_problem(P)


#: The shortest side of a mark (m): smaller cannot be printed and found.
MIN_SIDE_M = 0.003
#: The smallest angle of the triangle (degrees): a thinner one is nearly collinear, and
#: its vertices (the intersections of nearly parallel edges) are ill-determined.
MIN_ANGLE_DEG = 10.0


def shape_problem(P: np.ndarray) -> str | None:
    """Why the triangle P (3, 3), in metres, is too small or too thin to track, or None."""
    sides = [float(np.linalg.norm(P[(i + 2) % 3] - P[(i + 1) % 3])) for i in range(3)]
    if min(sides) < MIN_SIDE_M:
        i = int(np.argmin(sides))
        return (
            f"side P{(i + 1) % 3}–P{(i + 2) % 3} is {sides[i] * 1e3:.2g} mm "
            f"(at least {MIN_SIDE_M * 1e3:g} mm)"
        )
    angles = []
    for i in range(3):
        u, v = P[(i + 1) % 3] - P[i], P[(i + 2) % 3] - P[i]
        c = float(u @ v) / (np.linalg.norm(u) * np.linalg.norm(v))
        angles.append(float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))))
    if min(angles) < MIN_ANGLE_DEG:
        i = int(np.argmin(angles))
        return (
            f"the three points are (nearly) collinear: the angle at P{i} is "
            f"{angles[i]:.2g}° (at least {MIN_ANGLE_DEG:g}°)"
        )
    return None


def bgr_problem(value: object, *, chromatic: bool = False) -> str | None:
    """Why ``value`` is not a BGR colour [b, g, r] of integers 0–255, or None if it is.

    ``chromatic``: also refuse a colour too grey for colour mode (chroma below
    :data:`MIN_CHROMA`). For validating files and configs."""
    if not (
        isinstance(value, list | tuple | np.ndarray)
        and len(value) == 3
        and all(
            isinstance(c, int | np.integer) and not isinstance(c, bool) and 0 <= c <= 255
            for c in value
        )
    ):
        return "expected [b, g, r] integers 0–255"
    c = np.array(value, dtype=np.float64)
    chroma = float(np.linalg.norm(c - c.mean()))
    if chromatic and chroma < MIN_CHROMA:
        bgr = [int(x) for x in value]
        return f"{bgr} is too grey for colour mode (chroma {chroma:.0f}, needs {MIN_CHROMA:g})"
    return None

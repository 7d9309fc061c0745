"""The printed sheet's geometry, in mm: the triangle at 1:1 in the tool frame's axes,
never mirrored, the tool frame and the scale bar where they belong."""

import numpy as np
import pytest

from tracker.mark_sheet import sheet
from tracker.marks import MARK_BGR, TOOL_FRONT, TOOL_TRIANGLE, front_orientation

ODD = np.array([[0.03, 0.05, 0.01], [-0.01, 0.01, 0.01], [0.06, 0.015, 0.01]])


def pts(s, id: str) -> np.ndarray:
    return np.array(s.get(id).points)


def origin(s) -> np.ndarray:
    return pts(s, "origin").mean(axis=0)


def signed_area(q: np.ndarray) -> float:
    """Twice the area of q (3, 2) with u right and v down (the image convention)."""
    a, b = q[1] - q[0], q[2] - q[0]
    return float(a[0] * b[1] - a[1] * b[0])


@pytest.mark.parametrize("front", [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (0.1, 0.0, 0.99)])
@pytest.mark.parametrize("points", [TOOL_TRIANGLE, ODD], ids=["default", "odd"])
def test_the_key_is_the_points_in_mm_seen_from_the_front(points, front):
    s = sheet(points, MARK_BGR, front)
    up = -1 if front[2] > 0 else 1  # the tool's +y on the sheet: up (v decreasing) or down
    key = pts(s, "key-mark") - origin(s)
    expected = np.column_stack([points[:, 0], up * points[:, 1]]) * 1e3
    assert np.allclose(key, expected, atol=1e-6)
    # Not mirrored: the sheet turns P0 → P1 → P2 as the camera's image does.
    assert np.sign(signed_area(key)) == front_orientation(points, front)
    # The plate's mark is the key's, moved.
    shift = pts(s, "mark") - pts(s, "key-mark")
    assert np.allclose(shift, shift[0], atol=1e-9)
    # The axes start beyond the triangle on the far side and point along +x, +y.
    x, y = pts(s, "x-axis"), pts(s, "y-axis")
    assert np.allclose(x[:, 1], origin(s)[1]) and x[1, 0] > x[0, 0]
    assert np.allclose(y[:, 0], origin(s)[0]) and np.sign(y[1, 1] - y[0, 1]) == up
    assert s.get("P0-label").text == "P0"


def test_the_plates_ticks_are_on_the_tool_axes():
    s = sheet(ODD, MARK_BGR, TOOL_FRONT)
    plate = pts(s, "plate")
    o = origin(s) + (pts(s, "mark") - pts(s, "key-mark"))[0]  # the origin on the plate
    for side in ("left", "right"):
        t = pts(s, f"x-tick-{side}")
        assert np.allclose(t[:, 1], o[1])
        assert t[:, 0].max() < plate[:, 0].min() or t[:, 0].min() > plate[:, 0].max()
    for side in ("top", "bottom"):
        t = pts(s, f"y-tick-{side}")
        assert np.allclose(t[:, 0], o[0])
        assert t[:, 1].max() < plate[:, 1].min() or t[:, 1].min() > plate[:, 1].max()
    # The plate holds the mark with a margin all round.
    lo, hi = plate.min(axis=0), plate.max(axis=0)
    m = pts(s, "mark")
    assert np.all(m.min(axis=0) - lo >= 8.0 - 1e-9) and np.all(hi - m.max(axis=0) >= 8.0 - 1e-9)


def test_the_scale_bar_and_the_dimensions():
    s = sheet(TOOL_TRIANGLE, MARK_BGR, TOOL_FRONT)
    bar = pts(s, "scale-bar")
    assert np.isclose(np.linalg.norm(bar[1] - bar[0]), 50.0)
    assert s.get("scale-text").text == "check: this bar is 50.0 mm"
    dims = " ".join(s.get(f"dims-{i}").text for i in range(4))
    assert "P1 (-25.0, 40.0, 0.0)" in dims and "P1–P2 50.00 mm" in dims
    assert "P0–P1 47.17 mm" in dims and "plate 70.0 × 60.0 mm" in dims
    # Everything is on the sheet.
    every = np.concatenate([np.array(i.points) for i in s.items if hasattr(i, "points")])
    assert every.min() >= 0 and np.all(every.max(axis=0) <= (s.width, s.height))
    # A mark wider than 10 cm gets a 10 cm bar.
    big = sheet(TOOL_TRIANGLE * 3, MARK_BGR, TOOL_FRONT)
    assert np.isclose(np.ptp(pts(big, "scale-bar")[:, 0]), 100.0)
    assert big.get("scale-text").text == "check: this bar is 100.0 mm"


def test_a_grey_mark_brighter_than_its_plate_is_on_a_black_plate():
    assert sheet(TOOL_TRIANGLE, (230, 230, 230), TOOL_FRONT, bright_plate=True).get(
        "plate"
    ).fill == (0, 0, 0)
    s = sheet(TOOL_TRIANGLE, (20, 110, 240), TOOL_FRONT)
    assert s.get("plate").fill == (255, 255, 255) and s.get("mark").fill == (240, 110, 20)


def test_points_that_are_not_flat_in_the_tool_frame_are_refused():
    tilted = TOOL_TRIANGLE.copy()
    tilted[2, 2] = 0.004
    with pytest.raises(ValueError, match="one z in the tool frame, got z = 0, 0, 4 mm"):
        sheet(tilted, MARK_BGR, TOOL_FRONT)
    with pytest.raises(ValueError, match="not normal"):
        sheet(TOOL_TRIANGLE, MARK_BGR, (1.0, 0.0, 0.0))

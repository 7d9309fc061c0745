"""The overlay draws where the detection is — on the curved edges of a distorted camera,
at the vertices, along the projected axes — and nowhere else; without a pose too."""

import numpy as np
import pytest

from tracker.app.overlay import AXIS_BGR, STATUS_BGR, axis_length_for, draw
from tracker.camera import CameraModel
from tracker.marks import TOOL_TRIANGLE
from tracker.pipeline import PoseResult
from tracker.schema import Status
from tracker.transforms import T_from_rotvec

GREY = 128
AXIS_M = 0.03
# A strongly distorted 640×480 camera: straight edges near the border bow by pixels.
CAM = CameraModel(
    K=np.array([[420.0, 0, 319.5], [0, 420.0, 239.5], [0, 0, 1]]),
    D=np.array([-0.35, 0.12, 0.0, 0.0, 0.0]),
    width=640,
    height=480,
)
# A large mark (15 × 24 cm) 0.25 m away, its apex at the image centre, its base edge
# across the lower part of the image where the lens bends it by ~10 px; tilted 30° about
# x, so that z (towards the camera) is seen too.
MARK = 6.0 * TOOL_TRIANGLE
T_CAM_TOOL = T_from_rotvec(np.array([np.radians(30.0), 0.0, 0.0]), np.array([0.0, 0.0, 0.25]))


def _result(status=Status.OK, pose=True, vertices=True, quality=None) -> PoseResult:
    X = MARK @ T_CAM_TOOL[:3, :3].T + T_CAM_TOOL[:3, 3]
    return PoseResult(
        seq=7,
        t_capture_ns=1,
        status=status,
        T_cam_tool=T_CAM_TOOL if pose else None,
        vertices_px=CAM.project(X) if vertices else None,
        quality=quality or {},
        selected_by="prior" if pose else None,
        stage_ns={"detect": 400_000, "p3p": 50_000, "choose": 20_000},
        all_candidates=[T_CAM_TOOL, T_CAM_TOOL] if status == Status.AMBIGUOUS else [],
    )


def _image(h=480, w=640) -> np.ndarray:
    return np.full((h, w, 3), GREY, np.uint8)


def _changed(out: np.ndarray, at) -> bool:
    u, v = np.round(np.asarray(at)).astype(int)
    return bool(np.any(out[v, u] != GREY))


def _curve(a, b, n=2000):
    """Pixels along the straight segment a → b (normalised coordinates), distorted."""
    return CAM.normalized_to_pixels(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))


def test_edges_follow_the_distorted_curve_not_the_chord():
    res = _result()
    out = draw(_image(), CAM, res, axis_length_m=AXIS_M)
    v = res.vertices_px
    n = CAM.undistort(v)
    bows = []
    for i in range(3):
        a, b = n[i], n[(i + 1) % 3]
        for t in (0.25, 0.5, 0.75):  # on the true, curved edge
            assert _changed(out, CAM.normalized_to_pixels(a + t * (b - a))), (i, t)
        chord = (v[i] + v[(i + 1) % 3]) / 2  # where a straight line would pass
        bow = np.min(np.linalg.norm(_curve(a, b) - chord, axis=1))
        bows.append(bow)
        if bow > 6.0:
            assert not _changed(out, chord), (i, bow)
    # Bowing is what this camera and pose were chosen for: one edge must show it.
    assert max(bows) > 6.0, bows


def test_vertices_and_axes_are_drawn_in_their_colours_and_nothing_far_away():
    res = _result()
    img = _image()
    before = img.copy()
    out = draw(img, CAM, res, axis_length_m=AXIS_M)
    assert np.array_equal(img, before)  # the input is never drawn on
    for p in res.vertices_px:
        assert _changed(out, p)
    for k in range(3):
        tip = np.zeros(3)
        tip[k] = 0.75 * AXIS_M  # three quarters along the axis
        px = CAM.project(T_CAM_TOOL[:3, :3] @ tip + T_CAM_TOOL[:3, 3])
        u, v = np.round(px).astype(int)
        patch = out[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).astype(int)
        want = np.array(AXIS_BGR[k])
        # The nearest pixel to the axis' colour is close to it (anti-aliasing blends).
        assert np.min(np.abs(patch - want).sum(axis=1)) < 60, (k, patch)
    # Away from the mark, its axes and the panel nothing is drawn.
    assert np.all(out[130:, 560:] == GREY) and np.all(out[300:, :100] == GREY)


def test_grey_frames_come_out_bgr_with_the_same_drawing():
    res = _result()
    grey = np.full((480, 640), GREY, np.uint8)
    out = draw(grey, CAM, res, axis_length_m=AXIS_M)
    assert out.shape == (480, 640, 3) and out.dtype == np.uint8
    assert np.array_equal(out, draw(_image(), CAM, res, axis_length_m=AXIS_M))


def test_an_ambiguous_result_has_the_triangle_but_no_axes():
    res = _result(Status.AMBIGUOUS, pose=False)
    out = draw(_image(), CAM, res)
    for p in res.vertices_px:
        assert _changed(out, p)
    px = out.reshape(-1, 3).astype(int)
    for colour in AXIS_BGR:
        assert not np.any(np.abs(px - np.array(colour)).sum(axis=1) < 30), colour
    colour = np.array(STATUS_BGR[Status.AMBIGUOUS])
    assert np.any(np.abs(px - colour).sum(axis=1) < 30)  # the edges say the status


def test_a_lost_frame_is_only_the_panel():
    out = draw(_image(), CAM, _result(Status.LOST, pose=False, vertices=False))
    changed_rows = np.flatnonzero(np.any(out != GREY, axis=(1, 2)))
    changed_cols = np.flatnonzero(np.any(out != GREY, axis=(0, 2)))
    assert changed_rows.size and changed_rows.max() < 120 and changed_cols.max() < 400


def _panel_height(out: np.ndarray) -> int:
    """Rows of the darkened panel, counted down the first column."""
    col = out[:, 0, 0].astype(int)
    return int(np.argmax(col == GREY)) if np.any(col == GREY) else len(col)


def test_the_reason_is_a_line_of_its_own_and_long_text_is_cut_to_fit():
    plain = _panel_height(draw(_image(), CAM, _result()))
    with_reason = draw(_image(), CAM, _result(quality={"reason": "prior disagrees"}))
    assert _panel_height(with_reason) > plain
    long = draw(_image(), CAM, _result(quality={"reason": "very long " * 40}))
    assert np.any(long[: plain // 2, -1] == GREY)  # the panel stops short of the right


@pytest.mark.parametrize(("h", "w"), [(480, 640), (720, 1280)])
def test_text_grows_with_the_image(h, w):
    height = _panel_height(draw(_image(h, w), CAM, _result()))
    # Four lines (status, position, times): about 20 px a line at 640×480, more at 720p.
    assert height >= (60 if h == 480 else 90), height
    assert height < h / 4


def test_axis_length_is_the_longest_side():
    assert axis_length_for(TOOL_TRIANGLE) == pytest.approx(0.05)  # the base, P1 → P2
    assert axis_length_for(np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.03, 0]])) == pytest.approx(
        np.hypot(0.1, 0.03)
    )

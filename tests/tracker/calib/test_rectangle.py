"""The base rectangle in rendered images: found among clutter, sides to hundredths of a
pixel, corners labelled by the seed's rule; the reasons when it is not there."""

import math

import numpy as np
import pytest

from tracker.calib import rectangle as rc
from tracker.marks import BASE_RECTANGLE
from tracker.sim import render as rd
from tracker.sim import scenes
from tracker.sim import trajectory as tj
from tracker.transforms import apply

CAM = scenes.demo_camera()  # 640×480, f = 800 px, barrel distortion


def _pose(distance, tilt_deg, tilt_dir, spin_deg, lateral=(0.03, -0.02)):
    return tj.facing_pose(
        np.array([[*lateral, distance]]), np.radians([tilt_deg]), np.array([tilt_dir]),
        np.radians([spin_deg]), np.zeros(3),
    )[0]  # fmt: skip


# Near and far, face-on and steep, the rectangle turned up to ±35° in the image.
POSES = [
    _pose(0.6, 10, 0.0, 0),
    _pose(0.8, 45, 1.2, 25),
    _pose(1.0, 55, 0.3, -20),
    _pose(1.2, 30, 2.5, 35),
    _pose(1.0, 20, 4.0, -35),
]


@pytest.fixture(scope="module")
def background():
    return rd.photo_like(CAM.width, CAM.height, seed=5)


def _render(T, background, seed=0, **effects):
    return rd.render(
        rd.Scene(CAM, T_cam_base=T, background=background, effects=rd.Effects(seed=seed, **effects))
    )


def _truth(T, rect=BASE_RECTANGLE):
    return rd.project_points(CAM, T, rect)


@pytest.mark.parametrize("method", rc.METHODS)
def test_finds_and_labels_the_rectangle_in_clutter_noise_and_jpeg(background, method):
    for i, T in enumerate(POSES):
        img = _render(T, background, seed=i, noise_sigma=2.0, jpeg_quality=90)
        r = rc.find(img, CAM, method=method)
        assert isinstance(r, rc.Rectangle), (i, r)
        # Each corner at its own label's true image: the labels are right, to < 0.15 px.
        err = np.linalg.norm(r.corners - _truth(T), axis=1)
        assert err.max() < 0.15, (i, err)
        assert r.fit_rms < 0.15 and r.shape_error < 0.1
        assert all(len(p) >= 8 for p in r.edge_points)


@pytest.mark.parametrize(
    "effects",
    [
        {"gain": 0.5, "gradient": 0.8, "gradient_angle": 0.7, "noise_sigma": 2.0},  # dim, uneven
        {"defocus_sigma": 1.5, "noise_sigma": 2.0, "jpeg_quality": 85},
        {"noise_sigma": 3.0, "jpeg_quality": 70},
    ],
    ids=["dim-uneven", "defocus-jpeg85", "jpeg70"],
)
def test_dim_light_blur_and_strong_jpeg(background, effects):
    for i, T in enumerate(POSES[1:4]):
        r = rc.find(_render(T, background, seed=i, **effects), CAM)
        assert isinstance(r, rc.Rectangle), (i, r)
        assert np.linalg.norm(r.corners - _truth(T), axis=1).max() < 0.3


def test_sides_are_unbiased_on_a_clean_render(background):
    # No noise: what is left is the method's own error and the renderer's sampling noise
    # (≈ 0.004 px per edge pixel). The fitted sides pass within hundredths of a pixel of
    # the true corners (ideal pixels), on every slope: no pixel-phase bias (interpolated
    # profiles had 0.03 px of it on near-vertical sides).
    K = CAM.K
    ends = []
    for T in POSES:
        r = rc.find(_render(T, background), CAM)
        Pc = apply(T, BASE_RECTANGLE)
        ideal = Pc[:, :2] / Pc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        for line, (a, b) in zip(r.lines, [(0, 1), (1, 3), (3, 2), (2, 0)], strict=True):
            ends += list(ideal[[a, b]] @ line[:2] + line[2])
    ends = np.abs(ends)
    assert np.sqrt(np.mean(ends**2)) < 0.008 and ends.max() < 0.025


def test_coarse_lines_are_the_sides_within_a_pixel(background):
    T = POSES[1]
    r = rc.find(_render(T, background, noise_sigma=2.0), CAM)
    truth = _truth(T)
    for line, (a, b) in zip(r.coarse, [(0, 1), (1, 3), (3, 2), (2, 0)], strict=True):
        assert np.all(np.abs(truth[[a, b]] @ line[:2] + line[2]) < 1.5)


def _quad(roll_deg, w=60.0, h=33.0, centre=(300.0, 200.0)):
    """Image corners (4, 2) of P0…P3 with the rectangle's +x at roll_deg (y up)."""
    a = math.radians(roll_deg)
    x = np.array([math.cos(a), -math.sin(a)])  # image y grows downwards
    y = np.array([-math.sin(a), -math.cos(a)])
    s = np.sign(BASE_RECTANGLE[:, :2])
    return np.asarray(centre) + s[:, :1] * x * w / 2 + s[:, 1:] * y * h / 2


@pytest.mark.parametrize("roll", [-44.0, -30.0, -5.0, 0.0, 12.0, 44.0])
def test_the_seeds_rule_labels_any_order_of_the_corners(roll):
    quad = _quad(roll)
    cyclic = quad[[0, 1, 3, 2]]
    for start in range(4):
        for order in (cyclic, cyclic[::-1]):
            given = np.roll(order, start, axis=0)
            idx, angle = rc.label(given)
            np.testing.assert_allclose(given[idx], quad)
            assert angle == pytest.approx(roll, abs=1e-9)


def test_past_45_degrees_the_rule_turns_the_labels():
    # The seed's assumption: moderate rotations. At 50° the "upper" corners are others.
    quad = _quad(50.0)
    idx, angle = rc.label(quad[[0, 1, 3, 2]])
    assert not np.allclose(quad[[0, 1, 3, 2]][idx], quad)
    assert angle == pytest.approx(50.0 - 90.0)


def test_shape_error_tells_the_rectangle_from_another(background):
    T = POSES[2]
    ideal = rc.to_ideal(CAM, _truth(T))
    assert rc.shape_error(ideal, BASE_RECTANGLE, CAM) < 1e-9
    square = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]]) * 0.03
    assert rc.shape_error(ideal, square, CAM) > 0.3


def test_reasons_when_there_is_no_rectangle(background):
    r = rc.find(background, CAM)
    assert isinstance(r, rc.NotFound) and "rectangle's colour" in r.reason
    # A rectangle of the mark's colour, but a 5 × 5 cm square is claimed.
    img = _render(POSES[0], background)
    square = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]]) * 0.025
    r = rc.find(img, CAM, rect=square)
    assert isinstance(r, rc.NotFound) and "not the shape of a 0.05 × 0.05 m" in r.reason
    grey = np.full_like(background, 128)
    r = rc.find(grey, CAM)
    assert isinstance(r, rc.NotFound) and r.reason.startswith("no quadrilateral blob")


def test_another_colour_is_found_when_given(background):
    green = (40, 160, 40)
    scene = rd.Scene(
        CAM, T_cam_base=POSES[1], base=rd.BaseMark(color=green), background=background,
        effects=rd.Effects(noise_sigma=2.0),
    )  # fmt: skip
    img = rd.render(scene)
    assert isinstance(rc.find(img, CAM), rc.NotFound)
    r = rc.find(img, CAM, color_bgr=green)
    assert isinstance(r, rc.Rectangle)
    assert np.linalg.norm(r.corners - _truth(POSES[1]), axis=1).max() < 0.15


def test_of_two_quadrilaterals_the_rectangles_shape_is_taken(background):
    # A larger square of the same ink on its own plate: more edge, but the wrong shape.
    square = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]]) * 0.035
    T_square = _pose(0.7, 15, 0, 5, (0.1, 0.0))
    decoy = rd.render(
        rd.Scene(CAM, T_cam_base=T_square, base=rd.BaseMark(corners=square), background=background)
    )
    T = _pose(1.0, 30, 1.0, -10, (-0.12, 0.0))
    both = rd.render(
        rd.Scene(CAM, T_cam_base=T, background=decoy, effects=rd.Effects(noise_sigma=2))
    )
    r = rc.find(both, CAM)
    assert isinstance(r, rc.Rectangle)
    assert np.linalg.norm(r.corners - _truth(T), axis=1).max() < 0.15
    # Told it is the square, it takes the square.
    r = rc.find(both, CAM, rect=square)
    assert isinstance(r, rc.Rectangle)
    assert np.linalg.norm(r.corners - _truth(T_square, square), axis=1).max() < 0.15


def test_a_second_rectangle_is_counted(background):
    Ts = [_pose(0.6, 10, 0, 0, (0.1, 0.0)), _pose(1.2, 10, 0, 0, (-0.15, 0.0))]
    img = rd.render(rd.Scene(CAM, T_cam_base=Ts[0], background=background))
    img = rd.render(rd.Scene(CAM, T_cam_base=Ts[1], background=img))
    r = rc.find(img, CAM)
    assert isinstance(r, rc.Rectangle) and r.others == 1
    assert min(np.linalg.norm(r.corners - _truth(T), axis=1).max() for T in Ts) < 0.1


def test_fit_line_drops_outliers():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 50, 60)
    pts = np.stack([x, 0.2 * x + 3 + rng.normal(0, 0.02, x.size)], axis=1)
    pts[[5, 30]] += [0.0, 2.0]
    line, keep = rc.fit_line(pts)
    assert not keep[5] and not keep[30] and keep.sum() == 58
    n = np.array([-0.2, 1.0]) / math.hypot(0.2, 1.0)
    assert abs(abs(line[:2] @ n) - 1) < 1e-4
    assert abs(abs(line[2]) - 3 * n[1]) < 0.01


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="uint8"):
        rc.find(np.zeros((480, 640), np.uint8), CAM)
    with pytest.raises(ValueError, match="method"):
        rc.find(np.zeros((480, 640, 3), np.uint8), CAM, method="lsd")
    with pytest.raises(ValueError, match="grey"):
        rc.find(np.zeros((480, 640, 3), np.uint8), CAM, color_bgr=(90, 90, 90))

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tracker.camera import CameraModel
from tracker.detect import DetectorConfig, TriangleDetector
from tracker.sim import render as rd
from tracker.sim import trajectory as tj

CAM = CameraModel.ideal(800.0, 640, 480)
BG = rd.clutter(640, 480, seed=11)
ANCHOR = rd.TOOL_TRIANGLE.mean(axis=0)


def pose(spin=0.0, tilt=0.0, tilt_dir=0.0, pos=(0.0, 0.0, 0.5)):
    return tj.facing_pose(
        np.array([pos]), np.array([tilt]), np.array([tilt_dir]), np.array([spin]), ANCHOR
    )[0]


def frame(T, cam=CAM, seed=0, bg=BG, **fx):
    fx.setdefault("noise_sigma", 2.0)
    return rd.render(
        rd.Scene(cam, T_cam_tool=T, background=bg, effects=rd.Effects(seed=seed, **fx))
    )


def truth(T, cam=CAM):
    return rd.project_points(cam, T, rd.TOOL_TRIANGLE)


def matched_error(found, true):
    errs = [np.roll(found, -r, axis=0) - true for r in range(3)]
    return min(errs, key=lambda e: np.abs(e).max())


def test_every_in_plane_orientation_with_correct_labels():
    errs = []
    for i, spin in enumerate(np.radians(np.arange(0, 360, 5))):
        T = pose(spin=spin)
        det = TriangleDetector(camera=CAM).detect(frame(T, seed=i))
        assert det is not None, f"spin {np.degrees(spin):.0f}°"
        e = det.vertices - truth(T)  # seen square on, the labels must be right
        assert np.abs(e).max() < 0.3, f"spin {np.degrees(spin):.0f}°"
        errs.append(e)
    rms = np.sqrt(np.mean(np.concatenate(errs) ** 2) * 2)
    assert rms < 0.1


@pytest.mark.parametrize("tilt_deg", [15, 30, 45, 60])
def test_tilts_up_to_60_degrees(tilt_deg):
    errs = []
    for k, direction in enumerate(np.radians([0, 50, 100, 150, 200, 250, 300])):
        T = pose(spin=0.3 * k, tilt=np.radians(tilt_deg), tilt_dir=direction, pos=(0.0, 0.0, 0.4))
        det = TriangleDetector(camera=CAM).detect(frame(T, seed=k))
        assert det is not None, f"tilt {tilt_deg}° towards {np.degrees(direction):.0f}°"
        errs.append(matched_error(det.vertices, truth(T)))
    assert np.sqrt(np.mean(np.concatenate(errs) ** 2) * 2) < 0.1


def test_vertical_and_horizontal_edges():
    # spin 0: the base is horizontal; ±90°: vertical. Edges exactly on the pixel grid.
    for spin_deg in (0, 90, 180, 270):
        T = pose(spin=np.radians(spin_deg))
        det = TriangleDetector(camera=CAM).detect(frame(T))
        assert det is not None
        assert np.abs(det.vertices - truth(T)).max() < 0.15


def test_accuracy_and_bias_under_noise_on_a_trajectory():
    cam = CameraModel(K=CAM.K, D=np.array([-0.08, 0.02, 0, 0, 0]), width=640, height=480)
    T = tj.smooth_random(80, 60.0, seed=4, depth=(0.4, 0.6), lateral=0.12, max_tilt=np.radians(50))
    det = TriangleDetector(camera=cam)
    errs, radial, tracked = [], [], []
    for i in range(80):
        d = det.detect(frame(T[i], cam=cam, seed=100 + i))
        assert d is not None, i
        t = truth(T[i], cam)
        e = matched_error(d.vertices, t)
        errs.append(e)
        r = t - t.mean(axis=0)
        radial.append(np.einsum("ij,ij->i", e, r / np.linalg.norm(r, axis=1, keepdims=True)))
        tracked.append(d.tracked)
        assert d.normalized is not None and np.all(np.isfinite(d.normalized))
    assert not tracked[0] and all(tracked[1:])
    e = np.concatenate(errs)
    assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.1
    assert abs(np.mean(np.concatenate(radial))) < 0.02


def test_lens_model_removes_the_distortion_bias():
    cam = CameraModel(K=CAM.K, D=np.array([-0.35, 0.15, 0, 0, 0]), width=640, height=480)
    T = pose(spin=0.4, pos=(0.13, 0.09, 0.45))  # near a corner, where the edges bend
    img = frame(T, cam=cam, noise_sigma=0.0)
    with_lens = TriangleDetector(camera=cam).detect(img)
    without = TriangleDetector().detect(img)
    t = truth(T, cam)
    e_with = np.abs(matched_error(with_lens.vertices, t)).max()
    e_without = np.abs(matched_error(without.vertices, t)).max()
    assert e_with < 0.03 < e_without


@pytest.mark.parametrize("gain,gradient", [(0.45, 0.0), (0.95, 0.0), (1.0, 0.6), (0.7, -0.5)])
def test_illumination_gain_and_gradient(gain, gradient):
    T = pose(spin=0.7, tilt=0.4, tilt_dir=1.0)
    img = frame(T, gain=gain, gradient=gradient, gradient_angle=0.8)
    det = TriangleDetector(camera=CAM).detect(img)
    assert det is not None and not det.saturated
    assert np.abs(matched_error(det.vertices, truth(T))).max() < 0.08


@pytest.mark.parametrize("gain", [1.3, 1.6])
def test_an_overexposed_mark_or_plate_is_flagged(gain):
    # Gain 1.3 clips the mark's red (240 → 255), 1.6 the plate too (178 → 255): clipped
    # ramps bias the edges, whatever the projection, so the detection says so.
    T = pose(spin=0.7, tilt=0.4, tilt_dir=1.0)
    det = TriangleDetector(camera=CAM).detect(frame(T, gain=gain))
    assert det is not None and det.saturated
    assert np.abs(matched_error(det.vertices, truth(T))).max() < 0.3


def test_grey_camera():
    T = pose(spin=1.1, tilt=0.3, tilt_dir=2.0)
    tool = rd.ToolMark(color=(40, 40, 40), plate_color=(200, 200, 200))
    img = rd.render(
        rd.Scene(CAM, T_cam_tool=T, tool=tool, background=BG, effects=rd.Effects(noise_sigma=2))
    )
    grey = img.mean(axis=2).astype(np.uint8)
    det = TriangleDetector(DetectorConfig(mode="grey", grey_polarity="dark"), camera=CAM).detect(
        grey
    )
    assert det is not None
    assert np.abs(matched_error(det.vertices, truth(T))).max() < 0.15


def test_tracks_then_loses_the_mark_leaving_the_image():
    xs = np.linspace(0.0, 0.3, 40)  # walks off the right side of the image
    det = TriangleDetector(camera=CAM)
    seen = []
    for i, x in enumerate(xs):
        T = pose(spin=0.2, pos=(x, 0.0, 0.5))
        d = det.detect(frame(T, seed=i))
        seen.append(d is not None)
        if d is not None:
            assert np.abs(d.vertices[:, 0]).max() < 640
            assert np.abs(matched_error(d.vertices, truth(T))).max() < 0.2
    assert seen[0] and not seen[-1]
    # Once it touches the border it stays "no detection": never a cut triangle.
    first_lost = seen.index(False)
    assert not any(seen[first_lost:])


REJECT = {
    "partly outside": dict(T=pose(spin=0.3, pos=(0.205, 0.0, 0.5))),
    "occluded": dict(T=pose(spin=0.3), occlusion=0.3, occlusion_angle=0.4),
    "too small": dict(T=pose(spin=0.3, pos=(0.0, 0.0, 4.0))),
    "blurred": dict(T=pose(spin=0.3), defocus_sigma=3.0),
}


@pytest.mark.parametrize("case", list(REJECT))
def test_rejections_give_no_detection(case):
    kw = dict(REJECT[case])
    T = kw.pop("T")
    assert TriangleDetector(camera=CAM).detect(frame(T, **kw)) is None
    if case == "partly outside":  # sanity: the same mark fully inside is found
        assert TriangleDetector(camera=CAM).detect(frame(pose(spin=0.3))) is not None


def test_two_equally_good_marks_give_no_detection():
    first = frame(pose(spin=0.3, pos=(-0.08, 0.0, 0.5)), noise_sigma=0.0)
    both = frame(pose(spin=1.3, pos=(0.08, 0.02, 0.5)), bg=first)
    assert TriangleDetector(camera=CAM).detect(both) is None


def test_a_distractor_blob_of_the_same_colour_is_not_the_mark():
    T = pose(spin=0.5)
    img = frame(T, distractor=(520.0, 380.0, 25.0))
    det = TriangleDetector(camera=CAM).detect(img)
    assert det is not None and np.abs(matched_error(det.vertices, truth(T))).max() < 0.15
    # The blob alone is not a triangle.
    alone = rd.render(rd.Scene(CAM, background=BG, effects=rd.Effects(distractor=(320, 240, 30))))
    assert TriangleDetector(camera=CAM).detect(alone) is None


images = st.one_of(
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 80), st.integers(1, 80), st.just(3))),
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 80), st.integers(1, 80))),
    hnp.arrays(
        st.sampled_from([np.float32, np.int16, np.float64]),
        st.tuples(st.integers(1, 30), st.integers(1, 30), st.just(3)),
    ),
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(1, 5))),
    st.sampled_from([None, 3, "image", np.zeros((0, 0, 3), np.uint8), np.zeros(10, np.uint8)]),
)


@given(images)
def test_fuzz_never_raises_never_nan(img):
    for det in (TriangleDetector(), TriangleDetector(DetectorConfig(mode="grey"), camera=CAM)):
        d = det.detect(img)
        assert d is None or np.all(np.isfinite(d.vertices))


def test_uniform_images_and_blocks_give_nothing():
    det = TriangleDetector(camera=CAM)
    for img in (
        np.zeros((480, 640, 3), np.uint8),
        np.full((480, 640, 3), 255, np.uint8),
        np.tile(np.array(rd.MARK_BGR, np.uint8), (480, 640, 1)),  # all mark
    ):
        assert det.detect(img) is None
    # Random blocks of mark colour: straight edges and right angles everywhere, no triangle.
    for seed, size in ((0, 40), (1, 40), (2, 16), (3, 80)):
        grid = np.random.default_rng(seed).integers(0, 2, (480 // size, 640 // size))
        blocks = np.kron(grid, np.ones((size, size)))
        img = np.where(blocks[..., None] > 0, np.array(rd.MARK_BGR, np.uint8), 128)
        assert det.detect(img.astype(np.uint8)) is None, (seed, size)

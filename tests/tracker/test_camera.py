import cv2
import numpy as np
import pytest

from tracker import camera_info
from tracker.camera import CameraModel
from tracker.errors import InputError

K = np.array([[812.5, 0.0, 319.2], [0.0, 808.1, 241.7], [0.0, 0.0, 1.0]])
D = np.array([-0.31, 0.12, 0.0012, -0.0009, -0.021])


@pytest.fixture
def cam():
    return CameraModel(K=K, D=D, width=640, height=480, name="test")


def test_project_matches_opencv(cam):
    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(-0.3, 0.3, (500, 2)), rng.uniform(0.4, 1.5, 500)]
    ours = cam.project(P)
    ref, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, D)
    assert np.max(np.abs(ours - ref.reshape(-1, 2))) < 1e-9


def test_undistort_matches_opencv_and_truth(cam):
    rng = np.random.default_rng(1)
    xn = rng.uniform(-0.4, 0.4, (500, 2))
    px = cam.normalized_to_pixels(xn)
    ours = cam.undistort(px)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-16)
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), K, D, criteria=crit).reshape(-1, 2)
    assert np.max(np.abs(ours - ref)) < 1e-9
    assert np.max(np.abs(ours - xn)) < 1e-9


def test_undistort_without_distortion_is_exact():
    cam = CameraModel(K=K, width=640, height=480)
    xn = np.array([[0.1, -0.2], [0.0, 0.0]])
    assert np.allclose(cam.undistort(cam.normalized_to_pixels(xn)), xn, atol=1e-15)


def test_rays_are_unit_and_shapes_kept(cam):
    px = np.array([[[100.0, 50.0], [320.0, 240.0]]])
    r = cam.rays(px)
    assert r.shape == (1, 2, 3)
    assert np.allclose(np.linalg.norm(r, axis=-1), 1.0)


def test_pixel_centre_convention():
    cam = CameraModel.ideal(500.0, 640, 480)
    # The optical axis hits the middle of the image: between pixels 319 and 320.
    assert np.allclose(cam.project([[0.0, 0.0, 1.0]]), [[319.5, 239.5]])


def test_camera_info_round_trip(tmp_path, cam):
    path = tmp_path / "cam.yaml"
    camera_info.save(path, cam)
    back = camera_info.load(path)
    assert np.array_equal(back.K, cam.K) and np.array_equal(back.D, cam.D)
    assert (back.width, back.height, back.name) == (640, 480, "test")
    assert not list(tmp_path.glob(".*tmp"))


ROS_FILE = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [812.5, 0.0, 319.2,
         0.0, 808.1, 241.7, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.31, 0.12, 0.0012, -0.0009, -0.021]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [812.5, 0, 319.2, 0, 0, 808.1, 241.7, 0, 0, 0, 1, 0]
"""


def test_reads_a_ros_file():
    cam = camera_info.loads(ROS_FILE, "ros.yaml")
    assert cam.name == "narrow_stereo"
    assert cam.K[1, 1] == 808.1 and cam.D[4] == -0.021


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda s: s.replace("image_width: 640\n", ""), "image_width"),
        (lambda s: s.replace("image_height: 480", "image_height: -3"), "image_height"),
        (lambda s: s.replace("plumb_bob", "equidistant"), "distortion_model"),
        (
            lambda s: s.replace("  data: [-0.31, 0.12, 0.0012, -0.0009, -0.021]", "  data: [1, 2]"),
            "distortion_coefficients",
        ),
        (lambda s: s.replace("0.0, 0.0, 1.0]", "0.0, 1.0]"), "camera_matrix"),
        (lambda s: s.replace("812.5, 0.0, 319.2", "x, 0.0, 319.2"), "camera_matrix"),
        (lambda s: s.replace("cols: 4", "cols: 3"), "projection_matrix"),
        (lambda s: s + "  bad: [indent\n", "YAML"),
    ],
)
def test_bad_files_name_the_field(edit, field):
    with pytest.raises(InputError) as e:
        camera_info.loads(edit(ROS_FILE), "cam.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("cam.yaml: ") and field in msg


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        camera_info.load(tmp_path / "nope.yaml")


def test_skew_is_rejected():
    with pytest.raises(InputError, match="skew"):
        camera_info.loads(ROS_FILE.replace("812.5, 0.0, 319.2", "812.5, 0.5, 319.2"), "c.yaml")


def test_distort_point_agrees_with_the_array_version(cam):
    xn = np.random.default_rng(2).uniform(-0.5, 0.5, (200, 2))
    floats = np.array([cam.distort_point(x, y) for x, y in xn.tolist()])
    assert np.allclose(floats, cam.distort(xn), rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("distorted", [True, False])
def test_ideal_to_pixels_agrees_with_the_array_path(cam, distorted):
    if not distorted:
        cam = CameraModel(K=K, width=640, height=480)
    ideal = np.random.default_rng(3).uniform([0, 0], [640, 480], (200, 2))
    points = [tuple(p) for p in ideal.tolist()]
    xn = np.array(cam.ideal_to_normalized(points))
    assert np.allclose(xn, (ideal - K[:2, 2]) / np.diag(K)[:2], rtol=0.0, atol=1e-15)
    px = np.array(cam.ideal_to_pixels(points))
    assert np.allclose(px, cam.normalized_to_pixels(xn), rtol=0.0, atol=1e-10)
    if not distorted:
        assert np.allclose(px, ideal, rtol=0.0, atol=1e-10)


def test_ideal_pixel_map_undistorts_every_pixel_once():
    small = CameraModel(K=K * [[0.1], [0.1], [1]], D=D, width=64, height=48)
    m = small.ideal_pixel_map
    assert m.shape == (48 * 64, 2) and not m.flags.writeable
    assert small.ideal_pixel_map is m  # cached: the model is immutable
    v, u = 17, 40  # row v·width + u is pixel (u, v)
    xn = small.undistort([[u, v]])[0]
    expected = small.K[:2, :2] @ xn + small.K[:2, 2]
    assert np.allclose(m[v * 64 + u], expected, rtol=0.0, atol=1e-12)
    # and back: the map's ideal pixels distort onto the pixel grid
    back = np.array(small.ideal_to_pixels([tuple(p) for p in m.tolist()]))
    grid = np.stack(np.meshgrid(np.arange(64), np.arange(48)), axis=-1).reshape(-1, 2)
    assert np.abs(back - grid).max() < 1e-9


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda s: s.replace("812.5, 0.0, 319.2", ".nan, 0.0, 319.2"), "non-finite"),
        (lambda s: s.replace("0.0, 808.1, 241.7", "0.0, .inf, 241.7"), "non-finite"),
        (lambda s: s.replace("812.5, 0.0, 319.2", "0.0, 0.0, 319.2"), "focal lengths"),
        (lambda s: s.replace("812.5, 0.0, 319.2", "-812.5, 0.0, 319.2"), "focal lengths"),
        (lambda s: s.replace("812.5, 0.0, 319.2", "812.5, 0.0, 3192.0"), "principal point"),
        (lambda s: s.replace("812.5, 0.0, 319.2", f"{10**400}, 0.0, 319.2"), "camera_matrix"),
        (lambda s: s.replace("image_width: 640", "image_width: 1000000000"), "image_width"),
        (lambda s: s.replace("image_width: 640", "image_width: 640.0"), "image_width"),
        (lambda s: s.replace("[-0.31, 0.12,", "[-31000.0, 0.12,"), "distortion_coefficients"),
        (lambda s: s.replace("[-0.31, 0.12,", "[.nan, 0.12,"), "distortion_coefficients"),
    ],
)
def test_impossible_numbers_in_a_file_are_one_line_naming_the_field(edit, field):
    with pytest.raises(InputError) as e:
        camera_info.loads(edit(ROS_FILE), "cam.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("cam.yaml: ") and field in msg, msg


@pytest.mark.parametrize(
    "over",
    [
        {"K": np.where(np.eye(3, dtype=bool), np.nan, K)},
        {"K": K * [[0.0], [1.0], [1.0]]},
        {"D": np.array([np.inf, 0, 0, 0, 0])},
        {"width": 0},
        {"height": 10**6},
    ],
)
def test_a_camera_model_is_never_built_from_impossible_numbers(over):
    with pytest.raises(ValueError, match="camera 'c'"):
        CameraModel(**{"K": K, "D": D, "width": 640, "height": 480, "name": "c", **over})

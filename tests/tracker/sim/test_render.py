import numpy as np
import pytest

from tracker.camera import CameraModel
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.transforms import interpolate

CAM = CameraModel.ideal(800.0, 320, 240)
FLAT = np.full((240, 320, 3), 60, dtype=np.uint8)


def _pose(tilt=0.3, spin=0.4, pos=(0.0, 0.0, 0.45)):
    return tj.facing_pose(
        np.array([pos]),
        np.array([tilt]),
        np.array([0.7]),
        np.array([spin]),
        rd.TOOL_TRIANGLE.mean(axis=0),
    )[0]


def _clip_area(square, a, b, c):
    """Area of the part of a convex polygon where a·x + b·y + c ≥ 0 (exact)."""
    pts = []
    n = len(square)
    for i in range(n):
        p, q = square[i], square[(i + 1) % n]
        dp, dq = a * p[0] + b * p[1] + c, a * q[0] + b * q[1] + c
        if dp >= 0:
            pts.append(p)
        if (dp >= 0) != (dq >= 0):
            f = dp / (dp - dq)
            pts.append(p + f * (q - p))
    if len(pts) < 3:
        return 0.0
    pts = np.array(pts)
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_edge_coverage_matches_the_analytic_line():
    T = _pose()
    scene = rd.Scene(CAM, T_cam_tool=T, background=FLAT)
    img = rd.render(scene, quantize=False).astype(np.float64)
    uv = rd.project_points(CAM, T, rd.TOOL_TRIANGLE)
    mark = np.array(rd.MARK_BGR, float)
    plate = np.array(rd.PLATE_BGR, float)
    ch = int(np.argmax(np.abs(mark - plate)))
    alpha = (img[..., ch] - plate[ch]) / (mark[ch] - plate[ch])
    errors = []
    centre = uv.mean(axis=0)
    for i in range(3):
        p, q = uv[i], uv[(i + 1) % 3]
        a, b = -(q[1] - p[1]), q[0] - p[0]
        c = -(a * p[0] + b * p[1])
        if a * centre[0] + b * centre[1] + c < 0:
            a, b, c = -a, -b, -c
        norm = np.hypot(a, b)
        for t in np.linspace(0.15, 0.85, 40):  # away from the vertices
            x, y = p + t * (q - p)
            col, row = int(np.rint(x)), int(np.rint(y))
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    r, cc = row + dr, col + dc
                    sq = np.array(
                        [
                            [cc - 0.5, r - 0.5],
                            [cc + 0.5, r - 0.5],
                            [cc + 0.5, r + 0.5],
                            [cc - 0.5, r + 0.5],
                        ]
                    )
                    d = (a * cc + b * r + c) / norm
                    if abs(d) > 0.75:
                        continue  # only pixels the edge crosses, and only that edge
                    errors.append(alpha[r, cc] - _clip_area(sq, a, b, c))
    e = np.array(errors)
    assert len(e) > 100
    assert np.max(np.abs(e)) < 0.03  # per pixel, 16×16 jittered samples
    assert abs(e.mean()) < 2e-3  # unbiased: an edge fit sees ≪ 0.01 px of bias
    assert np.sqrt(np.mean(e**2)) < 0.01


def test_mark_and_plate_colours_and_ground_truth():
    T = _pose(tilt=0.0, spin=0.0)
    img = rd.render(rd.Scene(CAM, T_cam_tool=T, background=FLAT))
    uv = rd.project_points(CAM, T, rd.TOOL_TRIANGLE)
    c = np.rint(uv.mean(axis=0)).astype(int)
    assert tuple(img[c[1], c[0]]) == rd.MARK_BGR
    assert tuple(img[5, 5]) == (60, 60, 60)
    assert np.allclose(uv, CAM.project(rd.TOOL_TRIANGLE @ T[:3, :3].T + T[:3, 3]))


def test_distortion_is_exact_at_pixel_centres():
    cam = CameraModel(K=CAM.K, D=np.array([-0.3, 0.1, 0.001, -0.001, 0.0]), width=320, height=240)
    T = _pose(pos=(0.04, 0.03, 0.4))
    img = rd.render(rd.Scene(cam, T_cam_tool=T, background=FLAT), quantize=False)
    # Classify pixel centres through the exact lens model and compare with the render.
    v, u = np.mgrid[0:240, 0:320]
    xn = cam.undistort(np.stack([u, v], -1).astype(float))
    x, y, front = rd._plane_coords(xn, T)
    inside = rd._convex_inside(rd.TOOL_TRIANGLE[:, :2], x, y) & front
    mark = np.all(np.abs(img - np.array(rd.MARK_BGR)) < 1e-3, axis=-1)
    plate = np.all(np.abs(img - np.array(rd.PLATE_BGR)) < 1e-3, axis=-1)
    # Away from the edges (where coverage is partial) the two agree exactly.
    import cv2

    deep_in = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    deep_out = cv2.erode((~inside).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert deep_in.sum() > 500
    assert np.all(mark[deep_in])
    assert not np.any(mark[deep_out]) and plate[deep_out].sum() > 100


def test_same_seed_same_image_and_noise_level():
    T = _pose()
    fx = rd.Effects(noise_sigma=3.0, seed=7)
    a = rd.render(rd.Scene(CAM, T_cam_tool=T, background=FLAT, effects=fx))
    b = rd.render(rd.Scene(CAM, T_cam_tool=T, background=FLAT, effects=fx))
    assert np.array_equal(a, b)
    flat = a[:40, :40].astype(float)
    assert flat.std() == pytest.approx(3.0, rel=0.1)


def test_effects_change_what_they_should():
    T = _pose()
    base = rd.render(rd.Scene(CAM, T_cam_tool=T, background=FLAT))
    uv = rd.project_points(CAM, T, rd.TOOL_TRIANGLE)
    mark = np.all(base == np.array(rd.MARK_BGR, np.uint8), axis=-1).sum()
    occl = rd.render(
        rd.Scene(CAM, T_cam_tool=T, background=FLAT, effects=rd.Effects(occlusion=0.4))
    )
    assert np.all(occl == np.array(rd.MARK_BGR, np.uint8), axis=-1).sum() < 0.8 * mark
    dis = rd.render(
        rd.Scene(CAM, T_cam_tool=T, background=FLAT, effects=rd.Effects(distractor=(40, 200, 12)))
    )
    assert tuple(dis[200, 40]) == rd.MARK_BGR
    blur = rd.render(
        rd.Scene(CAM, T_cam_tool=T, background=FLAT, effects=rd.Effects(defocus_sigma=2.0))
    )
    assert np.all(blur == np.array(rd.MARK_BGR, np.uint8), axis=-1).sum() < mark
    lit = rd.render(
        rd.Scene(CAM, T_cam_tool=T, background=FLAT, effects=rd.Effects(gain=1.5, gradient=0.4))
    )
    assert lit[120, 300, 0] > lit[120, 20, 0] > FLAT[0, 0, 0]
    T_end = interpolate(T, _pose(pos=(0.01, 0.0, 0.45)), 1.0)
    moving = rd.render(rd.Scene(CAM, T_cam_tool=T, T_cam_tool_end=T_end, background=FLAT))
    # The blurred mark's centroid sits halfway along the motion (1 cm sideways ≈ 18 px).
    uv_end = rd.project_points(CAM, T_end, rd.TOOL_TRIANGLE)

    def centroid(img):
        w = np.abs(img.astype(float) - FLAT[0, 0]).sum(axis=-1)
        rows, cols = np.indices(w.shape)
        return np.array([(w * cols).sum(), (w * rows).sum()]) / w.sum()

    half = 0.5 * (uv_end.mean(axis=0) - uv.mean(axis=0))
    assert np.linalg.norm(half) > 5
    shift = centroid(moving) - centroid(base)
    assert np.linalg.norm(shift - half) < 0.2 * np.linalg.norm(half)


def test_base_mark_and_checkerboard_render():
    T_base = tj.facing_pose(
        np.array([[0.0, 0.0, 0.6]]), np.array([0.5]), np.array([0.0]), np.array([0.1]), np.zeros(3)
    )[0]
    img = rd.render(rd.Scene(CAM, T_cam_base=T_base, background=FLAT))
    uv = rd.project_points(CAM, T_base, rd.BASE_RECTANGLE)
    c = np.rint(uv.mean(axis=0)).astype(int)
    assert tuple(img[c[1], c[0]]) == rd.BASE_MARK_BGR
    import cv2

    board = rd.Checkerboard(cols=7, rows=5, square=0.02)
    T_board = tj.facing_pose(
        np.array([[0.0, 0.0, 0.5]]),
        np.array([0.3]),
        np.array([1.0]),
        np.array([0.05]),
        np.array([0.06, 0.04, 0.0]),
    )[0]
    big = CameraModel.ideal(600.0, 640, 480)
    img = rd.render(
        rd.Scene(
            big,
            T_cam_board=T_board,
            board=board,
            background=np.full((480, 640, 3), 90, np.uint8),
            effects=rd.Effects(defocus_sigma=1.2),
        )
    )
    ok, corners = cv2.findChessboardCorners(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (7, 5))
    assert ok
    truth = rd.project_points(big, T_board, board.corners())
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    corners = cv2.cornerSubPix(
        cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), corners, (9, 9), (-1, -1), crit
    )
    found = corners.reshape(-1, 2)
    # OpenCV may number the corners from another end: match each to its nearest.
    d = np.linalg.norm(found[:, None] - truth[None], axis=2)
    assert len(set(np.argmin(d, axis=1))) == len(truth)
    err = d.min(axis=1)
    # cornerSubPix is biased on perfectly sharp edges (0.06 px here); a little defocus, as
    # in any real lens, removes that. The renderer's geometry is checked exactly above.
    assert err.max() < 0.06 and err.mean() < 0.03


def test_jpeg_round_trip_is_the_codec_s_and_subsamples_chroma():
    T = _pose()
    raw = rd.render(rd.Scene(CAM, T_cam_tool=T, background=rd.photo_like(320, 240, 2)))
    q80 = rd.degrade(raw.astype(np.float32), rd.Effects(jpeg_quality=80))
    import cv2

    ok, buf = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok and np.array_equal(q80, cv2.imdecode(buf, cv2.IMREAD_COLOR))
    err = {s: np.abs(rd.jpeg(raw, 90, s).astype(int) - raw).mean() for s in ("420", "422", "444")}
    assert err["444"] < err["422"] < err["420"]  # less chroma kept, more error
    assert np.abs(rd.jpeg(raw, 95).astype(int) - raw).mean() < err["420"]
    with pytest.raises(ValueError, match="quality"):
        rd.jpeg(raw, 0)


def test_photo_like_background_is_deterministic_textured_and_not_the_mark():
    a, b = rd.photo_like(320, 240, 4), rd.photo_like(320, 240, 4)
    assert np.array_equal(a, b) and not np.array_equal(a, rd.photo_like(320, 240, 5))
    # Texture at every scale: gradients everywhere, not flat regions and a few edges.
    gy, gx = np.gradient(a.mean(axis=2))
    assert np.median(np.hypot(gx, gy)) > 0.5
    assert a.std() > 20

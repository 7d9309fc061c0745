"""`tracker calibrate intrinsics` through the command, on rendered webcam photos: a lens
with strong distortion, 24 board views covering the image (photo-like backgrounds, noise,
defocus, uneven light, most of them JPEG files), a bent board (the outlier), a photo
without a board and a board cut by the image edge. The lens comes back within 0.2 %, a
held-out test grid within 0.05 px; the bent view is named and dropped; the RMS is
OpenCV's own on the same corners; every board OpenCV's finder sees is found. Then the
warnings, the report without matplotlib, and each kind of bad input: one line, exit 2,
nothing written."""

import json
import os
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tracker import camera_info
from tracker.calib import intrinsics as ci
from tracker.sim import boards as sb
from tracker.sim import render as rd

CAM = sb.webcam()
BOARD = rd.Checkerboard(9, 6, 0.025)
ARGS = ("--board", "9x6", "--square", "0.025")


def rms_line(stdout: str) -> float:
    last = stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"RMS (\d+\.\d{3}) px", last)
    assert m, last
    return float(m.group(1))


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """The rendered photo set: a folder of 27 images, and each board view's pose."""
    d = tmp_path_factory.mktemp("photos")
    poses = {}
    backgrounds = [rd.photo_like(640, 480, k) for k in (11, 12)]
    views = sb.photo_set(CAM, BOARD, 24, seed=1, backgrounds=backgrounds)
    for i, (img, T) in enumerate(views):
        if i % 3 == 0:
            name = f"v{i:02d}.png"
            cv2.imwrite(str(d / name), img)
        else:  # a webcam's JPEG, quality 75–93
            name = f"v{i:02d}.jpg"
            cv2.imwrite(str(d / name), img, [cv2.IMWRITE_JPEG_QUALITY, 75 + 3 * (i % 7)])
        poses[name] = T
    cv2.imwrite(str(d / "bent.png"), sb.bend(views[5][0], amplitude=1.5, wavelength=160.0))
    rng = np.random.default_rng(9)
    empty = sb.view(CAM, BOARD, None, sb.webcam_effects(rng, 8), backgrounds[0][::-1].copy())
    cv2.imwrite(str(d / "empty.png"), empty)
    T = sb.facing_pose(CAM, BOARD, 600, 240, 0.45, (0.2, 0.3), 0.1)
    img = sb.view(CAM, BOARD, T, sb.webcam_effects(rng, 9), backgrounds[1][:, ::-1].copy())
    cv2.imwrite(str(d / "partial.png"), img)
    return d, poses


@pytest.fixture(scope="module")
def calibrated(photos, tmp_path_factory):
    """One run of the command over the folder: its output and the files it wrote."""
    d, _ = photos
    out = tmp_path_factory.mktemp("out")
    from helpers import run_cli

    r = run_cli("calibrate", "intrinsics", d, *ARGS, "--out", out / "webcam.yaml",
                "--corners", out / "corners.json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r, out


def test_the_lens_comes_back_within_0_2_percent_and_a_test_grid_within_0_05_px(calibrated):
    r, out = calibrated
    cam = camera_info.load(out / "webcam.yaml")
    assert cam.name == "webcam" and (cam.width, cam.height) == (640, 480)
    got = np.array([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]])
    want = np.array([CAM.K[0, 0], CAM.K[1, 1], CAM.K[0, 2], CAM.K[1, 2]])
    assert np.all(np.abs(got / want - 1) < 0.002), got / want - 1
    # A dense grid (25 × 19 points, 1 cm) at 8 poses over the image, none of them views
    # the calibration saw: the model images it as the true lens does.
    grid = rd.Checkerboard(25, 19, 0.01)
    poses = sb.covering_poses(CAM, grid, 8, seed=99, depth=(0.35, 0.6))
    res = ci.grid_residuals(cam, CAM, grid.corners(), poses)
    assert res.max() < 0.05 and np.sqrt(np.mean(res**2)) < 0.02
    assert rms_line(r.stdout) < 0.06


def test_the_bent_board_is_named_and_dropped_and_the_others_kept(calibrated):
    r, out = calibrated
    rows = {
        x.split()[0]: x for x in r.stdout.splitlines() if x.split()[0].endswith((".png", ".jpg"))
    }
    assert "dropped" in rows["bent.png"]
    assert not any("dropped" in line for name, line in rows.items() if name != "bent.png")
    assert "warning: bent.png: dropped" in r.stderr
    assert "views: 24 used, 1 dropped, 2 without a board, of 27 images" in r.stdout
    # Without --partial the board cut by the image edge is no board.
    assert re.search(r"^partial.png +- +- +no board$", r.stdout, re.M), r.stdout
    doc = json.loads((out / "corners.json").read_text())
    used = {os.path.basename(im["path"]): im.get("used") for im in doc["images"]}
    assert used["bent.png"] is False and used["v00.png"] is True and used["empty.png"] is None


def test_the_rms_is_opencvs_own_on_the_same_corners(calibrated):
    r, out = calibrated
    doc = json.loads((out / "corners.json").read_text())
    used = [im for im in doc["images"] if im.get("used")]
    obj = [np.float32(im["object_points"]) for im in used]
    img = [np.float32(im["image_points"]) for im in used]
    rms, K, *_ = cv2.calibrateCamera(obj, img, (640, 480), None, None)
    assert abs(doc["rms_px"] - rms) < 0.05 * rms
    assert abs(rms_line(r.stdout) - rms) < 5e-4
    cam = camera_info.load(out / "webcam.yaml")
    assert np.allclose(cam.K, K, rtol=1e-6)


def test_every_board_opencvs_finder_sees_is_found_and_fits_no_worse(calibrated, photos):
    r, out = calibrated
    d, _ = photos
    doc = json.loads((out / "corners.json").read_text())
    ours = {os.path.basename(im["path"]): im for im in doc["images"]}
    sb_found = {}
    for p in sorted(d.iterdir()):
        gray = cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2GRAY)
        ok, corners = cv2.findChessboardCornersSB(gray, (9, 6))
        if ok:
            sb_found[p.name] = corners
    assert len(sb_found) >= 24
    assert all(ours[name]["found"] for name in sb_found)
    # OpenCV's finder and calibration alone, on the views ours used.
    used = [n for n in sb_found if ours[n].get("used")]
    obj = [np.float32(BOARD.corners())] * len(used)
    rms_sb, *_ = cv2.calibrateCamera(obj, [sb_found[n] for n in used], (640, 480), None, None)
    assert rms_line(r.stdout) <= 1.05 * rms_sb
    assert "px as found)" in r.stdout  # the finders' own corners' RMS, reported too


def test_the_report_shows_each_image_the_coverage_and_the_distortion(calibrated):
    _, out = calibrated
    png = cv2.imread(str(out / "webcam-report.png"))
    assert png is not None and png.shape == (500, 1600, 3)
    # The dropped view's bar, in the report's red (BGR 40, 39, 214).
    red = np.all(png == (40, 39, 214), axis=-1)
    assert red.sum() > 200


def test_boards_cut_by_the_image_edge_are_used_with_partial(photos, tmp_path, run_cli):
    d, _ = photos
    some = [d / f"v{i:02d}.{'png' if i % 3 == 0 else 'jpg'}" for i in range(12)]
    r = run_cli("calibrate", "intrinsics", *some, d / "partial.png", *ARGS, "--partial",
                "--out", tmp_path / "c.yaml", "--no-report")  # fmt: skip
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("partial.png"))
    _, corners, finder, rms = line.split()
    assert finder == "sb-partial" and 27 <= int(corners) < 54
    assert float(rms) < 2 * rms_line(r.stdout)  # it fits as well as the whole boards
    assert "views: 13 used, 0 dropped, 0 without a board, of 13 images" in r.stdout
    assert not (tmp_path / "c-report.png").exists()


@pytest.fixture(scope="module")
def few_central(tmp_path_factory):
    """Five views of a board held square on near the middle of the image."""
    d = tmp_path_factory.mktemp("central")
    rng = np.random.default_rng(3)
    for i in range(5):
        u, v = 320 + rng.uniform(-30, 30), 240 + rng.uniform(-20, 20)
        tilt = tuple(rng.uniform(-0.3, 0.3, 2))
        T = sb.facing_pose(CAM, BOARD, u, v, 0.8, tilt, rng.uniform(-0.3, 0.3))
        cv2.imwrite(str(d / f"c{i}.png"), sb.view(CAM, BOARD, T, sb.webcam_effects(rng, i)))
    return d


def test_few_views_and_poor_coverage_warn(few_central, tmp_path, run_cli):
    r = run_cli("calibrate", "intrinsics", few_central, *ARGS, "--out", tmp_path / "c.yaml")
    assert r.returncode == 0, r.stderr
    assert "warning: only 5 views used: 10 or more" in r.stderr
    assert re.search(r"warning: the corners reach \d+% of the image", r.stderr)
    assert (tmp_path / "c.yaml").exists() and (tmp_path / "c-report.png").exists()


def test_without_matplotlib_the_calibration_is_written_and_one_line_says_why_no_report(
    few_central, tmp_path
):
    block = tmp_path / "block"
    (block / "matplotlib").mkdir(parents=True)
    (block / "matplotlib" / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'matplotlib'\", name='matplotlib')"
    )
    env = {**os.environ, "PYTHONPATH": str(block)}
    r = subprocess.run(
        [sys.executable, "-m", "tracker.app.cli", "calibrate", "intrinsics", str(few_central),
         *ARGS, "--out", str(tmp_path / "c.yaml")],
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.startswith("warning: no PNG")]
    assert lines == [
        "warning: no PNG report: matplotlib is not installed "
        "(pip install 'marker-tracker[plots]' (matplotlib))"
    ]
    assert (tmp_path / "c.yaml").exists() and not (tmp_path / "c-report.png").exists()


# ------------------------------------------------------------------------ bad input


def refused(r, tmp_path, *fragments):
    """Exit 2, one line naming the problem, nothing written into tmp_path's out/."""
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("tracker: ")
    for f in fragments:
        assert f in lines[-1], lines[-1]
    assert list((tmp_path / "out").iterdir()) == []


@pytest.fixture
def out(tmp_path):
    (tmp_path / "out").mkdir()
    return tmp_path / "out" / "c.yaml"


def test_a_board_size_other_than_the_one_shown_says_which_it_is(photos, tmp_path, out, run_cli):
    d, _ = photos
    some = [d / n for n in ("v00.png", "v03.png", "v06.png")]
    r = run_cli("calibrate", "intrinsics", *some, "--board", "10x7", "--square", "0.025",
                "--out", out)  # fmt: skip
    # Two images that agree are enough to tell: it stops there.
    refused(r, tmp_path, "no 10x7 board", "in the first 2 images", "they show a 9x6 board (2 of 2",
            "--board 9x6")  # fmt: skip
    r = run_cli("calibrate", "intrinsics", some[0], "--board", "10x7", "--square", "0.025",
                "--out", out)  # fmt: skip
    refused(r, tmp_path, "no 10x7 board", "any of the 1 images", "they show a 9x6 board (1 of 1")


def test_no_board_in_any_image_names_them(photos, tmp_path, out, run_cli):
    d, _ = photos
    r = run_cli("calibrate", "intrinsics", d / "empty.png", d / "empty.png", *ARGS, "--out", out)
    refused(r, tmp_path, "no 9x6 board", "empty.png")


def test_an_unreadable_image_is_named(photos, tmp_path, out, run_cli):
    d, _ = photos
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG not really")
    r = run_cli("calibrate", "intrinsics", d / "v00.png", bad, *ARGS, "--out", out)
    refused(r, tmp_path, f"{bad}: cannot read as an image")


def test_images_of_two_sizes_are_refused(photos, tmp_path, out, run_cli):
    d, _ = photos
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(d / "v03.png")), (320, 240)))
    r = run_cli("calibrate", "intrinsics", d / "v00.png", small, *ARGS, "--out", out)
    refused(r, tmp_path, f"{small}: 320×240 px", "640×480")


def test_too_few_boards_are_refused(photos, tmp_path, out, run_cli):
    d, _ = photos
    r = run_cli("calibrate", "intrinsics", d / "v00.png", d / "v03.png", d / "empty.png", *ARGS,
                "--out", out)  # fmt: skip
    refused(r, tmp_path, "a board in only 2 of 3 images", "v00.png", "need 3")


def test_views_that_do_not_pin_the_camera_down_warn(photos, tmp_path, run_cli):
    d, _ = photos
    r = run_cli("calibrate", "intrinsics", *[d / "v00.png"] * 3, *ARGS,
                "--out", tmp_path / "c.yaml", "--no-report")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert re.search(r"warning: the views leave the camera uncertain: fx ±\d+\.\d px", r.stderr)


def test_a_calibration_opencv_gives_up_on_is_one_line(photos, tmp_path, out, monkeypatch, capsys):
    from tracker.app import cli

    def fail(*args, **kwargs):
        raise cv2.error("OpenCV(5.1.0) calibration.cpp: error: (-3:Internal error) no convergence")

    d, _ = photos
    monkeypatch.setattr(ci.cv2, "calibrateCameraExtended", fail)
    code = cli.main(["calibrate", "intrinsics", str(d / "v00.png"), str(d / "v03.png"),
                     str(d / "v06.png"), *ARGS, "--out", str(out)])  # fmt: skip
    assert code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("tracker: c: the calibration failed (") and "no convergence" in last
    assert list((tmp_path / "out").iterdir()) == []


@pytest.mark.parametrize(
    "args, fragment",
    [(("MISSING", "--board", "9x6", "--square", "0.025"), "MISSING: no such file or directory"),
     (("{d}", "--board", "9by6", "--square", "0.025"), "--board: '9by6': expected COLSxROWS"),
     (("{d}", "--board", "9x1", "--square", "0.025"), "--board: 9x1: each count must be 2–200"),
     (("{d}", "--board", "9x6", "--square", "25"), "--square: 25: expected the square's side in "
                                                  "metres (25 mm is 0.025)"),
     (("{d}", *ARGS, "--outlier-ratio", "0.5"), "--outlier-ratio: 0.5")],
)  # fmt: skip
def test_bad_arguments_are_one_line(photos, tmp_path, out, run_cli, args, fragment):
    d, _ = photos
    r = run_cli("calibrate", "intrinsics", *(a.format(d=d) for a in args), "--out", out)
    refused(r, tmp_path, fragment)


def test_an_output_folder_that_does_not_exist_is_refused_before_any_work(photos, tmp_path, run_cli):
    d, _ = photos
    (tmp_path / "out").mkdir()
    r = run_cli("calibrate", "intrinsics", d, *ARGS, "--out", tmp_path / "nowhere" / "c.yaml")
    refused(r, tmp_path, "--out", "nowhere", "does not exist")
    assert "corners" not in r.stderr  # refused before reading a single image

"""`tracker calibrate stereo` through the command, on pairs rendered by two different
webcam lenses 12 cm apart and turned 8° to each other: camera 1's pose comes back within
1 mm / 0.1°, a pair whose two photos show different board poses is named and dropped,
the TOML fragment and both camera_info files are written; given intrinsics are kept;
bad input is one line, exit 2, nothing written."""

import math
import re
import shutil
import tomllib

import cv2
import numpy as np
import pytest

from tracker import camera_info
from tracker.camera import CameraModel
from tracker.sim import boards as sb
from tracker.sim import render as rd
from tracker.transforms import R_from_rotvec, inv, is_rotation, make_T, pose_error

CAM0 = sb.webcam(name="left")
CAM1 = CameraModel(
    K=np.array([[598.0, 0, 316.1], [0, 596.2, 241.9], [0, 0, 1]]),
    D=[-0.27, 0.08, -0.0004, 0.0007, 0.0], name="right",
)  # fmt: skip
T01 = make_T(R_from_rotvec([0.01, -0.14, 0.025]), [0.12, 0.004, -0.008])
BOARD = rd.Checkerboard(9, 6, 0.025)
ARGS = ("--board", "9x6", "--square", "0.025")


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """left/ and right/: 10 pairs p00–p09, the mismatched pair zz (left p01, right p02)
    and a photo only the left camera took."""
    d = tmp_path_factory.mktemp("rig")
    left, right = d / "left", d / "right"
    left.mkdir()
    right.mkdir()
    rng = np.random.default_rng(3)
    bg0, bg1 = rd.photo_like(640, 480, 40), rd.photo_like(640, 480, 41)
    for i, T in enumerate(sb.stereo_poses(CAM0, CAM1, T01, BOARD, 10, seed=2)):
        img0 = sb.view(CAM0, BOARD, T, sb.webcam_effects(rng, i), bg0)
        img1 = sb.view(CAM1, BOARD, inv(T01) @ T, sb.webcam_effects(rng, 100 + i), bg1)
        cv2.imwrite(str(left / f"p{i:02d}.png"), img0)
        cv2.imwrite(str(right / f"p{i:02d}.jpg"), img1, [cv2.IMWRITE_JPEG_QUALITY, 90])
    shutil.copy(left / "p01.png", left / "zz.png")
    shutil.copy(right / "p02.jpg", right / "zz.jpg")
    shutil.copy(left / "p03.png", left / "solo.png")
    return d


def test_camera_1s_pose_comes_back_within_1_mm_and_0_1_degrees(rig, tmp_path, run_cli):
    out = tmp_path / "rig.toml"
    r = run_cli("calibrate", "stereo", rig / "left", rig / "right", *ARGS, "--out", out)
    assert r.returncode == 0, r.stderr
    doc = tomllib.loads(out.read_text())["stereo"]
    T = np.array(doc["T_cam0_cam1"])
    assert T.shape == (4, 4) and is_rotation(T[:3, :3]) and T[3].tolist() == [0, 0, 0, 1]
    dt, dr = pose_error(T, T01)
    assert dt < 1e-3 and math.degrees(dr) < 0.1, (dt, math.degrees(dr))
    assert doc["cam0_calibration"] == "rig-cam0.yaml"
    cams = [camera_info.load(tmp_path / doc[f"cam{i}_calibration"]) for i in (0, 1)]
    assert [c.name for c in cams] == ["left", "right"]
    for got, want in zip(cams, (CAM0, CAM1), strict=True):
        assert np.allclose(np.diag(got.K)[:2], np.diag(want.K)[:2], rtol=2e-3)
    # The pair that is not one: named and dropped; the photo without a partner is no pair.
    zz = next(x for x in r.stdout.splitlines() if x.startswith("zz"))
    assert "dropped" in zz
    assert "pairs: 10 used, 1 dropped, of 11" in r.stdout
    assert re.fullmatch(r"RMS \d\.\d{3} px", r.stdout.strip().splitlines()[-1])


def test_intrinsics_given_are_kept(rig, tmp_path, run_cli):
    camera_info.save(tmp_path / "l.yaml", CAM0)
    camera_info.save(tmp_path / "r.yaml", CAM1)
    r = run_cli("calibrate", "stereo", rig / "left", rig / "right", *ARGS,
                "--intrinsics0", tmp_path / "l.yaml", "--intrinsics1", tmp_path / "r.yaml",
                "--out", tmp_path / "s.toml", "--cam1-info", tmp_path / "right.yaml")  # fmt: skip
    assert r.returncode == 0, r.stderr
    got = camera_info.load(tmp_path / "right.yaml")
    assert got.K.tolist() == CAM1.K.tolist() and got.D.tolist() == CAM1.D.tolist()
    assert (tmp_path / "s-cam0.yaml").exists()
    T = np.array(tomllib.loads((tmp_path / "s.toml").read_text())["stereo"]["T_cam0_cam1"])
    dt, dr = pose_error(T, T01)
    assert dt < 1e-3 and math.degrees(dr) < 0.1


def refused(r, out_dir, *fragments):
    assert r.returncode == 2, (r.stdout, r.stderr)
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("tracker: ")
    for f in fragments:
        assert f in last, last
    assert list(out_dir.iterdir()) == []


def test_folders_without_a_common_name_are_refused(rig, tmp_path, run_cli):
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(rig / "right" / "p00.jpg", other / "q00.jpg")
    (tmp_path / "out").mkdir()
    r = run_cli("calibrate", "stereo", rig / "left", other, *ARGS,
                "--out", tmp_path / "out" / "s.toml")  # fmt: skip
    refused(r, tmp_path / "out", "no file name in both")


def test_a_camera_without_a_board_in_any_photo_is_named(rig, tmp_path, run_cli):
    blank = tmp_path / "blank"
    blank.mkdir()
    for i in range(3):
        cv2.imwrite(str(blank / f"p{i:02d}.png"), np.full((480, 640, 3), 128, np.uint8))
    (tmp_path / "out").mkdir()
    r = run_cli("calibrate", "stereo", blank, rig / "right", *ARGS,
                "--out", tmp_path / "out" / "s.toml")  # fmt: skip
    refused(r, tmp_path / "out", "no 9x6 board", f"of {blank}", "p00.png")


def test_a_file_for_a_folder_is_refused(rig, tmp_path, run_cli):
    (tmp_path / "out").mkdir()
    r = run_cli("calibrate", "stereo", rig / "left" / "p00.png", rig / "right", *ARGS,
                "--out", tmp_path / "out" / "s.toml")  # fmt: skip
    refused(r, tmp_path / "out", "p00.png: not a directory")

"""`tracker calibrate extrinsics` through the real CLI, on rendered views of the base
rectangle (photo-like clutter, noise, lens distortion, JPEG): T_base_cam to 1 mm / 0.1°
at 1 m, the fragment the daemon's config takes, the overlay; and its errors — exit 2, one
line naming the image or argument, nothing written."""

import functools
import math
import shutil
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker import camera_info
from tracker.app import config
from tracker.sim import render as rd
from tracker.sim import scenes
from tracker.sim import trajectory as tj
from tracker.transforms import inv, pose_error

CAM = scenes.demo_camera()  # 640×480, f = 800 px, k1 = −0.08
ROOT = Path(__file__).resolve().parents[3]


def _T_cam_base(distance, tilt_deg, tilt_dir, spin_deg, lateral=(0.03, -0.02)):
    return tj.facing_pose(
        np.array([[*lateral, distance]]), np.radians([tilt_deg]), np.array([tilt_dir]),
        np.radians([spin_deg]), np.zeros(3),
    )[0]  # fmt: skip


#: The camera 1 m from the rectangle: looking down steeply, and flatter (30°: the bench
#: shows the rotation's error grows fast below 20°).
STEEP = _T_cam_base(1.0, 50, 0.4, 10)
FLAT = _T_cam_base(1.0, 30, 2.0, -15)
FACE_ON = _T_cam_base(1.0, 5, 1.0, 0)


@functools.cache
def _background():
    return rd.photo_like(CAM.width, CAM.height, seed=11)


def _views(folder, T, n, first_seed=0, names="view"):
    """n renders of the rectangle at T: half PNGs after a JPEG round trip (an MJPG
    camera), half written as JPEG files; a new noise and JPEG seed each."""
    bg = _background()
    paths = []
    for i in range(n):
        seed = first_seed + i
        jpeg_effect = 90 if i % 2 == 0 else 0
        fx = rd.Effects(noise_sigma=2.0, jpeg_quality=jpeg_effect, seed=seed)
        img = rd.render(rd.Scene(CAM, T_cam_base=T, background=bg, effects=fx))
        if jpeg_effect:
            p = folder / f"{names}{seed:02d}.png"
            cv2.imwrite(str(p), img)
        else:
            p = folder / f"{names}{seed:02d}.jpg"
            cv2.imwrite(str(p), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
        paths.append(p)
    return paths


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    d = tmp_path_factory.mktemp("extrinsics")
    camera_info.save(d / "camera.yaml", CAM)
    for name, T in (("steep", STEEP), ("flat", FLAT)):
        (d / name).mkdir()
        _views(d / name, T, 8)
    (d / "face-on").mkdir()
    _views(d / "face-on", FACE_ON, 2)
    (d / "moved").mkdir()
    _views(d / "moved", STEEP, 5)
    # The camera knocked 1 cm sideways for one shot.
    _views(d / "moved", _T_cam_base(1.0, 50, 0.4, 10, (0.04, -0.02)), 1, 50, "knocked")
    cv2.imwrite(str(d / "empty.png"), rd.photo_like(CAM.width, CAM.height, seed=3))
    return d


def _read_T_base_cam(path):
    doc = tomllib.loads(path.read_text())
    return np.array(doc["extrinsics"]["T_base_cam"], dtype=np.float64), doc


def _nothing_written(folder):
    return sorted(p.name for p in folder.iterdir()) == []


@pytest.mark.parametrize("which", ["steep", "flat"])
def test_T_base_cam_within_1_mm_and_a_tenth_of_a_degree_at_1_m(cell, which, run_cli, tmp_path):
    T_true = {"steep": STEEP, "flat": FLAT}[which]
    out = tmp_path / "cell.toml"
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml", cell / which,
                "--out", out)  # fmt: skip
    assert r.returncode == 0, r.stderr
    T_base_cam, doc = _read_T_base_cam(out)
    dt, dr = pose_error(inv(T_base_cam), T_true)
    assert dt < 1e-3 and dr < math.radians(0.1), (dt, math.degrees(dr))
    assert doc["extrinsics"]["source"] == "inline"
    text = out.read_text()
    assert "Reprojection residual: RMS" in text and "P4P (seed, refined) vs IPPE" in text
    assert "8 of 8 image(s) used" in text
    # The residual on its own line, as the intrinsics command prints its RMS.
    rms = [ln for ln in r.stdout.splitlines() if ln.startswith("RMS ")]
    assert len(rms) == 1 and float(rms[0].split()[1]) < 0.1
    # The two solvers agree on every view to well under the accuracy asked for.
    agree = next(ln for ln in r.stdout.splitlines() if ln.startswith("P4P vs IPPE"))
    mm, deg = float(agree.split()[3]), float(agree.split()[6].rstrip("°"))
    assert mm < 0.2 and deg < 0.05
    overlay = cv2.imread(str(tmp_path / "cell-overlay.png"))
    assert overlay.shape == (3 * 270, 3 * 360, 3)  # eight tiles, three to a row
    assert "warning" not in r.stderr
    angle = float(
        next(ln for ln in r.stdout.splitlines() if ln.startswith("viewing angle"))
        .split()[2]
        .rstrip("°")
    )
    assert abs(angle - {"steep": 50, "flat": 30}[which]) < 3


def test_the_fragment_is_a_config_the_daemon_loads(cell, run_cli, tmp_path):
    out = tmp_path / "frag.toml"
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml",
                *sorted((cell / "steep").iterdir())[:3], "--out", out)  # fmt: skip
    assert r.returncode == 0, r.stderr
    shutil.copy(cell / "camera.yaml", tmp_path / "cal.yaml")
    base = (ROOT / "config" / "example-v4l2.toml").read_text()
    head = base[: base.index("[extrinsics]")].replace("camera-demo.yaml", "cal.yaml")
    tail = base[base.index("[prior]") :]
    (tmp_path / "cell.toml").write_text(head + out.read_text() + tail)
    cfg = config.load(tmp_path / "cell.toml")
    np.testing.assert_allclose(cfg.T_base_cam, _read_T_base_cam(out)[0])


def test_a_view_from_a_knocked_camera_is_named_and_left_out(cell, run_cli, tmp_path):
    out = tmp_path / "x.toml"
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml", cell / "moved",
                "--out", out)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "far from the others, not used" in r.stderr and "knocked50" in r.stderr
    assert "OUTLIER" in r.stdout
    T_base_cam, _ = _read_T_base_cam(out)
    dt, dr = pose_error(inv(T_base_cam), STEEP)
    assert dt < 1.5e-3 and dr < math.radians(0.15)  # five views left
    assert "5 of 6 image(s) used" in out.read_text()


def test_a_face_on_view_is_warned_about(cell, run_cli, tmp_path):
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml", cell / "face-on",
                "--out", tmp_path / "x.toml")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "nearly face-on" in r.stderr and "view it at 30–60°" in r.stderr
    assert "viewing angle" in r.stdout


def test_images_without_the_rectangle_are_named_and_skipped(cell, run_cli, tmp_path):
    out = tmp_path / "x.toml"
    views = sorted((cell / "steep").iterdir())[:2]
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml", views[0],
                cell / "empty.png", views[1], "--out", out)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "no base rectangle in 1 image(s), skipped" in r.stderr and "empty.png" in r.stderr
    assert out.exists() and "2 of 3 image(s) used" in out.read_text()


def _fails(r, *words):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    last = lines[-1]
    assert last.startswith("tracker: "), r.stderr
    for w in words:
        assert w in last, (w, last)


def test_no_rectangle_in_any_image_names_the_images_and_writes_nothing(cell, run_cli, tmp_path):
    out = tmp_path / "out" / "x.toml"
    out.parent.mkdir()
    shutil.copy(cell / "empty.png", tmp_path / "also-empty.png")
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml", cell / "empty.png",
                tmp_path / "also-empty.png", "--out", out)  # fmt: skip
    _fails(r, "no base rectangle found in any of the 2 image(s)", "empty.png", "also-empty.png")
    assert _nothing_written(out.parent)


def test_the_wrong_rectangle_size_is_said(cell, run_cli, tmp_path):
    out = tmp_path / "out" / "x.toml"
    out.parent.mkdir()
    views = sorted((cell / "flat").iterdir())[:2]
    r = run_cli("calibrate", "extrinsics", "--camera", cell / "camera.yaml", *views,
                "--rect", "0.05", "0.05", "--out", out)  # fmt: skip
    _fails(r, "not the shape of a 0.05 × 0.05 m rectangle", "--rect")
    assert _nothing_written(out.parent)


def test_bad_inputs_exit_2_with_one_line_and_write_nothing(cell, run_cli, tmp_path):
    out = tmp_path / "out" / "x.toml"
    out.parent.mkdir()
    cam = cell / "camera.yaml"
    good = sorted((cell / "steep").iterdir())[0]
    garbage = tmp_path / "broken.png"
    garbage.write_bytes(b"\x89PNG\r\n\x1a\n not really")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320, 3), np.uint8))
    (tmp_path / "no-images").mkdir()
    (tmp_path / "bad.yaml").write_text("image_width: 640\n")
    cases = [
        ((good, garbage), (), [str(garbage), "cannot read the image"]),
        ((good, tmp_path / "nope.png"), (), ["nope.png", "no such image"]),
        ((good, small), (), [str(small), "320×240", "640×480"]),
        ((tmp_path / "no-images",), (), ["no-images", "no images in the folder"]),
        ((good,), ("--rect", "0", "0.04"), ["--rect"]),
        ((good,), ("--color", "90", "90", "90"), ["--color", "too grey"]),
    ]
    for images, extra, words in cases:
        r = run_cli("calibrate", "extrinsics", "--camera", cam, *images, *extra, "--out", out)
        _fails(r, *words)
        assert _nothing_written(out.parent), words
    r = run_cli("calibrate", "extrinsics", "--camera", tmp_path / "bad.yaml", good, "--out", out)
    _fails(r, "bad.yaml", "image_height: missing")
    r = run_cli(
        "calibrate", "extrinsics", "--camera", cam, good, "--out", tmp_path / "no" / "x.toml"
    )
    _fails(r, "--out", "no folder")
    assert _nothing_written(out.parent)

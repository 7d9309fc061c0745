"""`tracker calibrate tool` and `tracker calibrate hand-eye` through the real command, on
a rendered recording whose robot reports carry 2 mm / 0.5° of jitter (per axis)."""

import json
import math
import os
import tomllib

import numpy as np
import pytest

from tracker.transforms import pose_error

N_FRAMES = 120


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """(recording path, rig): 120 frames, 640×480, at 5 fps (24 s of slow motion, the
    mark tilting up to 50° about changing axes), the demo rig without bias."""
    from drivers.recording import Marker, RecordingWriter
    from tracker.marks import MARK_BGR, TOOL_TRIANGLE
    from tracker.sim import scenes
    from tracker.sim.robot_model import Rig

    out = tmp_path_factory.mktemp("calib") / "noisy"
    opt = scenes.RenderOptions(frames=N_FRAMES, fps=5.0, noise=2.0)
    cam = scenes.demo_camera()
    demo = scenes.demo_rig(0)
    rig = Rig(
        demo.T_base_cam, demo.T_tcp_tool,
        jitter_translation=0.002, jitter_rotation=math.radians(0.5), seed=1000,
    )  # fmt: skip
    with RecordingWriter(
        out, cam, marker=Marker(TOOL_TRIANGLE, MARK_BGR),
        T_base_cam=rig.T_base_cam, T_tcp_tool=rig.T_tcp_tool,
    ) as w:  # fmt: skip
        for img, t_ns, T_tcp, T_true in scenes.frames(opt, cam, rig):
            w.write(img, t_ns, T_base_tcp=T_tcp, T_cam_tool_true=T_true, block=True)
    return out, rig


@pytest.fixture(scope="module")
def tool_run(noisy, tmp_path_factory):
    """The tool command on the noisy recording: (completed process, the fragment)."""
    from helpers import run_cli

    out = tmp_path_factory.mktemp("tool") / "tool.toml"
    return run_cli("calibrate", "tool", noisy[0], "--out", out), out


def _variant(src, dst, n=None, edit_frame=None, edit_meta=None):
    """A copy of recording ``src`` at ``dst``: its first n frames, each line and the
    metadata edited in place by the given functions. The PNGs are hard links (a symlink
    out of the recording is refused)."""
    (dst / "frames").mkdir(parents=True)
    meta = json.loads((src / "recording.json").read_text())
    if edit_meta:
        edit_meta(meta)
    (dst / "recording.json").write_text(json.dumps(meta))
    lines = [json.loads(x) for x in (src / "frames.jsonl").read_text().splitlines()][:n]
    for rec in lines:
        os.link(src / rec["image"], dst / rec["image"])
        if edit_frame:
            edit_frame(rec)
    (dst / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    return dst


def _only_error(r, *words):
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.startswith("tracker:")]
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def _nothing_left(folder):
    assert [p.name for p in folder.iterdir()] == [], list(folder.iterdir())


def test_tool_recovers_T_tcp_tool_within_1_mm_and_0_2_deg(noisy, tool_run):
    _, rig = noisy
    r, out = tool_run
    assert r.returncode == 0, r.stderr
    frag = tomllib.loads(out.read_text())["extrinsics"]
    T = np.array(frag["T_tcp_tool"])
    dt, dr = pose_error(T, rig.T_tcp_tool)
    assert dt < 1e-3 and dr < math.radians(0.2), (dt, math.degrees(dr))
    # T_base_cam is the one it was fitted with, unchanged.
    assert np.allclose(frag["T_base_cam"], rig.T_base_cam, atol=1e-9)
    assert frag["source"] == "inline"
    # Every frame has its row in the table: seq, used, mm, deg, px.
    rows = [x.split() for x in r.stdout.splitlines() if x.split() and x.split()[0].isdigit()]
    assert [int(x[0]) for x in rows] == list(range(N_FRAMES))
    used = [x for x in rows if x[1] == "yes"]
    assert len(used) >= 110
    mm = np.array([float(x[2]) for x in used])
    assert 2.0 < np.sqrt(np.mean(mm**2)) < 5.0  # the reports' jitter: 2 mm × √3
    # The residuals and the standard error are in the fragment's comments too.
    text = out.read_text()
    assert "# residuals of the used frames" in text and "standard error" in text
    assert "differs from the one in recording.json by" in r.stdout
    # Progress on stderr, never on stdout.
    assert "calibrate tool: 120/120 frames" in r.stderr and "/120 frames" not in r.stdout


def test_the_fragment_is_an_extrinsics_table_a_config_accepts(noisy, tool_run, tmp_path):
    from tracker.app import config

    rec, _ = noisy
    fragment = tool_run[1].read_text()
    cfg_path = tmp_path / "cell.toml"
    cfg_path.write_text(
        f'[camera]\nname = "cell"\ndriver = "replay"\n[camera.replay]\npath = "{rec}"\n[marker]\n'
        f'[prior]\nsource = "recording"\n{fragment}'
    )
    cfg = config.load(cfg_path)
    assert cfg.extrinsics_source == "inline"
    frag = tomllib.loads(fragment)["extrinsics"]
    assert np.allclose(cfg.T_tcp_tool, frag["T_tcp_tool"])


def test_hand_eye_recovers_both_transforms(noisy, run_cli, tmp_path):
    rec, rig = noisy
    # Nothing of the answer in the recording: no T_base_cam, no T_tcp_tool.
    blind = _variant(
        rec, tmp_path / "blind", edit_meta=lambda m: m.update(T_base_cam=None, T_tcp_tool=None)
    )
    out = tmp_path / "he.toml"
    r = run_cli("calibrate", "hand-eye", blind, "--out", out)
    assert r.returncode == 0, r.stderr
    frag = tomllib.loads(out.read_text())["extrinsics"]
    ct, cr = pose_error(np.array(frag["T_base_cam"]), rig.T_base_cam)
    tt, tr = pose_error(np.array(frag["T_tcp_tool"]), rig.T_tcp_tool)
    # Measured over ten renders (docs/calibration-tool.md): camera ≤ 1.6 mm / 0.21°,
    # tool ≤ 1.05 mm / 0.21°.
    assert ct < 2e-3 and cr < math.radians(0.3), (ct, math.degrees(cr))
    assert tt < 1.5e-3 and tr < math.radians(0.3), (tt, math.degrees(tr))
    assert "T_base_cam" in r.stdout and "standard errors" in r.stdout


def test_config_gives_T_base_cam_and_the_mark(noisy, run_cli, tmp_path):
    rec, rig = noisy
    no_cam = _variant(rec, tmp_path / "nocam", n=40, edit_meta=lambda m: m.update(T_base_cam=None))
    rows = ",\n".join(str(list(map(float, row))) for row in rig.T_base_cam)
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        f'[camera]\nname = "cell"\ndriver = "replay"\n[camera.replay]\npath = "{no_cam}"\n'
        f'[marker]\n[extrinsics]\nsource = "inline"\nT_base_cam = [{rows}]\n'
        '[prior]\nsource = "none"\n'
    )
    r = run_cli("calibrate", "tool", no_cam, "--config", cfg)
    assert r.returncode == 0, r.stderr
    assert f"T_base_cam: from {cfg}" in r.stdout
    # Without --out the fragment follows the table on stdout.
    frag = tomllib.loads(r.stdout[r.stdout.index("# tracker calibrate tool") :])["extrinsics"]
    assert np.allclose(frag["T_base_cam"], rig.T_base_cam, atol=1e-9)
    assert pose_error(np.array(frag["T_tcp_tool"]), rig.T_tcp_tool)[0] < 2e-3  # 40 frames
    # A mark of another colour is not found: no frame can be used.
    cfg.write_text(cfg.read_text().replace("[marker]\n", "[marker]\ncolor_bgr = [200, 40, 40]\n"))
    r = run_cli("calibrate", "tool", no_cam, "--config", cfg)
    _only_error(r, "of 40 frames have a robot pose and a detected mark", "no detection (no_blob)")


def test_a_recording_without_robot_poses_is_one_line(noisy, run_cli, tmp_path):
    rec, _ = noisy
    bare = _variant(rec, tmp_path / "bare", n=5, edit_frame=lambda f: f.pop("T_base_tcp"))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    for what in ("tool", "hand-eye"):
        r = run_cli("calibrate", what, bare, "--out", out_dir / "x.toml")
        _only_error(r, str(bare), "no robot poses")
        _nothing_left(out_dir)


def test_too_few_usable_frames_says_how_many(noisy, run_cli, tmp_path):
    rec, _ = noisy
    short = _variant(rec, tmp_path / "short", n=6)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    r = run_cli("calibrate", "tool", short, "--out", out_dir / "x.toml")
    _only_error(r, "only 6 of 6 frames", "need at least 10")
    _nothing_left(out_dir)
    r = run_cli("calibrate", "tool", short, "--out", out_dir / "x.toml", "--min-frames", "20")
    _only_error(r, "need at least 20")


def test_tool_without_T_base_cam_points_to_hand_eye(noisy, run_cli, tmp_path):
    rec, _ = noisy
    v = _variant(rec, tmp_path / "v", n=12, edit_meta=lambda m: m.update(T_base_cam=None))
    r = run_cli("calibrate", "tool", v)
    _only_error(r, "no T_base_cam", "hand-eye")


def test_hand_eye_on_a_robot_that_does_not_turn(noisy, run_cli, tmp_path):
    rec, _ = noisy
    first = json.loads((rec / "frames.jsonl").read_text().splitlines()[0])["T_base_tcp"]
    still = _variant(rec, tmp_path / "still", n=30, edit_frame=lambda f: f.update(T_base_tcp=first))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    r = run_cli("calibrate", "hand-eye", still, "--out", out_dir / "x.toml")
    _only_error(r, "hand-eye", "rotations about different axes")
    _nothing_left(out_dir)


def test_bad_arguments_are_one_line(noisy, run_cli, tmp_path):
    rec, _ = noisy
    r = run_cli("calibrate", "tool", rec, "--out", tmp_path / "missing" / "x.toml")
    _only_error(r, "--out", "does not exist")
    r = run_cli("calibrate", "tool", rec, "--gate-mm", "0")
    _only_error(r, "--gate-mm")
    r = run_cli("calibrate", "hand-eye", rec, "--min-frames", "2")
    _only_error(r, "--min-frames")
    r = run_cli("calibrate", "hand-eye", tmp_path / "nothing-here")
    _only_error(r, "not a recording directory")
    broken = _variant(rec, tmp_path / "broken", n=12)
    (broken / "frames" / "000004.png").unlink()  # a new file, not the shared one
    (broken / "frames" / "000004.png").write_bytes(b"not a png")
    r = run_cli("calibrate", "tool", broken)
    _only_error(r, "seq 4", "000004.png")

"""`tracker replay`: accuracy through the whole pipeline on rendered recordings."""

import json

import numpy as np
import pytest
from helpers import run_cli

from drivers.recording import Recording
from tracker.app.rendering import render_recording
from tracker.sim import scenes
from tracker.transforms import pose_error, rotation_angle


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory):
    out = tmp_path_factory.mktemp("traj") / "smooth"
    render_recording(out, scenes.RenderOptions(frames=90, fps=60.0, seed=3))
    return out


def _replay(rec, tmp_path, prior):
    out = tmp_path / f"poses-{prior}.jsonl"
    p = run_cli("replay", rec, "--out", out, "--prior", prior, timeout=300)
    assert p.returncode == 0, p.stderr
    return [json.loads(x) for x in out.read_text().splitlines()], p.stdout


def test_with_the_robot_prior_every_branch_is_right(trajectory, tmp_path):
    msgs, summary = _replay(trajectory, tmp_path, "robot")
    rec = Recording(trajectory)
    assert len(msgs) == len(rec)
    pos = []
    for m, fr in zip(msgs, rec.frames, strict=True):
        assert m["status"] in ("ok", "degraded"), m["seq"]
        T = np.array(m["T_cam_tool"])
        dt, dr = pose_error(T, fr.T_cam_tool_true)
        assert dr < np.radians(2.0), m["seq"]  # the right branch, not its mirror
        pos.append(dt)
        # T_base_tool is T_base_cam @ T_cam_tool, as the conventions say.
        assert np.allclose(np.array(m["T_base_tool"]), rec.T_base_cam @ T, atol=1e-12)
    assert np.median(pos) < 1e-3
    assert "branch correct: 100.0 %" in summary


def test_without_a_prior_nothing_is_chosen_silently(trajectory, tmp_path):
    msgs, _ = _replay(trajectory, tmp_path, "none")
    rec = Recording(trajectory)
    for m, fr in zip(msgs, rec.frames, strict=True):
        assert m["status"] in ("ambiguous", "lost"), m["seq"]
        assert m["T_cam_tool"] is None
        if m["status"] == "ambiguous":
            # Every candidate is published, and the truth is among them.
            errs = [
                rotation_angle(np.array(c)[:3, :3].T @ fr.T_cam_tool_true[:3, :3])
                for c in m["candidates"]
            ]
            assert len(m["candidates"]) >= 2 and min(errs) < np.radians(2.0)


def test_through_the_danger_cylinder_the_prior_holds_what_vision_cannot(tmp_path):
    from tracker.marks import TOOL_TRIANGLE
    from tracker.pipeline import SelectionConfig
    from tracker.singularity import cylinder_distance

    sigma_rad = SelectionConfig().prior_sigma_rad

    out = tmp_path / "cyl"
    render_recording(
        out, scenes.RenderOptions(frames=40, trajectory="cylinder", seed=2, base=False)
    )
    msgs, summary = _replay(out, tmp_path, "robot")
    rec = Recording(out)
    near = far_ok = far = 0
    for m, fr in zip(msgs, rec.frames, strict=True):
        T = fr.T_cam_tool_true
        s = cylinder_distance(TOOL_TRIANGLE @ T[:3, :3].T + T[:3, 3])
        if abs(s) < 0.1:
            # Vision alone is singular here; fused with the prior the pose is ok, and no
            # less sure than the prior alone.
            near += 1
            assert m["status"] == "ok", (m["seq"], s, m["status"], m["quality"].get("reason"))
            assert m["quality"]["sigma_rotation_rad"] <= sigma_rad * (1 + 1e-6)
        elif abs(s) > 0.5:
            far += 1
            far_ok += m["status"] == "ok"
        if m["T_cam_tool"] is not None:  # whatever is chosen is the right branch
            dr = rotation_angle(np.array(m["T_cam_tool"])[:3, :3].T @ T[:3, :3])
            assert dr < np.radians(8.0), m["seq"]
            if m["status"] == "ok":  # and what is called ok is accurate
                assert dr < np.radians(2.5), (m["seq"], np.degrees(dr))
    assert near >= 3 and far >= 10 and far_ok >= 0.8 * far
    assert "wrong but ok: 0" in summary


# --- --overlay: the frames with the detection drawn -------------------------------------


@pytest.mark.parametrize("name", ["overlay.mp4", "overlay.avi"])
def test_overlay_video_is_readable_with_every_frame(small_recording, tmp_path, name):
    import cv2

    out = tmp_path / name
    p = run_cli("replay", small_recording, "--overlay", out, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"overlay: 30 frames to {out}" in p.stdout
    cap = cv2.VideoCapture(str(out))
    frames = []
    while (got := cap.read())[0]:
        frames.append(got[1])
    cap.release()
    assert len(frames) == 30 and frames[0].shape == (240, 320, 3)
    assert sorted(f.name for f in tmp_path.iterdir()) == [name]  # no temporary left


def test_overlay_png_folder_holds_the_drawn_frames(small_recording, tmp_path):
    import cv2

    out = tmp_path / "frames"
    p = run_cli("replay", small_recording, "--overlay", out, timeout=120)
    assert p.returncode == 0, p.stderr
    files = sorted(out.iterdir())
    assert [f.name for f in files] == [f"{i:06d}.png" for i in range(30)]
    rec = Recording(small_recording)
    for f, (_, raw) in zip(files[:3], rec, strict=False):
        drawn = cv2.imread(str(f))
        assert drawn.shape == raw.shape
        # The same frame, but with the panel and the mark drawn on it.
        assert np.mean(drawn[:20, :60]) < np.mean(raw[:20, :60]) - 20
        assert np.array_equal(drawn[200:, 250:], raw[200:, 250:])
    assert sorted(f.name for f in tmp_path.iterdir()) == ["frames"]


def test_overlay_targets_that_cannot_be_written_are_one_line(small_recording, tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.png").write_bytes(b"")
    for target, what in [
        (tmp_path / "missing" / "o.mp4", "does not exist"),
        (tmp_path / "full", "must be new or empty"),
    ]:
        p = run_cli("replay", small_recording, "--overlay", target, timeout=120)
        assert p.returncode == 2 and what in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1
    assert sorted(f.name for f in tmp_path.iterdir()) == ["full"]


@pytest.mark.parametrize("name", ["o.mp4", "frames"])
def test_a_failure_midway_leaves_nothing_half_written(small_recording, tmp_path, monkeypatch, name):
    from tracker.app import evaluate, overlay

    real, calls = overlay.draw, []

    def draw_then_fail(*args, **kw):
        calls.append(1)
        if len(calls) == 10:
            raise RuntimeError("disk full, say")
        return real(*args, **kw)

    monkeypatch.setattr(overlay, "draw", draw_then_fail)
    with pytest.raises(RuntimeError, match="disk full"):
        evaluate.replay_recording(str(small_recording), None, None, "robot", str(tmp_path / name))
    assert len(calls) == 10 and list(tmp_path.iterdir()) == []

"""`tracker servo teach` against a real daemon (in a thread of this process, Zenoh on a
free 127.0.0.1 port) replaying rendered recordings: a still tool is taught to within the
pose's accuracy and read back through ``[servo.target] file``; a moving tool, no
daemon, or bad arguments give one line (exit 2) and write nothing."""

from __future__ import annotations

import argparse
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_until

from tracker.app import config
from tracker.app.service import Daemon
from tracker.app.servo_config import parse_servo_target
from tracker.app.servo_teach import add_arguments, run
from tracker.errors import InputError
from tracker.marks import MARK_BGR, TOOL_TRIANGLE
from tracker.sim import render as rd
from tracker.sim import scenes
from tracker.sim import trajectory as tj
from tracker.transforms import pose_error


@pytest.fixture(scope="module")
def still_recording(tmp_path_factory):
    """20 frames of the mark standing still (fresh sensor noise in each), with the
    robot's reports and the truth."""
    from drivers.recording import Marker, RecordingWriter

    out = tmp_path_factory.mktemp("still") / "still"
    cam = scenes.demo_camera(320, 240)
    rig = scenes.demo_rig(0)
    T = tj.smooth_random(30, 60.0, seed=0, depth=(0.4, 0.6), lateral=0.15)[10]
    n = 20
    reports = rig.report(np.repeat(T[None], n, axis=0))
    times = tj.frame_times_ns(n, 60.0)
    with RecordingWriter(
        out, cam, marker=Marker(TOOL_TRIANGLE, MARK_BGR),
        T_base_cam=rig.T_base_cam, T_tcp_tool=rig.T_tcp_tool,
    ) as w:  # fmt: skip
        for i in range(n):
            scene = rd.Scene(cam, T_cam_tool=T, T_cam_base=rig.T_cam_base,
                             effects=rd.Effects(noise_sigma=1.0, seed=i))  # fmt: skip
            w.write(rd.render(scene), int(times[i]), T_base_tcp=reports[i],
                    T_cam_tool_true=T, block=True)  # fmt: skip
    return out, rig.T_base_cam @ T


def _config(tmp_path: Path, recording: Path, port: int, extra: str = "") -> Path:
    p = tmp_path / "tracker.toml"
    p.write_text(
        f'[camera]\nname = "teachcam"\ndriver = "replay"\n'
        f'[camera.replay]\npath = "{recording}"\nspeed = 1.0\nloop = true\n'
        "[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]\n"
        "color_bgr = [20, 110, 240]\n"
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        "[daemon]\nstatus_interval_s = 0.5\n" + extra
    )
    return p


class Running:
    """The daemon in a thread; stopped on exit."""

    def __init__(self, tmp_path: Path, recording: Path, extra: str = "") -> None:
        self.port = free_port()
        self.daemon = Daemon(config.load(_config(tmp_path, recording, self.port, extra)))
        self.seen = 0
        self.daemon.observers.append(lambda r: setattr(self, "seen", self.seen + 1))
        self.thread = threading.Thread(target=self.daemon.run, daemon=True)
        self.thread.start()
        assert wait_until(lambda: self.seen > 3, timeout=20)

    def close(self) -> None:
        self.daemon.stop()
        self.thread.join(timeout=5)


@pytest.fixture
def still(tmp_path, still_recording):
    r = Running(tmp_path, still_recording[0])
    yield r, still_recording[1]
    r.close()


def _args(port: int, out: Path, **kw) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    argv = ["--connect", f"tcp/127.0.0.1:{port}", "--camera", "teachcam", "--out", str(out)]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return p.parse_args(argv)


def test_a_still_tool_is_taught_and_the_file_is_a_target(still, tmp_path, capsys):
    daemon, T_base_tool_true = still
    out = tmp_path / "target.toml"
    assert run(_args(daemon.port, out, frames=15, timeout=10)) == 0
    assert "taught" in capsys.readouterr().out
    doc = tomllib.loads(out.read_text())
    table = doc["servo"]["target"]
    taught = table["taught"]
    assert taught["camera"] == "teachcam" and taught["count"] == 15
    assert len(taught["run_id"]) == 16 and taught["taught_at"].endswith("Z")
    # Noise of 1 grey level: the poses of a still tool agree to well under the bounds.
    assert 0 < taught["spread_max_mm"] < 0.5 and 0 < taught["spread_max_deg"] < 0.2
    assert taught["spread_rms_mm"] <= taught["spread_max_mm"]
    # Read back as the servo's config reads it: a file, relative to the config's folder,
    # and the same table merged into a config (pose and matrix both there, agreeing).
    spec = parse_servo_target({"file": "target.toml"}, "servo.toml", tmp_path)
    assert spec.source == "fixed" and spec.file == out.resolve()
    t = spec.target
    assert (t.frame, t.source) == ("base", "file")
    merged = parse_servo_target(table, "servo.toml", tmp_path).target
    np.testing.assert_allclose(merged.T_frame_tool, t.T_frame_tool, atol=1e-12)
    # The taught pose is where the tool is, to the pose's accuracy at this distance.
    dt, dr = pose_error(t.T_frame_tool, T_base_tool_true)
    assert dt < 2e-3 and np.degrees(dr) < 0.5


def test_a_moving_tool_is_refused_and_nothing_written(tmp_path, small_recording):
    r = Running(tmp_path, small_recording)
    try:
        out = tmp_path / "target.toml"
        out.write_text("# the old target\n")
        with pytest.raises(InputError, match=r"spread up to .* is the tool still\?"):
            run(_args(r.port, out, frames=20, timeout=10))
        assert out.read_text() == "# the old target\n"
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    finally:
        r.close()


def test_poses_without_a_choice_are_not_taught_and_the_line_says_what_came(
    tmp_path, still_recording
):
    # No prior and no extrinsics: every frame honestly ambiguous, none in the base frame.
    r = Running(tmp_path, still_recording[0], '[prior]\nsource = "none"\n'
                '[extrinsics]\nsource = "none"\n')  # fmt: skip
    try:
        out = tmp_path / "target.toml"
        with pytest.raises(InputError, match=r"0 ok pose\(s\) .* \(also: \d+ ambiguous\)"):
            run(_args(r.port, out, frames=5, timeout=0.5))
        assert not out.exists()
    finally:
        r.close()


def test_no_daemon_means_too_few_poses_and_nothing_written(tmp_path):
    out = tmp_path / "target.toml"
    with pytest.raises(InputError, match=r"0 ok pose\(s\) of camera 'teachcam'.*30 needed"):
        run(_args(free_port(), out, timeout=0.5))
    assert not out.exists()


def test_too_short_a_wait_for_the_frames_asked_is_refused(still, tmp_path):
    daemon, _ = still
    out = tmp_path / "target.toml"
    # 60 frames/s for 0.3 s cannot give 1000 poses.
    with pytest.raises(InputError, match=r"ok pose\(s\) .* within 0.3 s, 1000 needed"):
        run(_args(daemon.port, out, frames=1000, timeout=0.3))
    assert not out.exists()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"frames": 0}, "--frames: 0"),
        ({"timeout": -1}, "--timeout: -1"),
        ({"max_spread_mm": 0}, "--max-spread-mm: 0"),
        ({"max_spread_deg": "nan"}, "--max-spread-deg: nan"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, kw, match):
    with pytest.raises(InputError, match=match):
        run(_args(free_port(), tmp_path / "t.toml", **kw))
    with pytest.raises(InputError, match="no folder"):
        run(_args(free_port(), tmp_path / "nowhere" / "t.toml"))

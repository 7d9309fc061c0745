"""A camera that cannot be opened at start is one line naming it and exit 2 — through the
real command, on real files (service.open_camera, drivers/opencv_camera.py)."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import REPO, free_port, run_cli

from drivers.recording import Recording


def free_video_index() -> int:
    """An index N with no /dev/videoN on this machine."""
    return next(n for n in range(99, -1, -1) if not os.path.exists(f"/dev/video{n}"))


def write_video(path: Path, frames: int) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    assert w.isOpened()
    for i in range(frames):
        w.write(np.full((480, 640, 3), 20 * i, np.uint8))
    w.release()
    return path


def config(folder: Path, camera: str, extra: str = "") -> Path:
    """A daemon config beside a copy of the demo calibration; ``camera`` is the camera's
    driver table."""
    shutil.copy(REPO / "config" / "camera-demo.yaml", folder / "cal.yaml")
    extra = extra or '[extrinsics]\nsource = "none"\n'
    p = folder / "cam.toml"
    p.write_text(
        f'[camera]\nname = "c"\ncalibration = "cal.yaml"\n{camera}\n[marker]\n{extra}'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
    )
    return p


def opencv(folder: Path, device: object) -> Path:
    return config(folder, f'driver = "opencv"\n[camera.opencv]\ndevice = {json.dumps(device)}')


def one_line(p) -> str:
    """The single stderr line of a refused start (and nothing on stdout)."""
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and p.stdout == "", p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    return lines[0]


# case → (device as written in the config, files to make, what the line must say)
CASES = {
    "missing file": ("clip.mp4", None, ["clip.mp4", "no such file"]),
    "not a video": ("notes.mp4", "text", ["notes.mp4", "not a video"]),
    "a video without frames": ("empty.avi", "empty", ["empty.avi", "gave no frame"]),
    "missing /dev/videoN by path": ("DEV", None, ["/dev/video", "no such device"]),
    "missing /dev/videoN by index": ("INDEX", None, ["/dev/video", "no such device"]),
}


@pytest.mark.parametrize("command", ["run", "record"])
@pytest.mark.parametrize("case", list(CASES))
def test_a_camera_that_cannot_open_is_one_line_naming_it_and_exit_2(tmp_path, case, command):
    device, make, says = CASES[case]
    n = free_video_index()
    device = {"DEV": f"/dev/video{n}", "INDEX": n}.get(device, device)
    if make == "text":
        (tmp_path / device).write_text("not a video\n")
    elif make == "empty":
        write_video(tmp_path / device, 0)
    cfg = opencv(tmp_path, device)
    out = tmp_path / "rec"
    argv = ["--config", cfg] + (["--out", out, "--seconds", 1] if command == "record" else [])
    line = one_line(run_cli(command, *argv, timeout=30))
    assert line.startswith(f"tracker: {cfg}: camera.opencv.device: opencv: "), line
    for part in says:
        assert part in line, line
    if isinstance(device, str) and not device.startswith("/"):
        # Relative to the config's folder, not to where the command ran.
        assert str(tmp_path / device) in line, line
    else:
        assert f"/dev/video{n}" in line, line
    assert not out.exists()  # record wrote nothing


@pytest.mark.parametrize("command", ["run", "record"])
def test_a_negative_index_is_refused_at_config_load(tmp_path, command):
    cfg = opencv(tmp_path, -1)
    argv = ["--config", cfg] + (["--out", tmp_path / "rec"] if command == "record" else [])
    line = one_line(run_cli(command, *argv, timeout=30))
    assert line == (
        f"tracker: {cfg}: camera.opencv.device: a camera index 0–99 (N of /dev/videoN), got -1"
    )


def test_record_without_the_simulator_is_one_line_naming_its_host(tmp_path):
    eye = "[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]"
    cfg = config(
        tmp_path,
        'driver = "sim"\n[camera.sim]\nrobot_host = "127.0.0.9"',
        f'[extrinsics]\nsource = "inline"\nT_base_cam = {eye}\nT_tcp_tool = {eye}\n',
    )
    line = one_line(run_cli("record", "--config", cfg, "--out", tmp_path / "rec", timeout=30))
    assert line.startswith(f"tracker: {cfg}: camera.sim.robot_host: sim camera: "), line
    assert "127.0.0.9" in line and not (tmp_path / "rec").exists()


def test_a_relative_video_path_is_taken_from_the_config_folder(tmp_path):
    folder = tmp_path / "configs"
    folder.mkdir()
    write_video(folder / "clip.avi", 8)
    cfg = opencv(folder, "clip.avi")
    assert Path.cwd() != folder  # run_cli runs here, not beside the clip
    p = run_cli("record", "--config", cfg, "--out", tmp_path / "rec", "--frames", 8, timeout=30)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("recorded 8 frames") and len(p.stdout.splitlines()) == 1
    assert p.stderr.splitlines()[-1].startswith("record: 8/8 frames (100 %), "), p.stderr
    # The frame open() read to check the file is recorded too: none is lost.
    rec = Recording(tmp_path / "rec")
    assert len(rec) == 8 and rec.source == "opencv"
    grey = [int(img[240, 320, 0]) for _, img in rec]
    assert np.allclose(grey, [20 * i for i in range(8)], atol=3), grey


def test_a_live_camera_lost_later_is_reopened_with_backoff(tmp_path):
    from helpers import MJPEGServer

    server = MJPEGServer(frames=20)
    cfg = opencv(tmp_path, server.url)
    cfg.write_text(cfg.read_text() + "[daemon]\nstatus_interval_s = 0.2\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    events: list[dict] = []
    try:
        deadline = time.monotonic() + 30
        # Lost and reopened twice: the stream is cut after every 20 frames.
        while sum(e["msg"] == "camera lost, reconnecting" for e in events) < 2:
            assert time.monotonic() < deadline, events
            line = proc.stderr.readline()
            assert line, f"the daemon ended: {events}"
            events.append(json.loads(line))
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stderr.close()
        server.stop()
    msgs = [e["msg"] for e in events]
    assert msgs.count("camera open") >= 2 and server.connections >= 2
    lost = [e for e in events if e["msg"] == "camera lost, reconnecting"]
    assert "read failed" in lost[0]["error"] and lost[0]["backoff_s"] == 0.1
    status = [e for e in events if e["msg"] == "status"]
    assert status and max(s["frames"] for s in status) > 20  # frames after the reconnect

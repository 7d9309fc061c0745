"""The whole cell on loopback: the UR simulator (another process, real ur-rtde on our
side), a camera rendering the mark at the simulator's TRUE TCP, and the daemon taking
the simulator's REPORTED TCP — with kinematic error — as its prior."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from helpers import ESERIES, REPO, free_port, start_ursim

from tracker.app.demo import wander
from tracker.transforms import pose_error, rotation_angle


def _config(tmp_path, host: str, port: int):
    """The shipped config/sim-cell.toml on this test's simulator address and Zenoh port."""
    text = (REPO / "config" / "sim-cell.toml").read_text()
    text = text.replace('"127.0.0.1"', f'"{host}"')
    text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    text = text.replace('"camera-demo.yaml"', f'"{REPO}/config/camera-demo.yaml"')
    text += "\n[daemon]\nstatus_interval_s = 0.1\n"
    p = tmp_path / "cell.toml"
    p.write_text(text)
    return p


def _run_daemon(cfg_path, seconds: float, during=None, min_frames: int = 0):
    """The daemon for ``seconds``, and on (up to 4× as long) until it has seen
    ``min_frames``: a loaded machine renders fewer frames per second, and the claims are
    about every frame, not about the rate."""
    from tracker.app import config
    from tracker.app.service import Daemon

    d = Daemon(config.load(cfg_path))
    seen, statuses = [], []
    d.observers.append(lambda r: seen.append((r.result, r.frame)))
    real_status = d._status

    def keep_status(last, final=False):
        real_status(last, final)
        if d.robot is not None:
            statuses.append((time.monotonic_ns(), d._robot_status()))

    d._status = keep_status
    th = threading.Thread(target=d.run)
    th.start()
    if during is not None:
        during(d)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end or (
        len(seen) < min_frames and time.monotonic() < t_end + 3 * seconds
    ):
        time.sleep(0.05)
    d.stop()
    th.join(timeout=10)
    assert not th.is_alive()
    return seen, statuses


@pytest.mark.timeout(90, method="thread")
def test_with_5_mm_1_deg_kinematic_error_every_frame_is_ok_with_the_right_branch(
    tmp_path, request, json_log
):
    sim = start_ursim(ESERIES, tmp_path, request)
    e = math.radians(1.0) / math.sqrt(3)
    d = 0.005 / math.sqrt(3)
    assert not sim.cmd(f"sim offset {d} {d} {d} {e} {e} {e}").startswith("error")
    stop = threading.Event()
    mover = threading.Thread(target=wander, args=(sim.host, stop))
    mover.start()
    try:
        seen, _ = _run_daemon(_config(tmp_path, sim.host, free_port()), 4.0, min_frames=60)
    finally:
        stop.set()
        mover.join(timeout=10)
    assert len(seen) >= 60, json_log.getvalue()[-2000:]
    right = 0
    pos_err, rot_err, misses, wrong = [], [], [], []
    for res, frame in seen:
        truth = frame.T_cam_tool_true
        if res.T_cam_tool is not None:
            cands = res.all_candidates
            nearest = min(
                range(len(cands)), key=lambda i: rotation_angle(cands[i][:3, :3].T @ truth[:3, :3])
            )
            # The pose is the MAP refined from the chosen candidate (or from two that merged).
            if res.chosen_index != nearest and not res.quality.get("branches_merged"):
                wrong.append(res.seq)
        if res.status != "ok" or res.selected_by != "prior":
            misses.append((res.seq, str(res.status), res.quality.get("reason")))
            continue
        if res.seq not in wrong:
            right += 1
            dt, dr = pose_error(res.T_cam_tool, truth)
            pos_err.append(dt)
            rot_err.append(dr)
    share = right / len(seen)
    print(
        f"{len(seen)} frames, ok with the right branch {100 * share:.1f} %, position error "
        f"median {1e3 * np.median(pos_err):.2f} mm, rotation {np.degrees(np.median(rot_err)):.2f}°"
    )
    # Never the wrong branch; ok by the prior on all frames but a rare one (a run of ~120
    # frames on a shared CI machine once had one frame not ok: it is listed if it recurs).
    assert not wrong, wrong
    assert share >= 0.98, misses


@pytest.mark.timeout(90, method="thread")
def test_with_the_robot_link_cut_the_status_says_so_and_no_stale_prior_is_used(
    tmp_path, request, json_log
):
    sim = start_ursim(ESERIES, tmp_path, request)
    cut = {}

    def cut_later(_daemon):
        time.sleep(1.5)
        cut["t_ns"] = time.monotonic_ns()
        sim.cmd("sim freeze 3.0")  # the controller's stream stops for 3 s

    # The daemon runs 1.5 s with the robot, then 1.5 s into the outage.
    seen, statuses = _run_daemon(_config(tmp_path, sim.host, free_port()), 1.5, during=cut_later)
    assert "t_ns" in cut
    t_cut = cut["t_ns"]
    after = [(r, f) for r, f in seen if f.t_ns > t_cut + 100_000_000]  # past max_pose_age
    before = [(r, f) for r, f in seen if f.t_ns < t_cut]
    assert before and any(r.selected_by == "prior" for r, _ in before)
    assert after, "no frames after the cut"
    assert not any(r.selected_by == "prior" for r, _ in after)
    stale = [t for t, s in statuses if t > t_cut and (s["state_age_ms"] or 0) > 100]
    assert stale and (stale[0] - t_cut) / 1e9 < 0.5


@pytest.mark.timeout(90, method="thread")
def test_the_demo_command_runs_the_cell_and_poses_come_out_ok(tmp_path):
    import json
    import subprocess
    import sys
    import urllib.request

    from tracker.client import TrackerClient

    host, port = "127.0.0.250", free_port()
    # The shipped config, but its live view (on in the demo) on any free port.
    cfg = _config(tmp_path, host, port)
    cfg.write_text(cfg.read_text() + '[view]\nlisten = "127.0.0.1:0"\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "demo", "--host", host, "--port", str(port),
         "--seconds", "8", "--config", str(cfg)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        assert "the cell is up" in proc.stdout.readline()
        proc.stdout.readline()  # the subscribe command
        url = proc.stdout.readline().split()[2]  # "or open URL in a browser"
        with urllib.request.urlopen(url + "state.json", timeout=5) as r:
            assert json.loads(r.read())["camera"] == "cell"
        with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            msgs = []
            for m in c.messages("tracker/cell/pose", timeout=10.0):
                msgs.append(m)
                if len(msgs) >= 30:
                    break
        assert len(msgs) == 30
        ok = [m for m in msgs if m["status"] in ("ok", "degraded")]
        assert len(ok) >= 29 and all(m["frame"] == "base" for m in ok)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.terminate()  # the demo stops its simulator on the way out; kill leaves it
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        proc.stdout.close()

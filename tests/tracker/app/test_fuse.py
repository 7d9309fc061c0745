"""`tracker fuse` with two `tracker run` daemons replaying two renders of one motion (a
stereo pair), all on real Zenoh sessions on 127.0.0.1; and its config's validation."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
from helpers import free_port

from tracker.app.fuse import load_fuse_config
from tracker.errors import InputError
from tracker.schema import validate
from tracker.sim.scenes import RenderOptions, tool_poses
from tracker.sim.stereo import camera1_pose
from tracker.transforms import angle_between, inv

FRAMES, FPS = 20, 20.0
POINTS = "points = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]"


def _rows(T: np.ndarray) -> str:
    return json.dumps(np.asarray(T).tolist())


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """Two recordings of one rendered motion, stamped alike (`tracker render --stereo`'s
    :func:`render_stereo`): (folder with cam0/ and cam1/, T01, truth in cam0)."""
    from tracker.app.rendering import render_stereo

    root = tmp_path_factory.mktemp("stereo") / "pair"
    opt = RenderOptions(frames=FRAMES, fps=FPS, seed=4, noise=2.0, depth=(0.45, 0.55),
                        max_tilt_deg=30.0)  # fmt: skip
    render_stereo(root, opt, 0.2, 0.5)
    T01 = np.array(tomllib.loads((root / "stereo.toml").read_text())["stereo"]["T_cam0_cam1"])
    assert np.allclose(T01, camera1_pose(0.2, 0.5), atol=1e-15)
    return root, T01, list(tool_poses(opt))


def _daemon_config(tmp_path, rec, name, port, loop=True):
    p = tmp_path / f"{name}.toml"
    p.write_text(
        f'[camera]\nname = "{name}"\ndriver = "replay"\n'
        f'[camera.replay]\npath = "{rec}"\nspeed = 1.0\nloop = {str(loop).lower()}\n'
        "align = true\n"
        f"[marker]\n{POINTS}\ncolor_bgr = [20, 110, 240]\n"
        '[prior]\nsource = "none"\n'  # one camera alone: every frame ambiguous
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        "[daemon]\nstatus_interval_s = 0.5\n"
    )
    return p


def _fuse_config(tmp_path, T01, ports, listen, extra="", daemons=("", "")):
    p = tmp_path / "fuse.toml"
    connect = json.dumps([f"tcp/127.0.0.1:{q}" for q in ports])
    p.write_text(
        '[fuse]\nrig = "rig"\ntolerance_ms = 1.0\nwait_ms = 100\nstatus_interval_s = 0.5\n'
        "connect_timeout_s = 60\n"
        f"{extra}"
        f'[[fuse.cameras]]\nname = "cam0"\n{daemons[0]}'
        f'[[fuse.cameras]]\nname = "cam1"\nT_ref_cam = {_rows(T01)}\n{daemons[1]}'
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{listen}"]\nconnect = {connect}\n'
    )
    return p


def _stop(procs) -> None:
    """Terminate every process, then kill what has not ended within 10 s."""
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _start(*args):
    return subprocess.Popen([sys.executable, "-m", "tracker.app.cli", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip


@pytest.mark.parametrize("clock", ["monotonic", "unix"])
def test_two_daemons_and_the_fusion_node_give_ok_poses_where_each_is_ambiguous(
    tmp_path, pair, clock
):
    """``unix``: paired on wall time through each daemon's status (one host here, so the
    clocks agree; across hosts chrony/PTP would have to make them)."""
    from tracker.client import TrackerClient

    root, T01, truth = pair
    ports = [free_port(), free_port()]
    listen = free_port()
    procs = [
        _start("run", "--config", str(_daemon_config(tmp_path, root / f"cam{k}", f"cam{k}", q)))
        for k, q in enumerate(ports)
    ]
    try:
        cfg = _fuse_config(tmp_path, T01, ports, listen, f'clock = "{clock}"\n')
        procs.append(_start("fuse", "--config", str(cfg)))
        fused, singles, status = [], [], None
        endpoints = [f"tcp/127.0.0.1:{q}" for q in (*ports, listen)]
        with TrackerClient(connect=endpoints) as c:
            deadline = time.monotonic() + 60
            for m in c.messages("tracker/**", timeout=30.0):
                if m.get("camera") == "rig" and m.get("schema") == "tracker.pose/1":
                    fused.append(m)
                elif m.get("schema") == "tracker.pose/1":
                    singles.append(m)
                elif m.get("camera") == "rig":
                    status = m
                both = [x for x in fused if x["quality"].get("views") == 2]
                if (len(both) >= 30 and status is not None) or time.monotonic() > deadline:
                    break
        assert all(p.poll() is None for p in procs), [p.poll() for p in procs]
    finally:
        _stop(procs)
    assert len(both) >= 30, (len(fused), [x["quality"] for x in fused[-3:]])
    for m in fused:
        assert validate(m) == [], validate(m)
    # Each daemon's own frames are ambiguous (no prior, one camera); fused, they are ok.
    assert singles and all(s["status"] == "ambiguous" for s in singles)
    errors = []
    for m in both:
        assert m["status"] == "ok", m["quality"]
        s0, s1 = m["quality"]["camera_seqs"]
        assert s0 % FRAMES == s1 % FRAMES  # the same capture of the two cameras
        T = np.array(m["T_cam_tool"])
        Tt = truth[s0 % FRAMES]
        errors.append((np.linalg.norm(T[:3, 3] - Tt[:3, 3]) * 1e3,
                       math.degrees(angle_between(T[:3, :3], Tt[:3, :3]))))  # fmt: skip
        assert m["quality"]["capture_spread_ms"] < 1.0
    e = np.array(errors)
    lat = [(m["t_publish_ns"] - m["t_capture_ns"]) / 1e6 for m in both]
    lat1 = [(m["t_publish_ns"] - m["t_capture_ns"]) / 1e6 for m in singles]
    print("latency fused", np.percentile(lat, [50, 95]), "single", np.percentile(lat1, [50, 95]))
    print(
        f"fused: {len(both)} poses, position mm median {np.median(e[:, 0]):.3f} max "
        f"{e[:, 0].max():.3f}, rotation deg median {np.median(e[:, 1]):.3f}; latency p50 "
        f"{status['latency_ms_p50']} ms, fuse p50 {status['fuse_ms_p50']} ms"
    )
    assert e[:, 0].max() < 2.0 and e[:, 1].max() < 0.5
    assert status["published"] >= 1 and status["latency_ms_p50"] is not None


@pytest.mark.parametrize("where", ["zenoh", "in-process"])
def test_a_camera_that_stops_leaves_the_other_ones_own_result(tmp_path, pair, where):
    """Camera 1 stops: its daemon is killed (``zenoh``), or its replay ends after one
    pass (``in-process``: the node runs both daemons itself, ``fuse.cameras[].daemon``,
    one process driving two cameras, their results handed over without Zenoh; it still
    publishes on Zenoh). The rig's poses go on from camera 0 alone, with its own
    ambiguity handling (no prior: ``ambiguous``, its candidates in the rig's frame),
    never a stereo pose."""
    from tracker.client import TrackerClient

    root, T01, _ = pair
    ports = [free_port(), free_port()]
    listen = free_port()
    configs = [
        _daemon_config(tmp_path, root / f"cam{k}", f"cam{k}", q, loop=k == 0 or where == "zenoh")
        for k, q in enumerate(ports)
    ]
    procs = []
    if where == "zenoh":
        procs = [_start("run", "--config", str(c)) for c in configs]
        cfg = _fuse_config(tmp_path, T01, ports, listen)
        endpoints = [f"tcp/127.0.0.1:{q}" for q in (*ports, listen)]
    else:
        cfg = _fuse_config(tmp_path, T01, [], listen,
                           daemons=tuple(f'daemon = "{c}"\n' for c in configs))  # fmt: skip
        endpoints = [f"tcp/127.0.0.1:{q}" for q in (*ports, listen)]
    procs.append(_start("fuse", "--config", str(cfg)))
    fused = []
    try:
        with TrackerClient(connect=endpoints) as c:
            deadline = time.monotonic() + 60
            for m in c.messages("tracker/rig/pose", timeout=30.0):
                fused.append(m)
                views = [x["quality"].get("views") for x in fused]
                if where == "zenoh" and views.count(2) == 8:
                    procs[1].terminate()  # camera 1's daemon goes away
                after = views[views.index(2) :].count(1) if 2 in views else 0
                if after >= 10 or time.monotonic() > deadline:
                    break
        assert procs[-1].poll() is None  # the node runs on
    finally:
        _stop(procs)
    views = [m["quality"].get("views") for m in fused]
    assert 2 in views, views
    first_two = views.index(2)
    last_two = len(views) - 1 - views[::-1].index(2)
    alone = fused[last_two + 1 :]
    assert len(alone) >= 10, views
    for m in fused:
        assert validate(m) == [], validate(m)
    for m in fused[first_two : last_two + 1]:
        if m["quality"]["views"] == 2:
            assert m["status"] == "ok" and m["quality"]["fused_by"] == "stereo", m["quality"]
    for m in alone:
        assert m["quality"]["views"] == 1 and m["quality"]["fused_by"] == "single:cam0"
        assert m["status"] == "ambiguous" and len(m["candidates"]) >= 2, m["quality"]
        assert m["quality"]["camera_seqs"][1] is None


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("wait_ms = 100", 'wait_ms = 100\nclock = "gps"', "fuse.clock"),
        ("tolerance_ms = 1.0", "tolerance_ms = 0", "fuse.tolerance_ms"),
        ("wait_ms = 100", "wait_ms = true", "fuse.wait_ms"),
        ("wait_ms = 100", "wait_ms = 100\ncolour = 1", "fuse.colour"),
        ("wait_ms = 100", 'wait_ms = 100\nstereo = "missing.toml"', "fuse.stereo"),
        ('name = "cam1"', 'name = "cam 1"', "fuse.cameras.name"),
        ('rig = "rig"', 'rig = "rig"\nsigma_px = 0', "fuse.sigma_px"),
    ],
)
def test_a_bad_fuse_config_is_one_line_naming_the_key(tmp_path, old, new, key):
    p = _fuse_config(tmp_path, np.eye(4), [7000, 7001], 7002)
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    with pytest.raises(InputError, match=f": {re.escape(key)}: "):
        load_fuse_config(p)


def test_fuse_config_rules_between_keys(tmp_path):
    p = _fuse_config(tmp_path, np.eye(4), [7000, 7001], 7002)
    cfg = load_fuse_config(p)
    assert [c.name for c in cfg.fuse.cameras] == ["cam0", "cam1"] and cfg.fuse.clock == "monotonic"
    text = p.read_text()
    p.write_text(text.replace('name = "cam1"', 'name = "cam0"'))
    with pytest.raises(InputError, match=r"fuse\.cameras: names must differ"):
        load_fuse_config(p)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    p.write_text(text.replace(_rows(np.eye(4)), _rows(bad)))
    with pytest.raises(InputError, match=r"fuse\.cameras\.T_ref_cam: not a rigid"):
        load_fuse_config(p)
    stereo = tmp_path / "stereo.toml"
    T = camera1_pose()
    stereo.write_text(f"[stereo]\nT_cam0_cam1 = {_rows(T)}\n")
    text = text.replace(f"T_ref_cam = {_rows(np.eye(4))}\n", "")
    p.write_text(text.replace("wait_ms = 100\n", 'wait_ms = 100\nstereo = "stereo.toml"\n'))
    assert np.allclose(load_fuse_config(p).T_ref_cams[1], T)
    yaml = tmp_path / "cam.yaml"
    yaml.write_text("x")
    p.write_text(text.replace('name = "cam0"\n', 'name = "cam0"\ndaemon = "fuse.toml"\n'
                              'calibration = "cam.yaml"\n'))  # fmt: skip
    with pytest.raises(InputError, match=r"fuse\.cameras\[0\]: daemon and calibration given"):
        load_fuse_config(p)


def test_an_in_process_daemon_must_run_the_camera_it_is_named_for(tmp_path, pair):
    from tracker.app.fuse import FusionNode

    root, T01, _ = pair
    d = _daemon_config(tmp_path, root / "cam1", "cam1", free_port())
    cfg = _fuse_config(tmp_path, T01, [], free_port(), daemons=(f'daemon = "{d}"\n', ""))
    with pytest.raises(
        InputError, match=r"fuse\.cameras\[0\]\.daemon: .* runs camera 'cam1', not 'cam0'"
    ):
        FusionNode(load_fuse_config(cfg))


def test_render_stereo_writes_a_pair_of_one_motion_and_its_extrinsics(pair):
    """`tracker render --stereo`: the same capture times in both recordings, each
    camera's truth in its own frame (camera 1's = T01⁻¹ · camera 0's), camera 1's
    T_base_cam through the pair; a second render into it is refused, nothing changed."""
    from drivers.recording import Recording
    from tracker.app.rendering import render_stereo

    root, T01, truth = pair
    r0, r1 = Recording(root / "cam0"), Recording(root / "cam1")
    assert [f.t_ns for f in r0.frames] == [f.t_ns for f in r1.frames]
    assert len(r0.frames) == FRAMES
    for f0, f1, T in zip(r0.frames, r1.frames, truth, strict=True):
        assert np.allclose(f0.T_cam_tool_true, T, atol=1e-12)
        assert np.allclose(f1.T_cam_tool_true, inv(T01) @ T, atol=1e-12)
        assert np.array_equal(f0.T_base_tcp, f1.T_base_tcp)
    assert np.allclose(r1.T_base_cam, r0.T_base_cam @ T01, atol=1e-12)
    before = sorted(p.name for p in root.iterdir())
    with pytest.raises(InputError, match="exists"):
        render_stereo(root, RenderOptions(frames=2))
    assert sorted(p.name for p in root.iterdir()) == before

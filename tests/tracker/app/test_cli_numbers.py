"""The command and numbers from outside: `tracker subscribe` prints only valid JSON
whatever is published (real Zenoh on 127.0.0.1, the command in a subprocess); a
calibration or extrinsics with NaN, a zero focal length or a non-rigid rotation is one
line and exit 2."""

import json
import math
import subprocess
import sys
import threading

import numpy as np
import pytest
import yaml
import zenoh
from helpers import REPO, free_port

from drivers.recording import Recording
from drivers.zenoh_io import session_config
from tracker import camera_info
from tracker.pipeline import PoseResult
from tracker.schema import Status, encode, pose_message, validate
from tracker.transforms import R_from_rotvec, make_T

CAM = "numcam"


def _good(seq: int) -> bytes:
    res = PoseResult(seq=seq, t_capture_ns=5, status=Status.OK)
    res.T_cam_tool = make_T(R_from_rotvec([0.1, 0.2, 0.3]), [0.0, 0.05, 0.5])
    return encode(pose_message(res, CAM, 6, "00000000000000aa"))


def _strict(line: str):
    def refuse(name):
        raise ValueError(f"{name} in a printed line")

    return json.loads(line, parse_constant=refuse)


def test_subscribe_prints_only_valid_json_and_says_what_it_skipped():
    port = free_port()
    tx = zenoh.open(session_config("peer", [f"tcp/127.0.0.1:{port}"], []))
    pub = tx.declare_publisher(f"tracker/{CAM}/pose")
    good = json.loads(_good(0))
    bad = [
        json.dumps({**good, "T_cam_tool": [[math.nan] * 4] * 4}).encode(),  # NaN, marked ok
        json.dumps({**good, "position": [math.inf, 0, 0]}).encode(),  # Infinity
        json.dumps({**good, "candidates": None}).encode(),
        b'{"schema": "tracker.pose/1", "seq": 1e999}',
        b"NaN",
        b"[" * 100_000,
        b"garbage",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "tracker.app.cli", "subscribe", "--connect",
         f"tcp/127.0.0.1:{port}", "--count", "3", "--timeout", "20"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    stop = threading.Event()

    def publish():  # cycles of garbage and one good pose, until the command has 3
        seq = 0
        while not stop.wait(0.05):
            for b in bad:
                pub.put(b)
            pub.put(_good(seq))
            seq += 1

    th = threading.Thread(target=publish)
    th.start()
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        stop.set()
        th.join(timeout=5)
        pub.undeclare()
        tx.close()
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 3
    for line in lines:
        assert validate(_strict(line)) == []
    assert "invalid message" in err and "skipped" in err
    assert "NaN" not in out and "Infinity" not in out


def _replay_config(tmp_path, rec, extrinsics: str = "", calibration: str | None = None):
    """The shipped default config on ``rec``, on a free port, with a calibration file
    and inline extrinsics if given (without a prior then)."""
    text = (REPO / "config" / "default.toml").read_text()
    text = text.replace('path = "../var/demo"', f'path = "{rec}"').replace(
        "tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{free_port()}"
    )
    if calibration:
        text = text.replace("[camera.replay]", f'calibration = "{calibration}"\n[camera.replay]')
    if extrinsics:
        text = text.replace('source = "recording"       # recording | inline | none', extrinsics)
        text = text.replace(
            'source = "recording"       # recording (the', 'source = "none"  # (the'
        )
    p = tmp_path / "cfg.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("fx", "nan", "camera_matrix"),
        ("fx", "0.0", "camera_matrix"),
        ("fy", ".inf", "camera_matrix"),
        ("cx", "-1e9", "camera_matrix"),
    ],
)
def test_a_calibration_with_impossible_numbers_is_one_line_and_exit_2(
    tmp_path, small_recording, run_cli, old, new, field
):
    doc = camera_info.to_dict(Recording(small_recording).camera)
    doc["camera_matrix"]["data"][{"fx": 0, "fy": 4, "cx": 2}[old]] = "@@"
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    (tmp_path / "cam.yaml").write_text(text.replace("'@@'", new))
    cfg = _replay_config(tmp_path, small_recording, calibration="cam.yaml")
    r = run_cli("run", "--config", cfg, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cam.yaml" in lines[0] and field in lines[0], r.stderr


NAN_T = "[[1, 0, 0, nan], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
SCALED_T = "[[1.01, 0, 0, 0.3], [0, 1.01, 0, 0], [0, 0, 1.01, 0.5], [0, 0, 0, 1]]"
REFLECTED_T = "[[1, 0, 0, 0.3], [0, 1, 0, 0], [0, 0, -1, 0.5], [0, 0, 0, 1]]"


@pytest.mark.parametrize("T", [NAN_T, SCALED_T, REFLECTED_T])
@pytest.mark.parametrize("key", ["T_base_cam", "T_tcp_tool"])
def test_extrinsics_that_are_not_rigid_are_one_line_and_exit_2(
    tmp_path, small_recording, run_cli, key, T
):
    eye = np.eye(4).tolist()
    mats = {"T_base_cam": str(eye), "T_tcp_tool": str(eye), key: T}
    inline = 'source = "inline"\n' + "".join(f"{k} = {v}\n" for k, v in mats.items())
    cfg = _replay_config(tmp_path, small_recording, extrinsics=inline)
    r = run_cli("run", "--config", cfg, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"extrinsics.{key}" in lines[0], r.stderr

"""``[ros2]``: bad values are one line naming the key (Humble refused with why), good ones
reach the daemon's config with ``{camera}`` resolved; the daemon with ``[ros2]`` on a
replay puts its poses where a ROS node on rmw_zenoh reads them."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh
from helpers import REPO, free_port, run_cli, wait_until

from drivers.zenoh_io import session_config
from tracker.app.config import load
from tracker.app.service import Daemon
from tracker.errors import InputError
from tracker.ros2 import POSE_STAMPED, POSE_WITH_COVARIANCE_STAMPED, TF_MESSAGE, Reliability

BASE = """[camera]
name = "{cam}"
driver = "replay"
[camera.replay]
path = "{rec}"
[marker]
"""


def _write(tmp_path, extra: str, cam: str = "cell-1", rec=None):
    if rec is None:
        rec = tmp_path / "rec"
        rec.mkdir(exist_ok=True)
        (rec / "recording.json").write_text("{}")
    p = tmp_path / "r.toml"
    p.write_text(BASE.format(rec=rec, cam=cam) + extra)
    return p


ROS = "[ros2]\n"
BAD = {
    "humble": (ROS + 'distro = "humble"\n', "ros2.distro", "TypeHashNotSupported"),
    "iron": (ROS + 'distro = "iron"\n', "ros2.distro", "one of jazzy, kilted"),
    "router": (ROS + 'mode = "router"\n', "ros2.mode", "not router"),
    "client without router": (ROS + "connect = []\n", "ros2.connect", "missing"),
    "bad endpoint": (ROS + 'connect = ["robot:7447"]\n', "ros2.connect", "expected endpoints"),
    "domain": (ROS + "domain_id = 300\n", "ros2.domain_id", "0–232"),
    "relative namespace": (ROS + 'namespace = "cell"\n', "ros2.namespace", "absolute"),
    "topic": (ROS + 'pose_topic = "tracker//pose"\n', "ros2.pose_topic", "ROS names"),
    "node": (ROS + 'node_name = "a/b"\n', "ros2.node_name", "letters, digits and _"),
    "frame": (ROS + 'tool_frame = "/tool"\n', "ros2.tool_frame", "no leading /"),
    "depth": (ROS + "depth = 0\n", "ros2.depth", "1–10000"),
    "reliability": (ROS + 'reliability = "sometimes"\n', "ros2.reliability", "one of"),
    "unknown key": (ROS + "qos = 1\n", "ros2.qos", "unknown key"),
    "the tracker's own port": (
        '[zenoh]\nlisten = ["tcp/127.0.0.1:7447"]\n' + ROS,
        "ros2.connect",
        "is zenoh.listen too",
    ),
}


#: The tracker's own session off rmw_zenohd's default port (else ros2.connect clashes).
ZENOH = '[zenoh]\nlisten = ["tcp/127.0.0.1:17447"]\n'


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_ros2_values_are_one_line_naming_the_key(tmp_path, case):
    text, key, what = BAD[case]
    cfg = _write(tmp_path, text if "[zenoh]" in text else ZENOH + text)
    with pytest.raises(InputError) as e:
        load(cfg)
    msg = str(e.value)
    assert msg.startswith(f"{cfg}: {key}: ") and what in msg and "\n" not in msg, msg


def test_humble_exits_2_with_one_line_from_the_command(tmp_path):
    p = run_cli("run", "--config", _write(tmp_path, ZENOH + ROS + 'distro = "humble"\n'))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "ros2.distro" in lines[0] and "Humble" in lines[0], p.stderr


def test_good_ros2_values_reach_the_config_with_the_camera_resolved(tmp_path):
    cfg = load(_write(tmp_path, ZENOH + ROS + 'distro = "kilted"\ndomain_id = 5\n'
                      'namespace = "/cell"\npose_type = "pose"\nreliability = "best_effort"\n'
                      'depth = 3\nconnect = ["tcp/10.0.0.2:7447"]\n'))  # fmt: skip
    r = cfg.ros2
    assert r.node_name == "tracker_cell_1" and r.pose_topic == "tracker/cell_1/pose"
    assert r.camera_frame == "cell-1_optical_frame"  # a frame id may have a -
    s = r.settings()
    assert (s.distro, s.domain_id, s.namespace, s.pose_type) == ("kilted", 5, "/cell", POSE_STAMPED)
    assert s.pose_qos.reliability == Reliability.BEST_EFFORT and s.pose_qos.depth == 3
    assert load(_write(tmp_path, "")).ros2 is None
    assert load(_write(tmp_path, ZENOH + ROS + "enabled = false\n")).ros2 is None
    default = load(_write(tmp_path, ZENOH + ROS)).ros2.settings()
    assert default.pose_type == POSE_WITH_COVARIANCE_STAMPED and default.distro == "jazzy"


def test_the_daemon_puts_its_poses_where_a_ros_node_reads_them(tmp_path, small_recording):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(session_config("router", [ep], []))  # rmw_zenohd
    node = zenoh.open(session_config("peer", [], [ep]))  # a ROS node
    got: dict[str, int] = {}
    lock = threading.Lock()

    def count(s: zenoh.Sample) -> None:
        if s.attachment is not None and len(s.attachment.to_bytes()) == 33:
            with lock:
                got[str(s.key_expr)] = got.get(str(s.key_expr), 0) + 1

    sub = node.declare_subscriber("0/**", count)
    p = tmp_path / "d.toml"
    p.write_text(f"""[camera]\nname = "rcam"\ndriver = "replay"
[camera.replay]\npath = "{small_recording}"\nspeed = 1.0\nloop = true
[marker]\npoints = [[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]]
[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]
[ros2]\nconnect = ["{ep}"]
""")
    d = Daemon(load(p))
    th = threading.Thread(target=d.run)
    th.start()
    pose = "0/tracker/rcam/pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/"
    tf = f"0/tf/{TF_MESSAGE.replace('/msg/', '::msg::dds_::')}_/"
    try:
        assert wait_until(lambda: any(k.startswith(pose) and n >= 10 for k, n in got.items()),
                          30.0), got  # fmt: skip
        assert any(k.startswith(tf) for k in got), got
        status = d._status_fields(time.monotonic(), {"frames": 0, "t": 0.0, "detected": 0})
        assert status["ros2"]["published"] >= 10 and status["ros2"]["routers"] == 1
        assert status["ros2"]["errors"] == 0
    finally:
        d.stop()
        th.join(timeout=10)
        sub.undeclare()
        node.close()
        router.close()
    assert not th.is_alive()


def test_the_shipped_example_loads():
    cfg = load(REPO / "config" / "example-ros2.toml")
    s = cfg.ros2.settings()
    assert (s.node_name, s.pose_topic, s.camera_frame) == (
        "tracker_cell1", "tracker/cell1/pose", "cell1_optical_frame")  # fmt: skip
    assert cfg.ros2.connect == ("tcp/192.168.1.20:7447",)

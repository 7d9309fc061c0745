"""The ROS 2 sink on real Zenoh sessions on 127.0.0.1, a second session playing the ROS
side as rmw_zenoh sets it up: a router (``rmw_zenohd``), a ROS node as a peer of it, the
sink as a client. The node gets key, payload and attachment as rmw_zenoh parses them,
``/tf_static`` as a late transient-local subscriber, the graph's tokens (withdrawn when
the sink closes); the frame path never waits for the writer."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh
import zenoh.ext
from helpers import free_port, wait_until

from drivers.ros2_sink import QUEUE, Ros2Codec, Ros2Sink
from drivers.zenoh_io import session_config
from tracker.pipeline import PoseResult
from tracker.ros2 import (
    HUMBLE_HASH,
    POSE_STAMPED,
    POSE_WITH_COVARIANCE_STAMPED,
    TF_MESSAGE,
    Node,
    Qos,
    Ros2Settings,
    entity_gid,
    topic_key,
    transform_parts,
)
from tracker.schema import Status, pose_message
from tracker.transforms import T_from_rotvec

HASH = {
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    POSE_WITH_COVARIANCE_STAMPED:
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    TF_MESSAGE: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}  # fmt: skip
T_BASE_CAM = T_from_rotvec([0.0, 0.3, 0.1], [0.4, -0.2, 0.9])
T_CAM_TOOL = T_from_rotvec([0.1, 0.2, 0.3], [0.05, -0.02, 0.5])
SETTINGS = Ros2Settings(
    domain_id=7,
    namespace="/cell",
    node_name="tracker_rcam",
    pose_topic="tracker/rcam/pose",
    camera_frame="rcam_optical_frame",
)
POSE_KEY = (f"7/cell/tracker/rcam/pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/"
            f"{HASH[POSE_WITH_COVARIANCE_STAMPED]}")  # fmt: skip
TF_KEY = f"7/tf/tf2_msgs::msg::dds_::TFMessage_/{HASH[TF_MESSAGE]}"
STATIC_KEY = f"7/tf_static/tf2_msgs::msg::dds_::TFMessage_/{HASH[TF_MESSAGE]}"


def _session(mode: str, listen=(), connect=()) -> zenoh.Session:
    return zenoh.open(session_config(mode, listen, connect))


@pytest.fixture
def ros():
    """(router endpoint, the ROS node's session): rmw_zenohd and a node connected to it."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _session("router", listen=[ep])
    node = _session("peer", connect=[ep])
    yield ep, node
    node.close()
    router.close()


def _sink(ep: str, settings: Ros2Settings = SETTINGS, T_base_cam=T_BASE_CAM) -> Ros2Sink:
    return Ros2Sink(session_config("client", (), [ep]), settings, T_base_cam)


def _message(
    seq: int, t_capture_ns: int | None = None, lost: bool = False, cov: bool = True
) -> dict:
    t = time.monotonic_ns() if t_capture_ns is None else t_capture_ns
    if lost:
        return pose_message(PoseResult(seq=seq, t_capture_ns=t, status=Status.LOST), "rcam", t)
    cov = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4]) if cov else None
    res = PoseResult(seq=seq, t_capture_ns=t, status=Status.OK, T_cam_tool=T_CAM_TOOL,
                     T_base_tool=T_BASE_CAM @ T_CAM_TOOL, covariance=cov)  # fmt: skip
    return pose_message(res, "rcam", t)


class Inbox:
    """What a ROS subscription callback gets: (key, payload, attachment) per sample."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.lock = threading.Lock()

    def __call__(self, s: zenoh.Sample) -> None:
        att = None if s.attachment is None else s.attachment.to_bytes()
        with self.lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes(), att))


def _parse_attachment(att: bytes) -> tuple[int, int, bytes]:
    # As rmw_zenoh's AttachmentData does: zenoh-ext's deserializer, int64, int64, 16 bytes.
    seq, t_ns, gid = zenoh.ext.z_deserialize(
        tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(att)
    )
    assert len(gid) == 16
    return int(seq), int(t_ns), gid


def test_a_ros_node_gets_the_pose_and_tf_as_rmw_zenoh_parses_them(ros):
    ep, node = ros
    poses, tfs = Inbox(), Inbox()
    subs = [node.declare_subscriber(POSE_KEY, poses), node.declare_subscriber(TF_KEY, tfs)]
    sink = _sink(ep)
    codec = Ros2Codec("jazzy")
    try:
        assert sink.topic_keys()["/cell/tracker/rcam/pose"] == POSE_KEY
        # The first puts may go before the route is up: publish until samples come.
        t_capture = {}
        seq = 0
        while len(poses.samples) < 5 and seq < 500:
            seq += 1
            msg = _message(seq)
            t_capture[seq] = msg["t_capture_ns"]
            sink.publish_pose(msg, b"")
            time.sleep(0.01)
        assert wait_until(lambda: len(tfs.samples) >= 5, 5.0)
        mono_now, unix_now = time.monotonic_ns(), time.time_ns()
        for inbox, key in ((poses, POSE_KEY), (tfs, TF_KEY)):
            with inbox.lock:
                got = list(inbox.samples)
            assert {k for k, _, _ in got} == {key}
            assert all(a is not None for _, _, a in got)  # else rmw_zenoh drops the sample
            parsed = [_parse_attachment(a) for _, _, a in got]
            seqs = [p[0] for p in parsed]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs  # one each, in order
            assert len({p[2] for p in parsed}) == 1  # one publisher GID
            assert all(abs(p[1] - unix_now) < 10e9 for p in parsed)  # wall clock, ns
        pose = codec.decode(poses.samples[-1][1], POSE_WITH_COVARIANCE_STAMPED)
        assert pose.header.frame_id == "base"
        T_base_tool = T_BASE_CAM @ T_CAM_TOOL
        assert np.allclose([pose.pose.pose.position.x, pose.pose.pose.position.y,
                            pose.pose.pose.position.z], T_base_tool[:3, 3])  # fmt: skip
        assert pose.pose.covariance.shape == (36,) and pose.pose.covariance[0] > 0
        # header.stamp: the capture time on the wall clock (within this test's scheduling).
        stamp = pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec
        expected = t_capture[seq] + (unix_now - mono_now)
        assert abs(stamp - expected) < 50e6 or any(
            abs(stamp - (t + unix_now - mono_now)) < 50e6 for t in t_capture.values()
        )
        tf = codec.decode(tfs.samples[-1][1], TF_MESSAGE)
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id) == ("base", "tracker_tool")
        tr, _ = transform_parts(T_base_tool)
        assert np.allclose([t.transform.translation.x, t.transform.translation.y,
                            t.transform.translation.z], tr)  # fmt: skip
        # The GID in the attachment is the one the publisher's token names.
        gid = _parse_attachment(poses.samples[0][2])[2]
        token = next(tok for tok in sink.tokens() if "%cell%tracker%rcam%pose" in tok)
        assert gid == entity_gid(token)
        h = sink.health()
        assert h.published >= 5 and h.tf >= 5 and h.errors == 0
    finally:
        sink.close()
        for s in subs:
            s.undeclare()


def test_a_late_transient_local_subscriber_gets_tf_static(ros):
    ep, node = ros
    sink = _sink(ep)
    try:
        time.sleep(0.3)  # the sink published /tf_static at start, before anyone subscribed
        inbox, plain = Inbox(), Inbox()
        # The control: a volatile subscriber this late gets nothing (the sample is gone).
        plain_sub = node.declare_subscriber(STATIC_KEY, plain)
        # rmw_zenoh's TRANSIENT_LOCAL + RELIABLE subscription, depth 1.
        sub = zenoh.ext.declare_advanced_subscriber(
            node, STATIC_KEY, inbox,
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
            recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            subscriber_detection=True,
        )  # fmt: skip
        try:
            assert wait_until(lambda: len(inbox.samples) >= 1, 5.0)
            key, payload, att = inbox.samples[0]
            assert key == STATIC_KEY
            assert _parse_attachment(att)[0] == 1  # the first and only sample
            (t,) = Ros2Codec("jazzy").decode(payload, TF_MESSAGE).transforms
            assert (t.header.frame_id, t.child_frame_id) == ("base", "rcam_optical_frame")
            tr, q = transform_parts(T_BASE_CAM)
            assert np.allclose([t.transform.translation.x, t.transform.translation.y,
                                t.transform.translation.z], tr)  # fmt: skip
            assert np.allclose([t.transform.rotation.x, t.transform.rotation.w], [q[0], q[3]])
            time.sleep(0.2)
            assert plain.samples == [] and len(inbox.samples) == 1  # from the cache, once
        finally:
            sub.undeclare()
            plain_sub.undeclare()
    finally:
        sink.close()


def test_the_graph_sees_the_node_and_its_publishers_until_the_sink_closes(ros):
    ep, node = ros
    events: list[tuple[str, str]] = []
    lock = threading.Lock()

    def on_token(s: zenoh.Sample) -> None:
        with lock:
            events.append((str(s.kind), str(s.key_expr)))

    sub = node.liveliness().declare_subscriber("@ros2_lv/7/**", on_token, history=True)
    sink = _sink(ep)
    try:
        tokens = sink.tokens()
        assert len(tokens) == 4  # the node, the pose, /tf, /tf_static
        assert wait_until(lambda: {k for _, k in events} >= set(tokens), 5.0)
        zid = str(sink.session.info.zid())
        assert tokens[0] == f"@ros2_lv/7/{zid}/0/0/NN/%/%cell/tracker_rcam"
        kinds = [t.split("/")[5] for t in tokens]
        assert kinds == ["NN", "MP", "MP", "MP"]
        assert tokens[3].endswith(f"/%tf_static/tf2_msgs::msg::dds_::TFMessage_/"
                                  f"{HASH[TF_MESSAGE]}/1:1:1,1:,:,:,,")  # fmt: skip
        # Every token must be seen before the close: only then can a DELETE be told.
        sink.close()
        assert wait_until(
            lambda: {k for kind, k in events if "DELETE" in kind} >= set(tokens), 5.0
        ), events
    finally:
        sink.close()  # idempotent
        sub.undeclare()


def test_the_sink_starts_without_a_router_and_reaches_it_once_it_is_up():
    ep = f"tcp/127.0.0.1:{free_port()}"
    sink = _sink(ep, Ros2Settings(pose_type=POSE_STAMPED, pose_qos=Qos(depth=1), tf=False),
                 T_base_cam=None)  # fmt: skip
    router = node = None
    try:
        assert not sink.ready and sink.status()["routers"] == 0 and sink.tokens() == []
        sink.publish_pose(_message(1), b"")  # nowhere to go yet: counted, never queued
        assert sink.health().offline == 1 and "no router" in sink.status()["last_error"]
        router = _session("router", listen=[ep])
        node = _session("peer", connect=[ep])
        inbox = Inbox()
        key = topic_key(0, "/tracker/pose", POSE_STAMPED, HASH[POSE_STAMPED])
        sub = node.declare_subscriber(key, inbox)
        assert wait_until(lambda: sink.ready, 10.0), sink.status()
        assert [t.split("/")[9] for t in sink.tokens()[1:]] == ["%tracker%pose"]  # no tf
        deadline = time.monotonic() + 10.0
        seq = 1
        while not inbox.samples and time.monotonic() < deadline:
            seq += 1
            sink.publish_pose(_message(seq), b"")
            time.sleep(0.05)
        assert inbox.samples, "no pose after the router came up"
        status = sink.status()
        assert status["routers"] == 1 and status["ready"] and status["last_error"] is None
        msg = Ros2Codec("rolling").decode(inbox.samples[0][1], POSE_STAMPED)
        assert msg.header.frame_id == "base"
        sub.undeclare()
    finally:
        sink.close()
        for s in (node, router):
            if s is not None:
                s.close()


def test_a_sink_that_never_got_a_router_closes_at_once():
    sink = _sink(f"tcp/127.0.0.1:{free_port()}")
    t0 = time.monotonic()
    sink.close()
    assert time.monotonic() - t0 < 1.0 and not sink.ready


def test_the_frame_path_never_waits_for_a_stuck_writer(ros):
    ep, _ = ros
    sink = _sink(ep)
    release = threading.Event()
    real_send = sink._send
    sink._send = lambda m: (release.wait(10.0), real_send(m))
    try:
        sink.publish_pose(_message(1), b"")
        assert wait_until(lambda: not sink._queue, 2.0)  # the writer took it and hangs
        t0 = time.perf_counter()
        for seq in range(2, 2 + QUEUE + 5):
            sink.publish_pose(_message(seq), b"")
        took = time.perf_counter() - t0
        assert took < 1.0, took  # nothing waited on the stuck writer (it waits 10 s)
        assert sink.health().dropped == 5 and len(sink._queue) == QUEUE
        # The newest are kept: the oldest waiting went first.
        assert [m["seq"] for m in sink._queue] == list(range(7, 2 + QUEUE + 5))
        release.set()
        assert wait_until(lambda: sink.health().published == 1 + QUEUE, 5.0)
    finally:
        release.set()
        sink.close()


def test_frames_without_a_pose_publish_nothing_and_are_counted(ros):
    ep, node = ros
    inbox = Inbox()
    sub = node.declare_subscriber("7/**", inbox)
    sink = _sink(ep, T_base_cam=None)
    try:
        for seq in range(1, 4):
            sink.publish_pose(_message(seq, lost=True), b"")
        assert wait_until(lambda: sink.health().skipped == 3, 2.0)
        time.sleep(0.2)
        assert inbox.samples == [] and sink.health().published == 0
    finally:
        sink.close()
        sub.undeclare()


def test_a_pose_without_covariance_sends_its_tf_but_no_pose_message(ros):
    ep, node = ros
    inbox = Inbox()
    sub = node.declare_subscriber("7/**", inbox)
    sink = _sink(ep)
    try:
        assert wait_until(lambda: sink.session is not None, 5.0)
        time.sleep(0.3)  # the subscriber's declaration reaches the router
        for seq in range(1, 4):
            sink.publish_pose(_message(seq, cov=False), b"")
        assert wait_until(lambda: sink.health().tf == 3, 3.0)
        assert sink.health().no_covariance == 3 and sink.health().published == 0
        time.sleep(0.2)
        keys = {k.split("/")[1] for k, _, _ in inbox.samples}
        assert "tf" in keys and not any("Pose" in k for k, _, _ in inbox.samples)
    finally:
        sink.close()
        sub.undeclare()


def test_ros_subscribers_are_counted_and_a_wrong_type_is_said(ros):
    ep, node = ros
    sink = _sink(ep, T_base_cam=None)
    ros_node = Node(7, str(node.info.zid()), 0, "/", "listener")
    tokens = []
    try:
        wanted = [  # a matching subscriber of the pose, a Humble one of /tf, an unrelated one
            ("/cell/tracker/rcam/pose", POSE_WITH_COVARIANCE_STAMPED,
             HASH[POSE_WITH_COVARIANCE_STAMPED]),
            ("/tf", TF_MESSAGE, HUMBLE_HASH),
            ("/chatter", "std_msgs/msg/String", "RIHS01_" + "0" * 64),
        ]  # fmt: skip
        for i, (topic, msgtype, type_hash) in enumerate(wanted, start=1):
            tok = ros_node.publisher_token(i, topic, msgtype, type_hash, Qos())
            tok = tok.replace("/MP/", "/MS/")  # a subscription's token
            tokens.append(node.liveliness().declare_token(tok))
        assert wait_until(lambda: sink.status()["subscribers"] == 1, 5.0), sink.status()
        assert wait_until(lambda: len(sink.status()["mismatched"]) == 1, 5.0)
        (why,) = sink.status()["mismatched"]
        assert "/tf" in why and "Humble" in why and "\n" not in why
        for t in tokens:
            t.undeclare()
        tokens = []
        assert wait_until(lambda: sink.status()["subscribers"] == 0, 5.0)
        assert wait_until(lambda: sink.status()["mismatched"] == [], 5.0)
    finally:
        for t in tokens:
            t.undeclare()
        sink.close()

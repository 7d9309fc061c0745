"""A robot pose prior from any sender over Zenoh (tracker.robot_pose/1), real sessions on
127.0.0.1: the sender's clock mapped onto ours, the pose read at a capture time,
malformed messages refused, a silent sender stale."""

import json
import math
import threading
import time

import numpy as np
import zenoh
from helpers import free_port, wait_until

from drivers.protocols import RobotLink
from drivers.zenoh_io import ZenohRobotLink, session_config
from tracker.schema import ROBOT_POSE_SCHEMA
from tracker.transforms import R_from_rotvec, make_T

KEY = "cell/robot/pose"


T0 = time.monotonic()


def _pose(t_s: float):
    """A TCP moving at 0.25 m/s along x and turning at 0.5 rad/s about z (from T0, so
    it stays in a robot cell: a translation beyond 1 km is refused)."""
    t_s -= T0
    return make_T(R_from_rotvec([0.0, 0.0, 0.5 * t_s]), [0.25 * t_s, 0.1, 0.3])


def _sessions():
    port = free_port()
    rx = zenoh.open(session_config("peer", [f"tcp/127.0.0.1:{port}"], []))
    tx = zenoh.open(session_config("peer", [], [f"tcp/127.0.0.1:{port}"]))
    return rx, tx


def test_poses_from_another_clock_are_read_at_capture_time_and_go_stale():
    rx, tx = _sessions()
    link = ZenohRobotLink(rx, KEY, max_age_s=0.1)
    assert isinstance(link, RobotLink)
    link.connect()
    epoch = 12345.0  # the sender's clock starts elsewhere: only its steadiness matters
    stop = threading.Event()
    sent = []

    def send():
        pub = tx.declare_publisher(KEY)
        while not stop.is_set():
            t = time.monotonic()
            sent.append(t)
            T = _pose(t)
            pub.put(json.dumps({"schema": ROBOT_POSE_SCHEMA, "t_s": epoch + t,
                                "T_base_tcp": T.tolist()}))  # fmt: skip
            time.sleep(0.002)
        pub.undeclare()

    th = threading.Thread(target=send)
    th.start()
    try:
        assert wait_until(lambda: link.health().states > 100, 5.0)
        errors = []
        for _ in range(20):
            t_capture = time.monotonic_ns() - 10_000_000
            got = link.pose_at(t_capture)
            assert got.reason is None, got
            errors.append(np.linalg.norm(got.T[:3, 3] - _pose(t_capture / 1e9)[:3, 3]))
            time.sleep(0.01)
        # The clock map is early by the least transport delay (well under a ms here).
        assert np.median(errors) < 0.25 * 0.001
    finally:
        stop.set()
        th.join(timeout=5)
    # The sender went quiet: after max_age its last pose is never a prior.
    assert wait_until(lambda: link.pose_at(time.monotonic_ns()).reason == "stale", 1.0)
    assert link.latest() is None  # poses only, no modes
    link.close()
    tx.close()
    rx.close()


def test_malformed_messages_are_refused_and_said():
    rx, tx = _sessions()
    link = ZenohRobotLink(rx, KEY)
    link.connect()
    pub = tx.declare_publisher(KEY)
    bad = [
        "not json",
        json.dumps({"schema": "other/1", "t_s": 1.0, "T_base_tcp": np.eye(4).tolist()}),
        json.dumps(
            {"schema": ROBOT_POSE_SCHEMA, "t_s": math.inf, "T_base_tcp": np.eye(4).tolist()}
        ),
        json.dumps({"schema": ROBOT_POSE_SCHEMA, "t_s": 1.0, "T_base_tcp": [[1, 0], [0, 1]]}),
        json.dumps(
            {"schema": ROBOT_POSE_SCHEMA, "t_s": 1.0, "T_base_tcp": (2 * np.eye(4)).tolist()}
        ),
    ]
    time.sleep(0.3)  # the publisher's route to the subscriber
    for msg in bad:
        pub.put(msg)
    assert wait_until(lambda: link.health().last_error is not None, 2.0)
    time.sleep(0.2)
    assert link.health().states == 0 and link.pose_at(time.monotonic_ns()).T is None
    pub.undeclare()
    link.close()
    tx.close()
    rx.close()


def test_nan_inf_non_rigid_and_huge_poses_are_counted_and_never_a_prior(caplog):
    rx, tx = _sessions()
    link = ZenohRobotLink(rx, KEY)
    link.connect()
    pub = tx.declare_publisher(KEY)
    eye = np.eye(4).tolist()

    def msg(t_s, T):
        return json.dumps({"schema": ROBOT_POSE_SCHEMA, "t_s": t_s, "T_base_tcp": T})

    sheared = np.eye(4)
    sheared[0, 1] = 0.01
    mm = np.eye(4)
    mm[:3, 3] = [1400.0, -100.0, 300.0]  # millimetres
    bad = [
        msg(1.0, [[math.nan] * 4] * 4),  # the finding (json.dumps writes NaN)
        msg(1.0, [[math.inf, 0, 0, 0], *eye[1:]]),
        msg(math.nan, eye),
        msg(1.0, sheared.tolist()),
        msg(1.0, np.diag([1.0, -1.0, 1.0, 1.0]).tolist()),  # a reflection
        msg(1.0, mm.tolist()),
        msg(10**400, eye),  # an integer no float holds
        msg(1.0, [[10**400, 0, 0, 0], *eye[1:]]),
        msg(1e300, eye),  # finite, but its clock would overflow
        msg(1.7e18, eye),  # nanoseconds, not seconds
        '{"schema": "tracker.robot_pose/1", "t_s": 1e999, "T_base_tcp": [[1]]}',
        "[" * 100_000,  # deeper than any parser recursion
        b"\xff\xfe garbage",
    ]
    try:
        time.sleep(0.3)  # the publisher's route to the subscriber
        with caplog.at_level("WARNING", logger="drivers.zenoh_robot"):
            for m in bad:
                pub.put(m)
            assert wait_until(lambda: link.health().refused == len(bad), 10.0), link.health()
        h = link.health()
        assert h.states == 0 and link.pose_at(time.monotonic_ns()).T is None
        assert len([r for r in caplog.records if "robot pose refused" in r.getMessage()]) == 1
        # The link still works: a good pose after the garbage is the prior.
        pub.put(msg(time.monotonic(), eye))
        assert wait_until(lambda: link.health().states == 1, 2.0)
        assert link.pose_at(link._poses.history.newest_ns).T is not None
    finally:
        pub.undeclare()
        link.close()
        tx.close()
        rx.close()

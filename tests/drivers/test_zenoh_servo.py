"""The servo's Zenoh side with real sessions on 127.0.0.1: targets published and
received, bad ones refused, counted and logged once; the status message published and
received intact."""

import logging

import numpy as np
import pytest
import zenoh
from helpers import free_port, wait_until

from drivers.zenoh_io import session_config
from drivers.zenoh_servo import ServoPublisher, TargetSubscriber, publish_target
from tracker.schema import decode
from tracker.servo.command import IDLE
from tracker.servo.messages import servo_keys, servo_message, validate_servo
from tracker.servo.targets import TARGET_SCHEMA
from tracker.transforms import T_from_rotvec

KEYS = servo_keys("tracker", "cell")


@pytest.fixture
def sessions():
    port = free_port()
    rx = zenoh.open(session_config("peer", [f"tcp/127.0.0.1:{port}"], []))
    tx = zenoh.open(session_config("peer", [], [f"tcp/127.0.0.1:{port}"]))
    yield rx, tx
    tx.close()
    rx.close()


def _connected(rx, tx, sub) -> None:
    """Publish until the subscriber has one: the peers need a moment to meet."""
    T = T_from_rotvec([0.0, 0.0, 0.0], [0.0, 0.0, 0.5])
    assert wait_until(
        lambda: publish_target(tx, KEYS["target"], T, seq=0) and sub.latest() is not None, 5.0
    )


def test_targets_arrive_newest_first_in_their_frame(sessions):
    rx, tx = sessions
    got = []
    sub = TargetSubscriber(rx, KEYS["target"], got.append)
    _connected(rx, tx, sub)
    T = T_from_rotvec([0.1, 0.2, -0.3], [0.4, -0.1, 0.25])
    for seq in range(1, 6):
        publish_target(tx, KEYS["target"], T, frame="tool:cam2", seq=seq, t_ns=1000 + seq)
    # (A target of the connection check may still arrive first: seq 0.)
    assert wait_until(lambda: sub.latest().seq == 5, 3.0)
    t = sub.latest()
    assert (t.seq, t.t_ns, t.frame, t.source) == (5, 1005, "tool:cam2", "stream")
    np.testing.assert_allclose(t.T_frame_tool, T, atol=1e-12)
    assert [g.seq for g in got if g.seq > 0] == [1, 2, 3, 4, 5]  # in order, each once
    assert sub.health().refused == 0
    sub.close()
    sub.close()  # idempotent


def test_bad_targets_are_refused_counted_and_logged_once(sessions, caplog):
    rx, tx = sessions
    sub = TargetSubscriber(rx, KEYS["target"])
    _connected(rx, tx, sub)
    caplog.set_level(logging.WARNING, logger="drivers.zenoh_servo")
    nan_q = (b'{"schema": "%s", "frame": "base", "position": [0, 0, 0], '
             b'"quaternion_xyzw": [0, 0, 0, NaN]}' % TARGET_SCHEMA.encode())  # fmt: skip
    bad = [
        b"not json",
        nan_q,
        b'{"schema": "tracker.target/2", "frame": "base"}',
        b'{"schema": "%s", "frame": "moon", "matrix": []}' % TARGET_SCHEMA.encode(),
        b"x" * (1 << 20 | 1),
    ]
    for payload in bad * 4:
        tx.put(KEYS["target"], payload)
    assert wait_until(lambda: sub.health().refused == 20, 5.0)
    assert sub.health().last_error == "a payload over 1048576 bytes"
    # A refused message never replaces the target held (the connection check's).
    held = sub.latest()
    assert held.seq == 0 and held.T_frame_tool[2, 3] == 0.5
    refusals = [r for r in caplog.records if r.name == "drivers.zenoh_servo"]
    assert len(refusals) == 1  # once per 10 s, not once per message
    assert refusals[0].getMessage() == "target refused"
    assert refusals[0].fields["refused_since_last"] == 1
    sub.close()


def test_the_status_message_is_published_and_received_intact(sessions):
    rx, tx = sessions
    received = []
    sub = rx.declare_subscriber(KEYS["servo"], lambda s: received.append(s.payload.to_bytes()))
    pub = ServoPublisher(tx, KEYS["servo"])
    report = {
        "camera": "cell", "run_id": "00112233aabbccdd", "t_ns": 1, "time_unix_ns": 2,
        "state": "holding", "fault": None, "reason": "stale_pose", "target": None,
        "T_base_target": None, "error_m": None, "error_rad": None, "command": IDLE,
        "cycles": 10, "late_cycles": 0, "stops": 0, "commands": {"idle": 10},
        "latency_ms": {"n": 0},
    }  # fmt: skip
    msg = servo_message(report)
    assert wait_until(lambda: pub.publish(msg) and bool(received), 5.0)
    back = decode(received[-1])
    assert validate_servo(back) == [] and back == msg
    # A message that is no JSON is counted, never raised in the loop.
    assert pub.publish({"bad": float("nan")}) is False
    assert pub.errors == 1 and "JSON" in pub.last_error
    pub.close()
    assert pub.publish(msg) is False
    sub.undeclare()

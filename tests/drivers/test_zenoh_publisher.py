"""The daemon's publisher side: the liveliness token withdrawn and declared again, and a
``pose/latest`` that never serves an old pose as if it were current. Real Zenoh sessions
on 127.0.0.1."""

import json
import time

import pytest
from helpers import free_port, wait_until

from drivers.zenoh_io import TrackerClient, TrackerPublisher, session_config
from tracker.pipeline import PoseResult
from tracker.schema import Status, encode, new_run_id, pose_message

CAM = "pcam"


@pytest.fixture
def pair():
    port = free_port()
    pub = TrackerPublisher(
        session_config("peer", [f"tcp/127.0.0.1:{port}"], []), CAM, calibration={}, alive=False
    )
    client = TrackerClient(connect=[f"tcp/127.0.0.1:{port}"])
    yield pub, client
    client.close()
    pub.close()


def _publish(pub: TrackerPublisher, seq: int) -> None:
    res = PoseResult(seq=seq, t_capture_ns=time.monotonic_ns(), status=Status.LOST)
    msg = pose_message(res, CAM, time.monotonic_ns(), new_run_id())
    pub.publish_pose(msg, encode(msg))


def _latest_replies(client: TrackerClient) -> list:
    return list(client.session.get(f"tracker/{CAM}/pose/latest", timeout=2.0))


def test_the_token_is_withdrawn_and_declared_again_as_a_subscriber_sees(pair):
    pub, client = pair
    kinds = []
    sub = client.session.liveliness().declare_subscriber(
        f"tracker/{CAM}/alive", lambda s: kinds.append(str(s.kind)), history=True
    )
    try:
        assert not pub.alive and not client.alive(CAM, timeout=0.3)
        pub.set_alive(True)
        assert wait_until(lambda: len(kinds) == 1, 5.0) and "PUT" in kinds[0]
        pub.set_alive(True)  # already declared: nothing happens
        pub.set_alive(False)
        assert wait_until(lambda: len(kinds) == 2, 5.0) and "DELETE" in kinds[1]
        assert not client.alive(CAM, timeout=0.3)
        pub.set_alive(True)
        assert wait_until(lambda: len(kinds) == 3, 5.0) and "PUT" in kinds[2]
        assert client.alive(CAM)
    finally:
        sub.undeclare()


def test_latest_answers_an_error_with_the_age_instead_of_a_stale_pose(pair):
    pub, client = pair
    pub.set_alive(True)
    pub.stale_after_s = 0.3
    _publish(pub, 7)
    assert wait_until(lambda: client.latest(CAM) is not None, 5.0)
    assert client.latest(CAM).seq == 7
    time.sleep(0.4)
    (reply,) = _latest_replies(client)
    assert reply.ok is None
    err = json.loads(reply.err.payload.to_bytes())
    assert err["error"].startswith("stale") and err["age_s"] > 0.3
    assert client.latest(CAM) is None  # the client: the daemon answers, no current pose
    _publish(pub, 8)
    assert client.latest(CAM).seq == 8


def test_latest_answers_an_error_while_the_token_is_withdrawn(pair):
    pub, client = pair
    pub.set_alive(True)
    _publish(pub, 1)
    assert wait_until(lambda: client.latest(CAM) is not None, 5.0)
    pub.set_alive(False)
    (reply,) = _latest_replies(client)
    assert reply.ok is None and json.loads(reply.err.payload.to_bytes())["error"].startswith(
        "stalled"
    )


def test_close_closes_the_session_even_if_an_undeclare_fails(pair):
    pub, _ = pair
    pub.set_alive(True)

    class Broken:
        def undeclare(self):
            raise RuntimeError("undeclare failed")

    pub._q_calib = Broken()
    pub.close()
    assert pub.session.is_closed()
    pub.close()  # idempotent

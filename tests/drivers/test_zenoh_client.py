"""The client against the daemon's own publisher, in process, real Zenoh sessions on
127.0.0.1: newest-pose streams that never drift, bounded every-pose streams that count
what they drop, and TrackerUnavailable instead of a hang when no daemon answers or it
stops."""

import json
import logging
import math
import threading
import time

import numpy as np
import pytest
import zenoh
from helpers import free_port, wait_until

from drivers.zenoh_io import TrackerClient, TrackerPublisher, TrackerUnavailable, session_config
from tracker.pipeline import PoseResult
from tracker.schema import Status, encode, new_run_id, pose_message
from tracker.transforms import R_from_rotvec, make_T

CAM = "zcam"


class Feed:
    """A TrackerPublisher on its own port, and what it has published."""

    def __init__(self, port: int) -> None:
        self.pub = TrackerPublisher(
            session_config("peer", [f"tcp/127.0.0.1:{port}"], []), CAM, calibration={"k": 1}
        )
        self.run_id, self.seq = new_run_id(), 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def publish(self, n: int = 1) -> None:
        for _ in range(n):
            res = PoseResult(seq=self.seq, t_capture_ns=time.monotonic_ns(), status=Status.LOST)
            msg = pose_message(res, CAM, time.monotonic_ns(), self.run_id)
            self.pub.publish_pose(msg, encode(msg))
            self.seq += 1

    def run(self, hz: float) -> None:
        """Publish at ``hz`` from a thread until stop()."""

        def loop() -> None:
            while not self._stop.wait(1.0 / hz):
                self.publish()

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def close(self) -> None:
        self.stop()
        self.pub.close()


@pytest.fixture
def feed():
    port = free_port()
    f = Feed(port)
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        yield f, c
        f.close()


def test_a_slow_consumer_gets_the_newest_pose_every_time_and_never_drifts(feed):
    f, c = feed
    f.run(hz=200)
    ages_ms, behind = [], []
    stream = c.poses(CAM)
    t_end = time.monotonic() + 2.0
    for pose in stream:
        ages_ms.append((time.monotonic_ns() - pose.t_publish_ns) / 1e6)
        behind.append(f.seq - 1 - pose.seq)  # poses published since this one
        if time.monotonic() > t_end:
            break
        time.sleep(0.1)  # the slow consumer: 10 poses/s against 200
    stream.close()
    assert len(ages_ms) >= 15
    # A queue would make the n-th pose n × 95 ms late (1.9 s by the end); the newest is
    # at most one publishing interval old, plus delivery.
    assert max(ages_ms) < 100, ages_ms
    assert max(behind) <= 10, behind
    assert stream.skipped >= 200 and stream.dropped == 0


def test_every_mode_keeps_order_and_counts_drops_with_one_warning_per_burst(feed, caplog):
    f, c = feed
    stream = c.poses(CAM, every=True, queue=10)
    assert wait_until(f.pub.has_subscribers, 5.0)
    with caplog.at_level(logging.WARNING, logger="tracker.client"):
        f.publish(50)  # the consumer is not reading: 40 of them cannot be kept
        assert wait_until(lambda: stream.dropped == 40, 5.0), stream.dropped
        first = [next(stream).seq for _ in range(10)]
        f.publish(30)  # a second burst
        assert wait_until(lambda: stream.dropped == 60, 5.0), stream.dropped
        second = [next(stream).seq for _ in range(10)]
    assert first == list(range(40, 50)) and second == list(range(70, 80))
    warnings = [r for r in caplog.records if r.name == "tracker.client"]
    assert len(warnings) == 2, [r.getMessage() for r in warnings]
    assert "tracker/zcam/pose" in warnings[0].getMessage() and stream.skipped == 0
    stream.close()


def test_a_stopped_publisher_ends_the_stream_at_once_not_at_the_timeout(feed):
    f, c = feed
    f.run(hz=100)
    stream = c.poses(CAM, timeout=30.0)
    assert next(stream).run_id == f.run_id
    assert c.alive(CAM)
    f.close()  # undeclares the liveliness token
    t0 = time.monotonic()
    with pytest.raises(TrackerUnavailable, match="stopped") as e:
        for _ in stream:
            pass
    assert time.monotonic() - t0 < 2.0
    assert "tracker/zcam/alive" in str(e.value) and "poses() again" in str(e.value)
    assert list(stream) == []  # ended
    assert not c.alive(CAM, timeout=0.2)


def test_every_mode_hands_out_what_arrived_before_the_stop(feed):
    f, c = feed
    stream = c.poses(CAM, timeout=30.0, every=True, queue=100)
    assert wait_until(f.pub.has_subscribers, 5.0)
    f.publish(5)
    assert wait_until(lambda: len(stream._box.fifo) == 5, 5.0)
    f.close()
    assert [next(stream).seq for _ in range(5)] == [0, 1, 2, 3, 4]
    with pytest.raises(TrackerUnavailable, match="stopped"):
        next(stream)


def test_a_silent_daemon_is_told_apart_from_a_missing_one(feed):
    _, c = feed  # a publisher that holds its token but publishes nothing
    with pytest.raises(TrackerUnavailable, match="alive but publishes nothing"):
        next(c.poses(CAM, timeout=0.5))
    assert c.latest(CAM) is None  # the daemon answers: no pose yet
    assert c.calibration(CAM) == {"k": 1}


def test_without_a_daemon_every_call_raises_within_its_timeout():
    port = free_port()  # nobody listens
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        for call in (
            lambda: c.latest(CAM, timeout=0.5),
            lambda: c.calibration(CAM, timeout=0.5),
            lambda: next(c.poses(CAM, timeout=0.5)),
        ):
            t0 = time.monotonic()
            with pytest.raises(TrackerUnavailable) as e:
                call()
            assert 0.45 <= time.monotonic() - t0 < 1.5
            assert f"tcp/127.0.0.1:{port}" in str(e.value) and "tracker/zcam/" in str(e.value)
            assert "tracker run" in str(e.value)
        assert isinstance(e.value, ConnectionError)
        t0 = time.monotonic()
        assert c.alive(CAM, timeout=0.3) is False
        assert time.monotonic() - t0 < 1.3


def test_a_daemon_started_after_the_client_is_found_within_the_timeout():
    port = free_port()
    with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
        assert not c.alive(CAM, timeout=0.1)
        f = Feed(port)
        try:
            f.publish()
            assert c.latest(CAM, timeout=8.0).seq == 0  # the session reconnects first
            assert c.alive(CAM)
        finally:
            f.close()


def test_closing_the_client_ends_its_streams():
    port = free_port()
    c = TrackerClient(connect=[f"tcp/127.0.0.1:{port}"])
    stream = c.poses(CAM, timeout=None)
    out = []
    th = threading.Thread(target=lambda: out.extend(stream))
    th.start()
    c.close()
    th.join(timeout=5)
    assert not th.is_alive() and out == []
    with pytest.raises(ValueError, match="queue"):
        TrackerClient.poses(c, CAM, every=True, queue=0)


# ------------------------------------------------------------------ a publisher of garbage


def _good(seq: int) -> bytes:
    res = PoseResult(seq=seq, t_capture_ns=time.monotonic_ns(), status=Status.OK)
    res.T_cam_tool = make_T(R_from_rotvec([0.1, 0.2, 0.3]), [0.0, 0.05, 0.5])
    return encode(pose_message(res, CAM, time.monotonic_ns(), "00000000000000aa"))


def _edited(**over) -> bytes:
    """A good message with fields replaced, as Python's json writes it (NaN too)."""
    return json.dumps({**json.loads(_good(99)), **over}).encode()


NAN4 = [[math.nan] * 4] * 4
#: What a confused, buggy or hostile publisher on a pose key may send.
BAD_PAYLOADS = [
    _edited(T_cam_tool=NAN4),  # NaN marked ok: reached the user before
    _edited(position=[math.inf, 0.0, 0.0]),
    _edited(quaternion_xyzw=[math.nan] * 4),
    _edited(candidates=None),  # these three raised inside poses() before
    _edited(candidates=5),
    _edited(quality=None),
    _edited(seq=10**400),
    _edited(T_cam_tool=(2 * np.eye(4)).tolist()),
    _edited(status="ambiguous"),  # a pose with a status that has none
    b'{"schema": "tracker.pose/1", "seq": 1e999}',
    b"NaN",
    b"not json at all",
    b"[" * 100_000,
    b"\xff\x00\xfe",
    b"",
    b"[1, 2, 3]",
    b" " * ((1 << 20) + 10),  # over the size limit (1 MiB): never queued or parsed
]


def _garbage_publisher(port: int):
    tx = zenoh.open(session_config("peer", [f"tcp/127.0.0.1:{port}"], []))
    # BLOCK, not the default DROP: under load every message must arrive to be counted.
    block = zenoh.CongestionControl.BLOCK
    return tx, tx.declare_publisher(f"tracker/{CAM}/pose", congestion_control=block)


def test_a_publisher_of_garbage_never_ends_the_loop_and_the_good_poses_get_through(caplog):
    port = free_port()
    tx, pub = _garbage_publisher(port)
    try:
        with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            stream = c.poses(CAM, timeout=5.0, every=True, queue=1000)
            assert wait_until(lambda: pub.matching_status.matching, 5.0)
            with caplog.at_level(logging.WARNING, logger="tracker.client"):
                for seq in range(3):
                    pub.put(_good(seq))
                    for bad in BAD_PAYLOADS:
                        pub.put(bad)
                pub.put(_good(3))
                got = []
                for pose in stream:  # the user's loop: it must never see an exception
                    got.append(pose)
                    if pose.seq == 3:
                        break
            assert [p.seq for p in got] == [0, 1, 2, 3]
            assert all(p.ok and np.all(np.isfinite(p.T_cam_tool)) for p in got)
            assert stream.invalid == 3 * len(BAD_PAYLOADS)
            warnings = [r.getMessage() for r in caplog.records if r.name == "tracker.client"]
            assert len(warnings) == 1 and "PoseStream.invalid" in warnings[0], warnings
            stream.close()
    finally:
        pub.undeclare()
        tx.close()


def test_a_stream_of_only_garbage_is_unavailable_at_the_timeout_and_says_so():
    port = free_port()
    tx, pub = _garbage_publisher(port)
    stop = threading.Event()

    def flood():
        while not stop.wait(0.01):
            pub.put(_edited(T_cam_tool=NAN4))

    th = threading.Thread(target=flood)
    th.start()
    try:
        with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            stream = c.poses(CAM, timeout=1.0)  # newest mode: each garbage replaces the last
            t0 = time.monotonic()
            with pytest.raises(TrackerUnavailable, match="invalid messages skipped"):
                next(stream)
            assert time.monotonic() - t0 < 2.0  # garbage does not reset the timeout
            assert stream.invalid > 10
    finally:
        stop.set()
        th.join(timeout=5)
        pub.undeclare()
        tx.close()


def test_latest_skips_bad_replies_and_never_raises_for_them():
    port = free_port()
    tx = zenoh.open(session_config("peer", [f"tcp/127.0.0.1:{port}"], []))
    reply = {"payload": b""}
    key = f"tracker/{CAM}/pose/latest"
    q = tx.declare_queryable(key, lambda query: query.reply(key, reply["payload"]))
    calib_key = f"tracker/{CAM}/calibration"
    qc = tx.declare_queryable(calib_key, lambda query: query.reply(calib_key, reply["payload"]))
    try:
        with TrackerClient(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            for n, bad in enumerate(BAD_PAYLOADS[:-1], start=1):  # a reply has no size cap
                reply["payload"] = bad
                assert c.latest(CAM, timeout=5.0) is None  # answered, nothing valid
                assert c.invalid == n
            reply["payload"] = b"[1, 2]"
            with pytest.raises(TrackerUnavailable, match="no valid calibration"):
                c.calibration(CAM, timeout=5.0)
            reply["payload"] = _good(7)
            assert c.latest(CAM, timeout=5.0).seq == 7
    finally:
        q.undeclare()
        qc.undeclare()
        tx.close()

"""The serial sink on a real pseudo-terminal, through real pyserial: poses arrive as
frames that decode back to them; a stalled or vanished device never slows publish_pose."""

from __future__ import annotations

import os
import time

import numpy as np
from helpers import wait_until
from serial_helpers import KINDS, message, pty_pair

from drivers.serial_sink import SerialSink
from tracker.serial_frame import FRAME_BYTES, StreamDecoder


def _poses_until(pty, dec, n, timeout=3.0):
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += dec.feed(pty.read(0.05))
    return got


def test_poses_written_to_the_port_decode_back_to_the_same_poses():
    with pty_pair() as pty:
        sink = SerialSink(pty.name, 115200)
        try:
            assert wait_until(lambda: sink.health().connected)
            msgs = [message(s, b, seq=i) for i, (s, b) in enumerate(KINDS * 2)]
            dec, got = StreamDecoder(), []
            for m in msgs:  # one at a time: none is replaced by the next
                sink.publish_pose(m, b"")
                got += _poses_until(pty, dec, 1)
        finally:
            sink.close()
    assert [p.seq for p in got] == [m["seq"] for m in msgs]
    for p, m in zip(got, msgs, strict=True):
        assert p.status == m["status"] and p.frame == m["frame"] and p.run_id == m["run_id"]
        if m["position"] is not None:
            assert np.allclose(p.position, m["position"], atol=1e-6, rtol=0)
            assert np.allclose(p.quaternion_xyzw, m["quaternion_xyzw"], atol=1e-7, rtol=0)
    h = sink.health()
    assert h.published == len(msgs) and h.dropped == 0 and h.bytes_written == 96 * len(msgs)
    assert dec.counts.skipped_bytes == 0 and not h.connected  # closed


def test_bytes_corrupted_on_the_line_are_refused_and_the_rest_decoded():
    with pty_pair() as pty:
        sink = SerialSink(pty.name, 115200)
        try:
            assert wait_until(lambda: sink.health().connected)
            raw = b""
            for i in range(12):
                sink.publish_pose(message(*KINDS[i % len(KINDS)], seq=i), b"")
                assert wait_until(lambda n=i: sink.health().published > n)
                raw += pty.read(0.05)
        finally:
            sink.close()
    assert len(raw) == 12 * FRAME_BYTES
    line = bytearray(raw)
    rng = np.random.default_rng(1)
    hit = {1, 4, 5, 9}  # frames a burst of noise lands in
    for i in hit:
        at = i * FRAME_BYTES + int(rng.integers(0, FRAME_BYTES))
        line[at] ^= 0xFF
    dec = StreamDecoder()
    got = dec.feed(bytes(line))
    assert [p.seq for p in got] == [i for i in range(12) if i not in hit]
    assert dec.counts.bad_crc + dec.counts.bad_header >= len(hit)


def test_a_stalled_reader_never_stalls_publish_and_drops_are_counted():
    with pty_pair() as pty:
        sink = SerialSink(pty.name, 115200)
        try:
            assert wait_until(lambda: sink.health().connected)
            filled = pty.fill()  # nobody reads the master: the kernel buffer is full
            assert filled > 0
            took = []
            for i in range(300):
                t0 = time.perf_counter_ns()
                sink.publish_pose(message(*KINDS[i % len(KINDS)], seq=i), b"")
                took.append(time.perf_counter_ns() - t0)
                time.sleep(0.001)
            h = sink.health()
            assert h.published == 0 and h.dropped >= 250 and h.connected
            # publish_pose never waited for the device: a write waits up to 50 ms, so 300
            # calls that waited would take 15 s (loose bounds: the VM is shared)
            assert sum(took) < 1.5e9 and np.median(took) < 5e6
            # the reader wakes up: the stream resumes with a newer pose, frame-aligned
            dec = StreamDecoder()
            dec.feed(pty.read(0.3))  # the filler and whatever was stuck
            sink.publish_pose(message(*KINDS[0], seq=1000), b"")
            got = _poses_until(pty, dec, 1)
            t0 = time.monotonic()
        finally:
            sink.close()
        assert time.monotonic() - t0 < 0.5  # close() joins promptly
    assert got and got[-1].seq == 1000


def test_the_rate_limit_writes_at_most_rate_hz_and_the_newest_wins():
    with pty_pair() as pty:
        sink = SerialSink(pty.name, 115200, rate_hz=40.0)
        try:
            assert wait_until(lambda: sink.health().connected)
            dec, got = StreamDecoder(), []
            t0 = time.monotonic()
            for i in range(600):
                sink.publish_pose(message(*KINDS[0], seq=i), b"")
                time.sleep(0.002)
                if i % 20 == 0:
                    got += dec.feed(pty.read(0.0))
            seconds = time.monotonic() - t0
            time.sleep(0.1)
            got += dec.feed(pty.read(0.1))
        finally:
            sink.close()
    h = sink.health()
    assert len(got) == h.published <= 40.0 * seconds + 2
    assert h.published >= 0.5 * 40.0 * seconds  # it does write, near the rate
    assert h.rate_limited >= 600 - h.published - h.dropped - 2
    seqs = [p.seq for p in got]
    assert seqs == sorted(seqs) and seqs[-1] == 599  # the last pose, the newest, is written
    gaps = np.diff([p.t_capture_ns for p in got])
    assert gaps.min() > 0


def test_a_port_that_vanishes_is_reopened_and_an_absent_one_waited_for(tmp_path):
    link = tmp_path / "ttyTRACKER"  # as /dev/serial/by-id links are: re-pointed on re-plug
    sink = SerialSink(str(link), 115200)
    try:
        assert wait_until(lambda: sink.health().last_error is not None)
        t0 = time.perf_counter()
        for i in range(50):
            sink.publish_pose(message(*KINDS[0], seq=i), b"")
            time.sleep(0.002)
        assert time.perf_counter() - t0 < 0.5 and not sink.health().connected
        assert sink.health().dropped >= 40
        with pty_pair() as first:
            os.symlink(first.name, link)
            assert wait_until(lambda: sink.health().connected, timeout=4.0)
            sink.publish_pose(message(*KINDS[0], seq=100), b"")
            assert [p.seq for p in _poses_until(first, StreamDecoder(), 1)] == [100]
            os.unlink(link)
        # the device is gone (the master closed): the next write fails, the port closes
        for i in range(20):
            sink.publish_pose(message(*KINDS[0], seq=200 + i), b"")
            time.sleep(0.01)
        assert wait_until(lambda: not sink.health().connected, timeout=2.0)
        assert sink.health().errors == 1 and sink.health().last_error  # the write, then reopens
        with pty_pair() as second:
            os.symlink(second.name, link)
            assert wait_until(lambda: sink.health().connected, timeout=4.0)
            sink.publish_pose(message(*KINDS[0], seq=300), b"")
            assert [p.seq for p in _poses_until(second, StreamDecoder(), 1)] == [300]
            h = sink.health()
            assert h.reconnects >= 2
    finally:
        sink.close()


def test_status_names_the_port_and_the_counters():
    with pty_pair() as pty:
        sink = SerialSink(pty.name)
        try:
            assert wait_until(lambda: sink.health().connected)
            s = sink.status()
        finally:
            sink.close()
    assert s["port"] == pty.name and s["connected"] is True and s["written"] == 0
    assert set(s) >= {"dropped", "rate_limited", "partial", "reconnects", "last_error"}

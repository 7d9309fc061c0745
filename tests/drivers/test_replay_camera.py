import itertools
import time

import numpy as np
import pytest

from drivers.protocols import Camera, EndOfStream
from drivers.recording import Recording
from drivers.replay_camera import ReplayCamera


def _drain(cam, latest=False, timeout=1.0):
    out = []
    while True:
        try:
            f = cam.read_latest(timeout) if latest else cam.read_next(timeout)
        except EndOfStream:
            return out
        if f is not None:
            out.append((f, time.monotonic_ns()))


def test_is_a_camera(small_recording):
    assert isinstance(ReplayCamera(small_recording), Camera)


def test_frames_in_order_with_timestamps_and_robot_poses(small_recording):
    rec = Recording(small_recording)
    cam = ReplayCamera(small_recording, speed=0)
    cam.open()
    got = [f for f, _ in _drain(cam)]
    assert [f.seq for f in got] == [r.seq for r in rec.frames]
    assert [f.t_source_ns for f in got] == [r.t_ns for r in rec.frames]
    assert all(
        np.array_equal(f.T_base_tcp, r.T_base_tcp) for f, r in zip(got, rec.frames, strict=True)
    )
    assert all(f.T_cam_tool_true is not None for f in got)
    assert np.array_equal(got[3].image, rec.image(3))
    assert all(b.t_ns > a.t_ns for a, b in itertools.pairwise(got))
    assert cam.health().delivered == len(rec)


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_pacing_follows_the_recorded_schedule(small_recording, speed):
    cam = ReplayCamera(small_recording, speed=speed, preload=True)
    cam.open()
    got = _drain(cam)
    src = np.array([f.t_source_ns for f, _ in got])
    t = np.array([f.t_ns for f, _ in got])
    back = np.array([r for _, r in got])
    expected = (src - src[0]) / speed
    # Frame stamps follow the schedule, and each read returns when its frame is due.
    assert np.max(np.abs((t - t[0]) - expected)) < 1e6
    late = back - t
    # Loose: a shared 2-core VM may preempt any single wake-up.
    assert np.median(late) < 1e6 and np.percentile(late, 80) < 2e6


def test_read_latest_skips_to_the_newest(small_recording):
    cam = ReplayCamera(small_recording, speed=1.0, preload=True)
    cam.open()
    first = cam.read_next(1.0)
    time.sleep(0.1)  # six frames at 60 fps go by
    f = cam.read_latest(1.0)
    assert f.seq - first.seq >= 5
    assert cam.health().skipped == f.seq - first.seq - 1


def test_loop_keeps_seq_increasing(small_recording):
    cam = ReplayCamera(small_recording, speed=0, loop=True)
    cam.open()
    seqs = [cam.read_next(1.0).seq for _ in range(75)]
    assert seqs == sorted(seqs) and len(set(seqs)) == 75


def test_timeout_returns_none(small_recording):
    cam = ReplayCamera(small_recording, speed=0.01)  # 100× slower: next frame 1.7 s away
    cam.open()
    cam.read_next(1.0)
    t0 = time.monotonic()
    assert cam.read_next(0.05) is None
    assert 0.04 < time.monotonic() - t0 < 0.2


@pytest.mark.parametrize("preload", [False, True])
def test_a_corrupt_frame_is_dropped_not_fatal(small_recording, tmp_path, preload):
    import shutil

    rec_dir = tmp_path / "rec"
    shutil.copytree(small_recording, rec_dir)
    (rec_dir / "frames" / "000007.png").write_bytes(b"not a png")
    cam = ReplayCamera(rec_dir, speed=0, preload=preload)
    cam.open()
    seqs = [f.seq for f, _ in _drain(cam)]
    assert 7 not in seqs and len(seqs) == 29
    h = cam.health()
    assert h.dropped == 1 and "seq 7" in h.last_error


def test_read_latest_far_behind_a_looped_replay_jumps_to_the_newest(small_recording):
    # 100× speed: 0.5 s of wall time is 50 s of a 0.5 s recording, ≈ 100 loops behind.
    cam = ReplayCamera(small_recording, speed=100.0, loop=True, preload=True)
    cam.open()
    first = cam.read_next(1.0)
    time.sleep(0.5)
    t0 = time.monotonic()
    f = cam.read_latest(1.0)
    assert time.monotonic() - t0 < 0.1
    # 30 frames per loop, one loop = 0.5 s recorded = 5 ms here
    assert f.seq - first.seq > 30 * 80
    assert cam.health().skipped == f.seq - first.seq - 1


def test_read_latest_past_the_end_gives_the_last_frame_then_the_end(small_recording):
    cam = ReplayCamera(small_recording, speed=1.0, loop=False, preload=True)
    cam.open()
    time.sleep(0.7)  # the 30 frames (0.5 s) are all due
    f = cam.read_latest(1.0)
    assert f.seq == 29 and cam.health().skipped == 29
    with pytest.raises(EndOfStream):
        cam.read_latest(0.1)


def _first_frames(tmp_path, recording, n: int):
    import shutil

    rec = tmp_path / f"rec{n}"
    shutil.copytree(recording, rec)
    lines = (rec / "frames.jsonl").read_text().splitlines()[:n]
    (rec / "frames.jsonl").write_text("\n".join(lines) + "\n")
    return rec


@pytest.mark.parametrize("n", [1, 2])
@pytest.mark.parametrize("speed", [1.0, 0.5])
def test_a_looped_one_or_two_frame_recording_follows_its_schedule_and_speed(
    small_recording, tmp_path, n, speed
):
    cam = ReplayCamera(_first_frames(tmp_path, small_recording, n), speed=speed, loop=True,
                       preload=True)  # fmt: skip
    cam.open()
    got = [(cam.read_latest(1.0), time.monotonic_ns()) for _ in range(12)]
    # small_recording is 60 fps; one frame has no interval: LOOP_INTERVAL_S, 30 fps.
    interval_s = 1 / 30 if n == 1 else 1 / 60
    t = np.array([f.t_ns for f, _ in got])
    # One frame per interval / speed, none jumped over, each delivered when due.
    assert np.allclose(np.diff(t) / 1e9, interval_s / speed, atol=1e-6)
    assert [f.seq for f, _ in got] == list(range(12))
    assert cam.health().skipped == 0
    late = np.array([r - f.t_ns for f, r in got])
    assert np.median(late) < 2e6


def test_only_a_replay_at_speed_0_is_unpaced(small_recording):
    assert ReplayCamera(small_recording, speed=1.0).paced
    assert not ReplayCamera(small_recording, speed=0).paced


def test_aligned_replays_opened_apart_deliver_each_frame_at_the_same_instant(small_recording):
    # Two daemons replaying the recordings of one stereo capture, opened at any time:
    # frame i comes at one instant in both (each starts on a multiple of the loop period).
    a = ReplayCamera(small_recording, speed=4.0, loop=True, align=True)
    b = ReplayCamera(small_recording, speed=4.0, loop=True, align=True)
    a.open()
    time.sleep(0.013)
    b.open()
    n, period = len(a.recording), int(a._period_ns / 4.0)
    assert a._t0 % period == 0 and b._t0 % period == 0
    loops = (b._t0 - a._t0) // period  # b is this many of a's loops behind
    for k in range(3):
        f = b.read_next(2.0)
        assert f.seq % n == k
        assert abs(f.t_ns - a._schedule_ns(loops * n + k)) <= 2  # a's frame k, that loop
    c = ReplayCamera(small_recording, speed=4.0, loop=True)  # not aligned: starts now
    before = time.monotonic_ns()
    c.open()
    assert before <= c._t0 <= time.monotonic_ns()

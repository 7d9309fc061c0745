"""The watchdog's states on a clock the test moves (the daemon's use: test_service_alive)."""

import pytest

from tracker.app.watchdog import FIRST_POSE_S, FLOWING, STALLED, STARTING, Watchdog


class Clock:
    def __init__(self) -> None:
        self.t = 1_000_000_000

    def __call__(self) -> int:
        return self.t

    def advance(self, s: float) -> None:
        self.t += int(s * 1e9)


@pytest.fixture
def dog():
    clock, changes = Clock(), []
    w = Watchdog(0.3, lambda state, s: changes.append((state, round(s, 3))), clock=clock)
    return w, clock, changes


def test_flowing_at_the_first_beat_stalled_after_the_bound_and_back_at_the_next(dog):
    w, clock, changes = dog
    assert w.state == STARTING
    clock.advance(0.05)
    w.beat()
    w.check()
    assert w.state == FLOWING and changes == [(FLOWING, 0.05)]
    for _ in range(20):  # 50 fps
        clock.advance(0.02)
        w.beat()
        w.check()
    assert len(changes) == 1
    clock.advance(0.3)
    w.check()
    assert w.state == FLOWING  # exactly the bound: not yet
    clock.advance(0.01)
    w.check()
    assert w.state == STALLED and changes[-1] == (STALLED, 0.31) and w.stalls == 1
    clock.advance(0.5)
    w.check()
    assert len(changes) == 2  # one report per stall
    w.beat()
    w.check()
    assert w.state == FLOWING and changes[-1] == (FLOWING, 0.81)


def test_no_pose_ever_is_a_stall_too_after_the_first_pose_s_grace(dog):
    w, clock, changes = dog
    clock.advance(FIRST_POSE_S)
    w.check()
    assert w.state == STARTING  # a slow first frame is no stall
    clock.advance(0.01)
    w.check()
    assert w.state == STALLED and changes == [(STALLED, FIRST_POSE_S + 0.01)]
    assert w.stalls == 0  # it never flowed


def test_a_slow_source_stretches_the_bound_to_four_frame_intervals(dog):
    w, clock, _ = dog
    for _ in range(10):  # 5 fps
        clock.advance(0.2)
        w.beat()
        w.check()
    assert w.bound_s() == pytest.approx(0.8)
    clock.advance(0.5)  # more than stall_s, less than four intervals
    w.check()
    assert w.state == FLOWING
    clock.advance(0.31)
    w.check()
    assert w.state == STALLED


def test_the_thread_reports_a_stall_and_stops(dog):
    import threading

    seen = threading.Event()
    w = Watchdog(0.05, lambda state, s: seen.set() if state == STALLED else None, poll_s=0.01)
    w.start()
    try:
        w.beat()
        assert seen.wait(5.0)
    finally:
        w.stop()
    assert not w._thread.is_alive()

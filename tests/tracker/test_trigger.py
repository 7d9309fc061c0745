"""Which frame a trigger pulse belongs to, and the edges of a polled line (pure)."""

from __future__ import annotations

from tracker.trigger import EdgeDetector, PulseLog, quality_fields

MS = 1_000_000


def test_a_frame_takes_the_newest_pulse_before_it_within_the_window_once():
    log = PulseLog()
    for t in (100, 133, 166, 200):  # ms: a 30 Hz trigger
        log.add(t * MS)
    w = 20 * MS
    assert log.match(105 * MS, w).seq == 0  # 5 ms after pulse 0
    assert log.match(110 * MS, w) is None  # pulse 0 is taken: one exposure, one frame
    assert log.match(160 * MS, w) is None  # pulse 1 is 27 ms back: beyond the window
    assert log.match(170 * MS, w).seq == 2  # pulse 1 skipped (its frame was dropped)
    assert log.match(200 * MS, w).seq == 3  # at the capture instant itself
    assert log.match(199 * MS, w) is None  # the pulse after a capture is never its own
    assert log.attached == 3 and log.count == 4


def test_pulses_after_the_capture_are_passed_over_for_an_earlier_one():
    log = PulseLog()
    log.add(100 * MS)
    log.add(104 * MS)  # arrived before the frame at 103 ms was processed
    assert log.match(103 * MS, 10 * MS).seq == 0
    assert log.match(108 * MS, 10 * MS).seq == 1


def test_the_log_keeps_only_the_newest_pulses():
    log = PulseLog(keep=4)
    for i in range(10):
        log.add(i * MS)
    assert log.match(9 * MS, 100 * MS).seq == 9 and log.count == 10


def test_rising_edges_are_timed_between_the_two_samples_around_them():
    e = EdgeDetector()
    levels = [True, True, False, False, True, True, False, True]  # the first only sets it
    edges = [e.sample(t * 500_000, lv) for t, lv in enumerate(levels)]
    assert edges == [None, None, None, None, 1_750_000, None, None, 3_250_000]


def test_the_quality_fields_are_both_null_without_a_pulse():
    log = PulseLog()
    p = log.add(5)
    assert quality_fields(p) == {"trigger_seq": 0, "trigger_t_ns": 5}
    assert quality_fields(None) == {"trigger_seq": None, "trigger_t_ns": None}

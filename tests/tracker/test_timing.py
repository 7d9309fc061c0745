"""Putting the robot's reports on the camera's clock and reading them at capture time."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker.timing import (
    MAX_DEVICE_LEAD_NS,
    TIME_DEVICE,
    TIME_MID_EXPOSURE,
    TIME_READ,
    ClockMap,
    FrameIntervals,
    PoseHistory,
    capture_time,
)
from tracker.transforms import R_from_rotvec, make_T, pose_error


def _moving(t_s, v=(0.25, 0.0, 0.0), w=(0.0, 0.0, 0.5)):
    """A TCP moving at constant twist: position v·t (m), rotation w·t (rad)."""
    return make_T(R_from_rotvec(np.array(w) * t_s), np.array(v) * t_s)


def test_interpolated_at_capture_time_beats_the_latest_report():
    h = PoseHistory()
    for k in range(100):  # 500 Hz reports
        h.add(k * 2_000_000, _moving(k * 0.002))
    t_capture = 190_000_000 + 1_000_000  # between two reports, 10 ms before the newest
    got = h.at(t_capture)
    dt, dr = pose_error(got.T, _moving(t_capture / 1e9))
    assert got.reason is None and dt < 1e-6 and dr < 1e-6
    assert got.age_ns == t_capture - 198_000_000
    latest_error = pose_error(h._T[-1], _moving(t_capture / 1e9))[0]
    assert latest_error == pytest.approx(0.25 * 0.007, rel=1e-6)  # 1.75 mm


def test_lookups_outside_what_is_known_are_refused_with_a_reason():
    h = PoseHistory(max_gap_ns=10_000_000, max_extrapolation_ns=3_000_000, max_age_ns=50_000_000)
    assert h.at(0).reason == "empty"
    h.add(100_000_000, _moving(0.1))
    h.add(102_000_000, _moving(0.102))
    h.add(130_000_000, _moving(0.13))  # a 28 ms hole in the reports
    assert h.at(99_000_000).reason == "past"
    assert h.at(115_000_000).reason == "gap"
    assert h.at(101_000_000).reason is None
    assert h.at(131_000_000).reason == "gap"  # nor extrapolated from across the hole
    h.add(131_000_000, _moving(0.131))
    got = h.at(133_000_000)  # a little extrapolation is fine
    assert got.reason is None and pose_error(got.T, _moving(0.133))[0] < 1e-9
    assert h.at(135_000_000).reason == "future"
    assert h.at(182_000_000).reason == "stale"


def test_repeated_or_out_of_order_reports_are_ignored():
    h = PoseHistory()
    h.add(10, _moving(0.0))
    h.add(10, _moving(1.0))
    h.add(5, _moving(2.0))
    assert len(h) == 1 and np.allclose(h.at(10).T, _moving(0.0))


@given(
    delays=st.lists(st.integers(0, 3_000_000), min_size=5, max_size=200),
    offset=st.integers(-(10**12), 10**12),
)
def test_clock_map_takes_the_least_delayed_report(delays, offset):
    c = ClockMap(window=1000)
    for k, d in enumerate(delays):
        device_s = 12.5 + k * 0.002
        c.observe(device_s, round(device_s * 1e9) + offset + d)
    # The estimate is off by exactly the smallest transport delay seen.
    assert c.to_host_ns(20.0) == round(20.0 * 1e9) + offset + min(delays)


def test_clock_map_window_forgets_old_reports():
    c = ClockMap(window=3)
    for k, d in enumerate([0, 9, 9, 9]):  # the one fast report falls out of the window
        c.observe(k * 1.0, round(k * 1e9) + d)
    assert c.to_host_ns(0.0) == 9
    with pytest.raises(ValueError):
        c.observe(float("nan"), 0)


def test_a_frame_is_timed_by_its_exposure_when_the_device_stamp_is_believable():
    read = 10_000_000_000
    start = read - 8_000_000  # the exposure began 8 ms before the host had the frame
    assert capture_time(read, start, 2_000_000) == (start + 1_000_000, TIME_MID_EXPOSURE)
    assert capture_time(read, start) == (start, TIME_DEVICE)  # exposure unknown: its start
    # No stamp, one after the read, one far older than any frame in flight: the read time.
    assert capture_time(read, None, 2_000_000) == (read, TIME_READ)
    assert capture_time(read, read + 1, 2_000_000) == (read, TIME_READ)
    assert capture_time(read, read - MAX_DEVICE_LEAD_NS - 1) == (read, TIME_READ)
    # An exposure that would put the middle after the read is not this frame's.
    assert capture_time(read, read - 1_000, 4_000_000) == (read - 1_000, TIME_DEVICE)


def test_frame_intervals_give_the_real_rate_and_count_the_frames_a_gap_lost():
    fi = FrameIntervals(window=50, min_intervals=10)
    rng = np.random.default_rng(1)
    t, lost = 5_000_000_000, []
    period = 16_683_350  # 59.94 fps
    for k in range(60):
        # frames 30–32 never arrive (a 4-period gap); the rest ±0.2 ms of jitter
        t += period * (4 if k == 30 else 1) + int(rng.normal(0, 200_000))
        lost.append(fi.add(t))
    assert sum(lost) == 3 and lost[30] == 3
    assert abs(fi.median_ns - period) < 300_000
    assert 0 < fi.jitter_ns() < 2_000_000
    # A stamp that goes back (the source restarted) starts over, counting nothing.
    assert fi.add(t - 1) == 0 and fi.median_ns is None and fi.jitter_ns() is None


def test_frame_intervals_follow_a_camera_that_halves_its_rate_for_good():
    fi = FrameIntervals()
    t, lost = 0, []
    for k in range(300):  # 30 fps, then 15 fps (auto exposure in dim light)
        t += 33_333_333 if k < 50 else 66_666_667
        lost.append(fi.add(t))
    # Counted as lost while the window still holds the old rate, then not at all.
    assert sum(lost[50:]) <= 30 and sum(lost[120:]) == 0
    assert abs(fi.median_ns - 66_666_667) < 1000


def test_frame_intervals_count_no_gap_before_they_know_the_rate():
    fi = FrameIntervals(window=20, min_intervals=5)
    assert [fi.add(t) for t in (0, 10, 100, 110, 120, 130, 140)] == [0] * 7
    assert fi.median_ns == 10 and fi.add(180) == 3

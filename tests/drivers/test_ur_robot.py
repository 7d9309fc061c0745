"""The UR driver's read side: reports refused or kept, the link state, a robot that is
not there (the real ur-rtde, in the driver's child process, against a closed port)."""

import math
import time

import numpy as np
import pytest

from drivers.protocols import RobotLink, RobotMode, SafetyMode
from drivers.ur_robot import URRobot, state_from_report
from tracker.transforms import T_from_rotvec, pose_error

POSE = [0.4, -0.1, 0.3, 0.0, math.pi, 0.0]


def _report(host_ns, ts, pose=POSE, robot_mode=7, safety_mode=1, runtime_state=2):
    pose = list(pose) if isinstance(pose, list) else pose
    return (host_ns, ts, pose, [0.0] * 6, [0.0] * 6, robot_mode, safety_mode, runtime_state)


def test_is_a_robot_link():
    assert isinstance(URRobot("127.0.0.1"), RobotLink)


def test_a_report_becomes_a_state_with_its_pose_and_modes():
    s = state_from_report(_report(5, 1.25), t_ns=7)
    assert s.t_ns == 7 and s.t_controller_s == 1.25
    assert np.allclose(s.T_base_tcp, T_from_rotvec(POSE[3:], POSE[:3]))
    assert s.robot_mode is RobotMode.RUNNING and s.safety_mode is SafetyMode.NORMAL
    assert s.can_move
    stopped = state_from_report(_report(5, 1.25, safety_mode=3), t_ns=7)
    assert stopped.safety_mode is SafetyMode.PROTECTIVE_STOP and not stopped.can_move


@pytest.mark.parametrize(
    "bad",
    [
        {"pose": [0.4, float("nan"), 0.3, 0.0, 0.0, 0.0]},
        {"pose": [0.4, 0.0, float("inf"), 0.0, 0.0, 0.0]},
        {"pose": [0.4, 0.0, 0.3]},
        {"robot_mode": 42},
        {"safety_mode": 0},
        {"robot_mode": 7.5},
        {"pose": [1500.0, 0.0, 300.0, 0.0, 0.0, 0.0]},  # millimetres: beyond 1 km
        {"pose": [0.4, 0.0, 0.3, 1e300, 1e300, 0.0]},  # no rotation comes of it
        {"pose": [0.4, 0.0, 0.3, 0.0, 10**400, 0.0]},
        {"pose": None},
        {"pose": ["0.4", 0.0, 0.3, 0.0, 0.0, 0.0]},
        {"pose": [True] * 6},
        {"ts": float("nan")},
        {"ts": -1.0},
        {"ts": 1e300},
        {"ts": None},
    ],
)
def test_a_bad_report_is_refused(bad):
    bad = dict(bad)
    ts = bad.pop("ts", 1.25)
    with pytest.raises(ValueError, match="robot report"):
        state_from_report(_report(5, ts, **bad), t_ns=7)


def test_a_malformed_report_is_refused_not_raised():
    for report in (None, (), (1, 2, 3), "report", (5, 1.25, POSE, [0.0] * 6)):
        with pytest.raises(ValueError, match="robot report"):
            state_from_report(report, t_ns=7)


def test_bad_reports_are_counted_never_a_prior_and_logged_once_per_burst(caplog):
    r = URRobot("127.0.0.1", frequency_hz=500.0)
    r._on_link(True, None)
    t0 = time.monotonic_ns()
    r._on_state(_report(t0, 100.0))
    with caplog.at_level("WARNING", logger="drivers.ur_robot"):
        for k in range(1, 501):  # a second of NaN poses at 500 Hz
            r._on_state(_report(t0 + k * 2_000_000, 100.0 + 0.002 * k, [float("nan")] * 6))
    h = r.health()
    assert (h.refused, h.states) == (500, 1)
    refused = [rec for rec in caplog.records if rec.getMessage() == "robot report refused"]
    assert len(refused) == 1  # one line for the burst, not 500
    assert refused[0].fields["refused_since_last"] == 1
    assert r.pose_at(t0 + 500 * 2_000_000).T is None  # the last good one is long stale


def test_reports_are_kept_on_the_host_clock_and_interpolated():
    r = URRobot("127.0.0.1", frequency_hz=500.0)
    r._on_link(True, None)
    t0 = time.monotonic_ns()
    for k in range(20):  # 0.25 m/s along x, arriving 1 ms after the controller's stamp
        pose = [0.4 + 0.25 * 0.002 * k, -0.1, 0.3, 0.0, math.pi, 0.0]
        r._on_state(_report(t0 + k * 2_000_000 + 1_000_000, 100.0 + 0.002 * k, pose))
    # The clock map puts report k at t0 + k·2 ms + 1 ms (the least delay seen).
    got = r.pose_at(t0 + 1_000_000 + 5 * 2_000_000 + 1_000_000)  # halfway between 5 and 6
    want = T_from_rotvec(POSE[3:], [0.4 + 0.25 * 0.011, -0.1, 0.3])
    assert got.reason is None and pose_error(got.T, want)[0] < 1e-9
    r._on_state(_report(t0, 100.1, [float("nan")] * 6))
    assert "NaN or infinity" in r.health().last_error and r.health().states == 20
    r._on_link(False, "connection lost")
    assert r.pose_at(t0).reason == "disconnected"


def test_a_robot_that_is_not_there_is_reported_and_never_a_prior():
    r = URRobot("127.0.0.9", frequency_hz=125.0)  # nothing listens on this address
    r.connect()
    try:
        deadline = time.monotonic() + 15.0
        while r.health().last_error is None and time.monotonic() < deadline:
            time.sleep(0.05)
        h = r.health()
        assert not h.connected and "127.0.0.9" in h.last_error
        assert r.pose_at(time.monotonic_ns()).T is None
        assert r.read_state(0.05) is None
    finally:
        r.close()

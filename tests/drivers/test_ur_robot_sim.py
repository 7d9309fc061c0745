"""URRobot (the tracker's UR driver, real ur-rtde in its child process) against the
controller simulator in another process: pose and modes, faults seen within 100 ms of
the driver's next read, and the prior taken at a frame's capture time."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import rtde_control
from helpers import CB3, ESERIES, start_ursim
from helpers import wait_until as _wait

from drivers.protocols import SafetyMode
from drivers.ur_robot import URRobot
from tracker.transforms import T_from_rotvec, pose_error


@pytest.fixture
def linked(request, tmp_path):
    """(simulator, connected URRobot) for the version in the test's parameter."""
    version = getattr(request, "param", ESERIES)
    sim = start_ursim(version, tmp_path, request)
    robot = URRobot(sim.host, frequency_hz=125.0 if version == CB3 else 500.0)
    request.addfinalizer(robot.close)
    robot.connect()
    assert _wait(lambda: robot.latest() is not None, 15.0), robot.health()
    time.sleep(0.1)  # some history to interpolate in
    return sim, robot


@pytest.mark.timeout(40, method="thread")
@pytest.mark.parametrize("linked", [CB3, ESERIES], indirect=True)
def test_the_driver_reads_the_simulated_pose_and_modes(linked):
    sim, robot = linked
    state = robot.read_state(1.0)
    true = T_from_rotvec(sim.true_pose()[3:], sim.true_pose()[:3])
    assert np.allclose(state.T_base_tcp, true, atol=1e-9)  # standing still, no offset
    assert state.robot_mode == 7 and state.safety_mode is SafetyMode.NORMAL
    h = robot.health()
    assert h.connected and h.states > 0 and h.state_age_s < 0.1
    got = robot.pose_at(time.monotonic_ns() - 20_000_000)
    assert got.reason is None and np.allclose(got.T, true, atol=1e-9)


@pytest.mark.timeout(40, method="thread")
@pytest.mark.parametrize("linked", [CB3, ESERIES], indirect=True)
def test_a_protective_stop_is_seen_within_100_ms_of_the_next_read(linked):
    sim, robot = linked
    t0 = time.monotonic()
    assert sim.cmd("sim protective_stop").lower().startswith(("ok", "protective"))
    assert _wait(lambda: robot.latest().safety_mode == SafetyMode.PROTECTIVE_STOP, 1.0, 0.002)
    print(f"protective stop seen after {(time.monotonic() - t0) * 1e3:.0f} ms")
    assert time.monotonic() - t0 < 0.1
    assert not robot.latest().can_move


@pytest.mark.timeout(40, method="thread")
@pytest.mark.parametrize("linked", [CB3, ESERIES], indirect=True)
def test_a_frozen_stream_makes_the_pose_stale_and_then_comes_back(linked):
    sim, robot = linked
    sim.cmd("sim freeze 0.6")
    t0 = time.monotonic()
    # max_age 0.1 s: after that the pose is refused, stale, never used as a prior.
    assert _wait(lambda: robot.pose_at(time.monotonic_ns()).reason == "stale", 1.0)
    assert time.monotonic() - t0 < 0.1 + 0.1
    assert _wait(lambda: robot.pose_at(time.monotonic_ns()).reason is None, 3.0)


@pytest.mark.timeout(60, method="thread")
@pytest.mark.parametrize("linked", [CB3, ESERIES], indirect=True)
def test_a_dropped_connection_is_seen_and_the_driver_reconnects(linked):
    sim, robot = linked
    t0 = time.monotonic()
    assert sim.cmd("sim drop_connection").startswith("ok")
    assert _wait(lambda: not robot.health().connected, 3.0, step=0.002)
    seen = time.monotonic() - t0
    assert robot.pose_at(time.monotonic_ns()).T is None
    assert _wait(lambda: robot.health().connected and robot.health().reconnects >= 1, 20.0)
    assert _wait(lambda: robot.pose_at(time.monotonic_ns()).reason is None, 5.0)
    # ur-rtde notices a closed socket on its next receive; the child polls isConnected.
    print(f"dropped connection seen after {seen * 1e3:.0f} ms")
    assert seen < 0.1


@pytest.mark.timeout(60, method="thread")
def test_the_prior_at_capture_time_is_where_the_robot_was_then(linked):
    """0.25 m/s, frames reaching the pipeline 10 ms after capture: the pose interpolated
    at capture time against the newest report, both against the simulator's truth."""
    sim, robot = linked
    ctl = rtde_control.RTDEControlInterface(sim.host)
    try:
        ctl.speedL([0.25, 0.0, 0.0, 0.0, 0.0, 0.0], 2.5)
        time.sleep(0.5)  # 0.1 s of ramp, then constant speed
        at_capture, latest, late = [], [], []
        for _ in range(20):
            now = time.monotonic_ns()
            t_capture = now - 10_000_000
            got = robot.pose_at(t_capture)
            newest = robot.latest().T_base_tcp
            truth = np.array(json.loads(sim.cmd(f"sim true_pose_at {t_capture}")))
            if got.reason == "future":
                # The state stream stalled past the extrapolation limit on a loaded host
                # (the refusal is right, and it is not this test's subject): counted.
                late.append(got.age_ns)
                time.sleep(0.02)
                continue
            assert got.reason is None, got
            at_capture.append(np.linalg.norm(got.T[:3, 3] - truth[:3]))
            latest.append(np.linalg.norm(newest[:3, 3] - truth[:3]))
            time.sleep(0.02)
        ctl.speedStop(2.5)
    finally:
        ctl.stopScript()
        ctl.disconnect()
    assert len(late) <= 5, late
    at_capture_mm, latest_mm = np.median(at_capture) * 1e3, np.median(latest) * 1e3
    print(f"prior at capture time {at_capture_mm:.3f} mm, latest {latest_mm:.3f} mm")
    assert at_capture_mm <= 0.5
    assert 1.5 <= latest_mm <= 3.5  # ≈ 0.25 m/s × 10 ms


@pytest.mark.timeout(40, method="thread")
def test_the_command_line_kinematic_error_is_in_what_the_driver_reads(request, tmp_path):
    sim = start_ursim(ESERIES, tmp_path, request, ("--error-mm", "5", "--error-deg", "1"))
    robot = URRobot(sim.host)
    request.addfinalizer(robot.close)
    robot.connect()
    assert _wait(lambda: robot.latest() is not None, 15.0)
    true = T_from_rotvec(sim.true_pose()[3:], sim.true_pose()[:3])
    reported = robot.latest().T_base_tcp
    dt, dr = pose_error(reported, true)
    assert dt == pytest.approx(0.005, abs=1e-9) and dr == pytest.approx(np.radians(1.0), abs=1e-9)

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.protocols import RobotMode, SafetyMode
from tracker.sim.ur_model import (
    Limits,
    Motion,
    T_from_pose,
    URModel,
    pose_from_T,
)
from tracker.transforms import R_from_rotvec, rotvec_from_R

DT = 0.002


def run(m: URModel, seconds: float, dt: float = DT) -> None:
    for _ in range(round(seconds / dt)):
        m.step(dt)


def test_mode_numbers_match_the_driver_enums():
    m = URModel()
    assert m.robot_mode == RobotMode.RUNNING
    assert m.safety_mode == SafetyMode.NORMAL
    m.protective_stop()
    assert m.safety_mode == SafetyMode.PROTECTIVE_STOP
    m.unlock()
    m.emergency_stop()
    assert m.safety_mode == SafetyMode.ROBOT_EMERGENCY_STOP
    assert m.robot_mode == RobotMode.POWER_OFF


def test_pose_vector_round_trip():
    p = np.array([0.1, -0.2, 0.3, 0.2, -1.0, 0.5])
    np.testing.assert_allclose(pose_from_T(T_from_pose(p)), p, atol=1e-12)


def test_speed_l_reaches_the_twist_in_v_over_acc_and_moves_by_the_integral():
    m = URModel()
    p0 = m.true_pose()
    v, acc = 0.2, 0.5  # ramp 0.4 s
    m.speed_l([v, 0, 0, 0, 0, 0], acc)
    run(m, 0.4 - DT)
    assert m.twist[0] < v
    run(m, DT)
    assert m.twist[0] == pytest.approx(v)
    run(m, 0.6)  # 1 s in all
    expected = v**2 / (2 * acc) + v * 0.6
    assert m.true_pose()[0] - p0[0] == pytest.approx(expected, abs=1e-6)
    np.testing.assert_allclose(m.true_pose()[1:3], p0[1:3], atol=1e-12)


def test_speed_l_rotation_integrates_about_base_axes():
    m = URModel(T_base_tcp=np.eye(4))
    m.speed_l([0, 0, 0, 0, 0, 0.5], 5.0)
    run(m, 1.1)
    # ramp 0.1 s at 5 rad/s², then 1.0 s at 0.5 rad/s
    angle = 0.5**2 / (2 * 5.0) + 0.5 * 1.0
    np.testing.assert_allclose(rotvec_from_R(m.T_base_tcp[:3, :3]), [0, 0, angle], atol=1e-6)


def test_servo_l_converges_to_the_target():
    m = URModel()
    target = m.true_pose() + np.array([0.05, -0.03, 0.02, 0.0, 0.0, 0.0])
    target[3:] = rotvec_from_R(R_from_rotvec([0.1, 0, 0]) @ R_from_rotvec(target[3:]))
    assert m.servo_l(target, 0.1, 300)
    run(m, 2.0)
    np.testing.assert_allclose(m.true_pose()[:3], target[:3], atol=1e-5)
    np.testing.assert_allclose(
        R_from_rotvec(m.true_pose()[3:]), R_from_rotvec(target[3:]), atol=1e-5
    )
    assert np.linalg.norm(m.twist) < 1e-3


def test_servo_time_constant_grows_with_lookahead_and_shrinks_with_gain():
    def moved(lookahead: float, gain: float) -> float:
        m = URModel()
        target = m.true_pose() + np.array([0.01, 0, 0, 0, 0, 0])
        m.servo_l(target, lookahead, gain)
        run(m, 0.05)
        return m.true_pose()[0] - target[0] + 0.01

    assert moved(0.2, 300) < moved(0.05, 300)
    assert moved(0.1, 100) < moved(0.1, 1000)


def test_servo_l_follows_the_reported_frame():
    m = URModel()
    m.set_offset([0.01, 0, 0, 0, 0, 0])
    target = m.reported_pose() + np.array([0, 0.02, 0, 0, 0, 0])
    m.servo_l(target, 0.1, 300)
    run(m, 2.0)
    np.testing.assert_allclose(m.reported_pose()[:3], target[:3], atol=1e-5)


def test_stop_decelerates_at_the_given_rate():
    m = URModel()
    m.speed_l([0.3, 0, 0, 0, 0, 0], 2.0)
    run(m, 0.5)
    m.stop(1.0)
    run(m, 0.15)
    assert m.twist[0] == pytest.approx(0.15, abs=1e-9)
    run(m, 0.2)
    assert not np.any(m.twist)
    assert m.motion == Motion.IDLE


def test_protective_stop_freezes_motion_and_refuses_commands_until_unlock():
    m = URModel(program_running=True)
    m.speed_l([0.2, 0, 0, 0, 0, 0], 2.0)
    run(m, 0.3)
    m.protective_stop()
    p = m.true_pose()
    assert not np.any(m.twist)
    assert not m.program_running
    assert m.safety_status_bits & (1 << 2)
    assert not m.speed_l([0.2, 0, 0, 0, 0, 0], 2.0)
    run(m, 0.2)
    np.testing.assert_array_equal(m.true_pose(), p)
    m.unlock()
    assert m.speed_l([0.2, 0, 0, 0, 0, 0], 2.0)


def test_emergency_stop_needs_power_on_and_brake_release():
    m = URModel()
    m.emergency_stop()
    assert m.safety_status_bits & (1 << 7)
    m.unlock()
    assert not m.can_move
    m.power_on()
    m.brake_release()
    assert m.can_move


def test_reported_minus_true_is_the_offset_and_drift_adds_linearly():
    m = URModel()
    off = np.array([0.002, -0.001, 0.003, 0.01, -0.02, 0.005])
    drift = np.array([1e-4, 0, 0, 0, 0, 1e-3])
    m.set_offset(off, drift)
    for t in (0.0, 1.0):
        if t:
            run(m, t)
        want = off + drift * t
        T_t, T_r = m.T_base_tcp, m.reported_T_base_tcp()
        np.testing.assert_allclose(T_r[:3, 3] - T_t[:3, 3], want[:3], atol=1e-9)
        np.testing.assert_allclose(rotvec_from_R(T_r[:3, :3] @ T_t[:3, :3].T), want[3:], atol=1e-6)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_commands_are_refused(bad):
    m = URModel()
    p = m.true_pose()
    with pytest.raises(ValueError):
        m.servo_l([bad, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError):
        m.speed_l([0, 0, 0, 0, 0, bad], 1.0)
    with pytest.raises(ValueError):
        m.speed_l([0, 0, 0, 0, 0, 0], bad)
    run(m, 0.1)
    np.testing.assert_array_equal(m.true_pose(), p)


vec = st.lists(st.floats(-5, 5, allow_nan=False), min_size=6, max_size=6)
command = st.one_of(
    st.tuples(st.just("speed"), vec, st.floats(0.01, 100)),
    st.tuples(st.just("servo"), vec, st.floats(0.03, 0.2), st.floats(100, 2000)),
    st.tuples(st.just("stop"), st.floats(0.01, 100)),
)


@given(st.lists(st.tuples(command, st.integers(1, 200)), min_size=1, max_size=8))
def test_limits_are_never_exceeded(commands):
    lim = Limits(v_max=1.0, w_max=3.0, a_max=2.5, alpha_max=7.5)
    m = URModel(limits=lim)
    eps = 1e-9
    for cmd, steps in commands:
        if cmd[0] == "speed":
            m.speed_l(cmd[1], cmd[2])
        elif cmd[0] == "servo":
            m.servo_l(m.true_pose() + np.asarray(cmd[1]) * 0.1, cmd[2], cmd[3])
        else:
            m.stop(cmd[1])
        for _ in range(steps):
            v0 = m.twist.copy()
            m.step(DT)
            assert np.linalg.norm(m.twist[:3]) <= lim.v_max + eps
            assert np.linalg.norm(m.twist[3:]) <= lim.w_max + eps
            assert np.linalg.norm(m.twist[:3] - v0[:3]) <= lim.a_max * DT + eps
            assert np.linalg.norm(m.twist[3:] - v0[3:]) <= lim.alpha_max * DT + eps
            assert np.all(np.isfinite(m.T_base_tcp))


def test_at_rest_means_still_and_no_command_that_would_move_it():
    m = URModel()
    m.start_program()
    assert m.at_rest
    m.speed_l([0.05, 0, 0, 0, 0, 0], 1.0)
    assert not m.at_rest  # commanded, not yet moving: it will
    m.step(0.01)
    m.speed_l(np.zeros(6), 2.0)  # a zero speedL: the stop the streaming driver sends
    for _ in range(100):
        m.step(0.002)
    assert not np.any(m.twist) and m.at_rest
    m.servo_l(m.reported_pose(), 0.1, 300)
    assert not m.at_rest

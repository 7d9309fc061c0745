import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker import transforms as tf

vec3 = st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3).map(np.array)
rotvec = st.lists(st.floats(-3.1, 3.1, allow_nan=False), min_size=3, max_size=3).map(np.array)


@given(rotvec, vec3)
def test_inverse_and_compose(rv, t):
    T = tf.T_from_rotvec(rv, t)
    assert np.allclose(tf.inv(T) @ T, np.eye(4), atol=1e-12)
    assert np.allclose(tf.compose(T, tf.inv(T)), np.eye(4), atol=1e-12)


@given(rotvec)
def test_rotvec_round_trip(rv):
    R = tf.R_from_rotvec(rv)
    assert tf.is_rotation(R, 1e-12)
    assert np.allclose(tf.R_from_rotvec(tf.rotvec_from_R(R)), R, atol=1e-12)
    n = np.linalg.norm(rv)
    assert tf.rotation_angle(R) == pytest.approx(abs((n + np.pi) % (2 * np.pi) - np.pi), abs=1e-9)


def test_rotvec_matches_opencv():
    import cv2

    rng = np.random.default_rng(3)
    for rv in rng.normal(size=(50, 3)):
        assert np.allclose(tf.R_from_rotvec(rv), cv2.Rodrigues(rv)[0], atol=1e-14)
    tiny = np.array([1e-12, -2e-12, 0.5e-12])
    assert np.allclose(tf.R_from_rotvec(tiny), cv2.Rodrigues(tiny)[0], atol=1e-20, rtol=0)


@given(rotvec)
def test_quaternion_round_trip(rv):
    R = tf.R_from_rotvec(rv)
    q = tf.quat_from_R(R)
    assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
    assert np.allclose(tf.R_from_quat(q), R, atol=1e-12)


def test_quaternion_convention_xyzw():
    # 90° about z: q = (0, 0, sin 45°, cos 45°)
    R = tf.R_from_rotvec([0, 0, np.pi / 2])
    assert np.allclose(tf.quat_from_R(R), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])


def test_angle_near_pi_is_accurate():
    R = tf.R_from_rotvec([np.pi - 1e-9, 0, 0])
    assert tf.rotation_angle(R) == pytest.approx(np.pi - 1e-9, abs=1e-12)
    assert np.allclose(tf.rotvec_from_R(R), [np.pi - 1e-9, 0, 0], atol=1e-8)


def test_naming_convention_chain():
    # T_base_tool = inv(T_cam_base) @ T_cam_tool maps tool points into the base frame.
    T_cam_base = tf.T_from_rotvec([0.1, -0.2, 0.3], [0.5, 0.1, 1.2])
    T_cam_tool = tf.T_from_rotvec([-0.4, 0.2, 0.1], [0.05, -0.02, 0.6])
    T_base_tool = tf.inv(T_cam_base) @ T_cam_tool
    p_tool = np.array([0.01, 0.02, 0.03])
    p_cam = tf.apply(T_cam_tool, p_tool)
    assert np.allclose(tf.apply(T_base_tool, p_tool), tf.apply(tf.inv(T_cam_base), p_cam))


def test_pose_error():
    A = tf.T_from_rotvec([0, 0, 0], [0, 0, 0])
    B = tf.T_from_rotvec([0, 0.01, 0], [0.003, 0.004, 0])
    dt, dr = tf.pose_error(A, B)
    assert dt == pytest.approx(0.005)
    assert dr == pytest.approx(0.01)


def test_batched_shapes():
    rv = np.random.default_rng(0).normal(size=(5, 7, 3))
    R = tf.R_from_rotvec(rv)
    assert R.shape == (5, 7, 3, 3)
    assert tf.quat_from_R(R).shape == (5, 7, 4)
    assert np.all(tf.is_rotation(R))


@given(rotvec)
def test_scalar_quaternion_matches_vectorised(rv):
    R = tf.R_from_rotvec(rv)
    assert np.allclose(tf.quat_xyzw(R), tf.quat_from_R(R), atol=1e-12)


def test_the_plain_float_interpolation_is_the_array_one():
    rng = np.random.default_rng(3)
    for _ in range(200):
        T0 = tf.make_T(tf.R_from_rotvec(rng.normal(size=3)), rng.normal(size=3))
        small = rng.random() < 0.5  # half of them a few mrad apart, like robot reports
        step = rng.normal(size=3) * (1e-4 if small else 1.0)
        T1 = T0 @ tf.make_T(tf.R_from_rotvec(step), rng.normal(size=3) * 0.01)
        f = float(rng.uniform(-0.5, 1.5))
        np.testing.assert_allclose(tf.interpolate_one(T0, T1, f), tf.interpolate(T0, T1, f),
                                   atol=1e-9)  # fmt: skip

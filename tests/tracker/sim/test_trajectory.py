import numpy as np
import pytest

from tracker.marks import TOOL_TRIANGLE
from tracker.sim import trajectory as tj
from tracker.sim.robot_model import Rig
from tracker.singularity import cylinder_distance
from tracker.transforms import inv, is_rotation, pose_error


def _facing(T):
    # The mark's +z points back towards the camera (it is seen from the front).
    to_cam = -(T[..., :3, 3])
    return np.einsum("...i,...i->...", T[..., :3, 2], to_cam) > 0


def test_smooth_random_stays_in_its_box_and_is_smooth():
    T = tj.smooth_random(600, 100.0, seed=3, depth=(0.4, 0.8), max_tilt=np.radians(60))
    assert T.shape == (600, 4, 4) and np.all(is_rotation(T[:, :3, :3]))
    centre = np.einsum("nij,j->ni", T[:, :3, :3], TOOL_TRIANGLE.mean(0)) + T[:, :3, 3]
    assert np.all((centre[:, 2] >= 0.4 - 1e-9) & (centre[:, 2] <= 0.8 + 1e-9))
    assert np.all(_facing(T))
    tilt = np.arccos(np.clip(-T[:, 2, 2], -1, 1))
    assert tilt.max() <= np.radians(60) + 1e-9
    step = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    assert step.max() < 0.01  # < 1 m/s at 100 fps


def test_approach_converges_to_target():
    a, b = tj.smooth_random(2, 0.5, seed=1)
    T = tj.approach(a, b, 200, 100.0, time_constant=0.2)
    assert max(pose_error(T[0], a)) < 1e-12
    assert max(pose_error(T[-1], b)) < 1e-3
    d = [pose_error(t, b)[0] for t in T]
    assert np.all(np.diff(d) <= 1e-12)


def test_fronto_parallel_pass_has_no_tilt():
    T = tj.fronto_parallel_pass(50)
    assert np.allclose(T[:, :3, 2], [0, 0, -1])
    assert T[0, 0, 3] < T[-1, 0, 3]


def test_danger_cylinder_pass_crosses_the_cylinder():
    T, s = tj.danger_cylinder_pass(101, s_range=(-0.8, 1.5))
    measured = [cylinder_distance(TOOL_TRIANGLE @ t[:3, :3].T + t[:3, 3]) for t in T]
    assert np.allclose(measured, s, atol=1e-6)
    assert min(measured) < 0 < max(measured)


@pytest.mark.parametrize("bias", [0.0, 0.002])
def test_rig_reports_tcp_with_the_configured_error(bias):
    T_base_cam = tj.facing_pose(
        np.array([[0.1, 0.2, 1.0]]), np.array([0.7]), np.array([0.2]), np.array([0.3]), np.zeros(3)
    )[0]
    T_tcp_tool = tj.facing_pose(
        np.array([[0.0, 0.0, 0.05]]), np.array([0.1]), np.array([0.0]), np.array([0.0]), np.zeros(3)
    )[0]
    rig = Rig(T_base_cam, T_tcp_tool, bias_translation=bias)
    T = tj.smooth_random(20, 30.0, seed=2)
    rep = rig.report(T)
    # Through the chain: T_cam_tool = inv(T_base_cam) @ T_base_tcp @ T_tcp_tool
    back = inv(T_base_cam) @ rep @ T_tcp_tool
    dt, dr = pose_error(back, T)
    assert np.allclose(dt, bias, atol=1e-12) and np.all(dr < 1e-12)

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.marks import TOOL_TRIANGLE as TRI
from tracker.servo.ibvs import (
    IBVSConfig,
    IBVSLaw,
    IBVSRefused,
    camera_twist,
    conditioning,
    tool_twist,
)
from tracker.servo.law import LawConfig, pose_error
from tracker.sim.ur_model import T_from_pose, URModel
from tracker.singularity import circumcircle
from tracker.transforms import R_from_rotvec, inv, make_T

DT = 0.002
T_TCP_TOOL = make_T(R_from_rotvec([0.1, 0.2, 0.0]), [0.02, -0.01, 0.12])
START_TCP = T_from_pose([0.3, -0.2, 0.4, 0.0, 3.14, 0.0])
TARGET = START_TCP @ T_TCP_TOOL


def _moved(T, dp, rv):
    out = T.copy()
    out[:3, :3] = R_from_rotvec(rv) @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + dp
    return out


def _camera(s=1.0, height=0.3, phi=0.7):
    """T_base_cam of a camera fixed in the cell, looking at the target mark from
    ``height`` above its plane at normalised cylinder distance ``s``."""
    c, rho, n = circumcircle(TRI)
    C = c + rho * (1 + s) * np.array([math.cos(phi), math.sin(phi), 0.0]) + height * n
    z = TRI.mean(axis=0) - C
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.3], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # x_cam = R x_tool + t
    return TARGET @ inv(make_T(R, -R @ C))


CAM = _camera()


def _view(T_base_tool, T_base_cam=CAM):
    """Normalised image points (3, 2) and depths (3,) of the mark at T_base_tool."""
    P = (inv(T_base_cam) @ T_base_tool)[:3, :3] @ TRI.T
    P = P.T + (inv(T_base_cam) @ T_base_tool)[:3, 3]
    return P[:, :2] / P[:, 2:], P[:, 2]


def test_the_test_camera_is_well_conditioned():
    s, cond = conditioning(
        np.column_stack([_view(TARGET)[0] * _view(TARGET)[1][:, None], _view(TARGET)[1]])
    )
    assert s == pytest.approx(1.0) and cond < 1e4


@given(st.lists(st.floats(-0.01, 0.01), min_size=6, max_size=6))
@settings(max_examples=20, deadline=None)
def test_camera_twist_makes_the_image_error_decrease_exponentially(d):
    """A camera moving with v_c in a still scene (finite differences): ṡ = −λ (s − s*)."""
    m, Z = _view(_moved(TARGET, d[:3], d[3:]))
    m_star, _ = _view(TARGET)
    v_c = camera_twist(m, Z, m_star, gain=2.0)
    P = np.column_stack([m * Z[:, None], Z])
    h = 1e-7

    def seen(k):  # the points in the camera frame after it moved for k·h
        R = R_from_rotvec(v_c[3:] * k * h)
        Q = (P - v_c[:3] * k * h) @ R  # Rᵀ (P − t), row-wise
        return Q[:, :2] / Q[:, 2:]

    s_dot = (seen(1) - seen(-1)) / (2 * h)
    assert np.allclose(s_dot, -2.0 * (m - m_star), atol=1e-6)


@given(st.lists(st.floats(-0.01, 0.01), min_size=6, max_size=6))
@settings(max_examples=20, deadline=None)
def test_the_tool_twist_moves_the_image_like_the_camera_twist_would(d):
    """The camera fixed, the tool moved by tool_twist (base frame, its origin): the
    projected points move at −λ (s − s*), finite differences through the projection."""
    T = _moved(TARGET, d[:3], d[3:])
    m, Z = _view(T)
    m_star, _ = _view(TARGET)
    law = IBVSLaw(IBVSConfig(gain=2.0), LawConfig(), DT)
    tw = law.desired_tool_twist(m, Z, m_star, CAM, T)
    p_tool_cam = (inv(CAM) @ T)[:3, 3]
    assert np.allclose(tw, tool_twist(camera_twist(m, Z, m_star, 2.0), CAM, p_tool_cam))
    h = 1e-7
    s_dot = (
        _view(_moved(T, tw[:3] * h, tw[3:] * h))[0] - _view(_moved(T, -tw[:3] * h, -tw[3:] * h))[0]
    ) / (2 * h)
    assert np.allclose(s_dot, -2.0 * (m - m_star), atol=1e-6)


def test_closed_loop_converges_on_a_pure_simulation():
    """The arm (with a 5 mm / 1° kinematic error that IBVS never sees) driven by speedL at
    500 Hz, the camera fixed; from 2 cm / 5° to < 0.1 mm / 0.05°, limits held."""
    arm = URModel(T_base_tcp=START_TCP.copy())
    arm.set_offset([0.003, 0.004, 0.0, math.radians(1.0), 0.0, 0.0])
    arm.start_program()
    axis = np.array([1.0, -1.0, 2.0]) / math.sqrt(6.0)
    # The arm starts away from the target so that the tool is 2 cm / 5° off.
    T0 = _moved(TARGET, [0.012, -0.016, 0.0], axis * math.radians(5.0))
    arm.T_base_tcp = T0 @ inv(T_TCP_TOOL)
    cfg = LawConfig()
    law = IBVSLaw(IBVSConfig(gain=2.0), cfg, DT)
    m_star, _ = _view(TARGET)
    out = []
    for _ in range(int(5.0 / DT)):
        tool = arm.T_base_tcp @ T_TCP_TOOL
        m, Z = _view(tool)
        tw = law.step(m, Z, m_star, CAM, tool, T_TCP_TOOL)
        out.append(tw)
        arm.speed_l(tw, law.acceleration)
        arm.step(DT)
    e_t, e_r = pose_error(arm.T_base_tcp @ T_TCP_TOOL, TARGET)
    et_mm, er_deg = np.linalg.norm(e_t) * 1e3, math.degrees(np.linalg.norm(e_r))
    print(f"IBVS: 2 cm / 5° → {et_mm:.4f} mm / {er_deg:.4f}° in 5 s")
    assert np.linalg.norm(e_t) < 0.1e-3 and np.linalg.norm(e_r) < math.radians(0.05)
    u = np.vstack([np.zeros(6), out])
    a = np.diff(u, axis=0) / DT
    j = np.diff(np.vstack([np.zeros(6), a]), axis=0) / DT
    assert np.linalg.norm(u[:, :3], axis=1).max() <= cfg.v_max * (1 + 1e-9)
    assert np.linalg.norm(a[:, 3:], axis=1).max() <= cfg.alpha_max * (1 + 1e-9)
    assert np.linalg.norm(j[:, :3], axis=1).max() <= cfg.j_max * (1 + 1e-9)


def test_refuses_near_the_danger_cylinder():
    cam = _camera(s=0.02)
    m, Z = _view(TARGET, cam)
    m_star, _ = _view(_moved(TARGET, [0.001, 0, 0], [0, 0, 0]), cam)
    law = IBVSLaw(IBVSConfig(), LawConfig(), DT)
    with pytest.raises(IBVSRefused, match="cylinder_distance") as err:
        law.step(m, Z, m_star, cam, TARGET, T_TCP_TOOL)
    assert err.value.measure == "|cylinder_distance|"
    assert err.value.value == pytest.approx(0.02, rel=1e-6)
    assert not np.any(law.ramp.twist)  # nothing stepped
    # The same pose from a camera away from the cylinder runs.
    m, Z = _view(TARGET)
    assert np.all(np.isfinite(law.step(m, Z, _view(TARGET)[0], CAM, TARGET, T_TCP_TOOL)))


def test_refuses_on_the_condition_number_and_behind_the_camera():
    m, Z = _view(TARGET)
    law = IBVSLaw(IBVSConfig(max_cond=100.0), LawConfig(), DT)
    with pytest.raises(IBVSRefused, match="interaction_cond"):
        law.step(m, Z, m, CAM, TARGET, T_TCP_TOOL)
    with pytest.raises(IBVSRefused, match="depth"):
        IBVSLaw(IBVSConfig(), LawConfig(), DT).step(m, -Z, m, CAM, TARGET, T_TCP_TOOL)


def test_config_and_inputs_are_checked():
    for bad in ({"gain": 0.0}, {"min_cylinder": math.nan}, {"max_cond": "big"}):
        with pytest.raises(ValueError, match="IBVSConfig"):
            IBVSConfig(**bad)
    m, Z = _view(TARGET)
    law = IBVSLaw(IBVSConfig(), LawConfig(), DT)
    with pytest.raises(ValueError, match="image points"):
        law.step(np.full((3, 2), math.nan), Z, m, CAM, TARGET, T_TCP_TOOL)
    with pytest.raises(ValueError, match="depths"):
        law.step(m, Z[:2], m, CAM, TARGET, T_TCP_TOOL)

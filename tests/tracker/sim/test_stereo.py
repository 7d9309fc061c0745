"""Rendered stereo frames (tracker.sim.stereo) through each camera's real pipeline and the
fusion: what one camera cannot decide, two can."""

from __future__ import annotations

import math

import numpy as np

from tracker.fusion import frame_from_result, fuse
from tracker.marks import TOOL_TRIANGLE
from tracker.pipeline import Pipeline
from tracker.schema import Status
from tracker.sim.scenes import RenderOptions, demo_camera, demo_rig
from tracker.sim.stereo import camera1_pose, stereo_frames
from tracker.transforms import angle_between, inv


def test_camera1_looks_at_the_convergence_point():
    T01 = camera1_pose(0.2, 0.5)
    p_cam1 = inv(T01) @ np.array([0.0, 0.0, 0.5, 1.0])
    assert np.allclose(p_cam1[:2], 0.0, atol=1e-12) and p_cam1[2] > 0.5
    assert np.allclose(T01[:3, 3], [0.2, 0.0, 0.0])


def test_rendered_frames_ambiguous_for_each_camera_are_ok_with_two():
    opt = RenderOptions(frames=5, fps=30.0, seed=3, noise=2.0, depth=(0.45, 0.55),
                        max_tilt_deg=30.0)  # fmt: skip
    cam, rig, T01 = demo_camera(), demo_rig(3), camera1_pose(0.2, 0.5)
    pipes = [Pipeline(cam, TOOL_TRIANGLE) for _ in range(2)]  # no prior: nothing decides
    for i, f in enumerate(stereo_frames(opt, (cam, cam), rig, T01)):
        res = [p.process(f.images[k], f.t_ns, i) for k, p in enumerate(pipes)]
        assert [r.status for r in res] == [Status.AMBIGUOUS] * 2, [r.quality for r in res]
        frames = [frame_from_result(f"c{k}", res[k], cam, (np.eye(4), T01)[k]) for k in range(2)]
        fused = fuse(TOOL_TRIANGLE, frames, i, f.t_ns)
        assert fused.status == Status.OK, fused.quality
        E, T = fused.T_cam_tool, f.T_cam0_tool
        assert np.linalg.norm(E[:3, 3] - T[:3, 3]) < 1e-3
        assert math.degrees(angle_between(E[:3, :3], T[:3, :3])) < 0.5


def test_rendered_pass_across_camera0s_danger_cylinder_stays_ok_fused():
    from dataclasses import replace

    from tracker.pipeline import SelectionConfig
    from tracker.sim.robot_model import Rig

    n = 24
    opt = RenderOptions(frames=n, fps=30.0, seed=5, noise=2.0, trajectory="cylinder",
                        depth=(0.5, 0.5))  # fmt: skip
    cam, demo, T01 = demo_camera(), demo_rig(5), camera1_pose(0.2, 0.5)
    rig = Rig(demo.T_base_cam, demo.T_tcp_tool, seed=5, mark_sigma_translation=0.002,
              mark_sigma_rotation=math.radians(0.6))  # fmt: skip
    sel = replace(SelectionConfig(), fuse_prior=False)  # the prior picks the branch only
    pipes = [
        Pipeline(cam, TOOL_TRIANGLE, selection=sel, T_base_cam=T, T_tcp_tool=rig.T_tcp_tool)
        for T in (rig.T_base_cam, rig.T_base_cam @ T01)
    ]
    near = 0
    for i, f in enumerate(stereo_frames(opt, (cam, cam), rig, T01)):
        res = [p.process(f.images[k], f.t_ns, i, f.T_base_tcp) for k, p in enumerate(pipes)]
        frames = [frame_from_result(f"c{k}", res[k], cam, (np.eye(4), T01)[k]) for k in range(2)]
        fused = fuse(TOOL_TRIANGLE, frames, i, f.t_ns)
        assert fused.status == Status.OK, (i, fused.quality)
        near += res[0].status != Status.OK  # camera 0 alone cannot vouch for its pose
        E, T = fused.T_cam_tool, f.T_cam0_tool
        assert np.linalg.norm(E[:3, 3] - T[:3, 3]) < 1e-3
        assert math.degrees(angle_between(E[:3, :3], T[:3, :3])) < 0.5
    assert near >= 3  # of the frames about s = 0 (measured: 5: ambiguous, degraded)

"""Two rendered cameras watching the same motion (issue 18): camera 0 is the scene's
camera of :mod:`tracker.sim.scenes`, camera 1 stands ``baseline`` to its right, turned
in to look at the same point ``converge`` m ahead. Both render the same tool poses, the
same base mark and the same backdrop, with their own image noise; the truth is the
tool in camera 0's frame (the rig's reference, as ``tracker calibrate stereo`` makes it).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.robot_model import Rig
from tracker.sim.scenes import RenderOptions, tool_poses
from tracker.transforms import inv, make_T


def camera1_pose(baseline: float = 0.2, converge: float = 0.5) -> F64:
    """T_cam0_cam1 (4, 4): camera 1 at x = ``baseline`` (m) in camera 0's frame, its
    optical axis through (0, 0, ``converge``) (a toe-in about camera 0's y axis)."""
    theta = -math.atan2(baseline, converge)
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return make_T(R, [baseline, 0.0, 0.0])


@dataclass(frozen=True)
class StereoFrame:
    """One capture by both cameras: images (2 arrays), t_ns (shared capture time),
    T_base_tcp the robot's report, T_cam0_tool the truth (4, 4, camera 0's frame)."""

    images: tuple[np.ndarray, np.ndarray]
    t_ns: int
    T_base_tcp: F64
    T_cam0_tool: F64


def stereo_frames(
    opt: RenderOptions, cams: tuple[CameraModel, CameraModel], rig: Rig, T_cam0_cam1: F64
) -> Iterator[StereoFrame]:
    """Every frame of ``opt`` seen by camera 0 (the rig's camera) and by camera 1 at
    ``T_cam0_cam1``; each camera's noise is its own (seeds differ)."""
    T = tool_poses(opt)
    reports = rig.report(T)
    times = tj.frame_times_ns(opt.frames, opt.fps)
    background = rd.clutter(opt.width, opt.height, opt.seed) if opt.clutter else None
    T_cam1_cam0 = inv(T_cam0_cam1)
    for i in range(opt.frames):
        images = []
        for k, (cam, T_k0) in enumerate(zip(cams, (np.eye(4), T_cam1_cam0), strict=True)):
            scene = rd.Scene(
                cam,
                T_cam_tool=T_k0 @ T[i],
                T_cam_base=T_k0 @ rig.T_cam_base if opt.base else None,
                background=background,
                effects=rd.Effects(noise_sigma=opt.noise, seed=(opt.seed * 100003 + i) * 2 + k),
            )
            images.append(rd.render(scene))
        yield StereoFrame((images[0], images[1]), int(times[i]), reports[i], T[i])

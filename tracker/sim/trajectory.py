"""Tool motions in front of a camera, and the robot reports that go with them.

Every generator returns ``T_cam_tool`` (N, 4, 4) — the mark's pose in the camera frame,
the mark facing the camera (tool +z towards it) — sampled at ``fps``; times are
``frame_times_ns``. :class:`tracker.sim.robot_model.Rig` turns them into what a robot
beside the camera would report.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.marks import TOOL_TRIANGLE
from tracker.singularity import circumcircle
from tracker.transforms import R_from_rotvec, interpolate, make_T

_FLIP = np.diag([1.0, -1.0, -1.0])  # tool z → camera −z: the mark faces the camera


def frame_times_ns(n: int, fps: float, start_ns: int = 0) -> NDArray[np.int64]:
    """Timestamps (n,) int nanoseconds of n frames at fps."""
    return start_ns + np.rint(np.arange(n) * (1e9 / fps)).astype(np.int64)


def facing_pose(position: F64, tilt: F64, tilt_dir: F64, spin: F64, anchor: F64) -> F64:
    """T_cam_tool (N, 4, 4) of a mark facing the camera.

    position: (N, 3) where ``anchor`` (a tool-frame point, e.g. the triangle's centroid)
    sits in the camera frame; tilt: (N,) angle of the mark's normal away from the optical
    axis (rad), a rotation about the image-plane axis (cos tilt_dir, sin tilt_dir, 0);
    spin: (N,) in-plane rotation (rad).
    """
    n = len(position)
    axis = np.stack([np.cos(tilt_dir), np.sin(tilt_dir), np.zeros(n)], axis=1)
    R = R_from_rotvec(axis * tilt[:, None]) @ _FLIP @ R_from_rotvec(np.c_[np.zeros((n, 2)), spin])
    t = position - np.einsum("nij,j->ni", R, anchor)
    return make_T(R, t)


def _smooth(rng: np.random.Generator, t: F64, lo: float, hi: float, fmax: float) -> F64:
    """A smooth random signal in [lo, hi]: three sinusoids of random frequency and phase."""
    f = rng.uniform(0.15, 1.0, 3) * fmax
    ph = rng.uniform(0, 2 * np.pi, 3)
    amp = rng.uniform(0.5, 1.0, 3)
    s = (amp[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None])).sum(0)
    s /= amp.sum()
    return lo + (hi - lo) * (0.5 + 0.5 * s)


def smooth_random(
    n: int,
    fps: float,
    seed: int = 0,
    depth: tuple[float, float] = (0.4, 0.8),
    lateral: float = 0.2,
    max_tilt: float = np.radians(60.0),
    speed: float = 1.0,
    anchor: F64 | None = None,
) -> F64:
    """A random smooth path: depth in ``depth`` (m), lateral offsets up to ``lateral`` ×
    depth, tilt up to ``max_tilt``; ``speed`` scales every frequency (≈ 0.3 Hz at 1)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    fm = 0.3 * speed
    z = _smooth(rng, t, depth[0], depth[1], fm)
    x = _smooth(rng, t, -lateral, lateral, fm) * z
    y = _smooth(rng, t, -lateral, lateral, fm) * z
    tilt = _smooth(rng, t, 0.0, max_tilt, fm)
    tilt_dir = _smooth(rng, t, -np.pi, np.pi, fm * 0.5)
    spin = _smooth(rng, t, -np.pi, np.pi, fm * 0.5)
    a = _anchor(anchor)
    return facing_pose(np.stack([x, y, z], 1), tilt, tilt_dir, spin, a)


def approach(
    T_cam_tool_start: F64,
    T_cam_tool_target: F64,
    n: int,
    fps: float,
    time_constant: float = 0.5,
) -> F64:
    """A servo-like exponential approach from the start pose to the target (both
    T_cam_tool): the remaining error shrinks as exp(−t / time_constant), t in s."""
    t = np.arange(n) / fps
    return interpolate(T_cam_tool_start, T_cam_tool_target, 1.0 - np.exp(-t / time_constant))


def fronto_parallel_pass(
    n: int, depth: float = 0.5, x_range: tuple[float, float] = (-0.15, 0.15), anchor=None
) -> F64:
    """The mark facing the camera squarely (tilt 0), passing across the view at ``depth``."""
    x = np.linspace(x_range[0], x_range[1], n)
    pos = np.stack([x, np.zeros(n), np.full(n, depth)], 1)
    z = np.zeros(n)
    return facing_pose(pos, z, z, z, _anchor(anchor))


def danger_cylinder_pass(
    n: int,
    points: F64 | None = None,
    depth: float = 0.5,
    s_range: tuple[float, float] = (-0.8, 1.5),
    tilt_dir: float = 0.4,
) -> tuple[F64, F64]:
    """A pass of the optical centre across the danger cylinder of the triangle.

    The centre is on the cylinder when its foot on the mark's plane lies on the
    circumcircle: at depth d and circumradius ρ that is a tilt of asin(ρ(1 + s)/d) from
    looking straight at the circumcentre (≈ 3° for the seed's mark at 0.5 m). The tilt is
    swept so that s goes linearly over ``s_range``. Returns T_cam_tool (n, 4, 4) and s (n,).
    """
    pts = _anchor_points(points)
    centre, rho, _ = circumcircle(pts)
    s = np.linspace(s_range[0], s_range[1], n)
    tilt = np.arcsin(np.clip(rho * (1.0 + s) / depth, 0.0, 1.0))
    pos = np.tile([0.0, 0.0, depth], (n, 1))
    T = facing_pose(pos, tilt, np.full(n, tilt_dir), np.zeros(n), centre)
    return T, s


def _anchor_points(points):
    return TOOL_TRIANGLE if points is None else np.asarray(points, dtype=np.float64)


def _anchor(anchor):
    return _anchor_points(None).mean(axis=0) if anchor is None else np.asarray(anchor)

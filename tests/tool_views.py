"""Synthetic calibration data shared by the calibration tests: a camera beside a robot,
the mark on its TCP, and every P3P candidate of each view (all three labellings) — the
true branch and the others, as the pipeline gives them."""

from __future__ import annotations

import numpy as np

from tracker import p3p
from tracker.marks import TOOL_TRIANGLE
from tracker.sim import scenes
from tracker.sim.robot_model import Rig
from tracker.sim.trajectory import smooth_random
from tracker.transforms import make_T


def candidates_of(T_cam_tool: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    """Every P3P pose (k, 4, 4) of every cyclic labelling of the mark seen at T_cam_tool,
    its vertices moved by ``noise`` (normalised image units, Gaussian per coordinate)."""
    P = TOOL_TRIANGLE @ T_cam_tool[:3, :3].T + T_cam_tool[:3, 3]
    m = P[:, :2] / P[:, 2:] + rng.normal(scale=noise, size=(3, 2))
    out = [
        make_T(R, t)
        for s in range(3)
        for R, t in p3p.solve(TOOL_TRIANGLE, m[[(i + s) % 3 for i in range(3)]])
    ]
    return np.array(out).reshape(-1, 4, 4)


def views(
    n: int,
    seed: int = 0,
    jitter_mm: float = 0.0,
    jitter_deg: float = 0.0,
    noise_px: float = 0.0,
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, Rig]:
    """(T_base_tcp reports (n, 4, 4), candidates (n arrays), true T_cam_tool (n, 4, 4),
    the rig) for n views along a smooth random path (the demo rig, no bias; jitter per
    axis; ``noise_px`` of vertex noise at the demo camera's f = 800 px)."""
    demo = scenes.demo_rig(0)
    rig = Rig(
        demo.T_base_cam, demo.T_tcp_tool,
        jitter_translation=jitter_mm / 1000.0, jitter_rotation=np.radians(jitter_deg),
        seed=seed + 1,
    )  # fmt: skip
    T = smooth_random(n, 2.0, seed=seed, depth=(0.4, 0.6), lateral=0.15, max_tilt=np.radians(50))
    rng = np.random.default_rng(seed + 2)
    cands = [candidates_of(Ti, noise_px / 800.0, rng) for Ti in T]
    return rig.report(T), cands, T, rig

"""Image-based visual servoing (IBVS) on the mark's three image points, with the seed's
interaction matrix (seed 002 eq. 6, :func:`tracker.singularity.interaction_matrix`).
Pure: no clock, no I/O. The optional mode of issue 14; PBVS (:mod:`.law`) is the default.

The features s are the three points' normalised image coordinates (x_i, y_i), stacked
(6,). For a camera moving with the screw v_c = (v, ω) (camera frame) in a still scene,
ṡ = L · v_c. Here the camera is fixed in the cell and the tool moves: the image moves as
if the camera moved with the opposite screw, so the law ṡ = −λ (s − s*) asks for the
camera screw v_c = −λ L⁻¹ (s − s*) and the tool is moved by −v_c, which at the tool's
origin and in the base frame is

    ω_tool = −R_base_cam · ω_c,   v_tool = R_base_cam · (−v_c − ω_c × P_tool),

P_tool the tool origin in the camera frame (the screw −v_c is about the camera's
origin). From there the command path is PBVS's: saturation, tool → TCP, ramp.

The law refuses (:class:`IBVSRefused`) where the matrix nears rank loss: the optical
centre near the danger cylinder (|cylinder_distance| < ``min_cylinder``) or the
ρ-scaled condition number over ``max_cond`` (the measures of :mod:`tracker.singularity`),
or a point not in front of the camera. Near there a small image error asks for a huge
motion in a badly determined direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from tracker._types import F64
from tracker.servo.law import LawConfig, Ramp, finite, lever_arm, ramped_tcp_twist
from tracker.singularity import circumcircle, cylinder_distance, interaction_matrix


class IBVSRefused(Exception):
    """IBVS will not run here: ``measure`` (its name) is ``value``, past ``bound``."""

    def __init__(self, measure: str, value: float, bound: float) -> None:
        self.measure, self.value, self.bound = measure, value, bound
        super().__init__(f"IBVS refused: {measure} = {value:.4g} (bound {bound:.4g})")


@dataclass(frozen=True)
class IBVSConfig:
    """gain: λ (1/s) on the image error. min_cylinder: the smallest |cylinder_distance|
    (dimensionless) it runs at. max_cond: the largest condition number of the ρ-scaled
    interaction matrix. All finite and > 0. For the seed's mark (ρ = 28 mm) the condition
    number is ≈ 2.6e3 at 0.3 m and 2e4 at 0.6 m with |cylinder_distance| = 1, and grows
    as (depth/ρ)² / |cylinder_distance|: the cylinder bound is the one that usually
    refuses, the condition bound catches collinear points and extreme distances."""

    gain: float = 1.0
    min_cylinder: float = 0.1
    max_cond: float = 1e6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"IBVSConfig.{f.name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"IBVSConfig.{f.name} must be finite and > 0, got {v!r}")


def points_in_camera(m: ArrayLike, Z: ArrayLike) -> F64:
    """Camera-frame points (3, 3) of normalised image points m (3, 2) at depths Z (3,)."""
    m = finite("image points", m, (3, 2))
    Z = finite("depths", Z, (3,))
    return np.column_stack([m * Z[:, None], Z])


def conditioning(P_cam: F64) -> tuple[float, float]:
    """(cylinder_distance, ρ-scaled condition number) of points P_cam (3, 3)."""
    _, rho, _ = circumcircle(P_cam)
    if not (math.isfinite(rho) and np.all(P_cam[:, 2] > 0)):
        return 0.0, math.inf
    sv = np.linalg.svd(interaction_matrix(P_cam, rho), compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    return cylinder_distance(P_cam), cond


def check(P_cam: F64, cfg: IBVSConfig) -> None:
    """Raise IBVSRefused if the points P_cam (3, 3) are too near rank loss for IBVS."""
    z = float(np.min(P_cam[:, 2]))
    if not z > 0:
        raise IBVSRefused("smallest depth (m)", z, 0.0)
    s, cond = conditioning(P_cam)
    if abs(s) < cfg.min_cylinder:
        raise IBVSRefused("|cylinder_distance|", abs(s), cfg.min_cylinder)
    if not cond <= cfg.max_cond:
        raise IBVSRefused("interaction_cond", cond, cfg.max_cond)


def camera_twist(m: ArrayLike, Z: ArrayLike, m_target: ArrayLike, gain: float) -> F64:
    """v_c = −λ L⁻¹ (s − s*) (6,): the camera screw (m/s, rad/s, camera frame) that would
    make the features decrease exponentially; m, m_target (3, 2), Z (3,) m."""
    P = points_in_camera(m, Z)
    ds = (finite("image points", m, (3, 2)) - finite("target points", m_target, (3, 2))).ravel()
    return -gain * np.linalg.solve(interaction_matrix(P), ds)


def tool_twist(v_c: F64, T_base_cam: F64, p_tool_cam: F64) -> F64:
    """The tool's twist (6,) at its origin, base frame, that moves the image as the
    camera screw v_c (6,) would: see the module docstring. p_tool_cam (3,) m."""
    R = T_base_cam[:3, :3]
    v, w = v_c[:3], v_c[3:]
    return np.concatenate([R @ (-v - np.cross(w, p_tool_cam)), -(R @ w)])


class IBVSLaw:
    """IBVS stepped once per control period; the saturation and :class:`Ramp` of PBVS."""

    def __init__(self, cfg: IBVSConfig, law: LawConfig, period_s: float) -> None:
        self.cfg = cfg
        self.law = law
        self.ramp = Ramp(law, period_s)

    def reset(self, twist: F64 | None = None) -> None:
        """The ramp restarts from ``twist`` (6,) (None, after a stop: from rest)."""
        self.ramp.reset(twist)

    def desired_tool_twist(
        self, m: F64, Z: F64, m_target: F64, T_base_cam: F64, T_base_tool: F64
    ) -> F64:
        """The tool's desired twist (6,) before saturation; IBVSRefused near rank loss.

        m, m_target: (3, 2) normalised image points now and at the target. Z: (3,) the
        points' depths (m, from the chosen P3P pose). T_base_cam, T_base_tool: (4, 4).
        """
        check(points_in_camera(m, Z), self.cfg)
        T_bc = finite("T_base_cam", T_base_cam, (4, 4))
        T_bt = finite("T_base_tool", T_base_tool, (4, 4))
        p_tool_cam = T_bc[:3, :3].T @ (T_bt[:3, 3] - T_bc[:3, 3])
        return tool_twist(camera_twist(m, Z, m_target, self.cfg.gain), T_bc, p_tool_cam)

    def step(
        self,
        m: F64,
        Z: F64,
        m_target: F64,
        T_base_cam: F64,
        T_base_tool: F64,
        T_tcp_tool: F64,
    ) -> F64:
        """The TCP twist (6,) for speedL this period, base frame; advances the ramp.
        Arguments as :meth:`desired_tool_twist`, and T_tcp_tool (4, 4) the mark on the
        TCP. IBVSRefused (the ramp untouched: the caller stops) or ValueError."""
        desired = self.desired_tool_twist(m, Z, m_target, T_base_cam, T_base_tool)
        lever = lever_arm(T_base_tool, finite("T_tcp_tool", T_tcp_tool, (4, 4)))
        return ramped_tcp_twist(self.ramp, self.law, desired, lever)

    @property
    def acceleration(self) -> float:
        """The number to pass as speedL's acceleration: see :attr:`Ramp.acceleration`."""
        return self.ramp.acceleration

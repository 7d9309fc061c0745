"""What a robot reports for a true pose: the camera beside the robot, the mark on its tool,
and the robot's kinematic error (a fixed bias plus per-report jitter), or an error of
known σ at the mark (for checking a pose covariance against the truth)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracker._types import F64
from tracker.transforms import R_from_rotvec, inv, make_T


@dataclass
class Rig:
    """A camera fixed beside a robot, and a mark mounted on the robot's tool.

    T_base_cam: the camera in the robot base frame. T_tcp_tool: the mark (tool frame) on
    the TCP. Reports carry a kinematic error: a constant bias (translation m, rotation
    rad, about/along random fixed directions) plus per-frame Gaussian jitter.
    """

    T_base_cam: F64
    T_tcp_tool: F64
    bias_translation: float = 0.0
    bias_rotation: float = 0.0
    jitter_translation: float = 0.0
    jitter_rotation: float = 0.0
    seed: int = 0
    mark_sigma_translation: float = 0.0
    mark_sigma_rotation: float = 0.0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        d = self._rng.normal(size=(2, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # The reported TCP frame in the true one: T_base_reported = T_base_tcp @ this.
        self._T_tcp_reported = make_T(
            R_from_rotvec(d[1] * self.bias_rotation), d[0] * self.bias_translation
        )

    @property
    def T_cam_base(self) -> F64:
        return inv(self.T_base_cam)

    def true_tcp(self, T_cam_tool: F64) -> F64:
        """T_base_tcp (..., 4, 4) that puts the mark at T_cam_tool exactly."""
        return self.T_base_cam @ T_cam_tool @ inv(self.T_tcp_tool)

    def report(self, T_cam_tool: F64) -> F64:
        """What the robot reports as T_base_tcp for marks at T_cam_tool (N, 4, 4)."""
        true = self.true_tcp(T_cam_tool)
        n = len(true)
        jit = make_T(
            R_from_rotvec(self._rng.normal(scale=self.jitter_rotation, size=(n, 3))),
            self._rng.normal(scale=self.jitter_translation, size=(n, 3)),
        )
        out = true @ self._T_tcp_reported @ jit
        if self.mark_sigma_translation > 0 or self.mark_sigma_rotation > 0:
            # Drawn only when asked for: without it the stream of draws, and so every
            # report, is the same as it always was.
            at_mark = make_T(
                R_from_rotvec(self._rng.normal(scale=self.mark_sigma_rotation, size=(n, 3))),
                self._rng.normal(scale=self.mark_sigma_translation, size=(n, 3)),
            )
            out = out @ self.T_tcp_tool @ at_mark @ inv(self.T_tcp_tool)
        return out

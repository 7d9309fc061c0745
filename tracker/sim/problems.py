"""Benchmark and test problem sets for P3P: exact, noiseless, fixed seed.

``lambda_protocol``: the Lambda Twist protocol (Persson & Nordberg 2018): uniform random
rotation, unit translation, image points uniform in [-1, 1]², depths uniform in
[0.1, 100]. ``triangle_set``: the tool triangle (5 cm base × 4 cm height) at 0.4–0.8 m,
tilt 0–60°, anywhere in a 640×480 image at f = 800 px. Noiseless, so the ground truth is
an exact solution of every problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.marks import TOOL_TRIANGLE
from tracker.transforms import R_from_quat, R_from_rotvec

TRIANGLE = TOOL_TRIANGLE


@dataclass
class Problems:
    name: str
    X: np.ndarray  # (N, 3, 3) object points
    m: np.ndarray  # (N, 3, 2) normalised image points
    R: np.ndarray  # (N, 3, 3) true rotation
    t: np.ndarray  # (N, 3) true translation
    #: Every problem has the same object triangle: the batch solver is given it once, as
    #: the tracker does for its one mark.
    one_triangle: bool = False

    @property
    def X_batch(self) -> np.ndarray:
        return self.X[0] if self.one_triangle else self.X


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniformly distributed rotations (n, 3, 3) (normalised Gaussian quaternions)."""
    return R_from_quat(rng.normal(size=(n, 4)))


def lambda_protocol(n: int, seed: int = 0) -> Problems:
    rng = np.random.default_rng(seed)
    R = random_rotations(rng, n)
    t = rng.normal(size=(n, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    m = rng.uniform(-1.0, 1.0, (n, 3, 2))
    z = rng.uniform(0.1, 100.0, (n, 3))
    Pc = np.concatenate([m, np.ones((n, 3, 1))], axis=2) * z[..., None]
    X = np.einsum("nji,npj->npi", R, Pc - t[:, None])  # Rᵀ (P − t)
    return Problems("lambda-twist protocol", X, m, R, t)


def triangle_set(n: int, seed: int = 1, f: float = 800.0) -> Problems:
    """The tool mark seen from the front at 0.4–0.8 m, tilted 0–60°, inside a 640×480 view."""
    rng = np.random.default_rng(seed)
    spin = R_from_rotvec(np.stack([np.zeros(n), np.zeros(n), rng.uniform(-np.pi, np.pi, n)], 1))
    tilt = rng.uniform(0.0, np.radians(60.0), n)
    phi = rng.uniform(-np.pi, np.pi, n)
    axis = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], 1)
    # Facing the camera: the mark's +z (its normal) points back towards it, then tilted.
    flip = np.diag([1.0, -1.0, -1.0])
    R = R_from_rotvec(axis * tilt[:, None]) @ flip @ spin
    z = rng.uniform(0.4, 0.8, n)
    u = rng.uniform(60, 580, n) - 319.5
    v = rng.uniform(60, 420, n) - 239.5
    centroid = TRIANGLE.mean(axis=0)
    t = np.stack([u / f * z, v / f * z, z], 1) - np.einsum("nij,j->ni", R, centroid)
    Pc = np.einsum("nij,pj->npi", R, TRIANGLE) + t[:, None]
    m = Pc[..., :2] / Pc[..., 2:3]
    return Problems(
        "triangle 5×4 cm, 0.4–0.8 m", np.broadcast_to(TRIANGLE, (n, 3, 3)).copy(), m, R, t, True
    )

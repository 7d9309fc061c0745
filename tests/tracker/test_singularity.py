import math

import numpy as np
import pytest

from tracker import p3p
from tracker.singularity import (
    analyze,
    circumcircle,
    cylinder_distance,
    interaction_matrix,
    triangle_shape,
)

TRI = np.array([[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]])


def _look_at(C, target, up=(0.0, 1.0, 0.3)):
    """Pose (R, t) of a camera at C looking at target: x_cam = R x + t."""
    z = target - C
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ C


def _camera_at(s, height=0.4, phi=0.7):
    centre, rho, n = circumcircle(TRI)
    C = centre + rho * (1 + s) * np.array([np.cos(phi), np.sin(phi), 0.0]) + height * n
    return _look_at(C, TRI.mean(axis=0))


def test_circumcircle():
    c, rho, n = circumcircle(TRI)
    assert np.allclose(np.linalg.norm(TRI - c, axis=1), rho)
    assert abs(n @ (TRI[1] - TRI[0])) < 1e-15


@pytest.mark.parametrize("phi", [0.0, 0.7, 2.0, 4.0])
@pytest.mark.parametrize("height", [0.2, 0.6, 1.5])
def test_on_the_cylinder_the_interaction_matrix_loses_rank(phi, height):
    R, t = _camera_at(0.0, height, phi)
    q = analyze(TRI, R, t)
    assert abs(q.cylinder_distance) < 1e-9
    assert q.interaction_min_sv < 1e-12
    assert q.jacobian_kappa < 1e-9


def test_far_from_the_cylinder_it_is_well_conditioned():
    on = analyze(TRI, *_camera_at(0.0))
    near = analyze(TRI, *_camera_at(0.01))
    far = analyze(TRI, *_camera_at(3.0))
    assert far.cylinder_distance == pytest.approx(3.0)
    assert far.interaction_min_sv > 100 * near.interaction_min_sv > 1e6 * on.interaction_min_sv
    assert far.jacobian_kappa > 0.3
    assert far.interaction_cond < 1e5


def test_inside_is_negative_and_sign_is_kept():
    assert cylinder_distance(TRI @ _camera_at(-0.5)[0].T + _camera_at(-0.5)[1]) < 0
    # Straight above the circumcentre: s = −1.
    c, _, n = circumcircle(TRI)
    R, t = _look_at(c + 0.5 * n, c, up=(0.0, 1.0, 0.0))
    assert analyze(TRI, R, t).cylinder_distance == pytest.approx(-1.0)


def test_rank_loss_matches_numerical_svd():
    R, t = _camera_at(0.0)
    P = TRI @ R.T + t
    _, rho, _ = circumcircle(P)
    assert np.linalg.matrix_rank(interaction_matrix(P, rho), tol=1e-10) == 5
    R, t = _camera_at(1.0)
    P = TRI @ R.T + t
    assert np.linalg.matrix_rank(interaction_matrix(P, rho), tol=1e-10) == 6


def test_collinearity_flagged():
    assert triangle_shape([[0, 0], [1, 1], [2, 2]]) == 0.0
    assert triangle_shape([[0, 0], [1, 0], [0.5, math.sqrt(3) / 2]]) == pytest.approx(1.0)
    thin = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 1e-9, 0.0]])
    q = analyze(thin, np.eye(3), np.array([0.0, 0.0, 1.0]))
    assert q.collinearity < 1e-6 and q.interaction_min_sv < 1e-6


def test_gap_to_other_solution_and_json():
    R, t = _camera_at(2.0)
    P = TRI @ R.T + t
    sols = p3p.solve(TRI, P[:, :2] / P[:, 2:])
    assert len(sols) >= 2
    i = min(range(len(sols)), key=lambda k: np.abs(sols[k][0] - R).sum())
    others = [s for k, s in enumerate(sols) if k != i]
    q = analyze(TRI, *sols[i], others)
    assert q.n_solutions == len(sols) and q.gap_rotation > 0.01 and q.gap_translation > 0
    d = analyze(TRI, R, t).as_dict()
    assert d["gap_rotation"] is None and d["n_solutions"] == 1

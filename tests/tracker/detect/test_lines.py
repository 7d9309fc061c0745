"""Line and vertex algebra, and the one TLS fit fed by raw or central moments."""

import math

import numpy as np
import pytest

from tracker.detect.lines import (
    central_moments,
    covariance,
    lines_from_vertices,
    point_moments,
    signed_area,
    tls_from_moments,
    tls_line,
    tls_lines,
    tls_mean_square,
    vertices_from_lines,
)

TRIANGLE = [(100.0, 50.0), (40.0, 160.0), (170.0, 140.0)]


def test_lines_and_vertices_round_trip_inside_positive():
    L = lines_from_vertices(TRIANGLE)
    centroid = np.mean(TRIANGLE, axis=0)
    for i, (a, b, c) in enumerate(L):
        assert math.hypot(a, b) == pytest.approx(1.0)
        assert a * centroid[0] + b * centroid[1] + c > 0  # inside positive
        assert a * TRIANGLE[i][0] + b * TRIANGLE[i][1] + c > 0  # line i misses vertex i
    assert np.allclose(vertices_from_lines(L), TRIANGLE, atol=1e-12)


def test_degenerate_triangles_and_parallel_lines_give_none():
    assert lines_from_vertices([(1.0, 1.0), (1.0, 1.0), (5.0, 2.0)]) is None
    assert lines_from_vertices([(math.nan, 1.0), (3.0, 1.0), (5.0, 2.0)]) is None
    assert vertices_from_lines([(0.0, 1.0, -1.0), (0.0, 1.0, -5.0), (1.0, 0.0, 0.0)]) is None


def test_signed_area_sign_is_the_orientation():
    v = np.array(TRIANGLE)  # v0 → v1 → v2 turns from +y towards +x: negative
    assert signed_area(v) == 0.5 * ((-60.0) * 90.0 - 110.0 * 70.0)
    assert signed_area(v[[0, 2, 1]]) == -signed_area(v)


def _points(angle, n=60, noise=0.2, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(-40.0, 40.0, n)
    nx, ny = -math.sin(angle), math.cos(angle)
    off = rng.normal(0.0, noise, n)
    return 300.0 + t * math.cos(angle) + off * nx, 200.0 + t * math.sin(angle) + off * ny


def _svd_line(x, y):
    """Reference TLS: the normal is the right singular vector of the smallest value."""
    P = np.stack([x - x.mean(), y - y.mean()], axis=1)
    normal = np.linalg.svd(P)[2][-1]
    dist = P @ normal
    return normal, -(normal @ [x.mean(), y.mean()]), math.sqrt(np.mean(dist**2))


@pytest.mark.parametrize("angle_deg", [0, 17, 45, 90, 120, 179, -60])
def test_tls_from_moments_is_the_total_least_squares_line(angle_deg):
    x, y = _points(math.radians(angle_deg), seed=angle_deg % 7)
    a, b, c, rms = tls_from_moments(*point_moments(x, y).sum(axis=1).tolist())
    normal, c_ref, rms_ref = _svd_line(x, y)
    sign = 1.0 if normal @ [a, b] > 0 else -1.0
    assert np.allclose([a, b, c], sign * np.array([*normal, c_ref]), atol=1e-9)
    assert b >= 0 and rms == pytest.approx(rms_ref, rel=1e-6)
    # The central moments (from the points, no cancellation) give the same line.
    assert np.allclose(tls_line(*central_moments(x, y)), (a, b, c), atol=1e-9)


def test_collinear_points_have_zero_residual():
    x = np.arange(10.0)
    a, b, c, rms = tls_from_moments(*point_moments(x, 0.5 * x + 3.0).sum(axis=1).tolist())
    assert rms < 1e-6 and abs(a * 4.0 + b * 5.0 + c) < 1e-9


def test_moment_helpers_work_elementwise_on_arrays():
    groups = [_points(math.radians(d), n=20, seed=d) for d in (5, 50, 95)]
    M = np.stack([point_moments(x, y).sum(axis=1) for x, y in groups], axis=1)  # (6, 3)
    together = tls_mean_square(*covariance(*M)[2:])
    one_by_one = [tls_mean_square(*covariance(*M[:, i].tolist())[2:]) for i in range(3)]
    assert np.allclose(together, one_by_one, rtol=1e-12, atol=0.0)
    assert np.allclose(np.sqrt(together), [tls_from_moments(*M[:, i])[3] for i in range(3)])


def test_tls_lines_fits_groups_and_refuses_an_empty_one():
    x = np.concatenate([_points(0.1, n=10)[0], _points(1.2, n=12)[0]])
    y = np.concatenate([_points(0.1, n=10)[1], _points(1.2, n=12)[1]])
    lines, rms = tls_lines(np.add.reduceat(point_moments(x, y), [0, 10], axis=1))
    assert lines.shape == (2, 3) and rms.shape == (2,)
    assert np.allclose(lines[1], tls_from_moments(*point_moments(x[10:], y[10:]).sum(1))[:3])
    assert tls_lines(np.zeros((6, 2))) is None

import warnings

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from tracker import jit, p3p, singularity
from tracker.sim.problems import lambda_protocol, triangle_set
from tracker.transforms import R_from_rotvec, is_rotation, make_T, pose_error

coord = st.floats(-1.0, 1.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


@st.composite
def problems(draw):
    """Random non-degenerate problem seen from a random pose, not near a singularity."""
    X = np.array(draw(st.tuples(point, point, point))) * draw(st.floats(0.01, 10.0))
    rv = np.array(draw(st.tuples(*[st.floats(-3.0, 3.0)] * 3)))
    R = R_from_rotvec(rv)
    centre = X.mean(axis=0)
    size = np.max(np.linalg.norm(X - centre, axis=1))
    dist = size * draw(st.floats(1.5, 30.0))
    off = np.array(draw(st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)))) * dist
    t = np.array([off[0], off[1], dist]) - R @ centre
    P = X @ R.T + t
    assume(np.all(P[:, 2] > 0.2 * dist))
    m = P[:, :2] / P[:, 2:3]
    # Well conditioned: a real triangle, distinct rays, away from the danger cylinder.
    sides = np.linalg.norm(X[[1, 2, 0]] - X, axis=1)
    area = 0.5 * np.linalg.norm(np.cross(X[1] - X[0], X[2] - X[0]))
    assume(area > 0.05 * max(sides) ** 2)
    assume(singularity.triangle_shape(m) > 0.05)
    assume(abs(singularity.cylinder_distance(P)) > 0.05)
    return X, m, R, t


def _reprojection(X, m, R, t):
    P = X @ R.T + t
    return np.max(np.abs(P[:, :2] / P[:, 2:3] - m)), P


@pytest.mark.parametrize("method", ["default", "lambda"])
@given(problems())
def test_true_pose_among_solutions(method, prob):
    X, m, R, t = prob
    sols = p3p.solve(X, m, method=method)
    assert 1 <= len(sols) <= 4
    errs = [max(pose_error(make_T(Ri, ti), make_T(R, t))) for Ri, ti in sols]
    assert min(errs) < 1e-6 * max(1.0, np.linalg.norm(t))
    for Ri, ti in sols:
        rep, P = _reprojection(X, m, Ri, ti)
        assert rep < 1e-9
        assert np.all(P[:, 2] > 0) and is_rotation(Ri, 1e-12)
    # No duplicates.
    for i in range(len(sols)):
        for j in range(i):
            assert max(pose_error(make_T(*sols[i]), make_T(*sols[j]))) > 1e-9


@given(problems())
def test_batch_and_scalar_agree(prob):
    # The vectorised batch (the NumPy path's) against the scalar solver (compiled when
    # numba runs): the two constructions, whichever path solve takes.
    X, m, _, _ = prob
    scalar = p3p.solve(X, m)
    with jit.numpy_path():
        R, t, valid = p3p.solve_batch(X[None], m[None])
    batch = [(R[0, k], t[0, k]) for k in range(4) if valid[0, k]]
    assert len(batch) == len(scalar)
    for Rs, ts in scalar:
        d = [max(pose_error(make_T(Rs, ts), make_T(Rb, tb))) for Rb, tb in batch]
        # pose_error's translation part is absolute: agreement is relative to the scale
        # (|t| reaches hundreds here; 1.06e-9 was seen at |t| = 202).
        assert min(d) < 1e-9 * max(1.0, np.linalg.norm(ts))
    assert np.all(R[0][~valid[0]] == 0) and np.all(t[0][~valid[0]] == 0)


@given(problems())
def test_fischler_bolles_solutions_are_valid(prob):
    X, m, _, _ = prob
    for Ri, ti in p3p.solve(X, m, method="fischler-bolles"):
        rep, P = _reprojection(X, m, Ri, ti)
        assert rep < 1e-6 and np.all(P[:, 2] > 0) and is_rotation(Ri, 1e-9)


def test_fischler_bolles_finds_the_truth_nearly_always():
    # The seed's quartic is the reference, not the default: it loses roots near double
    # roots (see the benchmark). It must still find the truth in ≥ 97 % of problems.
    for P in (lambda_protocol(2000, seed=5), triangle_set(2000, seed=6)):
        R, t, valid = p3p.solve_batch(P.X, P.m, method="fischler-bolles")
        err = np.abs(R - P.R[:, None]).sum((-1, -2)) + np.abs(t - P.t[:, None]).sum(-1)
        found = np.any(valid & (err < 1e-6), axis=1)
        assert found.mean() > 0.97, P.name


def test_default_batch_misses_nothing_on_both_benchmark_sets():
    for P in (lambda_protocol(5000, seed=7), triangle_set(5000, seed=8)):
        R, t, valid = p3p.solve_batch(P.X, P.m)
        err = np.abs(R - P.R[:, None]).sum((-1, -2)) + np.abs(t - P.t[:, None]).sum(-1)
        assert np.all(np.any(valid & (err < 1e-6), axis=1)), P.name


def test_triangle_mark_has_at_least_two_solutions():
    P = triangle_set(500, seed=9)
    _, _, valid = p3p.solve_batch(P.X, P.m)
    assert np.all(valid.sum(axis=1) >= 2)


def test_fischler_bolles_quartic_is_the_seeds():
    rng = np.random.default_rng(0)
    for _ in range(20):
        A, B, C = rng.uniform(0.2, 3.0, 3)
        ca, cb, cg = rng.uniform(-0.2, 0.99, 3)
        seed = [
            4 * B * C * ca**2 - (A - B - C) ** 2,
            -4 * C * (A + B - C) * ca * cb
            - 8 * B * C * ca**2 * cg
            + 4 * (A - B - C) * (A - B) * cg,
            4 * C * (A - C) * cb**2
            + 8 * C * (A + B) * ca * cb * cg
            + 4 * C * (B - C) * ca**2
            - 2 * (A - B - C) * (A - B + C)
            - 4 * (A - B) ** 2 * cg**2,
            -8 * A * C * cb**2 * cg
            - 4 * C * (B - C) * ca * cb
            - 4 * A * C * ca * cb
            + 4 * (A - B) * (A - B + C) * cg,
            4 * A * C * cb**2 - (A - B + C) ** 2,
        ]
        assert np.allclose(p3p.fischler_bolles_quartic(A, B, C, ca, cb, cg), seed, rtol=1e-12)


TRI = np.array([[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]])
M_OK = np.array([[0.01, 0.02], [-0.03, 0.07], [0.05, 0.06]])


@pytest.mark.parametrize(
    ("X", "m"),
    [
        (np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]), M_OK),  # collinear points
        (np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0.0]]), M_OK),  # coincident points
        (np.zeros((3, 3)), M_OK),
        (TRI, np.array([[0.1, 0.1], [0.1, 0.1], [0.2, 0.3]])),  # coincident rays
        (TRI, np.zeros((3, 2))),  # all rays equal
        (TRI, np.array([[0, 0], [0.1, 0.1], [0.2, 0.2]])),  # collinear rays, not a plane view
        (TRI * np.nan, M_OK),
        (TRI, M_OK * np.inf),
        (TRI * 1e300, M_OK),
        (TRI * 1e-300, M_OK),
    ],
)
@pytest.mark.parametrize("method", ["lambda", "fischler-bolles"])
def test_degenerate_input_gives_no_solution_quietly(X, m, method):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sols = p3p.solve(X, m, method=method)
        R, t, valid = p3p.solve_batch(X[None], m[None], method=method)
    assert sols == [] or all(np.all(np.isfinite(R)) for R, _ in sols)
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(t))
    if np.all(np.isfinite(X)) and np.linalg.matrix_rank(X[1:] - X[0]) < 2:
        assert sols == [] and not valid.any()


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="must be"):
        p3p.solve(np.zeros((4, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="unknown method"):
        p3p.solve(TRI, M_OK, method="magic")


def test_batch_with_one_triangle_for_all():
    P = triangle_set(100, seed=2)
    R1, t1, v1 = p3p.solve_batch(P.X[0], P.m)
    R2, t2, v2 = p3p.solve_batch(P.X, P.m)
    assert np.array_equal(v1, v2) and np.allclose(R1, R2) and np.allclose(t1, t2)
    R, _, v = p3p.solve_batch(P.X[0], np.zeros((0, 3, 2)))
    assert R.shape == (0, 4, 3, 3) and v.shape == (0, 4)

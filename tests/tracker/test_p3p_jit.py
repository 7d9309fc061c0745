"""The compiled P3P (tracker.p3p_jit) against the NumPy path, on the same problems.

The kernels are called directly, so without numba (their pure-Python bodies) the same
assertions run. The per-frame kernel and the batch kernel are the scalar solver of the
NumPy path compiled: they must give its solutions, in its order, on every problem,
degenerate or not. The vectorised NumPy batch is another construction of the same maths;
against it the kernels must agree on the problems the p3p tests hold it to (well
conditioned) and on degenerate input (no solution from either).
"""

import numpy as np
import pytest

from tracker import jit, p3p, p3p_jit, singularity
from tracker.sim.problems import Problems, lambda_protocol, triangle_set

TOL = 1e-9  # rotation entries; translations relative to max(1, |t|)


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    """Compile or load the kernels once for the module (a cached load: ~0.2 s)."""
    jit.warm_up(("tracker.p3p_jit",))


def _near_degenerate(n: int, seed: int) -> Problems:
    """Protocol problems pushed towards each degeneracy by 1e-12 … 1e-4: nearly collinear
    or coincident points, nearly coincident or collinear rays, extreme scales."""
    rng = np.random.default_rng(seed)
    P = lambda_protocol(n, seed=seed)
    X, m = P.X.copy(), P.m.copy()
    eps = 10.0 ** rng.uniform(-12, -4, n)
    for i, kind in enumerate(rng.integers(0, 5, n)):
        if kind == 0:
            X[i, 2] = X[i, 0] + rng.uniform() * (X[i, 1] - X[i, 0]) + eps[i] * rng.normal(size=3)
        elif kind == 1:
            X[i, 1] = X[i, 0] + eps[i] * rng.normal(size=3)
        elif kind == 2:
            m[i, 2] = m[i, 0] + eps[i] * rng.normal(size=2)
        elif kind == 3:
            m[i, 2] = m[i, 0] + rng.uniform() * (m[i, 1] - m[i, 0]) + eps[i] * rng.normal(size=2)
        else:
            X[i] *= 10.0 ** rng.uniform(-100, 100)
    return Problems("near-degenerate", X, m, P.R, P.t)


TRI = np.array([[0.0, 0.0, 0.0], [-0.025, 0.04, 0.0], [0.025, 0.04, 0.0]])
M_OK = np.array([[0.01, 0.02], [-0.03, 0.07], [0.05, 0.06]])
#: The degenerate input of test_p3p (no NaN, no exception).
DEGENERATE = [
    (np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]), M_OK),
    (np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0.0]]), M_OK),
    (np.zeros((3, 3)), M_OK),
    (TRI, np.array([[0.1, 0.1], [0.1, 0.1], [0.2, 0.3]])),
    (TRI, np.zeros((3, 2))),
    (TRI, np.array([[0, 0], [0.1, 0.1], [0.2, 0.2]])),
    (TRI * np.nan, M_OK),
    (TRI, M_OK * np.inf),
    (TRI * 1e300, M_OK),
    (TRI * 1e-300, M_OK),
]
#: Those of which no pose exists: collinear or coincident points, one ray, not finite.
#: (Collinear rays have poses, the triangle's plane through the camera; of coincident
#: rays the vectorised batch keeps two and the scalar solver none, as before numba.)
NO_POSE = [0, 1, 2, 4, 6, 7]


def _sets() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for P in (lambda_protocol(300, seed=31), triangle_set(300, seed=32), _near_degenerate(600, 33)):
        out[P.name] = (np.ascontiguousarray(P.X), np.ascontiguousarray(P.m))
    out["degenerate"] = (
        np.stack([np.asarray(X, dtype=np.float64) for X, _ in DEGENERATE]),
        np.stack([np.asarray(m, dtype=np.float64) for _, m in DEGENERATE]),
    )
    return out


SETS = _sets()


def _well_conditioned(X: np.ndarray, m: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """test_p3p's conditions: a real triangle, distinct rays, away from the danger cylinder."""
    keep = np.zeros(len(m), dtype=bool)
    for i in range(len(m)):
        sides = np.linalg.norm(X[i, [1, 2, 0]] - X[i], axis=1)
        area = 0.5 * np.linalg.norm(np.cross(X[i, 1] - X[i, 0], X[i, 2] - X[i, 0]))
        keep[i] = (
            area > 0.05 * max(sides) ** 2
            and singularity.triangle_shape(m[i]) > 0.05
            and abs(singularity.cylinder_distance(X[i] @ R[i].T + t[i])) > 0.05
        )
    return keep


def _python(X: np.ndarray, m: np.ndarray) -> list:
    """The NumPy path's per-frame solver (p3p.solve_floats within jit.numpy_path)."""
    with jit.numpy_path():
        return p3p.solve_floats(X.tolist(), m.tolist())


def _close(Ra, ta, Rb, tb) -> float:
    """Largest difference, rotation entries absolute, translation relative to max(1, |t|)."""
    Ra, ta, Rb, tb = (np.asarray(a, dtype=np.float64) for a in (Ra, ta, Rb, tb))
    return max(np.abs(Ra - Rb).max(), np.abs(ta - tb).max() / max(1.0, np.abs(tb).max()))


def _kernel_batch(X: np.ndarray, m: np.ndarray):
    n = len(m)
    R, t, count = np.zeros((n, 4, 3, 3)), np.zeros((n, 4, 3)), np.zeros(n, dtype=np.int64)
    with np.errstate(all="ignore"):  # the pure-Python body on NumPy scalars, when no numba
        p3p_jit.solve_many(X, m, R, t, count)
    return R, t, count


@pytest.mark.parametrize("name", SETS)
def test_per_frame_kernels_give_the_python_solvers_solutions_in_order(name):
    X, m = SETS[name]
    worst, total = 0.0, 0
    R1, t1 = np.zeros((4, 3, 3)), np.zeros((4, 3))
    for i in range(len(m)):
        ref = _python(X[i], m[i])
        with np.errstate(all="ignore"):
            frame = p3p_jit.solve_frame((*X[i].ravel().tolist(), *m[i].ravel().tolist()))
            k = p3p_jit.solve_one(X[i], m[i], R1, t1)
        assert len(frame) == len(ref) == k, (name, i)
        for (Rf, tf), (Rr, tr), j in zip(frame, ref, range(k), strict=True):
            worst = max(worst, _close(Rf, tf, Rr, tr), _close(R1[j], t1[j], Rr, tr))
        total += k
    assert worst <= TOL, (name, worst)
    assert total > 0.5 * len(m) or name == "degenerate", name  # not only empty lists


@pytest.mark.parametrize("name", SETS)
def test_batch_kernel_gives_the_python_solvers_solutions_in_order(name):
    X, m = SETS[name]
    R, t, count = _kernel_batch(X, m)
    worst = 0.0
    for i in range(len(m)):
        ref = _python(X[i], m[i])
        assert count[i] == len(ref), (name, i)
        for k, (Rr, tr) in enumerate(ref):
            worst = max(worst, _close(R[i, k], t[i, k], Rr, tr))
        assert not R[i, count[i] :].any() and not t[i, count[i] :].any()  # unused: zeros
    assert worst <= TOL, (name, worst)


def test_batch_kernel_with_one_triangle_for_all():
    P = triangle_set(200, seed=34)
    shared = _kernel_batch(np.ascontiguousarray(P.X[:1]), P.m)
    each = _kernel_batch(np.ascontiguousarray(P.X), P.m)
    for a, b in zip(shared, each, strict=True):
        assert np.array_equal(a, b)
    assert each[2].min() >= 2  # the mark seen from the front: two solutions at least


@pytest.mark.parametrize("make", [lambda_protocol, triangle_set])
def test_batch_kernel_matches_the_vectorised_batch_where_it_is_held(make):
    P = make(600, seed=35)
    keep = _well_conditioned(P.X, P.m, P.R, P.t)
    assert keep.sum() > 400
    X, m = np.ascontiguousarray(P.X[keep]), np.ascontiguousarray(P.m[keep])
    R, t, count = _kernel_batch(X, m)
    with jit.numpy_path():
        Rn, tn, vn = p3p.solve_batch(X, m)
    assert np.array_equal(count, vn.sum(axis=1))
    worst = 0.0
    for i in range(len(m)):
        theirs = [k for k in range(4) if vn[i, k]]
        for k in range(count[i]):  # matched one to one: each to its nearest, all distinct
            d = [_close(R[i, k], t[i, k], Rn[i, j], tn[i, j]) for j in theirs]
            worst = max(worst, min(d))
            theirs.pop(int(np.argmin(d)))
    assert worst <= TOL, worst


def test_both_batches_refuse_input_of_which_no_pose_exists():
    X, m = (a[NO_POSE] for a in SETS["degenerate"])
    _, _, count = _kernel_batch(X, m)
    with jit.numpy_path(), np.errstate(all="ignore"):
        _, _, valid = p3p.solve_batch(X, m)
    assert not count.any() and not valid.any()


def test_dispatch_takes_the_kernels_only_when_they_run(monkeypatch):
    calls = []

    def kernels():
        calls.append(1)
        return p3p_jit

    monkeypatch.setattr(p3p, "_kernels", kernels)
    monkeypatch.setattr(p3p, "_p3p_jit", None)  # solve_floats' cached module: ask every time
    P = triangle_set(3, seed=36)
    X, m = P.X[0], P.m[0]

    def every_entry():
        return (
            p3p.solve_floats(X.tolist(), m.tolist()),
            p3p.solve(X, m),
            p3p.solve_batch(X, P.m),
            p3p.solve_batch(X, P.m, method="fischler-bolles"),  # NumPy only, either way
        )

    with jit.numpy_path():
        floats, arrays, batch, _ = every_entry()
    assert calls == []
    assert isinstance(floats[0][1], list)  # the Python solver's rows and t are lists
    assert not batch[0].flags.c_contiguous  # the vectorised batch returns transposed views
    floats_k, arrays_k, batch_k, _ = every_entry()
    assert len(calls) == (3 if jit.enabled() else 0)
    assert isinstance(floats_k[0][1], tuple if jit.enabled() else list)
    # Same solutions through either path (the batch's order may differ: matched).
    assert len(floats_k) == len(floats) and len(arrays_k) == len(arrays)
    for (Ra, ta), (Rb, tb) in zip(floats_k + arrays_k, floats + arrays, strict=True):
        assert _close(Ra, ta, Rb, tb) <= TOL
    for i in range(len(P.m)):
        a = [(batch_k[0][i, k], batch_k[1][i, k]) for k in range(4) if batch_k[2][i, k]]
        b = [(batch[0][i, k], batch[1][i, k]) for k in range(4) if batch[2][i, k]]
        assert len(a) == len(b) >= 2
        for Ra, ta in a:
            assert min(_close(Ra, ta, Rb, tb) for Rb, tb in b) <= TOL

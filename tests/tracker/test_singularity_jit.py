"""The compiled quality stage (tracker.singularity_jit) against the NumPy path, same poses.

The kernels are called directly, so without numba (their pure-Python bodies) the same
assertions run; the dispatch of ``analyze``/``analyze_pose``/``cylinder_distance_of`` is
checked on top. Tolerances (the NumPy path is the reference):

- singular values (Jacobi against LAPACK): 1e-12 of the largest; so interaction_min_sv
  (smallest / largest) and 1 / interaction_cond to 1e-10 absolute;
- everything else is the same plain-float code compiled: 1e-12 (relative for
  cylinder_distance and gap_translation, absolute for the dimensionless rest);
- inf, 0, NaN and n_solutions identical.
"""

import math

import numpy as np
import pytest

from tracker import jit, p3p, singularity, singularity_jit
from tracker.marks import TOOL_TRIANGLE
from tracker.sim.problems import random_rotations

SV_TOL = 1e-10
TOL = 1e-12
X = np.ascontiguousarray(TOOL_TRIANGLE, dtype=np.float64)


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    """Compile or load the kernels once for the module (a cached load: ~0.2 s)."""
    jit.warm_up(("tracker.singularity_jit",))


def _look_at(C, target, rng):
    """(R, t) of a camera at C looking at target (x_cam = R x + t), random roll."""
    z = target - C
    z /= np.linalg.norm(z)
    x = np.cross(rng.normal(size=3), z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ C


def _at_distance(s, rng, P=X):
    """A pose of a camera at cylinder distance s (random height and azimuth) of P."""
    centre, rho, n = singularity.circumcircle(P)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    phi = rng.uniform(0, 2 * np.pi)
    C = centre + rho * (1 + s) * (np.cos(phi) * u + np.sin(phi) * v)
    C = C + rng.uniform(0.1, 1.5) * n * rng.choice([-1.0, 1.0])
    return _look_at(C, P.mean(axis=0), rng)


def _random_pose(rng):
    """Anywhere 0.15–1.5 m from the triangle, looking at it (maybe a little off)."""
    d = rng.normal(size=3)
    C = X.mean(axis=0) + rng.uniform(0.15, 1.5) * d / np.linalg.norm(d)
    return _look_at(C, X.mean(axis=0) + rng.normal(scale=0.05, size=3), rng)


def _others(rng, R, t, k):
    """k poses near (R, t): small rotations and shifts, as other P3P branches are."""
    out = []
    for Rj in random_rotations(rng, k):
        # a fraction of a random rotation: Rj^a by its axis-angle (Rodrigues)
        w = rng.uniform(0.0, 0.5) * _axis_angle(Rj)
        out.append((_rodrigues(w) @ R, t + rng.normal(scale=0.02, size=3)))
    return out


def _axis_angle(R):
    a = math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0))))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(w)
    return w / n * a if n > 0 else np.zeros(3)


def _rodrigues(w):
    a = np.linalg.norm(w)
    if a == 0:
        return np.eye(3)
    k = w / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def _cases():
    """(name, X, R, t, others): seeded poses of every kind the quality stage meets."""
    rng = np.random.default_rng(16)
    cases = []
    for i in range(40):
        R, t = _random_pose(rng)
        cases.append((f"random{i}", X, R, t, _others(rng, R, t, i % 4)))
    for i, s in enumerate([0.0, 0.0, 1e-12, -1e-9, 1e-6, -1e-4, 1e-2, -0.5, -1.0 + 1e-9, 3.0]):
        R, t = _at_distance(s, rng)
        cases.append((f"cylinder{i}({s:g})", X, R, t, _others(rng, R, t, i % 4)))
    for i, eps in enumerate([0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-3]):
        Xc = X.copy()
        Xc[2] = Xc[0] + 0.7 * (Xc[1] - Xc[0]) + eps * rng.normal(size=3)
        R, t = _random_pose(rng)
        cases.append((f"collinear{i}({eps:g})", Xc, R, t, _others(rng, R, t, 3 - i % 4)))
    for i in range(6):
        R, t = _random_pose(rng)
        # all behind the camera, or the triangle straddling the image plane
        t = t - np.array([0.0, 0.0, (2.0 if i % 2 else 1.0) * (t[2] + 0.01 * i)])
        cases.append((f"behind{i}", X, R, t, _others(rng, R, t, i % 4)))
    # the others as the real P3P solutions of the pose's own image
    n_real = 0
    while n_real < 12:
        R, t = _random_pose(rng)
        P = X @ R.T + t
        if not (P[:, 2] > 0).all():
            continue
        sols = p3p.solve(X, P[:, :2] / P[:, 2:])
        if not sols:
            continue
        j = int(np.argmin([np.abs(Rs - R).max() for Rs, _ in sols]))
        others = [s for i, s in enumerate(sols) if i != j]
        cases.append((f"p3p{n_real}({len(sols)})", X, *sols[j], others))
        n_real += 1
    # the translation as a column, and integer input (normalised before the kernel)
    R, t = _random_pose(rng)
    cases.append(("t-column", X, R, t[:, None], [(R, t[:, None] + 0.01)]))
    cases.append(("integers", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.eye(3, dtype=int),
                  np.array([0, 0, 2]), [(np.eye(3, dtype=int), np.array([1, 0, 2]))]))  # fmt: skip
    # Z ~ 1e-300: an interaction matrix with ±inf (NaN singular values) and with NaN.
    Xz = np.array([[1.0, 0.0, 1e-300], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    cases.append(("overflow-inf", Xz, np.eye(3), np.zeros(3), []))
    cases.append(("overflow-nan", Xz * [1e10, 1, 1], np.eye(3), np.zeros(3), []))
    return cases


CASES = _cases()
IDS = [c[0] for c in CASES]


def _reference(X, R, t, others):
    with jit.numpy_path():
        return singularity.analyze(X, R, t, others)


def _kernel(X, R, t, others):
    """The kernel analyze_rt_into on the stacked poses (also without numba)."""
    Rs = np.array([R, *(o[0] for o in others)], dtype=np.float64)
    ts = np.array([np.ravel(t), *(np.ravel(o[1]) for o in others)], dtype=np.float64)
    out = np.empty(8)
    with np.errstate(all="ignore"):  # the pure-Python body on NumPy scalars, when no numba
        singularity_jit.analyze_rt_into(np.ascontiguousarray(X, dtype=np.float64), Rs, ts, out)
    return singularity.quality_of(out)


def _assert_same(got, ref):
    """got (kernel) equals ref (NumPy path) to the module docstring's tolerances."""
    assert got.n_solutions == ref.n_solutions
    for name in ("cylinder_distance", "gap_translation"):
        a, b = getattr(got, name), getattr(ref, name)
        _same_special(name, a, b)
        if math.isfinite(b):
            assert abs(a - b) <= TOL * max(1.0, abs(b)), (name, a, b)
    for name in ("jacobian_kappa", "collinearity", "gap_rotation"):
        a, b = getattr(got, name), getattr(ref, name)
        _same_special(name, a, b)
        if math.isfinite(b):
            assert abs(a - b) <= TOL, (name, a, b)
    _same_special("interaction_min_sv", got.interaction_min_sv, ref.interaction_min_sv)
    if not math.isnan(ref.interaction_min_sv):
        assert abs(got.interaction_min_sv - ref.interaction_min_sv) <= SV_TOL
    # cond = 1 / min_sv, up to which of them was computed: compare the reciprocals
    assert abs(1.0 / got.interaction_cond - 1.0 / ref.interaction_cond) <= SV_TOL
    if ref.interaction_min_sv == 0.0 or math.isnan(ref.interaction_min_sv):
        assert got.interaction_cond == ref.interaction_cond == math.inf


def _same_special(name, a, b):
    """inf, NaN and exact zero: identical (the NumPy path's 'not computed' values)."""
    if math.isnan(b) or math.isinf(b) or b == 0.0:
        assert (math.isnan(a) and math.isnan(b)) or a == b, (name, a, b)


def test_the_cases_cover_each_kind():
    """Guard against a generator that silently stopped making the hard cases."""
    refs = {name: _reference(*case) for name, *case in CASES if name != "overflow-nan"}
    assert sum(q.interaction_min_sv < 1e-12 for q in refs.values() if q.n_solutions) >= 2
    assert sum(q.interaction_cond == math.inf for q in refs.values()) >= 6
    assert sum(q.collinearity == 0.0 for q in refs.values()) >= 4
    assert {q.n_solutions for q in refs.values()} == {1, 2, 3, 4}
    assert any(name.startswith("p3p") and q.n_solutions >= 2 for name, q in refs.items())
    assert math.isnan(refs["overflow-inf"].interaction_min_sv)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_kernel_gives_the_numpy_paths_quality(case):
    _, X_, R, t, others = case
    if case[0] == "overflow-nan":
        with pytest.raises(np.linalg.LinAlgError):
            _reference(X_, R, t, others)
        with pytest.raises(np.linalg.LinAlgError):
            _kernel(X_, R, t, others)
        return
    _assert_same(_kernel(X_, R, t, others), _reference(X_, R, t, others))


@pytest.mark.parametrize("case", CASES[:: len(CASES) // 12], ids=IDS[:: len(CASES) // 12])
def test_dispatch_and_the_4x4_form(case):
    """analyze (numba on when it imports) and analyze_pose on 4×4 poses: the reference's
    record; analyze_pose's kernel (analyze_into) too."""
    _, X_, R, t, others = case
    ref = _reference(X_, R, t, others)

    def T_of(Rj, tj):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rj, np.ravel(tj)
        return T

    T = T_of(R, t)
    Ts = np.array([T_of(*o) for o in others]).reshape(-1, 4, 4)
    _assert_same(singularity.analyze(X_, R, t, others), ref)
    _assert_same(singularity.analyze_pose(X_, T, Ts), ref)
    _assert_same(singularity.analyze_pose(X_, T[:3], Ts[:, :3]), ref)
    with jit.numpy_path():
        assert singularity.analyze_pose(X_, T, Ts) == ref
    out = np.empty(8)
    with np.errstate(all="ignore"):
        singularity_jit.analyze_into(np.ascontiguousarray(X_, dtype=np.float64), T, Ts, out)
    _assert_same(singularity.quality_of(out), ref)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_cylinder_distance_of(case):
    name, X_, R, t, _ = case
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    X_ = np.ascontiguousarray(X_, dtype=np.float64)
    with jit.numpy_path():
        ref = singularity.cylinder_distance_of(X_, T)
    with np.errstate(all="ignore"):
        got = singularity_jit.cylinder_distance_of(X_, T)
    _same_special("s", got, ref)
    assert abs(got - ref) <= TOL * max(1.0, abs(ref))
    assert singularity.cylinder_distance_of(X_, T) == got
    # the analyze record's distance is the same number where the pose is in front
    if name == "overflow-nan":
        return
    q = _reference(X_, R, t, [])
    if q.interaction_cond < math.inf:
        assert q.cylinder_distance == ref


def _test_matrices():
    rng = np.random.default_rng(7)
    out = [np.eye(6), np.zeros((6, 6)), np.diag([1.0, 1e-3, 1e-8, 1e-12, 1e-16, 0.0])]
    for _ in range(40):
        out.append(rng.normal(size=(6, 6)))
    for k in range(1, 6):  # rank k, and graded (condition numbers up to ~1e15)
        out.append(rng.normal(size=(6, k)) @ rng.normal(size=(k, 6)))
        U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        out.append(U @ np.diag(np.logspace(0, -3 * k, 6)) @ V.T)
    return out


def test_jacobi_singular_values_are_lapacks():
    """All six singular values, to 1e-12 of the largest, in few sweeps."""
    worst, sweeps = 0.0, []
    for A in _test_matrices():
        ref = np.linalg.svd(A, compute_uv=False)
        got = np.empty(6)
        sweeps.append(singularity_jit.singular_values_into(A.copy(), got))
        worst = max(worst, np.abs(got - ref).max() / max(ref[0], 1e-300))
    assert worst <= 1e-12, worst
    assert min(sweeps) >= 1 and max(sweeps) <= 12, sweeps


def test_the_numpy_path_is_unchanged():
    """The shared helpers rewritten for numba (tuples, loops) give the earlier code's
    exact numbers: checked against a plain re-statement of it on the random cases."""
    for name, X_, R, t, others in CASES[:40]:
        P = (np.asarray(X_, dtype=np.float64) @ np.asarray(R).T + np.ravel(t)).tolist()
        lam = [math.sqrt(sum(c * c for c in p)) for p in P]
        y = [[c / n for c in p] for p, n in zip(P, lam, strict=True)]
        c12, c13, c23 = (sum(a * b for a, b in zip(y[i], y[j], strict=True))
                         for i, j in ((0, 1), (0, 2), (1, 2)))  # fmt: skip
        l1, l2, l3 = lam
        J = [[l1 - c12 * l2, l2 - c12 * l1, 0.0], [l1 - c13 * l3, 0.0, l3 - c13 * l1],
             [0.0, l2 - c23 * l3, l3 - c23 * l2]]  # fmt: skip
        det = np.linalg.det(np.array(J))
        kappa = abs(det) / math.prod(math.sqrt(sum(v * v for v in row)) for row in J)
        q = _reference(X_, R, t, others)
        assert q.jacobian_kappa == pytest.approx(kappa, rel=1e-9, abs=1e-15), name
        for Ro, _ in others:
            Rl, Rol = np.asarray(R).tolist(), np.asarray(Ro).tolist()
            tr = sum(Rl[k][i] * Rol[k][i] for i in range(3) for k in range(3))
            assert singularity.angle_between(Rl, Rol) == math.acos(
                max(-1.0, min(1.0, 0.5 * (tr - 1.0)))
            )

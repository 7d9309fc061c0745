"""The common-frame kernel (tracker.pose_jit) against the pipeline's general path.

Two pipelines see the same frames and priors, one with ``common_kernel`` off: every
result must be the same bit for bit (the kernel calls the general path's own kernels, in
its order). Frames outside the common case must be handed to the general path, each for
its reason. Without numba the kernel's pure-Python body runs in the same tests (the
pipeline's gate is opened for it).
"""

import numpy as np
import pytest

from tracker import jit
from tracker import pipeline as pl_mod
from tracker import pose_jit as pk
from tracker.checks import LAST_ROW_TOL, MAX_TRANSLATION_M, ROTATION_TOL, rigid_problem
from tracker.pipeline import Pipeline
from tracker.schema import Status
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera, demo_rig
from tracker.transforms import R_from_rotvec, make_T

CAM = demo_camera(640, 480)
RIG = demo_rig()


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    jit.warm_up(("tracker.pose_jit",))


@pytest.fixture(autouse=True)
def _gate_open(monkeypatch):
    """The pipeline takes the kernel only when numba runs: without it, open the gate so
    the kernel's Python body is what runs (the other modules keep their NumPy path)."""
    if not jit.enabled():
        gate = {"enabled": staticmethod(lambda: True), "array_arg": staticmethod(jit.array_arg)}
        monkeypatch.setattr(pl_mod, "jit", type("J", (), gate))


def _frames(n: int, seed: int, max_tilt_deg: float = 60.0):
    T = tj.smooth_random(
        n, 60.0, seed=seed, depth=(0.35, 0.8), lateral=0.15, max_tilt=np.radians(max_tilt_deg)
    )
    imgs = [
        rd.render(rd.Scene(CAM, T_cam_tool=t, effects=rd.Effects(noise_sigma=2, seed=seed + i)))
        for i, t in enumerate(T)
    ]
    return imgs, RIG.report(T)


def _pair() -> tuple[Pipeline, Pipeline]:
    a, b = (
        Pipeline(CAM, rd.TOOL_TRIANGLE, T_base_cam=RIG.T_base_cam, T_tcp_tool=RIG.T_tcp_tool)
        for _ in range(2)
    )
    b.common_kernel = False
    return a, b


def _equal(x, y) -> bool:
    """Bit for bit with numba. Without it the kernel's Python body meets the general
    path's NumPy calls, which round otherwise: then to 1e-9 relative."""
    if jit.enabled():
        return np.array_equal(x, y)
    return np.allclose(x, y, rtol=1e-9, atol=1e-9 * np.abs(x).max())


def _same(a, b, where: str) -> None:
    assert a.status == b.status, where
    assert a.chosen_index == b.chosen_index and a.selected_by == b.selected_by, where
    for name in ("T_cam_tool", "T_base_tool", "covariance", "vertices_px", "vertex_cov_px"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), (where, name)
        if x is not None:
            assert _equal(x, y), (where, name, np.abs(x - y).max())
    assert len(a.all_candidates) == len(b.all_candidates), where
    for x, y in zip(a.all_candidates, b.all_candidates, strict=True):
        assert _equal(x, y), where
    qa, qb = a.quality, b.quality
    assert qa.keys() == qb.keys(), where
    for k, x in qa.items():
        y = qb[k]
        if isinstance(x, float) and isinstance(y, float):
            assert _equal(np.array(x), np.array(y)), (where, k, x, y)
        else:
            assert x == y, (where, k, x, y)


def _run(imgs, priors, a: Pipeline, b: Pipeline) -> None:
    for i, (img, prior) in enumerate(zip(imgs, priors, strict=True)):
        t = i * 16_666_667
        _same(a.process(img, t, i, prior), b.process(img, t, i, prior), f"frame {i}")


@pytest.mark.parametrize("seed", [3, 11])
def test_common_frames_are_the_general_paths_bit_for_bit(seed):
    imgs, priors = _frames(80, seed)
    a, b = _pair()
    _run(imgs, priors, a, b)
    done = a.common_frames[pk.DONE]
    # Every frame but the first (an acquisition) is a common one on this motion.
    assert done >= 0.9 * (len(imgs) - 1), a.common_frames
    assert b.common_frames == [0] * 5


def test_frames_outside_the_common_case_go_to_the_general_path():
    """Near fronto-parallel (tilt ≤ 6°) the two branches are about as likely (the MAP
    from several starts decides) or the MAP lies along a valley more than one linear
    step away (iterated): both kernels' answers occur, and the general path decides
    those frames as it always has."""
    imgs, priors = _frames(24, 5, max_tilt_deg=6.0)
    a, b = _pair()
    _run(imgs, priors, a, b)
    counts = a.common_frames
    assert counts[pk.LONG_STEP] > 0 and counts[pk.NOT_DECISIVE] > 0, counts


def test_the_kernels_constants_are_the_pipelines():
    assert pk.MAX_LOG_RATIO == pl_mod._MAX_LOG_RATIO


def test_without_a_prior_or_tracking_nothing_changes():
    """No prior (continuity decides), or a frame the detector acquired: the kernel is
    not asked (its counts stay zero) and the results are the general path's."""
    imgs, priors = _frames(12, 8)
    a, b = _pair()
    _run(imgs, [None] * len(imgs), a, b)
    assert a.common_frames == [0] * 5
    a.reset()
    b.reset()
    _run(imgs[:1], priors[:1], a, b)  # the first frame after a reset is acquired
    assert a.common_frames == [0] * 5


def _rotation(rng) -> np.ndarray:
    return R_from_rotvec(rng.normal(size=3))


def test_rigid_ok_says_yes_exactly_when_rigid_problem_does():
    rng = np.random.default_rng(4)
    cases = []
    for _ in range(400):
        T = make_T(_rotation(rng), rng.uniform(-1, 1, 3))
        kind = rng.integers(8)
        if kind == 1:  # rotations noisy around the tolerance
            T[:3, :3] += rng.normal(scale=ROTATION_TOL * rng.uniform(0.1, 2.0), size=(3, 3))
        elif kind == 2:
            T[3, rng.integers(4)] += LAST_ROW_TOL * rng.uniform(0.5, 2.0) * rng.choice([-1, 1])
        elif kind == 3:
            T[rng.integers(3), 3] = MAX_TRANSLATION_M * rng.uniform(0.999, 1.001)
        elif kind == 4:
            T[rng.integers(4), rng.integers(4)] = rng.choice([np.nan, np.inf, -np.inf])
        elif kind == 5:
            T[:3, 0] *= -1.0  # a reflection
        elif kind == 6:
            T[:3, :3] *= 1e200  # an overflow in the products
        cases.append(T)
    with np.errstate(over="ignore", invalid="ignore"):  # the Python body's, without numba
        answers = [(bool(pk.rigid_ok(T, LAST_ROW_TOL, ROTATION_TOL, MAX_TRANSLATION_M)),
                    rigid_problem(T) is None) for T in cases]  # fmt: skip
    assert all(x == y for x, y in answers)
    assert 0 < sum(y for _, y in answers) < len(answers)  # both answers occur


def test_a_bad_prior_is_refused_with_the_checks_words():
    imgs, priors = _frames(3, 2)
    a, b = _pair()
    bad = priors[2].copy()
    bad[0, 0] = np.nan
    _run(imgs[:2], priors[:2], a, b)
    ra, rb = a.process(imgs[2], 10**9, 2, bad), b.process(imgs[2], 10**9, 2, bad)
    _same(ra, rb, "bad prior")
    assert ra.status == Status.AMBIGUOUS and a.last_bad_prior == "contains NaN or infinity"


def test_the_published_covariance_is_the_numpy_paths():
    """``schema._published_covariance`` on the kernel against its NumPy body: the same
    36 numbers to rounding (the kernel turns the blocks in its own order) in both frames,
    and the same refusals (not finite, not positive definite)."""
    from tracker import schema

    imgs, priors = _frames(10, 6)
    a, _ = _pair()
    results = [a.process(img, i * 16_666_667, i, p) for i, (img, p) in
               enumerate(zip(imgs, priors, strict=True))]  # fmt: skip
    checked = 0
    for r in results:
        if r.covariance is None:
            continue
        for frame in ("base", "camera"):
            fast = schema._published_covariance(r, frame)
            with jit.numpy_path():
                slow = schema._published_covariance(r, frame)
            assert (fast is None) == (slow is None)
            if fast is not None:
                f, s = np.array(fast), np.array(slow)
                assert np.abs(f - s).max() <= 1e-14 * np.abs(s).max()
                assert np.array_equal(f.reshape(6, 6), f.reshape(6, 6).T)
                checked += 1
    assert checked >= 10
    r = next(r for r in results if r.covariance is not None)
    for spoil in (lambda C: C.__setitem__((2, 2), np.nan), lambda C: C.__setitem__((0, 0), -1.0)):
        C = r.covariance.copy()
        spoil(C)
        r.covariance = C
        assert schema._published_covariance(r, "base") is None
        with jit.numpy_path():
            assert schema._published_covariance(r, "base") is None


def test_the_frame_path_calls_only_what_warm_up_compiled():
    """The kernels see at run time only the argument types their warm-up compiled (a new
    one would compile for seconds on a frame): read-only inputs (a camera's buffer, a
    frozen prior, points from a read-only array) included."""
    from tracker import schema

    took = jit.warm_up(("tracker.pose_jit",))
    if not jit.enabled():
        assert took == {}
        return
    kernels = (
        pk.tracked_prior_kernel, pk.rigid_ok, pk.published_cov_kernel, pk.map_prior,
        pk.compose_into,
    )  # fmt: skip
    assert [len(k.signatures) for k in kernels] == [1] * len(kernels)
    imgs, priors = _frames(6, 9)
    X = np.array(rd.TOOL_TRIANGLE, dtype=np.float64)
    X.setflags(write=False)
    pl = Pipeline(CAM, X, T_base_cam=RIG.T_base_cam, T_tcp_tool=RIG.T_tcp_tool)
    for i, (img, prior) in enumerate(zip(imgs, priors, strict=True)):
        img.setflags(write=False)
        prior = prior.copy()
        prior.setflags(write=False)
        res = pl.process(img, i * 16_666_667, i, prior)
        schema.encode(schema.pose_message(res, "cam", i))
    assert pl.common_frames[pk.DONE] >= 4
    assert [len(k.signatures) for k in kernels] == [1] * len(kernels)  # no compile in the run

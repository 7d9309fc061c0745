"""The shared boundary checks: rigid transforms, numbers of a shape, cameras, refusal
counting; never raising, whatever they are given."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tracker import checks
from tracker.checks import Refusals, camera_problem, numbers_problem, rigid_problem
from tracker.sim.problems import random_rotations
from tracker.transforms import make_T

#: Any value JSON (or a careless caller) can produce: NaN, infinities, huge integers,
#: nested lists and objects.
anything = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner, max_size=4)
    ),
    max_leaves=40,
)


def _rigid(seed: int = 0, t=(0.1, -0.2, 0.9)):
    return make_T(random_rotations(np.random.default_rng(seed), 1)[0], t)


@given(anything)
def test_the_checks_never_raise_and_refuse_all_but_numbers(v):
    for check in (
        rigid_problem,
        checks.rotation_problem,
        checks.number_problem,
        lambda x: numbers_problem(x, (3,)),
        lambda x: camera_problem(x, x, x, x),
    ):
        assert isinstance(check(v), str | None)
    assert rigid_problem(v) is not None  # nothing this strategy makes is 4×4


@given(st.integers(0, 10_000), st.lists(st.floats(-999.0, 999.0), min_size=3, max_size=3))
def test_every_rigid_transform_passes_as_array_lists_and_float32(seed, t):
    T = _rigid(seed, t)
    assert rigid_problem(T) is None
    assert rigid_problem(T.tolist()) is None
    assert rigid_problem(T.astype(np.float32)) is None  # ~1e-7 off orthonormal
    assert rigid_problem(np.round(T, 6).tolist()) is None  # typed into a config file


@pytest.mark.parametrize(
    ("edit", "why"),
    [
        (lambda T: T.__setitem__((0, 0), math.nan), "NaN or infinity"),
        (lambda T: T.__setitem__((2, 3), math.inf), "NaN or infinity"),
        (lambda T: T.__setitem__((1, 2), -math.inf), "NaN or infinity"),
        (lambda T: T.__setitem__(slice(None), math.nan), "NaN or infinity"),
        (lambda T: T[:3, :3].__imul__(1.001), "not a rotation"),  # scaled
        (lambda T: T.__setitem__((0, 1), T[0, 1] + 1e-4), "not a rotation"),  # sheared
        (lambda T: T[:, 2].__imul__(-1.0), "det"),  # a reflection: orthonormal, det −1
        (lambda T: T.__setitem__((3, 0), 0.1), "last row"),
        (lambda T: T.__setitem__((0, 3), 1500.0), "beyond ±1000 m"),  # millimetres
        (lambda T: T.__setitem__((2, 3), 1e300), "beyond"),
    ],
)
def test_what_is_not_a_rigid_transform_is_named(edit, why):
    T = _rigid(3)
    edit(T)
    assert why in rigid_problem(T)
    assert why in rigid_problem(T.tolist())


@pytest.mark.parametrize(
    "value",
    [
        None,
        "eye",
        [[1, 0], [0, 1]],
        [[1, 0, 0, 0]] * 3,
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1], [0, 0, 0, 1]],  # ragged
        [[True, False, False, False]] * 4,
        [[10**400, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],  # over a float
        [[[1.0]] * 4] * 4,  # a level too deep
        np.eye(4).astype(str),
        np.eye(3),
    ],
)
def test_malformed_matrices_are_refused_not_raised(value):
    assert isinstance(rigid_problem(value), str)


def test_deep_nesting_is_walked_only_as_deep_as_the_shape():
    v: list = [0.0]
    for _ in range(100_000):
        v = [v]
    assert "expected 4×4" in rigid_problem(v)
    assert numbers_problem(v, (1,)) == "expected numbers only"


K = [[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    ("K", "D", "w", "h", "why"),
    [
        ([[math.nan, 0, 319.5], [0, 800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "NaN"),
        ([[0.0, 0, 319.5], [0, 800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "focal"),
        ([[800, 0, 319.5], [0, -800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "focal"),
        ([[1e300, 0, 319.5], [0, 800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "focal"),
        ([[800, 0, 5000.0], [0, 800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "principal point"),
        ([[800, 0, math.inf], [0, 800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "NaN"),
        ([[800, 0.3, 319.5], [0, 800, 239.5], [0, 0, 1]], [0] * 5, 640, 480, "skew"),
        ([[800, 0, 319.5], [0, 800, 239.5], [0, 0, 2]], [0] * 5, 640, 480, "form"),
        (K, [math.nan, 0, 0, 0, 0], 640, 480, "distortion_coefficients"),
        (K, [1e6, 0, 0, 0, 0], 640, 480, "distortion_coefficients"),
        (K, [0] * 6, 640, 480, "distortion_coefficients"),
        (K, [0] * 5, 10**9, 480, "image_width"),
        (K, [0] * 5, 640, 0, "image_height"),
        (K, [0] * 5, 640.0, 480, "image_width"),
        (K, [0] * 5, True, 480, "image_width"),
    ],
)
def test_impossible_cameras_are_named_by_field(K, D, w, h, why):
    assert why in camera_problem(K, D, w, h)


def test_a_real_camera_passes():
    assert camera_problem(K, [-0.31, 0.12, 0.0012, -0.0009, -0.021], 640, 480) is None
    assert camera_problem(np.array(K), np.zeros((1, 5)), np.int64(640), 480) is None


def test_refusals_log_the_first_then_once_per_interval_with_the_count():
    r = Refusals(interval_ns=1_000)
    assert r.refuse("a", 0) == 1  # the first: log it
    assert [r.refuse("b", t) for t in (10, 20, 999)] == [None, None, None]
    assert r.refuse("c", 1_000) == 4  # the interval passed: the three since, and this one
    assert r.refuse("d", 1_500, n=5) is None
    assert (r.count, r.last) == (10, "d")

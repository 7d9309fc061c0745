import cv2
import numpy as np
import pytest

from tracker import p4p
from tracker.transforms import R_from_rotvec, make_T, pose_error

# The seed's base rectangle (7.8 × 4.3 cm), robot frame at its centre.
RECT = np.array(
    [[-0.0215, -0.039, 0.0], [0.0215, -0.039, 0.0], [-0.0215, 0.039, 0.0], [0.0215, 0.039, 0.0]]
)


def _views(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        tilt = R_from_rotvec(np.r_[rng.normal(scale=0.5, size=2), 0.0])
        spin = R_from_rotvec([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
        R = tilt @ np.diag([1.0, -1.0, -1.0]) @ spin
        t = np.r_[rng.uniform(-0.1, 0.1, 2), rng.uniform(0.3, 1.0)]
        yield R, t


def test_exact_data_gives_the_pose():
    for R, t in _views(300):
        P = RECT @ R.T + t
        T = p4p.solve(RECT, P[:, :2] / P[:, 2:], refine=False)
        dt, dr = pose_error(T, make_T(R, t))
        assert dt < 1e-9 and dr < 1e-9


def _rms(T, m):
    P = RECT @ T[:3, :3].T + T[:3, 3]
    return np.sqrt(np.mean((P[:, :2] / P[:, 2:] - m) ** 2))


def test_agrees_with_ippe_under_noise():
    # 0.3 px corner noise on a 7.8 × 4.3 cm rectangle at 0.3–1 m: the planar two-fold
    # ambiguity is real at this size, so compare the reprojection error first.
    rng = np.random.default_rng(4)
    f = 800.0
    worse = close = 0
    n = 200
    for R, t in _views(n, seed=1):
        P = RECT @ R.T + t
        m = P[:, :2] / P[:, 2:] + rng.normal(scale=0.3 / f, size=(4, 2))
        ours = p4p.solve(RECT, m)
        ok, rv, tv = cv2.solvePnP(RECT, m, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
        assert ok
        ref = make_T(cv2.Rodrigues(rv)[0], tv.ravel())
        worse += _rms(ours, m) > _rms(ref, m) + 1e-9
        dt, dr = pose_error(ours, ref)
        close += dt < 2e-3 and dr < np.radians(1.0)
    assert worse <= 0.02 * n
    assert close >= 0.9 * n  # measured 186/200; the rest sit on a flat cost valley


def test_any_planar_frame_works():
    # Points not in the z = 0 plane of their frame, in an arbitrary order of corners.
    T_obj = make_T(R_from_rotvec([0.3, -0.7, 1.1]), [0.2, -0.1, 0.05])
    X = RECT[[3, 0, 2, 1]] @ T_obj[:3, :3].T + T_obj[:3, 3]
    for R, t in _views(20, seed=2):
        T_true = make_T(R, t) @ np.linalg.inv(T_obj)
        P = X @ T_true[:3, :3].T + T_true[:3, 3]
        T = p4p.solve(X, P[:, :2] / P[:, 2:], refine=False)
        assert max(pose_error(T, T_true)) < 1e-9


@pytest.mark.parametrize(
    "X",
    [
        RECT + np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0.01]]),  # not coplanar
        np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0.0]]),  # three collinear
        np.zeros((4, 3)),
        RECT * np.nan,
    ],
)
def test_degenerate_input_gives_none(X):
    m = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [0.1, 0.1]])
    assert p4p.solve(X, m) is None

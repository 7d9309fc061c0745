"""Two cameras' relative pose: from exact corners seen by both (with the intrinsics
refined from a poor start, or kept), and a pair numbered differently in the two images
dropped."""

import numpy as np
import pytest

from tracker.calib import intrinsics as ci
from tracker.calib import stereo as cs
from tracker.camera import CameraModel
from tracker.sim import boards as sb
from tracker.sim import render as rd
from tracker.transforms import R_from_rotvec, inv, make_T, pose_error

CAM0 = sb.webcam(name="left")
CAM1 = CameraModel(
    K=np.array([[598.0, 0, 316.1], [0, 596.2, 241.9], [0, 0, 1]]),
    D=[-0.27, 0.08, -0.0004, 0.0007, 0.0], name="right",
)  # fmt: skip
T01 = make_T(R_from_rotvec([0.01, -0.14, 0.025]), [0.12, 0.004, -0.008])
BOARD = ci.Board(9, 6, 0.025)


@pytest.fixture(scope="module")
def pairs():
    rng = np.random.default_rng(2)
    poses = sb.stereo_poses(CAM0, CAM1, T01, rd.Checkerboard(9, 6, 0.025), 14, seed=2)
    X = BOARD.points()
    px0 = [rd.project_points(CAM0, T, X) + rng.normal(0, 0.02, (54, 2)) for T in poses]
    px1 = [rd.project_points(CAM1, inv(T01) @ T, X) + rng.normal(0, 0.02, (54, 2)) for T in poses]
    return [X] * len(poses), px0, px1


def off(cam: CameraModel, f: float) -> CameraModel:
    """The camera with its focal lengths and principal point off by the fraction f."""
    K = cam.K.copy()
    K[:2] *= 1 + f
    K[2] = [0, 0, 1]
    return CameraModel(K, cam.D * (1 - f), cam.width, cam.height, cam.name)


def test_the_relative_pose_and_both_lenses_come_back_from_a_poor_start(pairs):
    res = cs.calibrate(*pairs, off(CAM0, 0.004), off(CAM1, -0.004))
    dt, dr = pose_error(res.T_cam0_cam1, T01)
    assert dt < 2e-4 and np.degrees(dr) < 0.02
    for got, want in ((res.cam0, CAM0), (res.cam1, CAM1)):
        assert np.allclose(got.K, want.K, rtol=1e-3) and got.name == want.name
    assert res.used == tuple(range(14)) and res.view_rms.shape == (14, 2)
    assert 0.02 < res.rms < 0.035  # the noise put in


def test_intrinsics_kept_are_returned_as_given(pairs):
    res = cs.calibrate(*pairs, CAM0, CAM1, keep_intrinsics=True)
    assert res.cam0.K.tolist() == CAM0.K.tolist() and res.cam1.D.tolist() == CAM1.D.tolist()
    dt, dr = pose_error(res.T_cam0_cam1, T01)
    assert dt < 2e-4 and np.degrees(dr) < 0.02


def test_a_pair_numbered_differently_in_the_two_images_is_dropped(pairs):
    obj, px0, px1 = pairs
    px1 = list(px1)
    px1[4] = px1[4][::-1].copy()  # camera 1 numbered this board from the other end
    res = cs.calibrate(obj, px0, px1, CAM0, CAM1)
    assert [d.index for d in res.dropped] == [4] and 4 not in res.used
    assert np.nanmax(res.view_rms[4]) > 10
    dt, dr = pose_error(res.T_cam0_cam1, T01)
    assert dt < 2e-4 and np.degrees(dr) < 0.02


def test_too_few_pairs_is_an_error(pairs):
    obj, px0, px1 = pairs
    with pytest.raises(ValueError, match="need at least 3"):
        cs.calibrate(obj[:2], px0[:2], px1[:2], CAM0, CAM1)


def test_rotation_deg():
    assert cs.rotation_deg(make_T(R_from_rotvec([0, 0.1, 0]), [1, 2, 3])) == pytest.approx(
        np.degrees(0.1)
    )

"""The camera's pose and the mark's on the flange together: ``T_base_cam`` and
``T_tcp_tool`` from the mark's candidates and the robot's reports (robot-world /
hand-eye calibration, with the camera fixed beside the robot and the mark on the tool).

With ``Y = T_cam_base`` and ``X = T_tcp_tool`` unknown, frame i's true candidate is
``C_i = Y @ B_i @ X`` (``B_i = T_base_tcp``). Which of a frame's 2–4 candidates (per
labelling) is the true one is not known, and without ``T_base_cam`` no single frame
can say. Two frames can: ``inv(C_i) @ C_j = inv(X) @ inv(B_i) @ B_j @ X``, so the
camera's relative motion has the robot's rotation angle and its translation along the
rotation axis (the screw invariants). The RANSAC takes three frames whose robot motions
turn about different axes, keeps the candidate triples that pass the invariants, solves
each for X (the rotation axes aligned, then the translations by least squares) and Y,
and counts the frames that have a candidate within wide gates of ``Y @ B_i @ X``; each
new best is refitted on its frames and counted again within the normal gates. Then, as
for the tool alone (:mod:`tracker.calib.tool`), the pick and the fit alternate: the
closed form of ``cv2.calibrateRobotWorldHandEye`` (Shah's) on the picked candidates,
then Gauss–Newton on the tool-frame residuals of both transforms.

What it needs from the motion: rotations about at least two different axes (a robot that
only translates, or turns about one axis, leaves part of X and Y undetermined).

Arrays in, arrays out: transforms are 4×4 (stacks (N, 4, 4)), metres and radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from tracker._types import F64
from tracker.calib.tool import (
    FrameResiduals,
    Gates,
    Stacked,
    chosen_poses,
    gauss_newton,
    perturb,
    pick,
    residual_scale,
    residuals,
    sigmas,
)
from tracker.transforms import inv, make_T, rotvec_from_R, skew

#: The minimal solution from three noisy frames predicts the others only roughly: its
#: consensus is counted within the gates times this, then refitted.
WIDE = 3.0


@dataclass(frozen=True)
class HandEyeCalibration:
    """T_base_cam, T_tcp_tool (4×4) and how they were found.

    sigma_*: 1σ standard errors (m, rad; norm over the axes) from the scatter of the used
    frames, as if independent (see :class:`tracker.calib.tool.ToolCalibration`).
    consensus: frames within the gates of the best RANSAC hypothesis after its refit.
    """

    T_base_cam: F64
    T_tcp_tool: F64
    frames: FrameResiduals
    sigma_cam_translation: float
    sigma_cam_rotation: float
    sigma_tool_translation: float
    sigma_tool_rotation: float
    consensus: int


class MotionError(ValueError):
    """The robot's rotations are too alike to solve for both transforms."""


def _screw(T: F64) -> tuple[F64, F64]:
    """Rotation angle (rad) and translation along the rotation axis (m) of T (..., 4, 4)."""
    rv = rotvec_from_R(T[..., :3, :3])
    ang = np.linalg.norm(rv, axis=-1)
    axis = rv / np.maximum(ang, 1e-12)[..., None]
    return ang, np.sum(axis * T[..., :3, 3], axis=-1)


def solve_ax_xb(A: F64, B: F64) -> F64:
    """X (4, 4) with A_k @ X = X @ B_k for motions A, B (K ≥ 2, 4, 4) whose rotation axes
    are not all parallel: the rotation aligns B's axes with A's (least squares over the
    axes and their cross product), then (R_A − I) t = R B_t − A_t by least squares."""
    a, b = rotvec_from_R(A[:, :3, :3]), rotvec_from_R(B[:, :3, :3])
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    a = np.vstack([a, np.cross(a[0], a[1])])
    b = np.vstack([b, np.cross(b[0], b[1])])
    U, _, Vt = np.linalg.svd(b.T @ a)
    R = Vt.T @ np.diag([1.0, 1.0, np.linalg.det(Vt.T @ U.T)]) @ U.T
    M = (A[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    rhs = (np.einsum("ij,kj->ki", R, B[:, :3, 3]) - A[:, :3, 3]).ravel()
    return make_T(R, np.linalg.lstsq(M, rhs, rcond=None)[0])


def _mean_pose(T: F64) -> F64:
    """The chordal mean of poses (n, 4, 4): rotations by SVD, translations averaged."""
    U, _, Vt = np.linalg.svd(T[:, :3, :3].sum(0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make_T(R, T[:, :3, 3].mean(0))


def cv2_robot_world(B: F64, C: F64) -> tuple[F64, F64]:
    """``cv2.calibrateRobotWorldHandEye`` (Shah) on robot reports B = T_base_tcp and
    camera poses C = T_cam_tool (n ≥ 3, 4, 4): returns (Y = T_cam_base, X = T_tcp_tool).

    OpenCV's names, for a camera on a gripper and a target in the world, map onto ours
    (camera beside the robot, mark on the TCP) as: world → tool, camera → camera,
    gripper → base, base → TCP; so its ``world2cam`` is T_cam_tool, ``base2gripper`` is
    T_base_tcp, and it returns ``base2world`` = T_tool_tcp and ``gripper2cam`` =
    T_cam_base.
    """
    R_wb, t_wb, R_cg, t_cg = cv2.calibrateRobotWorldHandEye(
        list(C[:, :3, :3]), list(C[:, :3, 3:]), list(B[:, :3, :3]), list(B[:, :3, 3:]),
        method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    )  # fmt: skip
    return make_T(R_cg, t_cg.ravel()), inv(make_T(R_wb, t_wb.ravel()))


def _predict(Y: F64, B: F64, X: F64) -> F64:
    return Y @ B @ X


def _count(Y: F64, X: F64, B: F64, cands: Stacked, gates: Gates, factor: float) -> tuple:
    """(frames with a candidate within factor × gates of Y B_i X, −Σ their best cost)."""
    dt, dr = residuals(_predict(Y, B, X)[cands.frame], cands.C)
    cost = np.maximum(dt / gates.translation, dr / gates.rotation) / factor
    best = np.minimum.reduceat(cost, cands.first[cands.has()])
    inside = best <= 1.0
    return int(inside.sum()), -float(best[inside].sum())


def _motion_ok(B: F64, i: int, j: int, k: int, min_rotation: float) -> bool:
    """Robot motions i→j and i→k each turn by min_rotation and about axes ≥ 15° apart."""
    rv = rotvec_from_R(np.stack([inv(B[i]) @ B[j], inv(B[i]) @ B[k]])[:, :3, :3])
    ang = np.linalg.norm(rv, axis=1)
    if ang.min() < min_rotation:
        return False
    c = abs(float(rv[0] @ rv[1])) / (ang[0] * ang[1])
    return c < math.cos(math.radians(15.0))


def _triples(cands: Stacked, B: F64, f: tuple[int, int, int], gates: Gates) -> list:
    """Index triples into cands.C (one candidate of each frame f) whose pairwise relative
    motions match the robot's screw invariants within the wide gates."""
    idx = [np.flatnonzero(cands.frame == g) for g in f]
    tol_r, tol_t = WIDE * gates.rotation, WIDE * gates.translation

    def ok(p: int, q: int) -> np.ndarray:
        Ci, Cj = cands.C[idx[p]], cands.C[idx[q]]
        rel = inv(Ci)[:, None] @ Cj[None, :]
        ang, pitch = _screw(rel)
        ang_r, pitch_r = _screw(inv(B[f[p]]) @ B[f[q]])
        return (np.abs(ang - ang_r) <= tol_r) & (np.abs(pitch - pitch_r) <= tol_t)

    ok01, ok02, ok12 = ok(0, 1), ok(0, 2), ok(1, 2)
    out = []
    for a, b in zip(*np.nonzero(ok01), strict=True):
        for c in np.flatnonzero(ok02[a] & ok12[b]):
            out.append((idx[0][a], idx[1][b], idx[2][c]))
    return out


def _minimal(cands: Stacked, B: F64, f: tuple[int, int, int], t: tuple) -> tuple[F64, F64]:
    """(Y, X) from three frames f and their candidates t (indices into cands.C)."""
    C = cands.C[list(t)]
    Bf = B[list(f)]
    A = np.stack([inv(Bf[0]) @ Bf[1], inv(Bf[0]) @ Bf[2]])
    Bc = np.stack([inv(C[0]) @ C[1], inv(C[0]) @ C[2]])
    X = solve_ax_xb(A, Bc)
    return _mean_pose(C @ inv(X)[None] @ inv(Bf)), X


def _fit(Y0: F64, X0: F64, B: F64, C: F64, scale: tuple[float, float]) -> tuple:
    """Gauss–Newton from (Y0, X0) on frames B, C (n, 4, 4); (Y, X, covariance (12, 12))."""

    def predict(d: F64) -> F64:
        return _predict(perturb(Y0, d[:6]), B, perturb(X0, d[6:]))

    d, cov = gauss_newton(predict, 12, C, scale)
    return perturb(Y0, d[:6]), perturb(X0, d[6:]), cov


def _refit(
    Y: F64, X: F64, B: F64, cands: Stacked, gates: Gates, factor: float
) -> tuple[F64, F64, FrameResiduals]:
    """Pick within factor × gates of (Y, X), refit on the picked frames."""
    wide = Gates(gates.translation * factor, gates.rotation * factor)
    frames = pick(_predict(Y, B, X), cands, wide)
    idx, C = chosen_poses(cands, frames)
    if len(idx) >= 3:
        Y, X, _ = _fit(Y, X, B[idx], C, (gates.translation, gates.rotation))
    return Y, X, frames


def _ransac(
    B: F64, cands: Stacked, gates: Gates, iterations: int, min_rotation: float, seed: int
) -> tuple[F64, F64, int]:
    rng = np.random.default_rng(seed)
    usable = np.flatnonzero(cands.has())
    best: tuple | None = None
    best_wide = (-1, 0.0)
    tried = 0
    for _ in range(iterations * 20):  # draws that fail the motion test are not counted
        if tried >= iterations:
            break
        f = tuple(int(v) for v in rng.choice(usable, 3, replace=False))
        if not _motion_ok(B, *f, min_rotation):
            continue
        tried += 1
        for t in _triples(cands, B, f, gates):
            Y, X = _minimal(cands, B, f, t)
            wide = _count(Y, X, B, cands, gates, WIDE)
            if wide <= best_wide:
                continue
            best_wide = wide
            # Local optimisation: refit on the wide consensus, count within the gates.
            Y, X, _ = _refit(Y, X, B, cands, gates, WIDE)
            Y, X, _ = _refit(Y, X, B, cands, gates, 1.0)
            score = _count(Y, X, B, cands, gates, 1.0)
            if best is None or score > best[0]:
                best = (score, Y, X)
        if best is not None and best[0][0] >= 0.9 * len(usable):
            break
    if tried == 0:
        raise MotionError(
            f"no three frames whose robot motions turn by ≥ {math.degrees(min_rotation):.0f}° "
            "about different axes"
        )
    if best is None:
        raise ValueError(
            f"in {tried} triples of frames no candidates move as the robot does (do the "
            "robot poses belong to the frames?)"
        )
    return best[1], best[2], best[0][0]


def calibrate_hand_eye(
    T_base_tcp: F64,
    candidates: Sequence[F64],
    gates: Gates | None = None,
    iterations: int = 300,
    min_rotation: float = math.radians(10.0),
    seed: int = 0,
) -> HandEyeCalibration:
    """T_base_cam and T_tcp_tool from N frames: the robot's reports T_base_tcp (N, 4, 4)
    and each frame's candidate poses T_cam_tool (a list of N arrays (k_i, 4, 4)).

    ``iterations``: triples of frames tried (drawn with ``seed``); ``min_rotation``
    (rad): the least robot rotation between two frames of a triple. Raises
    :class:`MotionError` when no triple turns enough about different axes, ValueError
    with fewer than three frames with candidates or when no candidates move as the
    robot does.
    """
    gates = gates or Gates()
    B = np.asarray(T_base_tcp, dtype=np.float64)
    cands = Stacked.of(candidates)
    if np.count_nonzero(cands.has()) < 3:
        raise ValueError("calibrate_hand_eye: fewer than three frames with candidates")
    Y, X, consensus = _ransac(B, cands, gates, iterations, min_rotation, seed)
    frames = pick(_predict(Y, B, X), cands, gates)
    cov = np.full((12, 12), math.nan)
    for i in range(10):
        idx, C = chosen_poses(cands, frames)
        if len(idx) < 3:
            break
        if i == 0:  # the closed form on the first pick, then Gauss–Newton from there
            Y, X = cv2_robot_world(B[idx], C)
        Y, X, cov = _fit(Y, X, B[idx], C, residual_scale(frames, gates))
        new = pick(_predict(Y, B, X), cands, gates)
        same = np.array_equal(new.chosen, frames.chosen)
        frames = new
        if same and i > 0:
            break
    sct, scr = _camera_sigmas(Y, cov[:6, :6])
    stt, str_ = sigmas(cov[6:, 6:])
    return HandEyeCalibration(inv(Y), X, frames, sct, scr, stt, str_, consensus)


def _camera_sigmas(Y: F64, cov6: F64) -> tuple[float, float]:
    """1σ of T_base_cam = inv(Y) (m, rad) from the covariance of Y's perturbation d:
    inv(Y @ [R(θ) | δ]) moves the camera's position by t × θ − δ (t: its position), so
    the rotation's uncertainty reaches the position through the distance to the base."""
    t = inv(Y)[:3, 3]
    J = np.hstack([skew(t), -np.eye(3)])
    return float(np.sqrt(np.trace(J @ cov6 @ J.T))), float(np.sqrt(np.trace(cov6[:3, :3])))

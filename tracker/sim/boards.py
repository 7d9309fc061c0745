"""Rendered checkerboard views for the calibration commands' tests: a webcam-like lens,
board poses that cover the image, views degraded as a webcam degrades them, a bent board
(the outlier a real set has), and board poses seen by two cameras at once.

Frames: ``T_cam_board`` (4×4) maps board points (the board's z = 0 plane, origin at the
first inner corner, :class:`tracker.sim.render.Checkerboard`) into the camera (metres).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.sim import render as rd
from tracker.transforms import R_from_rotvec, apply, make_T


def webcam(width: int = 640, height: int = 480, name: str = "webcam") -> CameraModel:
    """A webcam-like lens at 640×480 (scaled for other sizes): f ≈ 612 px, non-square
    pixels (fy/fx = 0.994), the principal point 8 px right and 5 px above the centre,
    strong barrel distortion (k1 = −0.31, the image corners move ~25 px) and some
    decentring (p1, p2 ~ 1e-3)."""
    s = width / 640.0
    K = np.array(
        [[612.0 * s, 0.0, 327.3 * s], [0.0, 608.5 * s, 234.8 * height / 480.0], [0, 0, 1.0]]
    )
    D = np.array([-0.31, 0.12, 0.0009, -0.0006, -0.02])
    return CameraModel(K=K, D=D, width=width, height=height, name=name)


def outline(board: rd.Checkerboard) -> F64:
    """The board's outer edge (4, 3) in its frame, the white border included (metres)."""
    sq = board.square
    x0, y0, x1, y1 = -2 * sq, -2 * sq, (board.cols + 1) * sq, (board.rows + 1) * sq
    return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])


def facing_pose(
    camera: CameraModel,
    board: rd.Checkerboard,
    u: float,
    v: float,
    depth: float,
    tilt: tuple[float, float] = (0.0, 0.0),
    roll: float = 0.0,
) -> F64:
    """T_cam_board (4, 4) with the board's centre seen at pixel (u, v), ``depth`` m in
    front of the camera, turned ``tilt`` (rad about the board's x, then y axis) and
    ``roll`` (rad about the optical axis) from facing the camera square on."""
    xn = camera.undistort(np.array([u, v], dtype=np.float64))
    R = R_from_rotvec([0.0, 0.0, roll]) @ R_from_rotvec([tilt[0], 0, 0])
    R = R @ R_from_rotvec([0, tilt[1], 0])
    centre = board.corners().mean(axis=0)
    return make_T(R, depth * np.array([xn[0], xn[1], 1.0]) - R @ centre)


def in_view(camera: CameraModel, T_cam_board: F64, board: rd.Checkerboard, margin: float) -> bool:
    """The whole board (its border too) at least ``margin`` px inside the image."""
    edge = np.concatenate(
        [
            np.linspace(a, b, 12)
            for a, b in zip(outline(board), np.roll(outline(board), -1, 0), strict=True)
        ]
    )
    p = apply(T_cam_board, edge)
    if np.any(p[:, 2] <= 0.05):
        return False
    uv = camera.project(p)
    lo, hi = margin - 0.5, np.array([camera.width, camera.height]) - 0.5 - margin
    return bool(np.all(uv >= lo) and np.all(uv <= hi))


def _tilt(T_cam_board: F64) -> float:
    """The angle (rad) between the board's normal and the optical axis."""
    return math.acos(min(1.0, abs(float(T_cam_board[2, 2]))))


def covering_poses(
    camera: CameraModel,
    board: rd.Checkerboard,
    n: int,
    seed: int = 0,
    depth: tuple[float, float] = (0.3, 0.7),
    max_tilt: float = math.radians(50),
    margin: float = 4.0,
) -> F64:
    """``n`` board poses (n, 4, 4), every board entirely in view and turned at most
    ``max_tilt`` (rad) from square on, whose corners together
    cover the image: from a pool of random poses (centre anywhere, random depth, tilt
    and roll), greedily the one that puts corners into most cells of an 8 × 6 grid over
    the image not yet reached, then (all reached) random ones. Deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    pool, hits = [], []
    for _ in range(300 * n):
        if len(pool) >= 12 * n:
            break
        u, v = rng.uniform(0, camera.width), rng.uniform(0, camera.height)
        tilt = rng.uniform(-1, 1, 2) * max_tilt
        T = facing_pose(
            camera, board, u, v, rng.uniform(*depth), (tilt[0], tilt[1]), rng.uniform(-0.5, 0.5)
        )
        if _tilt(T) <= max_tilt and in_view(camera, T, board, margin):
            uv = camera.project(apply(T, board.corners()))
            cell = (uv[:, 1] * 6 // camera.height) * 8 + uv[:, 0] * 8 // camera.width
            pool.append(T)
            hits.append(set(np.clip(cell, 0, 47).astype(int).tolist()))
    if len(pool) < n:
        raise ValueError(f"only {len(pool)} board poses in view: the board is too large")
    chosen: list[int] = []
    reached: set[int] = set()
    for _ in range(n):
        gain = [len(h - reached) if i not in chosen else -1 for i, h in enumerate(hits)]
        best = int(np.argmax(gain))
        if gain[best] <= 0:
            best = int(rng.choice([i for i in range(len(pool)) if i not in chosen]))
        chosen.append(best)
        reached |= hits[best]
    return np.array([pool[i] for i in rng.permutation(chosen)])


def view(
    camera: CameraModel,
    board: rd.Checkerboard,
    T_cam_board: F64 | None,
    effects: rd.Effects | None = None,
    background: NDArray[np.uint8] | None = None,
) -> NDArray[np.uint8]:
    """One rendered view (H, W, 3) BGR uint8 of ``board`` at ``T_cam_board`` (None: no
    board, the background only)."""
    scene = rd.Scene(
        camera, T_cam_board=T_cam_board, board=board, background=background,
        effects=effects or rd.Effects(),
    )  # fmt: skip
    return rd.render(scene)


def bend(img: NDArray[np.uint8], amplitude: float, wavelength: float) -> NDArray[np.uint8]:
    """``img`` warped as a board printed on wavy paper looks: each pixel moved by up to
    ``amplitude`` px across the image's rows, a sine of ``wavelength`` px along them —
    a displacement no plane's pose can explain."""
    h, w = img.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    dv = amplitude * np.sin(2 * np.pi * u / wavelength).astype(np.float32)
    return cv2.remap(img, u, v + dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def stereo_poses(
    cam0: CameraModel,
    cam1: CameraModel,
    T_cam0_cam1: F64,
    board: rd.Checkerboard,
    n: int,
    seed: int = 0,
    depth: tuple[float, float] = (0.45, 0.9),
    max_tilt: float = math.radians(35),
    margin: float = 4.0,
) -> F64:
    """``n`` board poses in camera 0's frame (n, 4, 4), each entirely in view of both
    cameras (camera 1 at ``T_cam0_cam1``), spread over camera 0's image."""
    T_cam1_cam0 = np.linalg.inv(T_cam0_cam1)
    rng = np.random.default_rng(seed)
    out: list[F64] = []
    for _ in range(200 * n):
        if len(out) == n:
            break
        u, v = rng.uniform(0.1, 0.9) * cam0.width, rng.uniform(0.1, 0.9) * cam0.height
        tilt = rng.uniform(-1, 1, 2) * max_tilt
        T = facing_pose(cam0, board, u, v, rng.uniform(*depth), (tilt[0], tilt[1]))
        T = T @ make_T(R_from_rotvec([0, 0, rng.uniform(-0.4, 0.4)]), np.zeros(3))
        if _tilt(T) > max_tilt:
            continue
        if in_view(cam0, T, board, margin) and in_view(cam1, T_cam1_cam0 @ T, board, margin):
            out.append(T)
    if len(out) < n:
        raise ValueError(f"only {len(out)} of {n} board poses in view of both cameras")
    return np.array(out)


def webcam_effects(rng: np.random.Generator, seed: int) -> rd.Effects:
    """A webcam's degradations, drawn at random: sensor noise (σ 2 of 255), defocus
    (σ 0.5–1.2 px), exposure (gain 0.6–1.1) and uneven light (up to 80 % across the image,
    any direction). JPEG is left to whoever writes the file, as a webcam's own."""
    return rd.Effects(
        noise_sigma=2.0, defocus_sigma=float(rng.uniform(0.5, 1.2)),
        gain=float(rng.uniform(0.6, 1.1)), gradient=float(rng.uniform(0.0, 0.8)),
        gradient_angle=float(rng.uniform(0, 2 * math.pi)), seed=seed,
    )  # fmt: skip


def photo_set(
    camera: CameraModel,
    board: rd.Checkerboard,
    n: int,
    seed: int = 0,
    backgrounds: Sequence[NDArray[np.uint8]] | None = None,
) -> list[tuple[NDArray[np.uint8], F64]]:
    """``n`` webcam-like views [(image (H, W, 3) BGR, T_cam_board)] of ``board``: poses
    covering the image (:func:`covering_poses`), :func:`webcam_effects`, over the
    ``backgrounds`` in turn (default: three photo-like ones)."""
    rng = np.random.default_rng(seed)
    if backgrounds is None:
        backgrounds = [rd.photo_like(camera.width, camera.height, seed * 10 + k) for k in range(3)]
    out = []
    for i, T in enumerate(covering_poses(camera, board, n, seed=seed)):
        fx = webcam_effects(rng, seed * 1000 + i)
        out.append((view(camera, board, T, fx, backgrounds[i % len(backgrounds)]), T))
    return out

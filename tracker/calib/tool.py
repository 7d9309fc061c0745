"""Where the mark sits on the flange, ``T_tcp_tool``, from the mark itself.

A camera at a known ``T_base_cam`` sees the mark in N frames while the robot reports
its TCP pose ``B_i = T_base_tcp``. Each frame's P3P candidates ``C_ik = T_cam_tool``
(2–4 per labelling; every labelling when the labels are not known) give guesses

    G_ik = inv(B_i) @ T_base_cam @ C_ik

of the one constant ``X = T_tcp_tool``. Only the true branch agrees across frames: a
RANSAC over SE(3) takes candidates as hypotheses and counts the frames that have a guess
within the gates (translation and rotation) of it; the best hypothesis picks one
candidate per frame (the nearest within the gates; none when two are, or none is), and a
Gauss–Newton fit over the picked ones refines ``X``, alternating with the pick until it
stops changing.

The residual of a frame is the error of the prediction in the tool frame,
``E_i = inv(T_cam_base @ B_i @ X) @ C_i`` (for the tool alone this is ``inv(X) @ G_i``):
its translation (m) and rotation angle (rad). :mod:`tracker.calib.handeye` solves the
same problem with ``T_base_cam`` unknown too and shares the pick, the fit and the
report kept here.

Arrays in, arrays out: transforms are 4×4 (stacks (N, 4, 4)), metres and radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.transforms import R_from_rotvec, inv, make_T, quat_from_R, rotvec_from_R

#: Why a frame is not in the fit (its ``reason``); "" when it is.
NO_CANDIDATES = "no candidates"
FAR = "far"
AMBIGUOUS = "ambiguous"


@dataclass(frozen=True)
class Gates:
    """How far a candidate may be from the fit and still be its frame's pick: both its
    translation (m) and its rotation (rad) residual within these. Wide enough for the
    robot's report error (a UR: well under a millimetre; the simulator's noisy rig 2 mm
    / 0.5° per axis), narrow enough to exclude the other P3P branches (degrees to tens of
    degrees away, except within a few degrees of a fronto-parallel view)."""

    translation: float = 0.010
    rotation: float = math.radians(3.0)


@dataclass(frozen=True)
class FrameResiduals:
    """Per frame (N frames): which candidate the fit uses and how well it is predicted.

    chosen: (N,) index into the frame's candidates, −1 when the frame is not used.
    translation, rotation: (N,) m, rad: the residual of the frame's candidate nearest
    the fit (the chosen one when used); NaN when the frame has no candidates.
    reason: (N,) "" for a used frame, else :data:`NO_CANDIDATES`, :data:`FAR` (no
    candidate within the gates) or :data:`AMBIGUOUS` (two within the gates).
    """

    chosen: NDArray[np.int64]
    translation: F64
    rotation: F64
    reason: tuple[str, ...]

    @property
    def used(self) -> NDArray[np.bool_]:
        return self.chosen >= 0

    @property
    def n_used(self) -> int:
        return int(np.count_nonzero(self.chosen >= 0))

    def rms(self) -> tuple[float, float]:
        """RMS translation (m) and rotation (rad) residual of the used frames."""
        u = self.used
        if not u.any():
            return math.nan, math.nan
        return (
            float(np.sqrt(np.mean(self.translation[u] ** 2))),
            float(np.sqrt(np.mean(self.rotation[u] ** 2))),
        )


@dataclass(frozen=True)
class ToolCalibration:
    """T_tcp_tool (4×4) and how it was found.

    sigma_translation, sigma_rotation: 1σ standard error of T_tcp_tool (m, rad; the norm
    over the three axes) from the scatter of the used frames, as if their errors were
    independent — a real robot's kinematic error changes slowly with the pose, so
    frames close in pose are not, and the true error can be larger.
    consensus: frames with a guess within the gates of the best RANSAC hypothesis.
    """

    T_tcp_tool: F64
    frames: FrameResiduals
    sigma_translation: float
    sigma_rotation: float
    consensus: int


# ---------------------------------------------------------------- shared with handeye


@dataclass(frozen=True)
class Stacked:
    """Every frame's candidates in one stack. C: (M, 4, 4); frame: (M,) frame index of
    each (frames in order); n_frames: N; first: (N,) index of each frame's first
    candidate (for a frame without: where the next one starts)."""

    C: F64
    frame: NDArray[np.int64]
    n_frames: int
    first: NDArray[np.int64]

    @classmethod
    def of(cls, candidates: Sequence[F64]) -> Stacked:
        """From a list of N arrays (k_i, 4, 4), k_i ≥ 0."""
        arrays = [np.asarray(c, dtype=np.float64).reshape(-1, 4, 4) for c in candidates]
        counts = np.array([len(a) for a in arrays], dtype=np.int64)
        C = np.concatenate(arrays) if counts.sum() else np.zeros((0, 4, 4))
        frame = np.repeat(np.arange(len(arrays)), counts)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(arrays) else counts
        return cls(C, frame, len(arrays), first.astype(np.int64))

    def has(self) -> NDArray[np.bool_]:
        """(N,) frames with at least one candidate."""
        return np.bincount(self.frame, minlength=self.n_frames) > 0


def residuals(P: F64, C: F64) -> tuple[F64, F64]:
    """Translation (m) and rotation angle (rad) of ``inv(P) @ C`` for stacks (..., 4, 4):
    how far the pose C is from the prediction P, in the predicted frame."""
    dR = np.swapaxes(P[..., :3, :3], -1, -2) @ C[..., :3, :3]
    # The angle from the quaternion's vector part: accurate for small angles, where
    # arccos of the trace loses half the digits.
    q = quat_from_R(dR)
    dr = 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))
    return np.linalg.norm(C[..., :3, 3] - P[..., :3, 3], axis=-1), dr


def pick(P_frames: F64, cands: Stacked, gates: Gates) -> FrameResiduals:
    """One candidate per frame for predictions ``P_frames`` (N, 4, 4) of T_cam_tool (or,
    for the tool alone, of the guesses): the nearest within the gates, none if no
    candidate or two are within them."""
    N = cands.n_frames
    chosen = np.full(N, -1, dtype=np.int64)
    trans, rot = np.full(N, math.nan), np.full(N, math.nan)
    reason = np.full(N, NO_CANDIDATES, dtype=object)
    if len(cands.C):
        dt, dr = residuals(P_frames[cands.frame], cands.C)
        cost = np.maximum(dt / gates.translation, dr / gates.rotation)
        has = cands.has()
        starts = cands.first[has]
        # Sorted by frame, then cost: each frame's nearest candidate leads its run.
        nearest = np.lexsort((cost, cands.frame))[starts]
        n_in = np.add.reduceat((cost <= 1.0).astype(np.int64), starts)
        f = np.flatnonzero(has)
        trans[f], rot[f] = dt[nearest], dr[nearest]
        one = n_in == 1
        chosen[f[one]] = nearest[one] - starts[one]
        reason[f] = np.where(one, "", np.where(n_in == 0, FAR, AMBIGUOUS))
    return FrameResiduals(chosen, trans, rot, tuple(str(r) for r in reason))


def chosen_poses(cands: Stacked, frames: FrameResiduals) -> tuple[NDArray[np.int64], F64]:
    """The used frames' indices (n,) and their chosen candidates (n, 4, 4)."""
    idx = np.flatnonzero(frames.used)
    return idx, cands.C[cands.first[idx] + frames.chosen[idx]]


def perturb(T: F64, d: F64) -> F64:
    """T @ [R(d[:3]) | d[3:]]: a pose moved by d (6,): rotation vector (rad) then
    translation (m), both in T's own frame."""
    return T @ make_T(R_from_rotvec(d[:3]), d[3:])


def error_vectors(P: F64, C: F64, scale: tuple[float, float]) -> F64:
    """(n, 6): rotation vector of ``inv(P) @ C`` over scale[1] (rad), its translation
    over scale[0] (m) — the whitened residuals a fit minimises."""
    E = inv(P) @ C
    return np.concatenate([rotvec_from_R(E[:, :3, :3]) / scale[1], E[:, :3, 3] / scale[0]], 1)


def gauss_newton(
    predict, n_params: int, C: F64, scale: tuple[float, float], iterations: int = 20
) -> tuple[F64, F64]:
    """Minimise Σ |error_vectors(predict(d), C)|² over d (n_params,) from d = 0.

    predict: d → predicted poses (n, 4, 4) of the observed poses C (n, 4, 4). Returns
    the step d that minimises (apply it as the caller's predict does) and the 1σ
    covariance of d (n_params, n_params), scaled by the residuals' own variance.
    Numerical Jacobian (central differences): n_params is 6 or 12, cheap next to the
    fit's other steps.
    """
    d = np.zeros(n_params)
    h = 1e-6

    def r(x: F64) -> F64:
        return error_vectors(predict(x), C, scale).ravel()

    r0 = r(d)
    J = np.zeros((r0.size, n_params))
    for _ in range(iterations):
        for j in range(n_params):
            e = np.zeros(n_params)
            e[j] = h
            J[:, j] = (r(d + e) - r(d - e)) / (2 * h)
        step = np.linalg.lstsq(J, -r0, rcond=None)[0]
        d = d + step
        r0 = r(d)
        if np.abs(step).max() < 1e-12:
            break
    dof = max(r0.size - n_params, 1)
    cov = np.linalg.pinv(J.T @ J) * float(r0 @ r0) / dof
    return d, cov


def sigmas(cov6: F64) -> tuple[float, float]:
    """1σ translation (m) and rotation (rad) of a 6-parameter block of a covariance."""
    return (
        float(np.sqrt(np.trace(cov6[3:, 3:]))),
        float(np.sqrt(np.trace(cov6[:3, :3]))),
    )


def residual_scale(frames: FrameResiduals, gates: Gates) -> tuple[float, float]:
    """Per-axis RMS translation (m) and rotation (rad) of the used frames, the weights
    of the next fit; floored (a noiseless recording) and capped by the gates."""
    t, r = frames.rms()
    if not np.isfinite(t):
        return gates.translation, gates.rotation
    return (
        float(np.clip(t / math.sqrt(3), 1e-6, gates.translation)),
        float(np.clip(r / math.sqrt(3), 1e-7, gates.rotation)),
    )


# ---------------------------------------------------------------- the tool alone


def guesses(T_base_tcp: F64, T_base_cam: F64, cands: Stacked) -> F64:
    """G (M, 4, 4) = inv(B_frame) @ T_base_cam @ C for every candidate."""
    B = np.asarray(T_base_tcp, dtype=np.float64)
    return inv(B[cands.frame]) @ np.asarray(T_base_cam, dtype=np.float64) @ cands.C


def _consensus(G: F64, cands: Stacked, hyp: NDArray[np.int64], gates: Gates) -> NDArray:
    """For each hypothesis G[hyp[h]]: (frames with a guess within the gates, −Σ of each
    such frame's best cost) as an (H, 2) array to sort by."""
    q = quat_from_R(G[:, :3, :3])
    t = G[:, :3, 3]
    out = np.zeros((len(hyp), 2))
    has = cands.has()
    starts = cands.first[has]
    for lo in range(0, len(hyp), 256):  # (256, M) at a time: bounded memory
        h = hyp[lo : lo + 256]
        cos_half = np.clip(np.abs(q[h] @ q.T), 0.0, 1.0)
        dr = 2.0 * np.arccos(cos_half)
        dt = np.linalg.norm(t[h][:, None, :] - t[None, :, :], axis=-1)
        cost = np.maximum(dt / gates.translation, dr / gates.rotation)
        best = np.minimum.reduceat(cost, starts, axis=1)  # (H, frames with candidates)
        inside = best <= 1.0
        out[lo : lo + 256, 0] = inside.sum(1)
        out[lo : lo + 256, 1] = -np.where(inside, best, 0.0).sum(1)
    return out


def calibrate_tool(
    T_base_tcp: F64,
    T_base_cam: F64,
    candidates: Sequence[F64],
    gates: Gates | None = None,
    max_hypotheses: int = 600,
    seed: int = 0,
) -> ToolCalibration:
    """T_tcp_tool from N frames: the robot's reports T_base_tcp (N, 4, 4), the camera's
    pose T_base_cam (4, 4), and each frame's candidate poses T_cam_tool (a list of N
    arrays (k_i, 4, 4), k_i ≥ 0, e.g. every front-facing P3P solution of every
    labelling). ``max_hypotheses`` candidates (all, if fewer) are tried as hypotheses,
    drawn with ``seed``. Raises ValueError if no frame has a candidate."""
    gates = gates or Gates()
    cands = Stacked.of(candidates)
    if not len(cands.C):
        raise ValueError("calibrate_tool: no frame has a candidate")
    G = guesses(T_base_tcp, T_base_cam, cands)
    rng = np.random.default_rng(seed)
    m = len(G)
    hyp = np.arange(m) if m <= max_hypotheses else rng.choice(m, max_hypotheses, replace=False)
    score = _consensus(G, cands, hyp, gates)
    best = int(np.lexsort((score[:, 1], score[:, 0]))[-1])
    consensus = int(score[best, 0])
    X = G[hyp[best]]
    # Each frame's guesses, so that the pick compares guesses with X directly.
    guesses_of = Stacked(G, cands.frame, cands.n_frames, cands.first)
    frames = pick(np.broadcast_to(X, (cands.n_frames, 4, 4)), guesses_of, gates)
    cov = np.full((6, 6), math.nan)
    for i in range(10):
        _, Gu = chosen_poses(guesses_of, frames)
        if len(Gu) == 0:
            break
        # Weights from the residuals about the current estimate: after the first round
        # that is a fit, so the last round's covariance has the scatter's own scale.
        X, cov = _fit_tool(X, Gu, residual_scale(frames, gates))
        new = pick(np.broadcast_to(X, (cands.n_frames, 4, 4)), guesses_of, gates)
        same = np.array_equal(new.chosen, frames.chosen)
        frames = new
        if same and i > 0:
            break
    st, sr = sigmas(cov)
    return ToolCalibration(X, frames, st, sr, consensus)


def _fit_tool(X0: F64, G: F64, scale: tuple[float, float]) -> tuple[F64, F64]:
    """X minimising Σ |inv(X) @ G_i|² (whitened by scale), from X0; and its covariance."""
    n = len(G)
    d, cov = gauss_newton(lambda p: np.broadcast_to(perturb(X0, p), (n, 4, 4)), 6, G, scale)
    return perturb(X0, d), cov


def reprojection_rms(
    camera: CameraModel, points: F64, T_cam_tool_predicted: F64, T_cam_tool_seen: F64
) -> F64:
    """(n,) RMS distance (px, distorted image) between the mark's points (3, 3) (tool
    frame, m) placed at the predicted poses and at the seen ones (n, 4, 4): a seen P3P
    candidate reprojects the detected vertices exactly, so this is the prediction's
    reprojection error at the detected vertices."""
    P = np.asarray(points, dtype=np.float64)
    Tp = np.asarray(T_cam_tool_predicted, dtype=np.float64)
    Ts = np.asarray(T_cam_tool_seen, dtype=np.float64)
    a = camera.project(np.einsum("nij,kj->nki", Tp[:, :3, :3], P) + Tp[:, None, :3, 3])
    b = camera.project(np.einsum("nij,kj->nki", Ts[:, :3, :3], P) + Ts[:, None, :3, 3])
    return np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1), axis=-1))

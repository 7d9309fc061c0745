"""The maximum a posteriori pose of the three-point mark, and its covariance (issue 15,
items 1–2): the reprojection of the three vertices, weighted by the detector's vertex
covariance, plus an optional robot prior, minimised over SE(3) by Gauss–Newton with
Levenberg–Marquardt damping from a P3P candidate.

The 6-vector convention (the ROS ``PoseWithCovariance`` one), used for the steps, the
prior's residual and the covariance alike: δ = (δx, δy, δz, ωx, ωy, ωz) perturbs
T = (R, p) (``T_cam_tool``: tool → camera) as

    p' = p + δp,    R' = exp([ω]×) · R,

that is, a translation of the tool origin along the fixed x, y, z axes of the parent (the
camera) frame, in metres, then a small rotation about axes parallel to those, through the
tool origin (p does not move with ω), in radians. This is *not* the SE(3)
exponential exp([ω, v]^) · T, which would also move p by ω × p; keeping position and
rotation separate is what ROS means by "position then rotation about fixed axes", so the
covariance below can be published as it is. :func:`perturb` applies a δ,
:func:`difference` is its inverse.

The prior's residual is ``difference(T, T_prior)`` = (p − p_prior, log(R R_priorᵀ)), the
issue's log(inv(T_prior)·T) written in this convention: its rotation part is the body-
frame one turned by R_prior, and its translation is not coupled to the rotation as the
SE(3) logarithm's would be. With the same σ on every axis (:class:`PriorModel`) the
turn does not change its weight, so the prior needs no frame of its own.

Without a prior, three points and six unknowns are exactly determined: the MAP is the P3P
pose itself (cost ≈ 0) and its covariance J⁻¹ Σ J⁻ᵀ grows without bound near the danger
cylinder (``tracker.singularity``), which is what it should say there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from tracker import jit
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.transforms import rotvec_from_R

#: Stop when a step would move the estimate by less than this many of its own standard
#: deviations, squared (the step's dᵀHd): 1e-5 σ, far below anything three pixels can say.
STEP_TOL = 1e-10
#: ... or once a step of at most 1e-3 σ has been taken: Gauss–Newton's next step would be
#: about its square.
_SMALL_STEP = 1e-8

# Marquardt's damping: start almost Gauss–Newton (the start is a P3P solution, close), ×10
# on a step that raised the cost, ÷10 on one that lowered it.
_LAMBDA0 = 1e-6
_LAMBDA_MIN = 1e-12


@dataclass(frozen=True)
class PriorModel:
    """The robot prior's uncertainty, the same on every axis so it needs no frame: in the
    camera frame it is used in, each position component has σ ``sigma_m`` (m) and each
    rotation component σ ``sigma_rad`` (rad), all independent."""

    sigma_m: float
    sigma_rad: float

    def __post_init__(self) -> None:
        for name in ("sigma_m", "sigma_rad"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"PriorModel.{name}: {v!r}, expected a finite number > 0")

    @property
    def cov(self) -> F64:
        """(6, 6) the prior's covariance in the module's convention (m², rad²)."""
        return np.diag([self.sigma_m**2] * 3 + [self.sigma_rad**2] * 3)


@dataclass(frozen=True)
class MapResult:
    """The MAP pose and how well it is known.

    T_cam_tool: (4, 4) the estimate. cov: (6, 6) its covariance in the module's
    convention (x, y, z in m², then rotation about the camera's fixed x, y, z axes in
    rad²; row-major it is ROS's ``PoseWithCovariance.covariance``); inf everywhere if the
    normal matrix is singular. cost: ½ χ² at the estimate (reprojection + prior);
    chi2_image: the reprojection part of 2·cost (whitened by the vertex covariances);
    chi2_prior: the prior part, None without a prior. iterations: LM iterations run;
    converged: the last step was below :data:`STEP_TOL` (and was not taken), or a step
    small enough that the next would be was taken.
    """

    T_cam_tool: F64
    cov: F64
    cost: float
    chi2_image: float
    chi2_prior: float | None
    iterations: int
    converged: bool


# ---- the convention


def perturb(T: ArrayLike, delta: ArrayLike) -> F64:
    """T (4, 4) moved by δ (6,) = (δp m, ω rad): p + δp, exp([ω]×) R (module docstring)."""
    if jit.enabled():
        return _kernels().perturb(T, delta)
    T = np.asarray(T, dtype=np.float64)
    d = np.asarray(delta, dtype=np.float64).tolist()
    out = np.eye(4)
    # Plain floats: NumPy's per-call cost on 3×3 is most of the time (the per-frame path).
    out[:3, :3] = _matmul(_exp_so3(d[3], d[4], d[5]), T[:3, :3].tolist())
    out[:3, 3] = [T[0, 3] + d[0], T[1, 3] + d[1], T[2, 3] + d[2]]
    return out


def difference(T: ArrayLike, T_ref: ArrayLike) -> F64:
    """δ (6,) with ``perturb(T_ref, δ) == T``: (p − p_ref, log(R R_refᵀ)), m then rad."""
    if jit.enabled():
        return _kernels().difference(T, T_ref)
    T = np.asarray(T, dtype=np.float64)
    T_ref = np.asarray(T_ref, dtype=np.float64)
    out = np.empty(6)
    out[:3] = T[:3, 3] - T_ref[:3, 3]
    out[3:] = rotvec_from_R(T[:3, :3] @ T_ref[:3, :3].T)
    return out


# ---- closed-form Jacobians, in plain floats (three points: NumPy's per-call cost would
# be most of the time)


def image_jacobian(X: ArrayLike, T: ArrayLike, camera: CameraModel) -> tuple[F64, F64]:
    """Pixels (3, 2) of the tool points X (3, 3) placed by T (4, 4), distortion applied
    as :meth:`CameraModel.project` does, and their Jacobian (6, 6) in δ: rows (u0, v0, u1,
    v1, u2, v2) px, columns (δp m, ω rad)."""
    T = np.asarray(T, dtype=np.float64)
    R, p = T[:3, :3].tolist(), T[:3, 3].tolist()
    px, rows = _image_terms(camera, np.asarray(X, dtype=np.float64).tolist(), R, p)
    return np.array(px), np.array(rows)


def _image_terms(camera: CameraModel, X: list, R: list, p: list) -> tuple[list, list] | None:
    """[(u, v)] of the points X placed by (R, p), and the six Jacobian rows [u0, v0, …];
    None if a point is at or behind the camera."""
    K = camera.K
    cam = (K[0, 0], K[1, 1], K[0, 2], K[1, 2], *camera.D.tolist())
    px, rows = [], []
    for X0, X1, X2 in X:
        Z, u, v, row_u, row_v = _point_terms(cam, R, p, X0, X1, X2)
        if not Z > 0.0:
            return None
        px.append((u, v))
        rows += (row_u, row_v)
    return px, rows


_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _point_terms(cam: tuple, R: list, p: list, X0: float, X1: float, X2: float) -> tuple:
    """(Z, u, v, row_u, row_v) of the tool point X placed by (R, p): its depth (m), pixel
    and the two Jacobian rows (6-tuples) in δ, for ``cam`` = (fx, fy, cx, cy, k1, k2, p1,
    p2, k3); Z ≤ 0 (or NaN) with zeros when the point is at or behind the camera. Plain
    floats and tuples: the kernels (:mod:`tracker.posterior_jit`) compile it as it is."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = cam
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    a = r00 * X0 + r01 * X1 + r02 * X2  # R X: what ω turns about the camera's origin
    b = r10 * X0 + r11 * X1 + r12 * X2
    c = r20 * X0 + r21 * X1 + r22 * X2
    Z = c + p[2]
    if not Z > 0.0:
        return Z, 0.0, 0.0, _ZERO6, _ZERO6
    iz = 1.0 / Z
    x, y = (a + p[0]) * iz, (b + p[1]) * iz
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)  # d radial / d r²
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    # D = d (xd, yd) / d (x, y), symmetric off the diagonal.
    d00 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    d01 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
    d11 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    # G = diag(f) D N, N = d (x, y) / d P = [[1, 0, −x], [0, 1, −y]] / Z: the
    # normalised-image part (the seed's interaction matrix, for the object's motion);
    # d P / d δ = [I, −[R X]×].
    g0, g1 = fx * d00 * iz, fx * d01 * iz
    g2 = -(g0 * x + g1 * y)
    row_u = (g0, g1, g2, g2 * b - g1 * c, g0 * c - g2 * a, g1 * a - g0 * b)
    g0, g1 = fy * d01 * iz, fy * d11 * iz
    g2 = -(g0 * x + g1 * y)
    row_v = (g0, g1, g2, g2 * b - g1 * c, g0 * c - g2 * a, g1 * a - g0 * b)
    return Z, fx * xd + cx, fy * yd + cy, row_u, row_v


def so3_left_jacobian_inv(phi: ArrayLike) -> F64:
    """J_l⁻¹(φ) (3, 3): log(exp([ω]×) exp([φ]×)) ≈ φ + J_l⁻¹(φ) ω for small ω."""
    return np.array(_jl_inv(*np.asarray(phi, dtype=np.float64).tolist()))


def _jl_inv(x: float, y: float, z: float) -> tuple:
    """:func:`so3_left_jacobian_inv` as nested tuples: (1 − cθ²) I − ½[φ]× + c φφᵀ."""
    t2 = x * x + y * y + z * z
    theta = math.sqrt(t2)
    if theta < 1e-5:  # the series: the closed form's 1/θ² − … cancels to nothing here
        c = 1.0 / 12.0 + t2 / 720.0
    else:
        c = 1.0 / t2 - (1.0 + math.cos(theta)) / (2.0 * theta * math.sin(theta))
    d = 1.0 - c * t2
    return (
        (d + c * x * x, 0.5 * z + c * x * y, -0.5 * y + c * x * z),
        (-0.5 * z + c * x * y, d + c * y * y, 0.5 * x + c * y * z),
        (0.5 * y + c * x * z, -0.5 * x + c * y * z, d + c * z * z),
    )


def _log_so3(M: list) -> tuple:
    """Rotation vector (rad) of a rotation given as nested lists or tuples."""
    w0, w1, w2 = M[2][1] - M[1][2], M[0][2] - M[2][0], M[1][0] - M[0][1]
    s = 0.5 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    theta = math.atan2(s, 0.5 * (M[0][0] + M[1][1] + M[2][2] - 1.0))
    if theta > 3.1:  # the axis from the skew part loses its digits towards π
        return _log_so3_near_pi(M)
    k = 0.5 + theta * theta / 12.0 if theta < 1e-5 else 0.5 * theta / s
    return (k * w0, k * w1, k * w2)


def _log_so3_near_pi(M: list) -> tuple:
    """:func:`_log_so3` beyond 3.1 rad, through the quaternion. Within the kernels it is
    :func:`tracker.posterior_jit.log_so3_near_pi` (scalar, no array)."""
    x, y, z = rotvec_from_R(np.array(M)).tolist()
    return (x, y, z)


def _exp_so3(x: float, y: float, z: float) -> tuple:
    """exp([ω]×) as nested tuples (Rodrigues: I + a S + b S², S² = ωωᵀ − θ² I)."""
    t2 = x * x + y * y + z * z
    theta = math.sqrt(t2)
    if theta < 1e-5:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / t2
    d = 1.0 - b * t2
    return (
        (d + b * x * x, -a * z + b * x * y, a * y + b * x * z),
        (a * z + b * x * y, d + b * y * y, -a * x + b * y * z),
        (-a * y + b * x * z, a * x + b * y * z, d + b * z * z),
    )


def _matmul(A: list, B: list) -> tuple:
    """A B of 3×3 nested lists or tuples, unrolled, as nested tuples."""
    (a, b, c), (d, e, f), (g, h, i) = A
    (p, q, r), (s, t, u), (v, w, x) = B
    return (
        (a * p + b * s + c * v, a * q + b * t + c * w, a * r + b * u + c * x),
        (d * p + e * s + f * v, d * q + e * t + f * w, d * r + e * u + f * x),
        (g * p + h * s + i * v, g * q + h * t + i * w, g * r + h * u + i * x),
    )


def _matmul_t(A: list, B: list) -> tuple:
    """A Bᵀ of 3×3 nested lists or tuples, as nested tuples."""
    (a, b, c), (d, e, f), (g, h, i) = A
    B0, B1, B2 = B
    return (
        (a * B0[0] + b * B0[1] + c * B0[2], a * B1[0] + b * B1[1] + c * B1[2],
         a * B2[0] + b * B2[1] + c * B2[2]),
        (d * B0[0] + e * B0[1] + f * B0[2], d * B1[0] + e * B1[1] + f * B1[2],
         d * B2[0] + e * B2[1] + f * B2[2]),
        (g * B0[0] + h * B0[1] + i * B0[2], g * B1[0] + h * B1[1] + i * B1[2],
         g * B2[0] + h * B2[1] + i * B2[2]),
    )  # fmt: skip


def prior_jacobian(T: ArrayLike, prior_T: ArrayLike) -> tuple[F64, F64]:
    """The prior's residual ``difference(T, prior_T)`` (6,) and its Jacobian (6, 6) in δ
    (unweighted: m and rad): [[I, 0], [0, J_l⁻¹(φ)]] for φ its rotation part."""
    T = np.asarray(T, dtype=np.float64)
    prior_T = np.asarray(prior_T, dtype=np.float64)
    phi = _log_so3(_matmul_t(T[:3, :3].tolist(), prior_T[:3, :3].tolist()))
    r = np.r_[T[:3, 3] - prior_T[:3, 3], phi]
    J = np.zeros((6, 6))
    J[:3, :3] = np.eye(3)
    J[3:, 3:] = _jl_inv(*phi)
    return r, J


# ---- the estimate


def refine(
    X: F64,
    m_px: F64,
    vertex_cov_px: F64,
    camera: CameraModel,
    T0: F64,
    prior_T: F64 | None = None,
    prior: PriorModel | None = None,
    max_iter: int = 10,
) -> MapResult:
    """The MAP pose T_cam_tool of the tool points X (3, 3) (m) seen at m_px (3, 2), pixels
    of the distorted image (OpenCV's convention, as ``tracker.detect`` gives them), with
    covariances vertex_cov_px (3, 2, 2) (px², ``Detection.vertex_cov``), starting from T0
    (4, 4), a P3P candidate. With prior_T (4, 4, the robot's T_cam_tool) and prior its
    uncertainty, the posterior; with neither, vision alone. ValueError on non-finite or
    misshapen input, a vertex covariance not symmetric positive definite, T0 putting a point
    behind the camera, or only one of prior_T / prior.
    """
    X, m_px, W, T0, prior_T = _checked(X, m_px, vertex_cov_px, T0, prior_T, prior)
    return refine_whitened(X, m_px, W, camera, T0, prior_T, prior, max_iter)


def refine_whitened(
    X: F64,
    m_px: F64,
    W: F64,
    camera: CameraModel,
    T0: F64,
    prior_T: F64 | None = None,
    prior: PriorModel | None = None,
    max_iter: int = 10,
) -> MapResult:
    """:func:`refine` for inputs already checked (the per-frame path): float arrays of
    the shapes :func:`refine` names, finite, and the vertex whitening W (3, 2, 2) from
    :func:`vertex_whitening` in place of the covariances. ValueError only if T0 puts a
    point behind the camera."""
    if jit.enabled():
        return _kernels().refine_whitened(X, m_px, W, camera, T0, prior_T, prior, max_iter)
    Xl, ml, Wl = X.tolist(), m_px.tolist(), W.tolist()
    if prior is not None:
        wp, wr = 1.0 / prior.sigma_m, 1.0 / prior.sigma_rad
        Rp, pp = prior_T[:3, :3].tolist(), prior_T[:3, 3].tolist()

    def linearise(R: list, p: list) -> tuple[list, list] | None:
        """Whitened residuals and Jacobian rows at (R, p); None behind the camera."""
        terms = _image_terms(camera, Xl, R, p)
        if terms is None:
            return None
        px, rows = terms
        r, J = [], []
        for i in range(3):  # Wᵢ = [[w00, 0], [w10, w11]] (the inverse Cholesky factor)
            (w00, _), (w10, w11) = Wl[i]
            eu, ev = px[i][0] - ml[i][0], px[i][1] - ml[i][1]
            ju, jv = rows[2 * i], rows[2 * i + 1]
            r += [w00 * eu, w10 * eu + w11 * ev]
            J += [[w00 * a for a in ju], [w10 * a + w11 * b for a, b in zip(ju, jv, strict=True)]]
        if prior is None:
            return r, J
        phi = _log_so3(_matmul_t(R, Rp))
        r += [wp * (p[k] - pp[k]) for k in range(3)] + [wr * f for f in phi]
        J += [[wp if j == k else 0.0 for j in range(6)] for k in range(3)]
        J += [[0.0, 0.0, 0.0] + [wr * a for a in row] for row in _jl_inv(*phi)]
        return r, J

    def linearised(state: tuple[list, list]) -> tuple[F64, F64] | None:
        lin = linearise(*state)
        return None if lin is None else (np.array(lin[0]), np.array(lin[1]))

    def stepped(state: tuple[list, list], d: F64) -> tuple[list, list]:
        (R, p), d = state, d.tolist()
        return _matmul(_exp_so3(d[3], d[4], d[5]), R), [p[k] + d[k] for k in range(3)]

    start = (T0[:3, :3].tolist(), T0[:3, 3].tolist())
    if (first := linearised(start)) is None:
        raise ValueError("refine: T0 puts a tool point at or behind the camera (z ≤ 0)")
    (R, p), (r, J), cost, iterations, converged = damped_gauss_newton(
        start, first, linearised, stepped, max_iter
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return MapResult(
        T_cam_tool=T,
        cov=covariance_from_information(J.T @ J, checked=False),
        cost=cost,
        chi2_image=float(r[:6] @ r[:6]),
        chi2_prior=None if prior is None else float(r[6:] @ r[6:]),
        iterations=iterations,
        converged=converged,
    )


def damped_gauss_newton(
    start: Any,
    first: tuple,
    linearise: Callable[[Any], tuple | None],
    step: Callable[[Any, F64], Any],
    max_iter: int,
) -> tuple[Any, tuple, float, int, bool]:
    """Gauss–Newton with Marquardt's damping over a 6-vector step, as :func:`refine_whitened`
    and the stereo refinement (tracker.triangulation) both run it.

    ``linearise(state)``: ``(r, J, *extra)`` (whitened residuals (m,), Jacobian (m, 6), and
    anything the caller wants kept with them), or None where the state is not allowed (a
    point behind a camera: such a step is refused like one that raised the cost);
    ``first`` is its value at ``start``. ``step(state, d)``: the state moved by d (6,).
    Stops at :data:`STEP_TOL` or after a step of at most :data:`_SMALL_STEP` (see there).
    Returns (state, its linearisation, ½ rᵀr, iterations, converged)."""
    state, lin = start, first
    r, J = lin[0], lin[1]
    cost = 0.5 * float(r @ r)
    lam, iterations, converged = _LAMBDA0, 0, False
    while iterations < max_iter and not converged:
        iterations += 1
        H = J.T @ J
        try:
            d = np.linalg.solve(H + lam * np.diag(np.diag(H)), -(J.T @ r))
        except np.linalg.LinAlgError:
            lam *= 10.0
            continue
        # The step's size in the estimate's own standard deviations, squared: what the
        # measurements can tell apart, whatever the units.
        decrement = float(d @ H @ d)
        if decrement <= STEP_TOL:  # nothing left to move that the pixels could see
            converged = True
            break
        state_new = step(state, d)
        lin_new = linearise(state_new)
        cost_new = math.inf if lin_new is None else 0.5 * float(lin_new[0] @ lin_new[0])
        if cost_new <= cost:
            state, lin, cost = state_new, lin_new, cost_new
            r, J = lin[0], lin[1]
            lam = max(lam / 10.0, _LAMBDA_MIN)
            # Gauss–Newton converges quadratically from here: the next step would be
            # about this one squared, far below STEP_TOL.
            converged = decrement <= _SMALL_STEP
        else:  # a step that raised the cost: damp harder
            lam *= 10.0
    return state, lin, cost, iterations, converged


def _checked(
    X: ArrayLike,
    m_px: ArrayLike,
    vertex_cov_px: ArrayLike,
    T0: ArrayLike,
    prior_T: ArrayLike | None,
    prior: PriorModel | None,
) -> tuple[F64, F64, F64, F64, F64 | None]:
    """The inputs as float arrays, and the vertex whitening W (3, 2, 2) with
    Wᵢ Σᵢ Wᵢᵀ = I (the inverse of Σᵢ's Cholesky factor); ValueError naming what is wrong."""
    if (prior_T is None) != (prior is None):
        raise ValueError("refine: prior_T and prior go together (both or neither)")
    arrays = {"X": (X, (3, 3)), "m_px": (m_px, (3, 2)), "vertex_cov_px": (vertex_cov_px, (3, 2, 2))}
    arrays["T0"] = (T0, (4, 4))
    if prior_T is not None:
        arrays["prior_T"] = (prior_T, (4, 4))
    out = {}
    for name, (value, shape) in arrays.items():
        a = np.asarray(value, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"refine: {name} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"refine: {name} is not finite: {a.tolist()}")
        out[name] = a
    C = out["vertex_cov_px"]
    if not np.allclose(C, np.swapaxes(C, 1, 2), rtol=1e-9, atol=0.0):
        raise ValueError(f"refine: vertex_cov_px is not symmetric: {C.tolist()}")
    try:
        W = vertex_whitening(C)
    except ValueError as e:
        raise ValueError(f"refine: {e}") from None
    return out["X"], out["m_px"], W, out["T0"], out.get("prior_T")


# ---- which P3P branch


@dataclass(frozen=True)
class BranchScore:
    """How well one P3P branch explains the image given a reference pose (the robot's
    prior, or a motion model's prediction), linearised at the branch.

    log_evidence: log p(image | branch) up to a constant shared by every branch of the
    frame — ½ χ² plus the Laplace term ½ log det H, so that a branch whose vision
    information is weak (near the danger cylinder) is not favoured for the room it
    leaves. chi2: the reference's Mahalanobis distance from the branch through the
    combined covariance (vision ⊕ reference), χ²(6) when both are right. vision_info:
    (6, 6) the vision information JᵀΣ⁻¹J at the branch (the inverse of its vision-only
    covariance, which is singular on the cylinder). step: −H⁻¹Pr, the first step of the
    MAP from the branch when the reference is the prior.
    """

    log_evidence: float
    chi2: float
    vision_info: F64
    #: (6,) the Gauss–Newton step from the branch towards the posterior's mode.
    step: F64
    #: (6, 6) H⁻¹: the posterior's covariance, linearised at the branch.
    cov: F64


def vertex_whitening(vertex_cov_px: ArrayLike) -> F64:
    """W (3, 2, 2) with Wᵢ Σᵢ Wᵢᵀ = I for the vertex covariances Σ (3, 2, 2) px², the
    inverse Cholesky factors; ValueError unless each Σᵢ is symmetric positive definite."""
    if jit.enabled():
        return _kernels().vertex_whitening(vertex_cov_px)
    C = np.asarray(vertex_cov_px, dtype=np.float64)
    if C.shape != (3, 2, 2) or not np.all(np.isfinite(C)):
        raise ValueError(f"vertex_cov_px: expected finite (3, 2, 2), got {C.tolist()}")
    try:
        return np.linalg.inv(np.linalg.cholesky(C))
    except np.linalg.LinAlgError:
        raise ValueError(f"vertex_cov_px is not positive definite: {C.tolist()}") from None


def vision_information(X: ArrayLike, W: ArrayLike, camera: CameraModel, T: ArrayLike) -> F64:
    """JᵀΣ⁻¹J (6, 6) of the tool points X (3, 3) placed by T (4, 4), for vertex
    whitenings W (3, 2, 2) (:func:`vertex_whitening`): the information the three
    vertices carry about the pose, in the module's convention; the inverse is the
    vision-only covariance. ValueError if a point is at or behind the camera."""
    return vision_informations(X, [W], camera, [np.asarray(T, dtype=np.float64)])[0]


def vision_informations(X: ArrayLike, Ws: ArrayLike, camera: CameraModel, Ts: list[F64]) -> F64:
    """:func:`vision_information` (n, 6, 6) of n poses ``Ts`` at once, each with its own
    vertex whitening ``Ws`` (n, 3, 2, 2): one NumPy pass for every candidate of a frame."""
    if jit.enabled():
        return _kernels().vision_informations(X, Ws, camera, Ts)
    Xl = np.asarray(X, dtype=np.float64).tolist()
    rows = []
    for T in Ts:
        terms = _image_terms(camera, Xl, T[:3, :3].tolist(), T[:3, 3].tolist())
        if terms is None:
            raise ValueError("vision_information: T puts a tool point at or behind the camera")
        rows.append(terms[1])
    n = len(rows)
    A = (np.asarray(Ws, dtype=np.float64) @ np.array(rows).reshape(n, 3, 2, 6)).reshape(n, 6, 6)
    return A.transpose(0, 2, 1) @ A


def posterior_covariance(
    X: ArrayLike, W: ArrayLike, camera: CameraModel, T: F64, prior_T: F64, prior_info: F64
) -> F64:
    """(6, 6) the posterior covariance at the pose T (4, 4): the vertices' information
    (whitening W (3, 2, 2)) plus the prior's (``prior_info`` (6, 6), the inverse of its
    covariance, about ``prior_T``) through its residual's Jacobian at T — what
    :func:`refine` reports when it ends at T."""
    if jit.enabled():
        return _kernels().posterior_covariance(X, W, camera, T, prior_T, prior_info)
    Hv = vision_information(X, W, camera, T)
    phi = _log_so3(_matmul_t(T[:3, :3].tolist(), prior_T[:3, :3].tolist()))
    Jr = np.eye(6)
    Jr[3:, 3:] = _jl_inv(*phi)
    return covariance_from_information(Hv + Jr.T @ prior_info @ Jr, checked=False)


def score_branches(
    Ts: list[F64],
    vision_infos: list[F64] | F64,
    ref_T: F64,
    ref_cov: F64,
    ref_info: F64 | None = None,
) -> list[BranchScore]:
    """:class:`BranchScore` of each branch ``Ts[i]`` (4, 4, T_cam_tool) with vision
    information ``vision_infos[i]`` (6, 6, :func:`vision_information`) against the
    reference pose ``ref_T`` (4, 4) of covariance ``ref_cov`` (6, 6), both in the module's
    convention. At a P3P branch the image residual is zero, so the posterior about it is
    the reference's residual r = difference(T, ref_T) seen through H = Hv + P (P =
    ref_cov⁻¹): χ² = rᵀ(P − P H⁻¹ P) r (Woodbury: rᵀ(Σv + Σref)⁻¹r, finite even where Hv
    is singular). The log-det of the residual's own Jacobian (1 + θ²/12 for branches θ
    apart) is left out: below 0.01 for branches less than 20° from the reference.
    ``ref_info``: ref_cov⁻¹, when the caller has it (a fixed prior), symmetric."""
    if jit.enabled():
        return _kernels().score_branches(Ts, vision_infos, ref_T, ref_cov, ref_info)
    if not len(Ts):
        return []
    if ref_info is None:
        P = np.linalg.inv(np.asarray(ref_cov, dtype=np.float64))
        P = 0.5 * (P + P.T)
    else:
        P = ref_info
    Rr, pr = ref_T[:3, :3].tolist(), ref_T[:3, 3].tolist()
    r = np.array(
        [
            [T[0, 3] - pr[0], T[1, 3] - pr[1], T[2, 3] - pr[2],
             *_log_so3(_matmul_t(T[:3, :3].tolist(), Rr))]
            for T in Ts
        ]
    )  # fmt: skip
    H = np.asarray(vision_infos, dtype=np.float64) + P
    g = r @ P  # (n, 6): P r, P symmetric
    sign, logdet = np.linalg.slogdet(H)
    # H = Hv + P with P positive definite: never singular.
    Hinv = np.linalg.inv(H)
    Hinv = 0.5 * (Hinv + Hinv.transpose(0, 2, 1))
    Hg = (Hinv @ g[..., None])[..., 0]
    chi2 = np.einsum("ni,ni->n", r, g) - np.einsum("ni,ni->n", g, Hg)
    return [
        BranchScore(
            log_evidence=float(-0.5 * c - 0.5 * ld) if s > 0 else -math.inf,
            chi2=float(max(c, 0.0)),
            vision_info=vi,
            step=-st,
            cov=C,
        )
        for c, ld, s, vi, st, C in zip(
            chi2.tolist(), logdet.tolist(), sign.tolist(), vision_infos, Hg, Hinv, strict=True
        )
    ]


def covariance_from_information(info: ArrayLike, checked: bool = True) -> F64:
    """(6, 6) the covariance for an information matrix, symmetrised; inf everywhere if it
    is singular (a direction the measurements do not see). ``checked=False`` skips the
    test for finite positive variances where the information is JᵀJ of a finite J (the
    inverse of a positive definite matrix, or a LinAlgError)."""
    if jit.enabled():
        return _kernels().covariance_from_information(info, checked)
    try:
        cov = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)
    if checked and (not np.isfinite(cov).all() or (np.diag(cov) <= 0).any()):
        return np.full((6, 6), np.inf)
    return 0.5 * (cov + cov.T)


def sigmas(cov: ArrayLike) -> tuple[float, float]:
    """The largest standard deviation of the position block (m) and of the rotation
    block (rad) of a covariance (6, 6) in the module's convention; inf if not finite."""
    if jit.enabled():
        return _kernels().sigmas(cov)
    c = np.asarray(cov, dtype=np.float64).tolist()
    if not all(math.isfinite(x) for row in c for x in row):
        return math.inf, math.inf
    return (
        math.sqrt(max(_largest_eigenvalue([r[:3] for r in c[:3]]), 0.0)),
        math.sqrt(max(_largest_eigenvalue([r[3:] for r in c[3:]]), 0.0)),
    )


def _largest_eigenvalue(A: list) -> float:
    """The largest eigenvalue of a symmetric 3×3 (nested lists), in closed form (the
    trigonometric solution of the characteristic cubic)."""
    (a, b, c), (_, d, e), (_, _, f) = A
    q = (a + d + f) / 3.0
    p1 = b * b + c * c + e * e
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * p1
    if p2 <= 1e-300:
        return q  # a multiple of I
    p = math.sqrt(p2 / 6.0)
    # det((A − qI)/p) / 2, clamped against rounding
    a, d, f = (a - q) / p, (d - q) / p, (f - q) / p
    b, c, e = b / p, c / p, e / p
    r = 0.5 * (a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c))
    phi = math.acos(max(-1.0, min(1.0, r))) / 3.0
    return q + 2.0 * p * math.cos(phi)


#: :mod:`tracker.posterior_jit`, imported at the first call that runs a kernel.
_kernels = jit.lazy_module("tracker.posterior_jit")

"""Position-based visual servoing (PBVS) in the task-function sense of seed 002 §2.2:
regulate to zero the pose error between where vision measures the tool and where it
should be, and turn the correction into a TCP twist for ``speedL`` (or the next TCP pose
for ``servoL``). Pure: no clock (the period is a constructor argument), no I/O.

Conventions. Every pose is ``T_base_x`` (4, 4), metres; a twist is (vx, vy, vz) m/s then
(wx, wy, wz) rad/s about the base axes. The *correction* (:func:`pose_error`) is
``(p* − p, θu(R* Rᵀ))``: the translation and the rotation (about base axes) that take the
tool where it should be; the task function of the seed is its negative, so the law
``ė = −λ e`` is the twist ``+λ · correction``.

One cycle (:meth:`PBVSLaw.step`):

1. correction of the tool (origin and orientation), base frame;
2. deadband with hysteresis: inside both ``deadband_m`` and ``deadband_rad`` the desired
   twist is zero (the ramp brings the output down smoothly); it leaves only when one
   error exceeds twice its deadband, so noise at the edge does not flap it;
3. proportional with a gain schedule, translation and rotation separately,
   λ(e) = λ_near + (λ_far − λ_near) · (1 − exp(−|e| / scale)): high far away, low near
   the target where vision noise would be chased;
4. braking cap, |v| ≤ √(2 a |e|) (and the same in rotation): no faster than the
   acceleration limit can stop within the remaining error;
5. saturation |v| ≤ v_max, |ω| ≤ w_max, each part scaled as a whole (direction kept);
6. tool twist → TCP twist: same ω, v_tcp = v_tool − ω × (p_tool − p_tcp); if the TCP's
   linear speed then exceeds v_max the whole twist is scaled down (the screw kept);
7. :class:`Ramp`: the output moves toward that desired twist with |acceleration| and
   |jerk| within the limits at every step (see the class for the rule and its proof).

Which frame the twist is executed in. The controller's ``speedL`` moves its TCP (the
physical TCP, whatever the kinematic error) with the commanded twist about the base
axes; its kinematic error shows in the pose it *reports*, hardly in the direction it
moves (:class:`tracker.sim.ur_model.URModel` moves the true TCP by the commanded twist).
So the lever arm p_tool − p_tcp comes from vision and ``T_tcp_tool`` alone (exact),
not from the reported TCP pose (5 mm off with a 5 mm kinematic error): the law needs no
correction ``T_true_reported`` for ``speedL``. ``servoL`` is different: it servos the
*reported* pose, so :meth:`PBVSLaw.servo_pose` integrates the twist on a reported pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from tracker._types import F64
from tracker.servo.settings import setting
from tracker.transforms import R_from_rotvec

#: The acceleration passed to speedL is never below this fraction of the limits (UR
#: refuses 0, and a tiny value would make the controller lag the next command).
_MIN_ACC_FRACTION = 0.01


@dataclass(frozen=True)
class LawConfig:
    """Gains (1/s), their schedule scales, deadbands, and the TCP's speed (m/s, rad/s),
    acceleration (m/s², rad/s²) and jerk (m/s³, rad/s³) limits. All finite and > 0;
    ``gain_far ≥ gain_near`` (a schedule that is high far away)."""

    gain_far: float = setting(3.0, "gain far from the target", 0.01, 100, "1/s")
    gain_near: float = setting(1.0, "gain near the target", 0.01, 100, "1/s")
    gain_scale_m: float = setting(0.01, "error where the gain is half-way", 1e-4, 1, "m")
    gain_scale_rad: float = setting(0.05, "… in rotation", 1e-4, 3.2, "rad")
    deadband_m: float = setting(0.0001, "no motion inside this error", 1e-6, 0.01, "m")
    deadband_rad: float = setting(0.0003, "… and this rotation", 1e-6, 0.1, "rad")
    v_max: float = setting(0.1, "the law's TCP speed", 1e-3, 3, "m/s")
    w_max: float = setting(0.3, "the law's angular speed", 1e-3, 6.3, "rad/s")
    a_max: float = setting(0.5, "the law's acceleration", 0.01, 20, "m/s²")
    alpha_max: float = setting(1.0, "the law's angular acceleration", 0.01, 40, "rad/s²")
    j_max: float = setting(5.0, "the law's jerk", 0.1, 1000, "m/s³")
    jerk_ang_max: float = setting(10.0, "the law's angular jerk", 0.1, 2000, "rad/s³")

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"LawConfig.{f.name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"LawConfig.{f.name} must be finite and > 0, got {v!r}")
        if self.gain_far < self.gain_near:
            raise ValueError(
                f"LawConfig.gain_far ({self.gain_far}) must be ≥ gain_near ({self.gain_near})"
            )


def finite(name: str, value: ArrayLike, shape: tuple[int, ...]) -> F64:
    """``value`` as a float64 array of ``shape``, or ValueError naming it."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _norm(v: F64) -> float:
    """|v| of a 3-vector (np.linalg.norm costs 4× more, and the law runs at 500 Hz)."""
    return math.sqrt(float(v @ v))


def _cross(a: F64, b: F64) -> F64:
    """a × b of two 3-vectors (np.cross's generality costs ~20 µs a call)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _rotvec(R: F64) -> F64:
    """θu (3,) of one rotation (3, 3), |θ| ≤ π: Shepperd's quaternion (branch on the
    largest of w², x², y², z², so no division by a small number), in plain floats."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    tr = m00 + m11 + m22
    k = max(range(4), key=(tr, m00, m11, m22).__getitem__)
    if k == 0:
        r = math.sqrt(1.0 + tr) * 2.0
        q = ((m21 - m12) / r, (m02 - m20) / r, (m10 - m01) / r, 0.25 * r)
    elif k == 1:
        r = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = (0.25 * r, (m01 + m10) / r, (m02 + m20) / r, (m21 - m12) / r)
    elif k == 2:
        r = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m01 + m10) / r, 0.25 * r, (m12 + m21) / r, (m02 - m20) / r)
    else:
        r = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m02 + m20) / r, (m12 + m21) / r, 0.25 * r, (m10 - m01) / r)
    x, y, z, w = q if q[3] >= 0 else (-q[0], -q[1], -q[2], -q[3])
    sn = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 if sn < 1e-12 else 2.0 * math.atan2(sn, w) / sn
    return np.array([x * scale, y * scale, z * scale])


def pose_error(T_base_tool: ArrayLike, T_base_tool_target: ArrayLike) -> tuple[F64, F64]:
    """The correction from the tool pose to its target, both (4, 4) in the base frame:
    (3,) translation p* − p (m) and (3,) θu of R* Rᵀ (rad, |θu| ≤ π), about base axes.
    Moving the tool by these (rotating about its own origin) puts it on the target."""
    T = finite("T_base_tool", T_base_tool, (4, 4))
    Ts = finite("T_base_tool_target", T_base_tool_target, (4, 4))
    return Ts[:3, 3] - T[:3, 3], _rotvec(Ts[:3, :3] @ T[:3, :3].T)


def scheduled_gain(error: float, near: float, far: float, scale: float) -> float:
    """λ(|e|) = near + (far − near) · (1 − exp(−|e| / scale)) (1/s): ``near`` at the
    target, ``far`` far away, half-way at |e| = scale · ln 2."""
    return near + (far - near) * (1.0 - math.exp(-abs(error) / scale))


def saturate(v: F64, limit: float) -> F64:
    """``v`` (3,) scaled as a whole so that |v| ≤ limit (its direction kept)."""
    n = _norm(v)
    return v * (limit / n) if n > limit else v


def tool_to_tcp(twist_tool: F64, lever: F64) -> F64:
    """TCP twist (6,) of the rigid body whose tool origin moves with ``twist_tool`` (6,),
    base frame; ``lever`` (3,) = p_tool − p_tcp (m, base frame). Same ω;
    v_tcp = v_tool − ω × lever (the velocity field of a rigid body)."""
    w = twist_tool[3:]
    return np.concatenate([twist_tool[:3] - _cross(w, lever), w])


def _desired_part(e: F64, near: float, far: float, scale: float, a: float, vmax: float) -> F64:
    """One part's desired velocity (3,): scheduled gain, braking cap, saturation."""
    n = _norm(e)
    if n == 0.0:
        return np.zeros(3)
    speed = min(scheduled_gain(n, near, far, scale) * n, math.sqrt(2.0 * a * n), vmax)
    return e * (speed / n)


def limit_tcp_twist(twist_tcp: F64, v_max: float, w_max: float) -> F64:
    """``twist_tcp`` (6,) scaled as a whole (its screw kept) so that |v| ≤ v_max and
    |ω| ≤ w_max."""
    nv, nw = _norm(twist_tcp[:3]), _norm(twist_tcp[3:])
    s = min(1.0, v_max / nv if nv > 0 else 1.0, w_max / nw if nw > 0 else 1.0)
    return twist_tcp * s


def lever_arm(T_base_tool: F64, T_tcp_tool: F64) -> F64:
    """p_tool − p_tcp (3,) in the base frame, m: the mark's origin seen from the TCP,
    rotated by the tool's (vision) orientation, so the kinematic error does not enter."""
    R_base_tcp = T_base_tool[:3, :3] @ T_tcp_tool[:3, :3].T
    return R_base_tcp @ T_tcp_tool[:3, 3]


class _Part:
    """The jerk-limited ramp of one 3-vector (linear or angular); see :class:`Ramp`."""

    def __init__(self, v_max: float, a_max: float, j_max: float, dt: float) -> None:
        self.V, self.A, self.J, self.dt = v_max, a_max, j_max, dt
        self.u = np.zeros(3)
        self.a = np.zeros(3)

    def reset(self, u: F64) -> None:
        self.u = saturate(u.copy(), self.V)
        self.a = np.zeros(3)

    def _safe(self, a: F64) -> bool:
        """Invariant I for the state after acceleration ``a``: the speed and the speed
        the ramp would end at if it braked ``a`` to zero now are both ≤ V."""
        u = self.u + a * self.dt
        brake = u + a * (_norm(a) / (2.0 * self.J))
        # The tolerance only absorbs rounding: without it a state on the ball's surface
        # could be refused every candidate, full braking included, and stay there.
        V = self.V * (1.0 + 1e-12)
        return bool(_norm(u) <= V and _norm(brake) <= V)

    def step(self, target: F64) -> F64:
        J, A, dt = self.J, self.A, self.dt
        d = saturate(target, self.V) - self.u
        nd = _norm(d)
        # The acceleration α from which braking at the jerk limit after this step lands
        # on the target: α·dt + α²/(2J) = |d| (the braking curve; α ≈ |d|/dt when close,
        # so the last step lands exactly). The root written without the cancellation of
        # J(√(dt² + 2|d|/J) − dt), which would leave a residue of 1e-22 forever.
        alpha = 2.0 * nd / (math.sqrt(dt * dt + 2.0 * nd / J) + dt)
        a_des = d * (min(alpha, A) / nd) if nd > 0 else np.zeros(3)
        a_land = d / dt
        if nd <= J * dt * dt and _norm(a_land - self.a) <= J * dt:
            # Land on the target exactly: this step's and the next one's (back to zero)
            # jerk are both within the limit; otherwise the root above converges
            # super-linearly but leaves rounding dust that never settles to 0.
            self.u = saturate(target, self.V).copy()
            self.a = a_land
            return self.u
        step = a_des - self.a
        ns = _norm(step)
        a_new = self.a + (step * (J * dt / ns) if ns > J * dt else step)
        if not self._safe(a_new):
            a_new = self._fallback(a_new)
        self.u = self.u + a_new * dt
        self.a = a_new
        return self.u

    def _fallback(self, a_wanted: F64) -> F64:
        """The largest tested point toward ``a_wanted`` on the segment from the full-
        braking acceleration (which keeps invariant I: proved in :class:`Ramp`)."""
        na = _norm(self.a)
        keep = max(0.0, 1.0 - self.J * self.dt / na) if na > 0 else 0.0
        a_brake = self.a * keep
        lo, hi = 0.0, 1.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if self._safe(a_brake + mid * (a_wanted - a_brake)):
                lo = mid
            else:
                hi = mid
        return a_brake + lo * (a_wanted - a_brake)


class Ramp:
    """Jerk-limited, non-overshooting second-order filter of a twist (6,), one per part
    (linear: v_max, a_max, j_max; angular: w_max, alpha_max, jerk_ang_max), shared by
    PBVS and IBVS. Each :meth:`step` advances one period dt toward a desired twist.

    The rule, per part (u the output velocity, a = (u_k − u_{k−1})/dt its acceleration):

    - α from α·dt + α²/(2J) = |u* − u|: the largest acceleration from which braking
      at the jerk limit still lands on u*; a_des = (u* − u)/|u* − u| · min(α, A);
    - a_k = a_{k−1} moved toward a_des by at most J·dt: so |a_k − a_{k−1}| ≤ J·dt and,
      as a_{k−1} and a_des both lie in the ball |a| ≤ A, |a_k| ≤ A (the ball is convex);
    - the speed limit by an invariant I: |u| ≤ V and |u + a|a|/(2J)| ≤ V (where braking
      a to zero at the jerk limit would leave u; the discrete braking sum is below the
      continuous a²/(2J)). If a_k would break I, it is pulled back along the segment
      toward a_b = a_{k−1}(1 − J dt/|a_{k−1}|)⁺ (full braking), which keeps I: with
      x = |a_{k−1}|, y = J dt, the new speed and braking end lie on the old braking
      segment because (x−y)·dt ≤ x²/(2J) and (x−y)dt + (x−y)²/(2J) ≤ x²/(2J) reduce to
      (x−y)² + y² ≥ 0 and −y² ≤ 0. Every point of that segment keeps the acceleration
      and jerk bounds (both ends do; balls are convex).

    So at every step: |u| ≤ V, |a| ≤ A, |Δa| ≤ J·dt, by construction, whatever the input.
    """

    def __init__(self, cfg: LawConfig, period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be finite and > 0, got {period_s!r}")
        self.period_s = float(period_s)
        self._lin = _Part(cfg.v_max, cfg.a_max, cfg.j_max, self.period_s)
        self._ang = _Part(cfg.w_max, cfg.alpha_max, cfg.jerk_ang_max, self.period_s)
        self._floor = _MIN_ACC_FRACTION * min(cfg.a_max, cfg.alpha_max)
        self._cap = max(cfg.a_max, cfg.alpha_max)

    def reset(self, twist: ArrayLike | None = None) -> None:
        """Restart from ``twist`` (6,) at zero acceleration (None: at rest); a twist over
        the speed limits is scaled down part by part."""
        t = np.zeros(6) if twist is None else finite("twist", twist, (6,))
        self._lin.reset(t[:3])
        self._ang.reset(t[3:])

    def step(self, desired: F64) -> F64:
        """The next output twist (6,) toward ``desired`` (6,), one period later."""
        return np.concatenate([self._lin.step(desired[:3]), self._ang.step(desired[3:])])

    @property
    def twist(self) -> F64:
        """The last output twist (6,)."""
        return np.concatenate([self._lin.u, self._ang.u])

    @property
    def acceleration(self) -> float:
        """The speedL acceleration that lets the controller reach the last output within
        one period: max(|a_lin| m/s², |a_ang| rad/s²) (URScript takes one number for
        both), at least 1 % of the smaller limit, at most the larger limit."""
        a = max(_norm(self._lin.a), _norm(self._ang.a))
        return min(max(a, self._floor), self._cap)


def ramped_tcp_twist(ramp: Ramp, cfg: LawConfig, twist_tool: F64, lever: F64) -> F64:
    """Steps 5–7 for a desired tool twist (6,) (at the tool origin, base frame) and the
    lever p_tool − p_tcp (3,): saturate each part, convert to the TCP, limit, ramp.
    The one command path of PBVS and IBVS. Returns the TCP twist (6,)."""
    tool = np.concatenate(
        [saturate(twist_tool[:3], cfg.v_max), saturate(twist_tool[3:], cfg.w_max)]
    )
    return ramp.step(limit_tcp_twist(tool_to_tcp(tool, lever), cfg.v_max, cfg.w_max))


class PBVSLaw:
    """The PBVS law of the module docstring, stepped once per control period."""

    def __init__(self, cfg: LawConfig, period_s: float) -> None:
        self.cfg = cfg
        self.ramp = Ramp(cfg, period_s)
        self.in_deadband = False

    @property
    def period_s(self) -> float:
        """The control period (s) the ramp advances by each step."""
        return self.ramp.period_s

    def reset(self, twist: F64 | None = None) -> None:
        """The ramp restarts from ``twist`` (6,) (None, as after a stop: from rest)."""
        self.ramp.reset(twist)
        self.in_deadband = False

    def desired_tool_twist(self, T_base_tool: F64, T_base_tool_target: F64) -> F64:
        """The tool's desired twist (6,) (at its origin, base frame) before the ramp, and
        the deadband's state updated: steps 1–5 of the module docstring."""
        c = self.cfg
        e_t, e_r = pose_error(T_base_tool, T_base_tool_target)
        nt, nr = _norm(e_t), _norm(e_r)
        if self.in_deadband:
            self.in_deadband = nt <= 2.0 * c.deadband_m and nr <= 2.0 * c.deadband_rad
        else:
            self.in_deadband = nt < c.deadband_m and nr < c.deadband_rad
        if self.in_deadband:
            return np.zeros(6)
        v = _desired_part(e_t, c.gain_near, c.gain_far, c.gain_scale_m, c.a_max, c.v_max)
        w = _desired_part(e_r, c.gain_near, c.gain_far, c.gain_scale_rad, c.alpha_max, c.w_max)
        return np.concatenate([v, w])

    def step(
        self, T_base_tool: F64, T_base_tool_target: F64, T_tcp_tool: F64, T_base_tcp: F64
    ) -> F64:
        """The TCP twist (6,) for speedL this period, base frame; advances the ramp.

        T_base_tool: (4, 4) the true tool as well as it is known (the servo loop passes
        its prediction: vision's correction applied to the arm's newest report).
        T_base_tool_target: (4, 4). T_tcp_tool: (4, 4) the mark on the TCP. T_base_tcp:
        (4, 4) the TCP (the loop passes the corrected one), checked only: the lever arm
        comes from T_base_tool and T_tcp_tool (see the module docstring).
        ValueError on a non-finite or misshapen input (the ramp is left untouched).
        """
        T = finite("T_base_tool", T_base_tool, (4, 4))
        Ts = finite("T_base_tool_target", T_base_tool_target, (4, 4))
        T_tt = finite("T_tcp_tool", T_tcp_tool, (4, 4))
        finite("T_base_tcp", T_base_tcp, (4, 4))
        desired = self.desired_tool_twist(T, Ts)
        return ramped_tcp_twist(self.ramp, self.cfg, desired, lever_arm(T, T_tt))

    def servo_pose(self, twist: F64, T_base_tcp: F64) -> F64:
        """The TCP pose (4, 4) one period after ``T_base_tcp`` at ``twist`` (6,), for
        servoL: translation + v·dt, rotation exp(ω·dt) about base axes. Pass the last
        pose sent to servoL (start from the reported one): a controller's servoL lags
        its target, so integrating from the reported pose each period would crawl."""
        tw = finite("twist", twist, (6,))
        T = finite("T_base_tcp", T_base_tcp, (4, 4))
        dt = self.ramp.period_s
        out = T.copy()
        out[:3, 3] = T[:3, 3] + tw[:3] * dt
        out[:3, :3] = R_from_rotvec(tw[3:] * dt) @ T[:3, :3]
        return out

    @property
    def acceleration(self) -> float:
        """The number to pass as speedL's acceleration: see :attr:`Ramp.acceleration`."""
        return self.ramp.acceleration

"""A rigid-body model of a UR arm's TCP, as its controller would move it: servoL, speedL,
stop, protective and emergency stops, and a kinematic error between the true pose and
the pose the controller reports.

Pure: no clock, no sockets, no threads. The caller steps it with ``step(dt_s)``.

Frames and units: every pose and twist is in the robot base frame; metres, seconds,
radians. ``T_base_tcp`` (4×4) maps TCP-frame points into the base frame. A twist is
(vx, vy, vz) m/s then (wx, wy, wz) rad/s, the angular part about the base axes. Poses on
the wire are UR pose vectors ``[x, y, z, rx, ry, rz]`` (rotation vector, rad).

Motion law (what "UR-like" means here, documented because the real one is not):

- Every step the model chooses a desired twist, then moves the actual twist toward it by
  at most ``acc·dt`` (linear and angular parts separately, as vectors), and both the
  desired and so the actual twist are clipped to the speed limits. Acceleration and speed
  limits therefore hold at every step by construction.
- ``speed_l(twist, acc)``: the desired twist is the command; the ramp uses ``acc`` (m/s²
  for the linear part, the same number in rad/s² for the angular part, as URScript's
  ``speedl`` takes one acceleration), clipped to the model's limits.
- ``servo_l(pose, lookahead_s, gain)``: a first-order approach to the target, braked so it
  does not overshoot under the acceleration limit. The desired speed along the error is
  ``min(|e|/τ, sqrt(a·|e|), v_max)`` with time constant ``τ = lookahead_s · 300 / gain``
  (UR's defaults, lookahead 0.1 s and gain 300, give τ = 0.1 s; more lookahead smooths
  more, more gain follows harder), never below two steps so the discrete law stays
  stable. ``sqrt(a·|e|)`` is the speed from which braking at half the acceleration limit
  stops exactly on the target, so the approach has margin to brake without overshoot.
- ``stop(dec)``: the desired twist is zero, reached at ``dec``; then idle.
- ``protective_stop()`` / ``emergency_stop()``: motion freezes at once (twist zero, as a
  controller's category-2/1 stop at the model's time scale), the program stops and the
  arm refuses motion until ``unlock()`` (and, after an emergency stop, ``power_on()`` and
  ``brake_release()``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike

from tracker._types import F64
from tracker.transforms import R_from_rotvec, T_from_rotvec, rotvec_from_R

# UR's numbering (RTDE robot_mode / safety_mode); the same values as drivers.protocols'
# RobotMode and SafetyMode, which this pure layer may not import.
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_ROBOT_EMERGENCY_STOP = 7

#: RTDE runtime_state values.
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2

# robot_status_bits (RTDE): power on, program running.
ROBOT_BIT_POWER_ON = 1 << 0
ROBOT_BIT_PROGRAM_RUNNING = 1 << 1
# safety_status_bits (RTDE).
SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE_STOP = 1 << 2
SAFETY_BIT_ROBOT_EMERGENCY_STOP = 1 << 6
SAFETY_BIT_EMERGENCY_STOPPED = 1 << 7


class Motion(IntEnum):
    """What the model's motion generator is doing."""

    IDLE = 0
    SPEED = 1
    SERVO = 2
    STOPPING = 3


@dataclass(frozen=True)
class Limits:
    """The model's own limits: TCP speed (m/s, rad/s) and acceleration (m/s², rad/s²)."""

    v_max: float = 1.0
    w_max: float = 3.0
    a_max: float = 2.5
    alpha_max: float = 7.5

    def __post_init__(self) -> None:
        for name in ("v_max", "w_max", "a_max", "alpha_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")


def _finite(name: str, value: ArrayLike, shape: tuple[int, ...] | None = None) -> F64:
    a = np.asarray(value, dtype=np.float64)
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _clip_norm(v: F64, limit: float) -> F64:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


def _toward(v: F64, v_des: F64, max_dv: float) -> F64:
    d = v_des - v
    n = float(np.linalg.norm(d))
    return v_des.copy() if n <= max_dv else v + d * (max_dv / n)


def pose_from_T(T: ArrayLike) -> F64:
    """UR pose vector [x, y, z, rx, ry, rz] (m, rotation vector rad) of a 4×4 pose."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[:3, 3], rotvec_from_R(T[:3, :3])])


def T_from_pose(pose: ArrayLike) -> F64:
    """4×4 pose of a UR pose vector [x, y, z, rx, ry, rz] (m, rotation vector rad)."""
    p = np.asarray(pose, dtype=np.float64)
    return T_from_rotvec(p[3:], p[:3])


@dataclass
class URModel:
    """The arm's TCP as a rigid body; see the module docstring for the motion law.

    T_base_tcp: true pose (4×4, m). twist: (6,) actual TCP twist, base frame.
    offset: (6,) kinematic error as [dx, dy, dz, rx, ry, rz]: the reported translation is
    the true one plus (dx, dy, dz) m, the reported rotation is ``R(rx, ry, rz) @ R_true``
    (a rotation about base axes, rad). drift: (6,) the offset's rate (per second).
    """

    T_base_tcp: F64 = field(default_factory=lambda: T_from_pose([0.3, -0.2, 0.4, 0, 3.14, 0]))
    limits: Limits = field(default_factory=Limits)
    offset: F64 = field(default_factory=lambda: np.zeros(6))
    drift: F64 = field(default_factory=lambda: np.zeros(6))
    t_s: float = 0.0
    twist: F64 = field(default_factory=lambda: np.zeros(6))
    robot_mode: int = ROBOT_MODE_RUNNING
    safety_mode: int = SAFETY_NORMAL
    program_running: bool = False
    motion: Motion = Motion.IDLE
    _cmd_twist: F64 = field(default_factory=lambda: np.zeros(6), repr=False)
    _acc: float = 0.0
    _target: F64 | None = field(default=None, repr=False)
    _tau: float = 0.1
    _tau_eff: float = 0.1

    def __post_init__(self) -> None:
        self.T_base_tcp = _finite("T_base_tcp", self.T_base_tcp, (4, 4)).copy()
        self.offset = _finite("offset", self.offset, (6,)).copy()
        self.drift = _finite("drift", self.drift, (6,)).copy()

    # ------------------------------------------------------------------ state

    @property
    def can_move(self) -> bool:
        """The arm accepts motion: running, safety normal."""
        return self.robot_mode == ROBOT_MODE_RUNNING and self.safety_mode == SAFETY_NORMAL

    @property
    def at_rest(self) -> bool:
        """Still and staying so: no twist, and no command that would move it (idle, or a
        speed/stop command of zero)."""
        if np.any(self.twist) or self.motion == Motion.SERVO:
            return False
        return self.motion == Motion.IDLE or not np.any(self._cmd_twist)

    @property
    def runtime_state(self) -> int:
        """RTDE runtime_state: 2 PLAYING while a program runs, else 1 STOPPED."""
        return RUNTIME_PLAYING if self.program_running else RUNTIME_STOPPED

    @property
    def robot_status_bits(self) -> int:
        """RTDE robot_status_bits: bit 0 power on, bit 1 program running."""
        bits = ROBOT_BIT_POWER_ON if self.robot_mode >= ROBOT_MODE_IDLE else 0
        return bits | (ROBOT_BIT_PROGRAM_RUNNING if self.program_running else 0)

    @property
    def safety_status_bits(self) -> int:
        """RTDE safety_status_bits: bit 0 normal, 2 protective stop, 6 and 7 e-stop."""
        if self.safety_mode == SAFETY_PROTECTIVE_STOP:
            return SAFETY_BIT_PROTECTIVE_STOP
        if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
            return SAFETY_BIT_ROBOT_EMERGENCY_STOP | SAFETY_BIT_EMERGENCY_STOPPED
        return SAFETY_BIT_NORMAL if self.safety_mode == SAFETY_NORMAL else 0

    def current_offset(self) -> F64:
        """The kinematic error now: ``offset + drift · t_s`` (6,)."""
        return self.offset + self.drift * self.t_s

    def reported_T_base_tcp(self) -> F64:
        """The pose the controller reports (4×4): the true pose plus the kinematic error."""
        e = self.current_offset()
        T = np.eye(4)
        T[:3, :3] = R_from_rotvec(e[3:]) @ self.T_base_tcp[:3, :3]
        T[:3, 3] = self.T_base_tcp[:3, 3] + e[:3]
        return T

    def reported_pose(self) -> F64:
        """The reported pose as a UR pose vector (6,)."""
        return pose_from_T(self.reported_T_base_tcp())

    def true_pose(self) -> F64:
        """The true pose as a UR pose vector (6,)."""
        return pose_from_T(self.T_base_tcp)

    def target_pose(self) -> F64:
        """The servo target (reported, as a UR pose vector) or the reported pose."""
        if self.motion == Motion.SERVO and self._target is not None:
            return pose_from_T(self._target)
        return self.reported_pose()

    # --------------------------------------------------------------- commands

    def servo_l(self, pose: ArrayLike, lookahead_s: float = 0.1, gain: float = 300.0) -> bool:
        """Track ``pose`` (UR pose vector, the REPORTED frame, as a controller would take
        it) from now on. Returns False (and does nothing) when the arm cannot move.
        Raises ValueError on a non-finite number or lookahead/gain ≤ 0."""
        p = _finite("servo_l pose", pose, (6,))
        la = float(_finite("lookahead_s", lookahead_s))
        g = float(_finite("gain", gain))
        if la <= 0 or g <= 0:
            raise ValueError(f"lookahead_s and gain must be > 0, got {la}, {g}")
        if not self.can_move:
            return False
        # The controller servos its reported pose to the target, so the true pose goes to
        # the target minus the kinematic error.
        self._target = T_from_pose(p)
        self._tau = la * 300.0 / g
        self.motion = Motion.SERVO
        return True

    def speed_l(self, twist: ArrayLike, acc: float) -> bool:
        """Move at ``twist`` (6,) reached with acceleration ``acc`` (m/s², > 0). Returns
        False when the arm cannot move; ValueError on a non-finite number."""
        v = _finite("speed_l twist", twist, (6,))
        a = float(_finite("acc", acc))
        if a <= 0:
            raise ValueError(f"acc must be > 0, got {a}")
        if not self.can_move:
            return False
        self._cmd_twist = np.concatenate(
            [_clip_norm(v[:3], self.limits.v_max), _clip_norm(v[3:], self.limits.w_max)]
        )
        self._acc = a
        self.motion = Motion.SPEED
        return True

    def stop(self, dec: float | None = None) -> None:
        """Decelerate to rest at ``dec`` m/s² (default: the model's limit)."""
        d = self.limits.a_max if dec is None else float(_finite("dec", dec))
        if d <= 0:
            raise ValueError(f"dec must be > 0, got {d}")
        self._acc = d
        self._cmd_twist = np.zeros(6)
        self._target = None
        self.motion = Motion.STOPPING

    # ------------------------------------------------------------------ faults

    def _halt(self) -> None:
        self.twist = np.zeros(6)
        self._cmd_twist = np.zeros(6)
        self._target = None
        self.motion = Motion.IDLE
        self.program_running = False

    def protective_stop(self) -> None:
        """Freeze motion, stop the program, safety mode PROTECTIVE_STOP."""
        self._halt()
        self.safety_mode = SAFETY_PROTECTIVE_STOP

    def emergency_stop(self) -> None:
        """Freeze motion, stop the program, power off, safety ROBOT_EMERGENCY_STOP."""
        self._halt()
        self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
        self.robot_mode = ROBOT_MODE_POWER_OFF

    def unlock(self) -> None:
        """Clear a protective or emergency stop (safety NORMAL); after an emergency stop
        the arm stays powered off until ``power_on`` and ``brake_release``."""
        self.safety_mode = SAFETY_NORMAL

    def power_on(self) -> None:
        """Power the arm (robot mode IDLE) when it is off and safety is normal."""
        if self.robot_mode == ROBOT_MODE_POWER_OFF and self.safety_mode == SAFETY_NORMAL:
            self.robot_mode = ROBOT_MODE_IDLE

    def brake_release(self) -> None:
        """Release the brakes (robot mode RUNNING) when powered and safety is normal."""
        if self.robot_mode == ROBOT_MODE_IDLE and self.safety_mode == SAFETY_NORMAL:
            self.robot_mode = ROBOT_MODE_RUNNING

    def start_program(self) -> bool:
        """A program starts running (runtime PLAYING); False when the arm cannot move."""
        if not self.can_move:
            return False
        self.program_running = True
        return True

    def stop_program(self) -> None:
        """The program ends: motion stops at the model's deceleration limit."""
        self.program_running = False
        if self.motion != Motion.IDLE or np.any(self.twist):
            self.stop()

    def set_offset(self, offset: ArrayLike, drift: ArrayLike | None = None) -> None:
        """Set the kinematic error (6,) now (and its drift per second); see the class."""
        o = _finite("offset", offset, (6,))
        d = np.zeros(6) if drift is None else _finite("drift", drift, (6,))
        # Store so that current_offset() is ``o`` at this instant.
        self.offset = o - d * self.t_s
        self.drift = d

    # -------------------------------------------------------------------- step

    def _servo_twist(self) -> F64:
        assert self._target is not None
        T_goal = self._target
        # The target is in the reported frame: undo the kinematic error to get the
        # true pose the controller will end at.
        e = self.current_offset()
        R_goal = R_from_rotvec(-e[3:]) @ T_goal[:3, :3]
        p_goal = T_goal[:3, 3] - e[:3]
        e_lin = p_goal - self.T_base_tcp[:3, 3]
        e_ang = rotvec_from_R(R_goal @ self.T_base_tcp[:3, :3].T)
        out = []
        for err, a, vmax in (
            (e_lin, self.limits.a_max, self.limits.v_max),
            (e_ang, self.limits.alpha_max, self.limits.w_max),
        ):
            n = float(np.linalg.norm(err))
            if n < 1e-12:
                out.append(np.zeros(3))
                continue
            speed = min(n / self._tau_eff, math.sqrt(a * n), vmax)
            out.append(err * (speed / n))
        return np.concatenate(out)

    def step(self, dt_s: float) -> None:
        """Advance the model by ``dt_s`` seconds (> 0, finite)."""
        dt = float(_finite("dt_s", dt_s))
        if dt <= 0:
            raise ValueError(f"dt_s must be > 0, got {dt}")
        lim = self.limits
        self._tau_eff = max(self._tau, 2.0 * dt)
        if not self.can_move:
            self._halt_motion_only()
        if self.motion == Motion.SERVO:
            v_des = self._servo_twist()
            a_lin, a_ang = lim.a_max, lim.alpha_max
        elif self.motion in (Motion.SPEED, Motion.STOPPING):
            v_des = self._cmd_twist
            a_lin, a_ang = min(self._acc, lim.a_max), min(self._acc, lim.alpha_max)
        else:
            v_des = np.zeros(6)
            a_lin, a_ang = lim.a_max, lim.alpha_max
        v = np.concatenate(
            [
                _toward(self.twist[:3], v_des[:3], a_lin * dt),
                _toward(self.twist[3:], v_des[3:], a_ang * dt),
            ]
        )
        # Integrate with the mean of the old and new twist (exact for a constant ramp).
        v_mid = 0.5 * (self.twist + v)
        T = self.T_base_tcp.copy()
        T[:3, 3] += v_mid[:3] * dt
        T[:3, :3] = R_from_rotvec(v_mid[3:] * dt) @ T[:3, :3]
        self.T_base_tcp = T
        self.twist = v
        self.t_s += dt
        if self.motion == Motion.STOPPING and not np.any(v):
            self.motion = Motion.IDLE

    def _halt_motion_only(self) -> None:
        self.twist = np.zeros(6)
        self._cmd_twist = np.zeros(6)
        self._target = None
        self.motion = Motion.IDLE

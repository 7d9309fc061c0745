"""One control cycle put together: the pose predicted between camera frames, the servo
law, the safety gate. What the streaming process (:mod:`drivers.ur_control`) runs at
the controller's rate; pure (time comes in as arguments).

Why a prediction: the camera gives a pose 30–120 times a second, late by its latency;
the arm reports its TCP 500 times a second, on time but with its kinematic error. Each
ok vision pose, paired with the TCP the arm reported at that frame's *capture* time,
gives the correction: where the TCP truly is against where the arm believes it is, as
an offset of the position ``Δp = p_true − p_reported`` and a rotation ``ΔR = R_true ·
R_reportedᵀ`` about base axes — the form of a TCP reported with a fixed error (the
simulator's model, and locally any arm's). Until the next frame the true TCP is
predicted as the reported one (500 Hz, on time) moved by the newest correction; the
law servoes the predicted tool to the target. The twist goes to the arm as the law
gives it: ``speedL`` moves the physical TCP, and whatever rotation the controller's own
kinematic error adds to its direction the closed loop takes out.

Frames: all poses ``T_base_x`` (4×4, m) in the robot base frame; twists (6,) of the
TCP origin, base axes, m/s and rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from tracker._types import F64
from tracker.servo.command import IDLE, Command, CommandKind, Measurement, RobotSample
from tracker.servo.law import LawConfig, PBVSLaw, pose_error
from tracker.servo.safety import GateState, SafetyGate, SafetyLimits
from tracker.timing import PoseHistory
from tracker.transforms import R_from_rotvec, inv, rotvec_from_R


class Mode(StrEnum):
    """How the command reaches the arm: a TCP twist (``speedL``) or the next TCP pose
    each period (``servoL``)."""

    SPEED = "speed"
    SERVO = "servo"


@dataclass(frozen=True)
class LoopConfig:
    """period_s: the controller cycle (0.002 s e-Series, 0.008 s CB3). T_tcp_tool: (4, 4)
    the mark on the TCP. history_s: how much of the arm's reports is kept to pair with a
    frame's capture time. converged_m / converged_rad: the error under which the loop
    reports ``converged`` (after ``converged_s`` there)."""

    period_s: float
    T_tcp_tool: F64
    mode: Mode = Mode.SPEED
    law: LawConfig = field(default_factory=LawConfig)
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    lookahead_s: float = 0.1
    servo_gain: float = 300.0
    history_s: float = 1.0
    converged_m: float = 0.0005
    converged_rad: float = math.radians(0.2)
    converged_s: float = 0.2
    #: The correction is averaged over about this long (s): the kinematic error changes
    #: slowly, a frame's noise does not; 0 takes each frame's as it is.
    correction_tau_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("period_s", "lookahead_s", "servo_gain", "history_s", "converged_m",
                     "converged_rad", "converged_s"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.correction_tau_s) and self.correction_tau_s >= 0):
            raise ValueError(
                f"correction_tau_s must be finite and ≥ 0, got {self.correction_tau_s!r}"
            )
        T = np.asarray(self.T_tcp_tool, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("T_tcp_tool must be a finite 4×4 transform")
        object.__setattr__(self, "T_tcp_tool", T)


class ServoLoop:
    """Predictor + law + gate, stepped once per controller cycle (the
    ``drivers.ur_control.CycleController`` protocol)."""

    def __init__(self, cfg: LoopConfig) -> None:
        self.cfg = cfg
        self.law = PBVSLaw(cfg.law, cfg.period_s)
        self.gate = SafetyGate(cfg.limits, cfg.period_s)
        n = max(2, int(cfg.history_s / cfg.period_s))
        self._history = PoseHistory(
            capacity=n,
            max_gap_ns=int(max(0.05, 5 * cfg.period_s) * 1e9),
            max_extrapolation_ns=int(2 * cfg.period_s * 1e9),
            max_age_ns=int(cfg.history_s * 1e9),
        )
        self._pending: list[Measurement] = []
        self._servo_T: F64 | None = None  # the last servoL target sent
        self._events: list[dict] = []
        self.target: F64 | None = None
        #: The newest correction (Δp (3,), ΔR (3, 3)) and the capture time it is from.
        self.correction: tuple[F64, F64] | None = None
        self.correction_t_ns: int | None = None
        #: Vision against the arm's report at the newest paired frame: (m, rad) at the tool.
        self.disagreement: tuple[float, float] | None = None
        self.last: Command = IDLE
        self.error_m: float | None = None
        self.error_rad: float | None = None
        self.T_base_tool_predicted: F64 | None = None
        self._converged_since: int | None = None
        self.converged = False
        self.measurements = 0
        self.unpaired = 0  # ok poses whose capture time the arm's history did not cover
        self.cycles = 0
        self.by_kind: dict[str, int] = dict.fromkeys(CommandKind, 0)

    # ------------------------------------------------------------------ inputs

    def on_measurement(self, m: Measurement) -> None:
        """A vision pose (used at the next :meth:`step`, where the time is known)."""
        self._pending.append(m)

    def on_target(self, T_base_tool: F64 | None) -> None:
        """The tool's target pose (4, 4), base frame; None: no target (come to rest)."""
        if T_base_tool is None:
            self.target = None
            self._event(None, "target cleared")
            return
        T = np.asarray(T_base_tool, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            self._event(None, "target refused: not a finite 4×4 pose")
            return
        self.target = T.copy()
        self._converged_since, self.converged = None, False
        p = T[:3, 3]
        self._event(None, f"target set: ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m")

    def rearm(self, now_ns: int) -> bool:
        """Clear a latched stop (the gate says whether it can); the law restarts at rest."""
        ok = self.gate.rearm(now_ns)
        if ok:
            self.law.reset()
            self._servo_T = None
        return ok

    def stop(self, now_ns: int, reason: str) -> None:
        """Stop and stay stopped until :meth:`rearm` (the gate latches ``reason``)."""
        self.gate.stop(now_ns, reason)

    # ------------------------------------------------------------------ cycle

    def step(self, robot: RobotSample | None, now_ns: int) -> Command:
        """The command for this cycle (after the safety gate)."""
        self.cycles += 1
        if robot is not None and robot.connected:
            self._history.add(robot.t_ns, robot.T_base_tcp)
        pending, self._pending = self._pending, []  # taken even if one of them raises
        for m in pending:
            self._take(m, now_ns)
        proposed = self._propose(robot, now_ns)
        cmd = self.gate.filter(now_ns, robot, proposed)
        if self.gate.state != GateState.ARMED or cmd.kind in (CommandKind.STOP, CommandKind.IDLE):
            # The arm comes to rest (or is held): a later start ramps up from zero.
            self.law.reset()
            self._servo_T = None
        self.last = cmd
        self.by_kind[cmd.kind] += 1
        return cmd

    def _take(self, m: Measurement, now_ns: int) -> None:
        self.measurements += 1
        T_rob = None
        if m.T_base_tool is not None and np.all(np.isfinite(m.T_base_tool)):
            at = self._history.at(m.t_capture_ns)
            if at.T is not None:
                T_rob = at.T @ self.cfg.T_tcp_tool
        m = replace(m, T_base_tool_robot=T_rob)
        if self.gate.measure(m, now_ns) is not None:
            return  # refused (a jump, a disagreement, not rigid): it corrects nothing
        if m.ok and T_rob is not None:
            T_true = m.T_base_tool @ inv(self.cfg.T_tcp_tool)
            T_rep = T_rob @ inv(self.cfg.T_tcp_tool)
            new = (T_true[:3, 3] - T_rep[:3, 3], T_true[:3, :3] @ T_rep[:3, :3].T)
            self.correction = self._averaged(new, m.t_capture_ns)
            self.correction_t_ns = m.t_capture_ns
            d_lin, d_ang = pose_error(m.T_base_tool, T_rob)
            self.disagreement = (float(np.linalg.norm(d_lin)), float(np.linalg.norm(d_ang)))
        elif m.ok:
            self.unpaired += 1

    def _averaged(self, new: tuple[F64, F64], t_ns: int) -> tuple[F64, F64]:
        """The correction moved toward ``new`` by 1 − exp(−Δt/τ) (rotation on the
        geodesic): a first-order average over the frames of the last ~τ seconds."""
        old, t_old = self.correction, self.correction_t_ns
        tau = self.cfg.correction_tau_s
        if old is None or t_old is None or tau == 0 or t_ns <= t_old:
            return new if old is None or t_old is None or tau == 0 else old
        f = 1.0 - math.exp(-(t_ns - t_old) / 1e9 / tau)
        dp = old[0] + f * (new[0] - old[0])
        dR = R_from_rotvec(f * rotvec_from_R(new[1] @ old[1].T)) @ old[1]
        return dp, dR

    def _propose(self, robot: RobotSample | None, now_ns: int) -> Command:
        if robot is None or self.correction is None or not robot.connected:
            self.T_base_tool_predicted = None
            return IDLE
        dp, dR = self.correction
        T_tcp_true = np.eye(4)
        T_tcp_true[:3, :3] = dR @ robot.T_base_tcp[:3, :3]
        T_tcp_true[:3, 3] = robot.T_base_tcp[:3, 3] + dp
        T_tool = T_tcp_true @ self.cfg.T_tcp_tool
        self.T_base_tool_predicted = T_tool
        target = self.target if self.target is not None else T_tool  # none: come to rest
        e_lin, e_ang = pose_error(T_tool, target)
        self.error_m, self.error_rad = float(np.linalg.norm(e_lin)), float(np.linalg.norm(e_ang))
        self._track_convergence(now_ns)
        try:
            twist = self.law.step(T_tool, target, self.cfg.T_tcp_tool, T_tcp_true)
        except ValueError as e:  # a non-finite input: the gate stops on the command
            return Command(CommandKind.SPEED, twist=np.full(6, np.nan), reason=str(e))
        if self.cfg.mode == Mode.SERVO:
            # servoL's target leads the arm: integrate from the last one sent, not from
            # where the lagging arm is (that would crawl); from the arm after a stop.
            base = self._servo_T if self._servo_T is not None else robot.T_base_tcp
            self._servo_T = self.law.servo_pose(twist, base)
            return Command(
                CommandKind.SERVO,
                T_base_tcp=self._servo_T,
                lookahead_s=self.cfg.lookahead_s,
                gain=self.cfg.servo_gain,
                twist=twist,
            )
        return Command(CommandKind.SPEED, twist=twist, acceleration=self.law.acceleration)

    def _track_convergence(self, now_ns: int) -> None:
        inside = (
            self.target is not None
            and self.error_m is not None
            and self.error_m <= self.cfg.converged_m
            and self.error_rad <= self.cfg.converged_rad
        )
        if not inside:
            self._converged_since, self.converged = None, False
            return
        if self._converged_since is None:
            self._converged_since = now_ns
        was = self.converged
        self.converged = now_ns - self._converged_since >= self.cfg.converged_s * 1e9
        if self.converged and not was:
            self._event(now_ns, f"converged: {self.error_m * 1e3:.3f} mm, "
                        f"{math.degrees(self.error_rad):.3f}°")  # fmt: skip

    # ------------------------------------------------------------------ report

    def _event(self, t_ns: int | None, reason: str) -> None:
        # The loop's own news (a target, convergence), told apart from the gate's
        # state changes, which carry a "state".
        self._events.append({"t_ns": t_ns, "reason": reason, "loop": True})

    def pop_events(self) -> list[dict]:
        """State changes of the gate and the loop's own events since the last call."""
        out = self.gate.pop_events() + self._events
        self._events = []
        return out

    def report(self) -> dict:
        """The loop's part of the servo status (``tracker.servo.messages``' report):
        plain values and the last :class:`Command` (picklable, for the streaming
        process's pipe). Lengths m, angles rad."""
        state, why = self.gate.state, self.gate.fault
        d = self.disagreement
        return {
            "state": str(state),
            "fault": why if state == GateState.STOPPED else None,
            "reason": why if state == GateState.HOLDING else None,
            "mode": str(self.cfg.mode),
            "T_base_target": None if self.target is None else self.target.tolist(),
            "error_m": self.error_m,
            "error_rad": self.error_rad,
            "converged": self.converged,
            "command": self.last,
            "commands": {str(k): v for k, v in self.by_kind.items()},
            "loop_cycles": self.cycles,
            "measurements": self.measurements,
            "unpaired": self.unpaired,
            "vision_vs_robot_m": None if d is None else d[0],
            "vision_vs_robot_rad": None if d is None else d[1],
        }

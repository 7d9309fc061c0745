"""The safety gate: the last word on every command that goes to the arm, independent of
the servo law (an import contract checks it knows nothing of :mod:`.law` and friends).

The control loop calls, each cycle, :meth:`SafetyGate.measure` for a new vision pose (if
one arrived) and :meth:`SafetyGate.filter` with the robot's state and the law's proposed
command; what ``filter`` returns goes out. The gate has three states:

- ARMED: the proposed command passes unchanged if it is inside every limit.
- HOLDING (automatic): the newest pose is not ``ok`` or the newest ok one is older than
  ``pose_max_age_s`` by capture time. A STOP goes out, then IDLE; a fresh ok pose
  resumes ARMED. Holding longer than ``hold_max_s`` latches.
- STOPPED (latched, until :meth:`SafetyGate.rearm`): the RTDE link lost, the robot not
  normal, a non-finite number anywhere, a pose jump larger than the motion allows,
  vision and the robot's report disagreeing, the reported TCP outside the workspace box,
  a proposed command over a limit or whose stopping point leaves the box, the arm's own
  reported motion whose stopping point leaves the box (it may lag the command).

Whatever the input, a SPEED or SERVO goes out only while ARMED and inside the limits;
every STOP has a deceleration in (0, a_max]. Units SI, times int ns of
``time.monotonic_ns()``, poses ``T_base_x`` (4×4) of the *reported* robot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import StrEnum

import numpy as np

from tracker import checks
from tracker._types import F64
from tracker.errors import InputError
from tracker.servo.command import Command, CommandKind, Measurement, RobotSample
from tracker.servo.settings import setting
from tracker.transforms import pose_error, rotvec_from_R

#: Relative slack on a speed or acceleration limit: a law that saturates at exactly the
#: limit computes it to rounding (~1e-16 relative); 1e-9 passes that and nothing real.
LIMIT_RTOL = 1e-9
#: Absolute slack (m/s², rad/s²) on the acceleration implied by consecutive servo
#: targets: a second difference of positions ~1 m in float64 divided by a 2 ms period
#: squared carries ~1e-10 of rounding; 1e-6 is far above that and far below any limit.
SERVO_ACC_TOL = 1e-6
#: Below this reported speed (m/s and rad/s) the arm is at rest: a STOP need not repeat.
STILL_SPEED = 1e-3
#: UR's accepted servoL ranges (the controller refuses others).
LOOKAHEAD_RANGE_S = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)

# UR's safety_mode and robot_mode numbers (RTDE), named for the reason a gate stops.
_SAFETY_NAMES = {
    2: "reduced mode",
    3: "protective stop",
    4: "recovery mode",
    5: "safeguard stop",
    6: "system emergency stop",
    7: "emergency stop",
    8: "safety violation",
    9: "safety fault",
    10: "validate joint id",
    11: "undefined safety mode",
    12: "automatic mode safeguard stop",
    13: "three-position enabling stop",
}
_ROBOT_MODE_NAMES = {
    -1: "no controller",
    0: "disconnected",
    1: "confirm safety",
    2: "booting",
    3: "power off",
    4: "power on",
    5: "idle",
    6: "backdrive",
    8: "updating firmware",
}
_AXES = "xyz"
_ZERO6 = np.zeros(6)


@dataclass(frozen=True)
class SafetyLimits:
    """The gate's limits (SI). Every number finite and > 0, ``box_min < box_max`` on each
    axis; :class:`tracker.errors.InputError` naming the field otherwise.

    v_max, w_max: TCP speed (m/s, rad/s). a_max, alpha_max: TCP acceleration (m/s²,
    rad/s²); a SPEED's one ``acceleration`` (used for both parts, as URScript's speedl)
    is bounded by the smaller. stop_deceleration: of the STOPs the gate emits (m/s²).
    box_min, box_max: (3,) the workspace box of the reported TCP position, base frame
    (m). pose_max_age_s: the pose watchdog. hold_max_s: HOLDING longer than this
    latches. jump_m, jump_rad: slack over ``v_max·Δt`` / ``w_max·Δt`` between
    consecutive ok vision poses. disagree_m, disagree_rad: vision vs the robot's report
    at capture time. link_timeout_s: a robot sample older than this means the link is
    lost. horizon_s: the RTDE watchdog (how long the arm keeps a command if we die).
    """

    v_max: float = setting(0.25, "TCP speed", 1e-3, 3, "m/s")
    w_max: float = setting(0.6, "TCP angular speed", 1e-3, 6.3, "rad/s")
    a_max: float = setting(1.0, "TCP acceleration", 0.01, 20, "m/s²")
    alpha_max: float = setting(2.0, "TCP angular acceleration", 0.01, 40, "rad/s²")
    stop_deceleration: float = setting(1.0, "the gate's stops", 0.01, 20, "m/s²")
    box_min: tuple[float, float, float] = setting((-1.0, -1.0, 0.0), "workspace box, low corner")
    box_max: tuple[float, float, float] = setting((1.0, 1.0, 1.0), "workspace box, high corner")
    pose_max_age_s: float = setting(0.05, "the pose watchdog", 0.001, 1, "s")
    hold_max_s: float = setting(1.0, "holding this long stops", 0.01, 60, "s")
    jump_m: float = setting(0.01, "pose jump slack", 1e-4, 1, "m")
    jump_rad: float = setting(0.05, "pose jump slack, rotation", 1e-4, 3.2, "rad")
    disagree_m: float = setting(0.05, "vision vs the robot's report", 1e-4, 1, "m")
    disagree_rad: float = setting(0.2, "… in rotation", 1e-4, 3.2, "rad")
    link_timeout_s: float = setting(0.1, "robot state this old: link lost", 0.002, 1, "s")
    horizon_s: float = setting(0.1, "how long the arm may keep a command", 0.002, 1, "s")

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name in ("box_min", "box_max"):
                continue
            v = getattr(self, f.name)
            if checks.number_problem(v) is not None or not v > 0:
                raise InputError(f"safety limit {f.name} must be a finite number > 0, got {v!r}")
        for name in ("box_min", "box_max"):
            problem = checks.numbers_problem(getattr(self, name), (3,))
            if problem is not None:
                raise InputError(f"safety limit {name}: {problem}")
        if self.stop_deceleration > self.a_max:
            raise InputError(
                f"safety limit stop_deceleration {self.stop_deceleration:g} m/s² must be "
                f"≤ a_max {self.a_max:g} m/s² (it is a command's acceleration)"
            )
        for i, (lo, hi) in enumerate(zip(self.box_min, self.box_max, strict=True)):
            if not lo < hi:
                raise InputError(
                    f"safety limit box: {_AXES[i]} min {lo:g} m must be < max {hi:g} m"
                )


class GateState(StrEnum):
    """What the gate lets through."""

    ARMED = "armed"
    HOLDING = "holding"
    STOPPED = "stopped"


def _ms(ns: float) -> str:
    return f"{ns / 1e6:.0f} ms"


def _mode_problem(robot: RobotSample) -> str | None:
    """Why a connected robot would not move, naming its mode, or None."""
    if robot.safety_mode != 1:
        return _SAFETY_NAMES.get(robot.safety_mode, f"safety mode {robot.safety_mode}")
    if robot.robot_mode != 7:
        name = _ROBOT_MODE_NAMES.get(robot.robot_mode, str(robot.robot_mode))
        return f"robot mode {name}, not running"
    if not robot.program_running:
        return "program not running"
    return None


def _norm(v: F64) -> float:
    return math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2)


def _stop_of(cmd: Command, a_max: float, default: float) -> Command:
    """A proposed STOP as it goes out: deceleration min(its own, a_max), never 0."""
    dec = cmd.acceleration
    dec = min(dec, a_max) if math.isfinite(dec) and dec > 0 else default
    return Command(CommandKind.STOP, acceleration=dec, reason=cmd.reason or "stop")


def _command_numbers_problem(cmd: Command) -> str | None:
    """Why a proposed command is malformed (unknown kind, a non-finite number, a wrong
    shape), or None. Checked for every command in every state: a NaN anywhere latches."""
    if not isinstance(cmd, Command) or cmd.kind not in tuple(CommandKind):
        return "proposed command: not a command"
    for name, value, shape in (
        ("twist", cmd.twist, (6,)),
        ("acceleration", cmd.acceleration, ()),
        ("lookahead", cmd.lookahead_s, ()),
        ("gain", cmd.gain, ()),
        ("target", cmd.T_base_tcp, (4, 4)),
    ):
        if value is None and name == "target" and cmd.kind != CommandKind.SERVO:
            continue
        problem = (
            checks.number_problem(value) if shape == () else checks.numbers_problem(value, shape)
        )
        if problem is not None:
            return f"proposed {cmd.kind} command {name}: {problem}"
    return None


class SafetyGate:
    """The gate between the servo law and the arm; see the module docstring.

    limits: :class:`SafetyLimits`. period_s: the control period (s, finite > 0), the
    shortest Δt between commands and servoL's time per target. Starts STOPPED with fault
    ``not armed``. ``state``: :class:`GateState`. ``fault``: why STOPPED or HOLDING
    (None while ARMED). ``refusal``: why the last :meth:`rearm` said no (or None).
    """

    def __init__(self, limits: SafetyLimits, period_s: float) -> None:
        if checks.number_problem(period_s) is not None or not period_s > 0:
            raise InputError(f"safety gate period must be a finite number > 0, got {period_s!r}")
        self.limits = limits
        self.period_s = float(period_s)
        self.state = GateState.STOPPED
        self.fault: str | None = "not armed"
        self.refusal: str | None = None
        self._events: list[dict] = []
        self._box_lo = np.asarray(limits.box_min, dtype=np.float64)
        self._box_hi = np.asarray(limits.box_max, dtype=np.float64)
        # A STOP is owed on the next cycle (a transition away from ARMED); True at start
        # in case the arm moves when the gate comes up.
        self._stop_due = True
        # The last robot sample given to filter (while ARMED, this cycle's, and it passed).
        self._robot: RobotSample | None = None
        self._seen_robot = False
        self._prev_speed: tuple[int, float, float] | None = None  # t_ns, |v|, |w| reported
        self._newest_status: str | None = None  # of the newest measurement (see measure)
        self._newest_ns: int | None = None  # the newest capture time seen, any status
        self._fresh_ns: int | None = None  # capture time of the newest in-order ok pose
        self._ref: tuple[int, F64] | None = None  # the ok pose a jump is measured from
        self._disagree: str | None = None  # the newest ok pose vs the robot's report
        self._hold_since_ns = 0
        # What went out last: when, its kind, its twist (SERVO: implied; STOP/IDLE: 0),
        # its servo target (or None).
        self._out_ns: int | None = None
        self._out_kind = CommandKind.IDLE
        self._out_twist: F64 = _ZERO6
        self._out_target: F64 | None = None

    # ----------------------------------------------------------------- API

    def measure(self, m: Measurement, now_ns: int) -> str | None:
        """Take one new vision measurement (call as it arrives, ``now_ns`` the loop's
        clock). Latches on a non-finite or non-rigid pose, a capture time after
        ``now_ns``, a jump, a disagreement with the robot's report; returns that
        problem (None: nothing latched), so a pose it refused is used for nothing else."""
        problem = self._measurement_problem(m, now_ns)
        if problem is not None:
            self._newest_status = "invalid"
            self._latch(now_ns, problem)
            return problem
        t = int(m.t_capture_ns)
        newest = self._newest_ns is None or t > self._newest_ns
        if newest:
            self._newest_ns = t
        if not m.ok:
            # Late or not, a pose that is not ok holds: the next fresh ok one resumes.
            self._newest_status = str(m.status)[:40]
            return None
        if newest:
            # An ok pose older than the newest one seen says nothing about now.
            self._newest_status = "ok"
        assert m.T_base_tool is not None  # m.ok
        T = np.asarray(m.T_base_tool, dtype=np.float64)
        problem = self._jump_problem(t, T)
        in_order = self._fresh_ns is None or t > self._fresh_ns
        if in_order:
            # Out-of-order (or repeated) poses are checked against the track but neither
            # refresh the watchdog nor move the reference.
            self._fresh_ns = t
            self._ref = (t, T)
            self._disagree = self._disagreement(T, m.T_base_tool_robot)
            problem = problem or self._disagree
        if problem is not None:
            self._latch(now_ns, problem)
        return problem

    def filter(self, now_ns: int, robot: RobotSample | None, proposed: Command) -> Command:
        """The command that goes out this cycle (call once per control cycle): the
        proposed one while ARMED and inside the limits, else a STOP on the cycle of the
        transition (and again while the arm's reported speed is not coming down), else
        IDLE; a proposed STOP always goes out as a STOP (deceleration min(its own,
        a_max), never 0, and once not ARMED never below stop_deceleration) and a
        proposed IDLE as IDLE (as a STOP right after a SPEED or SERVO: IDLE only kicks
        the watchdog, the last speedL would go on)."""
        self._robot, self._seen_robot = robot, True
        problem = self._robot_problem(now_ns, robot)
        if problem is not None:
            self._latch(now_ns, problem)
        problem = _command_numbers_problem(proposed)
        if problem is not None:
            self._latch(now_ns, problem)
        if self.state != GateState.STOPPED:
            self._update_hold(now_ns)
        if self.state == GateState.ARMED:
            problem = self._arm_stopping_problem()
            if problem is None and proposed.kind in (CommandKind.SPEED, CommandKind.SERVO):
                problem = self._limits_problem(now_ns, proposed)
            if problem is not None:
                self._latch(now_ns, problem)
        out = self._output(robot, proposed)
        self._track_speed(robot)
        self._record(now_ns, out)
        return out

    def rearm(self, now_ns: int) -> bool:
        """STOPPED → ARMED, clearing the latch and the pose-jump reference (the next ok
        pose starts a new track). False, with the reason in ``refusal``, when a latching
        condition holds now: no robot sample yet, the link lost, the robot not normal,
        its TCP outside the box, the newest ok pose disagreeing with the robot's report.
        True (no change) when not STOPPED."""
        if self.state != GateState.STOPPED:
            self.refusal = None
            return True
        why = (
            self._robot_problem(now_ns, self._robot) or self._disagree
            if self._seen_robot
            else "no robot sample yet"
        )
        self.refusal = why
        if why is not None:
            return False
        self._ref = None
        self._stop_due = False
        self._set(now_ns, GateState.ARMED, None, "rearmed")
        return True

    def stop(self, now_ns: int, reason: str) -> None:
        """Latch STOPPED from outside (an operator's stop): as for any fault, a STOP goes
        out next, then IDLE, until :meth:`rearm`."""
        self._latch(now_ns, reason)

    def pop_events(self) -> list[dict]:
        """The state changes since the last call, oldest first: ``{"t_ns", "state",
        "reason"}`` (reason: why STOPPED/HOLDING, or what armed it)."""
        events, self._events = self._events, []
        return events

    # ---------------------------------------------------------- states

    def _set(self, now_ns: int, state: GateState, fault: str | None, reason: str) -> None:
        self.state = state
        self.fault = fault
        self._events.append({"t_ns": int(now_ns), "state": str(state), "reason": reason})

    def _latch(self, now_ns: int, reason: str) -> None:
        # The first reason stays: the one that stopped the arm.
        if self.state != GateState.STOPPED:
            self._stop_due = True
            self._set(now_ns, GateState.STOPPED, reason, reason)

    def _update_hold(self, now_ns: int) -> None:
        problem = self._pose_problem(now_ns)
        if problem is None:
            if self.state == GateState.HOLDING:
                self._set(now_ns, GateState.ARMED, None, "fresh pose")
            return
        if self.state == GateState.ARMED:
            self._hold_since_ns = now_ns
            self._stop_due = True
            self._set(now_ns, GateState.HOLDING, problem, problem)
            return
        held_s = (now_ns - self._hold_since_ns) / 1e9
        if held_s > self.limits.hold_max_s:
            self._latch(
                now_ns, f"held {held_s:.2f} s without a fresh pose > {self.limits.hold_max_s:g} s"
            )
        else:
            self.fault = problem

    def _pose_problem(self, now_ns: int) -> str | None:
        """Why the newest pose may not drive the arm (HOLDING), or None."""
        if self._fresh_ns is None:
            return "no pose yet"
        if self._newest_status != "ok":
            return f"pose not ok: {self._newest_status}"
        age_ns = now_ns - self._fresh_ns
        if age_ns > self.limits.pose_max_age_s * 1e9:
            return f"pose stale: {_ms(age_ns)} > {_ms(self.limits.pose_max_age_s * 1e9)}"
        return None

    # ------------------------------------------------------------ output

    def _output(self, robot: RobotSample | None, proposed: Command) -> Command:
        lim = self.limits
        if self.state == GateState.ARMED:
            if proposed.kind == CommandKind.STOP:
                return _stop_of(proposed, lim.a_max, lim.stop_deceleration)
            if proposed.kind == CommandKind.IDLE and self._out_kind in (
                CommandKind.SPEED,
                CommandKind.SERVO,
            ):
                # IDLE only kicks the watchdog: after a speedL the arm would keep going.
                return Command(
                    CommandKind.STOP,
                    acceleration=lim.stop_deceleration,
                    reason=proposed.reason or "idle after motion",
                )
            return proposed
        if self._stop_due or self._not_coming_down(robot):
            self._stop_due = False
            return Command(CommandKind.STOP, acceleration=lim.stop_deceleration, reason=self.fault)
        if proposed.kind == CommandKind.STOP:
            # Never softer than the gate's own stop, which already went out.
            stop = _stop_of(proposed, lim.a_max, lim.stop_deceleration)
            dec = max(stop.acceleration, lim.stop_deceleration)
            return Command(CommandKind.STOP, acceleration=dec, reason=stop.reason)
        return Command(CommandKind.IDLE, reason=self.fault)

    def _not_coming_down(self, robot: RobotSample | None) -> bool:
        """The arm's reported speed, in a new sample, is not below the last one's (and
        the arm is not at rest): the STOP did not take, send it again."""
        if robot is None or self._prev_speed is None or robot.t_ns == self._prev_speed[0]:
            return False
        tw = np.asarray(robot.twist, dtype=np.float64)
        if tw.shape != (6,) or not np.all(np.isfinite(tw)):
            return False
        v, w = _norm(tw[:3]), _norm(tw[3:])
        _, v0, w0 = self._prev_speed
        return (v > STILL_SPEED and v >= v0) or (w > STILL_SPEED and w >= w0)

    def _track_speed(self, robot: RobotSample | None) -> None:
        if robot is None:
            return
        tw = np.asarray(robot.twist, dtype=np.float64)
        if tw.shape == (6,) and np.all(np.isfinite(tw)) and checks.is_number(robot.t_ns):
            self._prev_speed = (robot.t_ns, _norm(tw[:3]), _norm(tw[3:]))

    def _record(self, now_ns: int, out: Command) -> None:
        twist, target = _ZERO6, None
        if out.kind == CommandKind.SPEED:
            twist = np.asarray(out.twist, dtype=np.float64)
        elif out.kind == CommandKind.SERVO:
            target = np.asarray(out.T_base_tcp, dtype=np.float64)
            twist = self._servo_twist(target)
        self._out_ns, self._out_kind = now_ns, out.kind
        self._out_twist, self._out_target = twist, target

    # ------------------------------------------------------------ checks

    def _robot_problem(self, now_ns: int, robot: RobotSample | None) -> str | None:
        """Why this robot sample latches the gate, or None."""
        lim = self.limits
        if robot is None:
            return "RTDE link lost: no robot sample"
        if not robot.connected:
            return "RTDE link lost: disconnected"
        problem = checks.number_problem(robot.t_ns)
        if problem is not None:
            return f"robot sample time: {problem}"
        age_ns = now_ns - robot.t_ns
        if age_ns > lim.link_timeout_s * 1e9:
            return f"RTDE link lost: sample {_ms(age_ns)} old > {_ms(lim.link_timeout_s * 1e9)}"
        if age_ns < 0:
            return f"robot sample from the future: {_ms(-age_ns)} after now"
        problem = checks.rigid_problem(robot.T_base_tcp)
        if problem is not None:
            return f"robot tcp pose: {problem}"
        problem = checks.numbers_problem(robot.twist, (6,))
        if problem is not None:
            return f"robot twist: {problem}"
        problem = _mode_problem(robot)
        if problem is not None:
            return problem
        return self._box_problem("tcp", np.asarray(robot.T_base_tcp)[:3, 3])

    def _box_problem(self, what: str, p: F64) -> str | None:
        for i in range(3):
            lo, hi, x = float(self._box_lo[i]), float(self._box_hi[i]), float(p[i])
            if not lo <= x <= hi:
                return f"{what} outside the box: {_AXES[i]} {x:.3f} m not in [{lo:.3f}, {hi:.3f}] m"
        return None

    def _measurement_problem(self, m: Measurement, now_ns: int) -> str | None:
        """Why a measurement latches by itself (garbage, not a judgement of the pose)."""
        problem = checks.number_problem(m.t_capture_ns)
        if problem is not None:
            return f"measurement capture time: {problem}"
        if m.t_capture_ns > now_ns:
            return f"measurement from the future: {_ms(m.t_capture_ns - now_ns)} after now"
        for name, T in (("vision pose", m.T_base_tool), ("robot report", m.T_base_tool_robot)):
            if T is not None:
                problem = checks.rigid_problem(T)
                if problem is not None:
                    return f"measurement {name}: {problem}"
        return None

    def _jump_problem(self, t_ns: int, T: F64) -> str | None:
        if self._ref is None:
            return None
        lim = self.limits
        t0, T0 = self._ref
        dt = max(0.0, (t_ns - t0) / 1e9)
        d, a = pose_error(T0, T)
        allowed_m = lim.v_max * dt + lim.jump_m
        allowed_rad = lim.w_max * dt + lim.jump_rad
        if d > allowed_m:
            return f"pose jump: {d * 1e3:.1f} mm in {dt * 1e3:.0f} ms > {allowed_m * 1e3:.1f} mm"
        if a > allowed_rad:
            return f"pose jump: {float(a):.3f} rad in {dt * 1e3:.0f} ms > {allowed_rad:.3f} rad"
        return None

    def _disagreement(self, T: F64, T_robot: F64 | None) -> str | None:
        if T_robot is None:
            return None
        lim = self.limits
        d, a = pose_error(T, T_robot)
        if d > lim.disagree_m:
            return f"vision and robot disagree: {d * 1e3:.0f} mm > {lim.disagree_m * 1e3:.0f} mm"
        if a > lim.disagree_rad:
            return f"vision and robot disagree: {float(a):.3f} rad > {lim.disagree_rad:.3f} rad"
        return None

    def _limits_problem(self, now_ns: int, cmd: Command) -> str | None:
        """Why a (finite) proposed SPEED or SERVO may not go out, or None."""
        assert self._robot is not None  # ARMED: this cycle's sample passed
        p = np.asarray(self._robot.T_base_tcp, dtype=np.float64)[:3, 3]
        if cmd.kind == CommandKind.SPEED:
            problem = self._acceleration_field_problem(cmd.acceleration)
            twist = np.asarray(cmd.twist, dtype=np.float64)
            dt = self.period_s
            if self._out_ns is not None:
                dt = max(dt, (now_ns - self._out_ns) / 1e9)
            what = "speed"
        else:
            problem = self._servo_target_problem(cmd)
            if problem is not None:
                return problem
            twist = self._servo_twist(np.asarray(cmd.T_base_tcp, dtype=np.float64))
            dt = self.period_s  # servoL's time per target, whatever the host's jitter
            what = "servo speed"
        return (
            problem
            or self._speed_problem(what, twist)
            or self._change_problem(what, twist, dt, cmd.kind == CommandKind.SERVO)
            or self._stopping_problem("stopping point", p, twist[:3])
        )

    def _arm_stopping_problem(self) -> str | None:
        """The arm's own motion (reported twist) must stop inside the box too: it may lag
        the command (a slow acceleration, a slow proposed STOP), and the box is checked
        every cycle, so the arm is stopped while the margin of a horizon still holds."""
        assert self._robot is not None  # ARMED: this cycle's sample passed
        p = np.asarray(self._robot.T_base_tcp, dtype=np.float64)[:3, 3]
        v = np.asarray(self._robot.twist, dtype=np.float64)[:3]
        return self._stopping_problem("arm's stopping point", p, v)

    def _acceleration_field_problem(self, acc: float) -> str | None:
        a_lim = min(self.limits.a_max, self.limits.alpha_max)
        if not 0 < acc <= a_lim * (1 + LIMIT_RTOL):
            return f"acceleration {acc:.3f} m/s² not in (0, {a_lim:.3f}] m/s²"
        return None

    def _servo_target_problem(self, cmd: Command) -> str | None:
        problem = checks.rigid_problem(cmd.T_base_tcp)
        if problem is not None:
            return f"servo target: {problem}"
        lo, hi = LOOKAHEAD_RANGE_S
        if not lo <= cmd.lookahead_s <= hi:
            return f"servo lookahead {cmd.lookahead_s:g} s not in [{lo:g}, {hi:g}] s"
        lo, hi = GAIN_RANGE
        if not lo <= cmd.gain <= hi:
            return f"servo gain {cmd.gain:g} not in [{lo:g}, {hi:g}]"
        return self._box_problem("servo target", np.asarray(cmd.T_base_tcp)[:3, 3])

    def _servo_twist(self, T: F64) -> F64:
        """The twist (6,) a servo target implies: from the previous servo target (or the
        reported TCP) in one period."""
        if self._out_kind == CommandKind.SERVO and self._out_target is not None:
            T_ref = self._out_target
        else:
            assert self._robot is not None
            T_ref = np.asarray(self._robot.T_base_tcp, dtype=np.float64)
        v = (T[:3, 3] - T_ref[:3, 3]) / self.period_s
        w = rotvec_from_R(T[:3, :3] @ T_ref[:3, :3].T) / self.period_s
        return np.concatenate([v, w])

    def _speed_problem(self, what: str, twist: F64) -> str | None:
        lim = self.limits
        v, w = _norm(twist[:3]), _norm(twist[3:])
        if v > lim.v_max * (1 + LIMIT_RTOL):
            return f"{what} {v:.3f} m/s > {lim.v_max:.3f} m/s"
        if w > lim.w_max * (1 + LIMIT_RTOL):
            return f"{what} {w:.3f} rad/s > {lim.w_max:.3f} rad/s"
        return None

    def _change_problem(self, what: str, twist: F64, dt: float, servo: bool) -> str | None:
        """The twist's change from the last command out over ``dt`` vs a_max/alpha_max."""
        lim = self.limits
        slack = SERVO_ACC_TOL if servo else 0.0
        a = _norm(twist[:3] - self._out_twist[:3]) / dt
        alpha = _norm(twist[3:] - self._out_twist[3:]) / dt
        if a > lim.a_max * (1 + LIMIT_RTOL) + slack:
            return f"{what} change {a:.3f} m/s² > {lim.a_max:.3f} m/s²"
        if alpha > lim.alpha_max * (1 + LIMIT_RTOL) + slack:
            return f"{what} change {alpha:.3f} rad/s² > {lim.alpha_max:.3f} rad/s²"
        return None

    def _stopping_problem(self, what: str, p: F64, v: F64) -> str | None:
        """Where the TCP would come to rest if this were the last command: carried on for
        the RTDE watchdog's horizon and a period, then braked at stop_deceleration."""
        lim = self.limits
        speed = _norm(v)
        stop = p + v * (lim.horizon_s + self.period_s) + v * speed / (2 * lim.stop_deceleration)
        return self._box_problem(what, stop)

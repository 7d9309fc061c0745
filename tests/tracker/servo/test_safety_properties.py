"""Property tests of the safety gate over random streams (hypothesis).

One example is a cell run for up to ``CYCLES`` cycles of a 2 ms loop. Each cycle draws:
a robot event (mostly normal; a protective or emergency stop, the program stopping, a
disconnect, a NaN, a stale sample, no sample, a recovery), maybe a vision measurement
(mostly ok, at a past cycle's true pose with the robot's report beside it; degraded,
ambiguous, lost, a jump, a NaN, a stale or future capture time, a disagreeing report),
a proposed command from an adversarial "law" (mostly a sane ramp of speedL twists or
servoL targets; twists up to 10× the limits, NaN, tiny or wrong accelerations, random
servo poses in and out of the box, STOPs of any deceleration, IDLE), and sometimes a
rearm. The gate's output drives the pure arm model ``URModel`` (its own limits 10× the
gate's, a 5 mm / 1° kinematic error), whose reported pose is the next robot sample.

The properties are checked every cycle by code written here from the rules (not the
gate's own checks):

1. Limits: every SPEED is finite, |v| ≤ v_max, |w| ≤ w_max, its acceleration in
   (0, min(a_max, alpha_max)], its change from the last command out ≤ a_max·dt and
   alpha_max·dt, and the stopping point of the reported TCP with it (and with the
   reported twist) inside the box; every SERVO a rigid target inside the box, its
   implied speed and acceleration within the limits; every STOP a deceleration in
   (0, a_max].
2. Stopped means stopped: no SPEED or SERVO while the gate is STOPPED or HOLDING; once
   STOPPED it stays STOPPED until a rearm returns True, and a rearm returns True only
   with a fresh, connected, normal robot sample.
3. The pose watchdog: a SPEED or SERVO goes out only with an ok pose captured at most
   pose_max_age_s ago and newer than any not-ok one; the first cycle after a motion
   command where that fails sends a STOP, so a STOP goes out within pose_max_age_s + one
   period after the last ok pose.
4. Latches stay latched: a cycle with a latching input this test recognises by itself
   (no sample, disconnected, stale, a NaN anywhere, the robot not normal) ends STOPPED.
5. The box: the arm's reported TCP never leaves the workspace box (by more than 1 mm).
"""

import math
import os
import re
from collections import Counter

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.checks import rigid_problem
from tracker.servo.command import IDLE, Command, CommandKind, Measurement, RobotSample
from tracker.servo.safety import GateState, SafetyGate, SafetyLimits
from tracker.sim.ur_model import Limits, URModel, pose_from_T
from tracker.transforms import R_from_rotvec, T_from_rotvec, rotvec_from_R

P = 0.002
PNS = 2_000_000
LIM = SafetyLimits()
ARM = Limits(v_max=2.5, w_max=6.0, a_max=10.0, alpha_max=20.0)
CYCLES = 300
RTOL = 1e-9
BOX_LO, BOX_HI = np.array(LIM.box_min), np.array(LIM.box_max)
#: What the runs covered, summed over examples (printed with SAFETY_PROPERTY_STATS=1).
COVERED: Counter = Counter()


def _n(v) -> float:
    return float(np.linalg.norm(v))


def _in_box(p, margin=0.0) -> bool:
    return bool(np.all(p >= BOX_LO - margin) and np.all(p <= BOX_HI + margin))


def _stops_inside(p, v) -> bool:
    s = _n(v)
    stop = p + v * (LIM.horizon_s + P) + v * s / (2 * LIM.stop_deceleration)
    return _in_box(stop)


class Oracle:
    """The rules, restated: what the last command out was, and whether this one may go."""

    def __init__(self) -> None:
        self.t_ns: int | None = None
        self.kind = CommandKind.IDLE
        self.twist = np.zeros(6)
        self.target: np.ndarray | None = None

    def servo_twist(self, T, T_reported) -> np.ndarray:
        ref = self.target if self.kind == CommandKind.SERVO else T_reported
        v = (T[:3, 3] - ref[:3, 3]) / P
        w = rotvec_from_R(T[:3, :3] @ ref[:3, :3].T) / P
        return np.concatenate([v, w])

    def check(self, now: int, out: Command, robot: RobotSample) -> None:
        """Property 1 for the command that went out (robot: this cycle's sample)."""
        if out.kind == CommandKind.STOP:
            assert math.isfinite(out.acceleration)
            assert 0 < out.acceleration <= LIM.a_max
            return
        if out.kind == CommandKind.IDLE:
            return
        p = robot.T_base_tcp[:3, 3]
        if out.kind == CommandKind.SPEED:
            tw = np.asarray(out.twist, dtype=float)
            assert np.all(np.isfinite(tw))
            assert 0 < out.acceleration <= min(LIM.a_max, LIM.alpha_max) * (1 + RTOL)
            dt = P if self.t_ns is None else max(P, (now - self.t_ns) / 1e9)
            slack = 0.0
        else:
            T = out.T_base_tcp
            assert T is not None and rigid_problem(T) is None
            assert _in_box(T[:3, 3])
            tw = self.servo_twist(T, robot.T_base_tcp)
            dt, slack = P, 1e-6
        assert _n(tw[:3]) <= LIM.v_max * (1 + RTOL)
        assert _n(tw[3:]) <= LIM.w_max * (1 + RTOL)
        assert _n(tw[:3] - self.twist[:3]) / dt <= LIM.a_max * (1 + RTOL) + slack
        assert _n(tw[3:] - self.twist[3:]) / dt <= LIM.alpha_max * (1 + RTOL) + slack
        assert _stops_inside(p, tw[:3])
        assert _stops_inside(p, np.asarray(robot.twist)[:3])

    def record(self, now: int, out: Command, robot: RobotSample | None) -> None:
        twist, target = np.zeros(6), None
        if out.kind == CommandKind.SPEED:
            twist = np.asarray(out.twist, dtype=float)
        elif out.kind == CommandKind.SERVO:
            target = out.T_base_tcp
            twist = self.servo_twist(target, robot.T_base_tcp)
        self.t_ns, self.kind, self.twist, self.target = now, out.kind, twist, target


class Law:
    """The adversarial law: a sane ramp most cycles, anything at all on the others."""

    def __init__(self, servo: bool, calm: int) -> None:
        self.servo = servo
        self.calm = calm  # 1 cycle in about calm/8 is adversarial
        self.goal = np.zeros(6)  # the twist the sane ramp heads for

    def ramp(self, oracle: Oracle) -> np.ndarray:
        """The next twist (6,) toward the goal, within 90 % of the acceleration limits."""
        step = np.concatenate(
            [
                _clip(self.goal[:3] - oracle.twist[:3], 0.9 * LIM.a_max * P),
                _clip(self.goal[3:] - oracle.twist[3:], 0.9 * LIM.alpha_max * P),
            ]
        )
        return oracle.twist + step

    def sane(self, oracle: Oracle, T_reported: np.ndarray) -> Command:
        tw = self.ramp(oracle)
        if not self.servo:
            return Command(CommandKind.SPEED, twist=tw, acceleration=0.8)
        ref = oracle.target if oracle.kind == CommandKind.SERVO else T_reported
        T = np.eye(4)
        T[:3, :3] = R_from_rotvec(tw[3:] * P) @ ref[:3, :3]
        T[:3, 3] = ref[:3, 3] + tw[:3] * P
        return Command(CommandKind.SERVO, T_base_tcp=T)

    def propose(self, data, oracle: Oracle, T_reported: np.ndarray) -> Command:
        k = data.draw(st.integers(0, self.calm), label="law") - self.calm + 30
        g = data.draw(st.integers(0, 40), label="new goal")
        if g == 0:
            self.goal = _random_twist(data, 0.8)
        elif g in (1, 2):  # head for the nearest wall
            p = T_reported[:3, 3]
            to_wall = np.where(p - BOX_LO < BOX_HI - p, BOX_LO - p, BOX_HI - p)
            axis = int(np.argmin(np.abs(to_wall)))
            self.goal = np.zeros(6)
            self.goal[axis] = math.copysign(0.8 * LIM.v_max, to_wall[axis])
        if k <= 22:
            return self.sane(oracle, T_reported)
        if k == 23:
            return Command(CommandKind.SPEED, twist=_random_twist(data, 10.0), acceleration=0.5)
        if k == 24:
            tw = np.zeros(6)
            tw[data.draw(st.integers(0, 5))] = math.nan
            return Command(CommandKind.SPEED, twist=tw, acceleration=0.5)
        if k == 25:
            xyz = data.draw(st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3))
            rv = data.draw(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
            return Command(CommandKind.SERVO, T_base_tcp=T_from_rotvec(rv, xyz))
        if k == 26:
            acc = data.draw(st.sampled_from([-0.5, 0.0, 1e-3, 1.0, 1.5, 3.0, math.nan]))
            return Command(CommandKind.SPEED, twist=self.ramp(oracle), acceleration=acc)
        if k == 27:
            dec = data.draw(st.sampled_from([0.0, 1e-3, 0.5, 5.0, math.nan]))
            return Command(CommandKind.STOP, acceleration=dec)
        if k == 28:
            return IDLE
        if k == 29:  # a slow acceleration toward a fast twist: the arm lags the command
            return Command(CommandKind.SPEED, twist=_random_twist(data, 1.0), acceleration=1e-3)
        sane = self.sane(oracle, T_reported)
        if sane.T_base_tcp is None:
            return sane
        T = sane.T_base_tcp.copy()
        T[:3, 3] += np.array(data.draw(st.lists(st.floats(-5e-3, 5e-3), min_size=3, max_size=3)))
        return Command(CommandKind.SERVO, T_base_tcp=T)


def _clip(v, limit):
    n = _n(v)
    return v * (limit / n) if n > limit else v


def _random_twist(data, scale: float) -> np.ndarray:
    u = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6)))
    return np.concatenate([u[:3] * LIM.v_max * scale, u[3:] * LIM.w_max * scale]) / math.sqrt(3)


def _robot(data, model: URModel, now: int, calm: int) -> tuple[RobotSample | None, bool]:
    """This cycle's sample and whether this test knows it latches (property 4); faults
    the rarer the calmer."""
    stopped = not (model.can_move and model.program_running)
    if stopped and data.draw(st.integers(0, 9), label="recover") == 0:
        model.unlock()
        model.power_on()
        model.brake_release()
        model.start_program()
    k = data.draw(st.integers(0, 999), label="robot") - 993  # ≥ 0: a fault
    if k >= 0 and data.draw(st.integers(0, calm // 400), label="fault") != 0:
        k = -1
    if k == 0:
        model.protective_stop()
    elif k == 1:
        model.stop_program()
    elif k == 2:
        model.emergency_stop()
    T, tw, t = model.reported_T_base_tcp(), model.twist.copy(), now
    connected = True
    if k == 3:
        connected = False
    elif k == 4:
        tw[data.draw(st.integers(0, 5))] = math.nan
    elif k == 5:
        t = now - 150_000_000
    elif k == 6:
        return None, True
    sample = RobotSample(
        t,
        T,
        tw,
        connected=connected,
        program_running=model.program_running,
        robot_mode=model.robot_mode,
        safety_mode=model.safety_mode,
    )
    return sample, k in (3, 4, 5) or not sample.normal


def _measurement(data, history, now, calm: int):
    """Maybe a measurement (13 cycles in 21): mostly ok; not ok, and garbage (a
    jump, NaN, stale, disagreeing, from the future) more often the less calm."""
    k = data.draw(st.integers(0, 20), label="measurement")
    if k > 12:
        return None
    if k >= 8 and data.draw(st.integers(0, calm // 40), label="garbage") != 0:
        k = 0
    if 5 <= k <= 7 and data.draw(st.integers(0, calm // 400), label="not ok") != 0:
        k = 0
    back = data.draw(st.integers(0, min(5, len(history) - 1)))
    if k == 10:
        back = min(30, len(history) - 1)  # 60 ms old already
    t, T_true, T_rep = history[-1 - back]
    if k == 5:
        return Measurement(t, "degraded", T_true, T_base_tool_robot=T_rep)
    if k == 6:
        return Measurement(t, "ambiguous", T_true)
    if k == 7:
        return Measurement(t, "lost", None)
    if k == 8:
        T_true = T_true.copy()
        T_true[:3, 3] += [0.03, 0.0, 0.0]
    elif k == 9:
        T_true = T_true.copy()
        T_true[data.draw(st.integers(0, 2)), 3] = math.nan
    elif k == 11:
        T_rep = T_rep.copy()
        T_rep[:3, 3] += [0.0, 0.06, 0.0]
    elif k == 12:
        t = now + 1_000_000
    return Measurement(t, "ok", T_true, T_base_tool_robot=T_rep)


class Run:
    """One example: the model, the gate, the law, and what this test knows by itself."""

    def __init__(self, data) -> None:
        start = data.draw(
            # anywhere in the box, often near a wall (1 m a side, 0.2 m/s for 0.4 s)
            st.tuples(st.floats(-0.98, 0.98), st.floats(-0.98, 0.98), st.floats(0.02, 0.98)),
            label="start",
        )
        self.data = data
        wall = data.draw(st.integers(-1, 5), label="near wall")  # ≥ 0: 8-20 mm from that one
        if wall >= 0:
            start = list(start)
            gap = data.draw(st.floats(0.008, 0.02))
            start[wall % 3] = BOX_HI[wall % 3] - gap if wall < 3 else BOX_LO[wall % 3] + gap
        self.model = URModel(T_base_tcp=T_from_rotvec([0.0, 3.14, 0.0], list(start)), limits=ARM)
        self.model.set_offset([0.005, 0.0, 0.0, 0.0, 0.0, math.radians(1.0)])
        self.model.start_program()
        self.gate = SafetyGate(LIM, P)
        self.oracle = Oracle()
        self.law = Law(
            servo=data.draw(st.booleans(), label="servo law"),
            calm=data.draw(st.sampled_from([4000, 800, 160, 30]), label="calm"),
        )
        if wall >= 0:
            self.law.goal[wall % 3] = 0.8 * LIM.v_max * (1 if wall < 3 else -1)
        self.now = 10**12
        self.history = [(self.now, self.model.T_base_tcp.copy(), self.model.reported_T_base_tcp())]
        self.last_ok_ns: int | None = None  # newest capture of a valid ok pose fed
        self.newest_ns, self.newest_ok = -1, False  # the newest capture fed, was it ok
        self.may_move = False  # False from a STOPPED cycle until a rearm returns True
        self.last_robot: RobotSample | None = None

    def try_rearm(self) -> bool:
        """Sometimes rearm a STOPPED gate (before this cycle's inputs); whether it is
        still STOPPED."""
        if self.gate.state != GateState.STOPPED:
            return False
        if self.data.draw(st.integers(0, 7), label="rearm") != 0 or not self.gate.rearm(self.now):
            return True
        COVERED["rearms"] += 1
        r = self.last_robot
        assert r is not None and r.normal
        assert self.now - r.t_ns <= LIM.link_timeout_s * 1e9
        self.may_move = True
        return False

    def feed_measurement(self) -> bool:
        """Maybe a measurement; whether it is garbage (NaN, from the future) that latches."""
        m = _measurement(self.data, self.history, self.now, self.law.calm)
        if m is None:
            return False
        valid = m.t_capture_ns <= self.now and (
            m.T_base_tool is None or bool(np.all(np.isfinite(m.T_base_tool)))
        )
        if valid and m.t_capture_ns > self.newest_ns:
            self.newest_ns, self.newest_ok = m.t_capture_ns, m.ok
        if valid and m.ok:
            self.last_ok_ns = max(self.last_ok_ns or m.t_capture_ns, m.t_capture_ns)
        if valid and not m.ok:
            self.newest_ok = False  # a not-ok pose holds, late or not
        self.gate.measure(m, self.now)
        return not valid

    def cycle(self) -> None:
        was_stopped = self.try_rearm()
        robot, latches = _robot(self.data, self.model, self.now, self.law.calm)
        latches |= self.feed_measurement()
        proposed = self.law.propose(self.data, self.oracle, self.model.reported_T_base_tcp())
        latches |= not (
            np.all(np.isfinite(proposed.twist))
            and math.isfinite(proposed.acceleration)
            and (proposed.T_base_tcp is None or np.all(np.isfinite(proposed.T_base_tcp)))
        )
        moved_before = self.oracle.kind in (CommandKind.SPEED, CommandKind.SERVO)
        out = self.gate.filter(self.now, robot, proposed)
        self.last_robot = robot
        COVERED["cycles"] += 1
        COVERED[f"out {out.kind}"] += 1
        COVERED[f"state {self.gate.state}"] += 1
        self.check(out, robot, was_stopped, latches, moved_before)
        _apply(self.model, out)
        self.model.step(P)
        self.now += PNS
        T_rep = self.model.reported_T_base_tcp()
        self.history.append((self.now, self.model.T_base_tcp.copy(), T_rep))
        # 5: the box
        assert _in_box(T_rep[:3, 3], margin=1e-3)

    def check(self, out, robot, was_stopped: bool, latches: bool, moved_before: bool) -> None:
        """Properties 1-4 for this cycle's output."""
        state = self.gate.state
        # 2: stopped means stopped
        if state == GateState.STOPPED:
            self.may_move = False
        else:
            assert not was_stopped, f"unlatched without a rearm: {state}"
        moving = out.kind in (CommandKind.SPEED, CommandKind.SERVO)
        if moving:
            assert state == GateState.ARMED and self.may_move
        # 4: the latches this test sees for itself
        if latches:
            assert state == GateState.STOPPED, (robot, out)
            COVERED["known latches"] += 1
        # 3: the pose watchdog
        age_ns = math.inf if self.last_ok_ns is None else self.now - self.last_ok_ns
        fresh = age_ns <= LIM.pose_max_age_s * 1e9 and self.newest_ok
        if moving:
            assert fresh
        elif moved_before and not fresh:
            assert out.kind == CommandKind.STOP
            COVERED["watchdog stops"] += 1
        # 1: limits
        if moving or out.kind == CommandKind.STOP:
            self.oracle.check(self.now, out, robot)
        self.oracle.record(self.now, out, robot)


@settings(max_examples=int(os.environ.get("SAFETY_PROPERTY_EXAMPLES", "100")), deadline=None)
@given(st.data())
def test_the_gate_never_lets_anything_unsafe_out(data):
    """Properties 1-5 of the module docstring, every cycle of a random stream."""
    run = Run(data)
    for _ in range(data.draw(st.integers(20, CYCLES), label="cycles")):
        run.cycle()
    COVERED["examples"] += 1
    for e in run.gate.pop_events():
        COVERED[f"{e['state']}: {re.split(r'[:0-9-]', e['reason'])[0].strip()}"] += 1


def _apply(model: URModel, out: Command) -> None:
    if out.kind == CommandKind.SPEED:
        model.speed_l(out.twist, out.acceleration)
    elif out.kind == CommandKind.SERVO:
        model.servo_l(pose_from_T(out.T_base_tcp), out.lookahead_s, out.gain)
    elif out.kind == CommandKind.STOP:
        model.stop(out.acceleration)


if __name__ == "__main__":  # what a run covers: python tests/.../test_safety_properties.py
    test_the_gate_never_lets_anything_unsafe_out()
    for key, n in sorted(COVERED.items()):
        print(f"{n:8d}  {key}")

"""The safety gate, one rule at a time (tracker/servo/safety.py).

Each test drives a gate through a few control cycles of a 2 ms loop with a still (or
scripted) robot and checks the command that goes out, the state and the reason.
"""

import ast
import math
import tomllib

import numpy as np
import pytest
from helpers import REPO

from tracker.errors import InputError
from tracker.servo.command import IDLE, Command, CommandKind, Measurement, RobotSample
from tracker.servo.safety import GateState, SafetyGate, SafetyLimits
from tracker.transforms import T_from_rotvec

P = 0.002  # s, the control period
PNS = 2_000_000
T0 = 10**12  # ns, any start
LIM = SafetyLimits()
HOME = T_from_rotvec([0.0, 0.0, 0.0], [0.0, 0.0, 0.5])


def at(x=0.0, y=0.0, z=0.5, rv=(0.0, 0.0, 0.0)) -> np.ndarray:
    return T_from_rotvec(list(rv), [x, y, z])


def speed(vx=0.0, vy=0.0, vz=0.0, w=(0.0, 0.0, 0.0), acc=0.5) -> Command:
    return Command(CommandKind.SPEED, twist=np.array([vx, vy, vz, *w]), acceleration=acc)


def servo(T: np.ndarray, **kw) -> Command:
    return Command(CommandKind.SERVO, T_base_tcp=T, **kw)


class Cell:
    """A gate, a clock (ns) and a robot that reports ``T`` and ``twist``; ``cycle`` runs
    one control cycle and advances the clock by a period. Armed with a fresh pose unless
    ``arm=False``."""

    def __init__(self, limits: SafetyLimits = LIM, T: np.ndarray = HOME, arm: bool = True):
        self.gate = SafetyGate(limits, P)
        self.now = T0
        self.T = T.copy()
        self.twist = np.zeros(6)
        self.robot_kw: dict = {}
        if arm:
            self.pose()
            self.cycle()
            assert self.gate.rearm(self.now), self.gate.refusal
            self.gate.pop_events()

    def sample(self, **kw) -> RobotSample:
        return RobotSample(self.now, self.T, self.twist, **{**self.robot_kw, **kw})

    def pose(self, T=None, status="ok", age_ns=0, robot=None) -> None:
        T = self.T if T is None else T
        m = Measurement(self.now - age_ns, status, T, T_base_tool_robot=robot)
        self.gate.measure(m, self.now)

    def cycle(self, cmd: Command = IDLE, robot="sample", dt_ns=PNS) -> Command:
        r = self.sample() if robot == "sample" else robot
        out = self.gate.filter(self.now, r, cmd)
        self.now += dt_ns
        return out

    def states(self) -> list[tuple[str, str]]:
        return [(e["state"], e["reason"]) for e in self.gate.pop_events()]


def assert_stop(out: Command, dec: float = LIM.stop_deceleration) -> None:
    assert out.kind == CommandKind.STOP
    assert out.acceleration == dec


# ------------------------------------------------------------------- arming


def test_starts_stopped_not_armed_and_arms_only_after_a_good_robot_sample():
    c = Cell(arm=False)
    assert c.gate.state == GateState.STOPPED and c.gate.fault == "not armed"
    assert not c.gate.rearm(c.now)
    assert c.gate.refusal == "no robot sample yet"
    c.pose()
    assert_stop(c.cycle(speed(0.001)))  # the first cycle stops, in case the arm moves
    out = c.cycle(speed(0.001))
    assert out.kind == CommandKind.IDLE and out.reason == "not armed"
    assert c.gate.rearm(c.now) and c.gate.refusal is None
    assert c.gate.state == GateState.ARMED and c.gate.fault is None
    assert c.states() == [("armed", "rearmed")]
    cmd = speed(0.001)
    assert c.cycle(cmd) is cmd


def test_rearm_when_not_stopped_changes_nothing():
    c = Cell()
    assert c.gate.rearm(c.now)
    assert c.gate.state == GateState.ARMED and c.states() == []


def test_pop_events_returns_each_change_once_with_time_state_and_reason():
    c = Cell()
    t = c.now
    c.cycle(robot=None)
    assert c.gate.pop_events() == [
        {"t_ns": t, "state": "stopped", "reason": "RTDE link lost: no robot sample"}
    ]
    assert c.gate.pop_events() == []


# ------------------------------------------------------------ the pose watchdog


def test_a_stale_pose_holds_with_one_stop_then_idle_and_a_fresh_pose_resumes():
    c = Cell()
    cmd = speed(0.001)
    outs = [c.cycle(cmd) for _ in range(26)]  # the pose was taken at the first cycle
    assert all(o is cmd for o in outs[:25])  # ages 2..50 ms: fresh (≤ 50 ms)
    assert_stop(outs[25])
    assert outs[25].reason == "pose stale: 52 ms > 50 ms"
    assert c.gate.state == GateState.HOLDING and c.gate.fault == "pose stale: 52 ms > 50 ms"
    out = c.cycle(cmd)
    assert out.kind == CommandKind.IDLE and out.reason.startswith("pose stale: 54 ms")
    c.pose()
    assert c.cycle(speed(0.001)).kind == CommandKind.SPEED
    assert c.states() == [
        ("holding", "pose stale: 52 ms > 50 ms"),
        ("armed", "fresh pose"),
    ]


@pytest.mark.parametrize("status", ["degraded", "ambiguous", "lost"])
def test_a_pose_not_ok_holds(status):
    c = Cell()
    c.pose(status=status, T=None if status == "lost" else c.T)
    assert_stop(c.cycle(speed(0.001)))
    assert c.gate.state == GateState.HOLDING
    assert c.gate.fault == f"pose not ok: {status}"
    c.pose()
    assert c.cycle(speed(0.001)).kind == CommandKind.SPEED


def test_an_ok_pose_that_arrives_already_stale_does_not_resume():
    c = Cell()
    c.pose(status="lost", T=None)
    c.cycle()
    c.pose(age_ns=60_000_000)  # older than the one before: out of order, no refresh
    assert c.cycle(speed(0.001)).kind == CommandKind.IDLE
    assert c.gate.state == GateState.HOLDING


def test_holding_longer_than_hold_max_latches():
    c = Cell(SafetyLimits(hold_max_s=0.1))
    c.pose(status="lost", T=None)
    for _ in range(51):  # 0 .. 100 ms of holding
        c.cycle()
    assert c.gate.state == GateState.HOLDING
    c.cycle()
    assert c.gate.state == GateState.STOPPED
    assert c.gate.fault == "held 0.10 s without a fresh pose > 0.1 s"
    c.pose()
    assert c.cycle(speed(0.001)).kind in (CommandKind.STOP, CommandKind.IDLE)
    assert c.gate.state == GateState.STOPPED


# ------------------------------------------------------------ the robot side


@pytest.mark.parametrize(
    ("robot", "reason"),
    [
        (None, "RTDE link lost: no robot sample"),
        ({"connected": False}, "RTDE link lost: disconnected"),
        ({"age_ns": 150_000_000}, "RTDE link lost: sample 150 ms old > 100 ms"),
        ({"age_ns": -3_000_000}, "robot sample from the future: 3 ms after now"),
        ({"safety_mode": 3}, "protective stop"),
        ({"safety_mode": 7, "robot_mode": 3}, "emergency stop"),
        ({"safety_mode": 5}, "safeguard stop"),
        ({"robot_mode": 5}, "robot mode idle, not running"),
        ({"program_running": False}, "program not running"),
    ],
)
def test_link_and_robot_faults_latch_and_stay_latched(robot, reason):
    c = Cell()
    if robot is not None:
        age = robot.pop("age_ns", 0)
        robot = RobotSample(c.now - age, c.T, c.twist, **robot)
    out = c.cycle(speed(0.001), robot=robot)
    assert_stop(out)
    assert out.reason == reason and c.gate.fault == reason
    assert c.states() == [("stopped", reason)]
    for _ in range(5):  # a good robot and fresh poses do not unlatch it
        c.pose()
        out = c.cycle(speed(0.001))
        assert out.kind == CommandKind.IDLE and out.reason == reason
    assert c.gate.state == GateState.STOPPED
    assert c.gate.rearm(c.now)
    c.pose()
    assert c.cycle(speed(0.001)).kind == CommandKind.SPEED


def test_rearm_is_refused_while_the_robot_is_in_a_protective_stop():
    c = Cell()
    c.robot_kw = {"safety_mode": 3}
    c.cycle()
    assert not c.gate.rearm(c.now)
    assert c.gate.refusal == "protective stop" and c.gate.state == GateState.STOPPED
    c.robot_kw = {}
    c.cycle()
    assert c.gate.rearm(c.now)


def test_rearm_is_refused_when_the_last_robot_sample_is_too_old():
    c = Cell()
    c.cycle(robot=None)
    c.cycle()  # a good sample, then nothing for 200 ms
    c.now += 200_000_000
    assert not c.gate.rearm(c.now)
    assert c.gate.refusal.startswith("RTDE link lost: sample 2")


def test_a_tcp_outside_the_box_latches():
    c = Cell()
    c.T = at(x=1.02)
    out = c.cycle()
    assert_stop(out)
    assert c.gate.fault == "tcp outside the box: x 1.020 m not in [-1.000, 1.000] m"
    assert not c.gate.rearm(c.now)


# ---------------------------------------------------------------- non-finite

NAN = float("nan")


def _scaled(T, s):
    T = T.copy()
    T[:3, :3] *= s
    return T


def _nan_T():
    T = HOME.copy()
    T[0, 3] = NAN
    return T


@pytest.mark.parametrize(
    "where",
    [
        "robot pose",
        "robot twist",
        "robot time",
        "vision pose",
        "robot report",
        "capture time",
        "twist",
        "acceleration",
        "servo target",
        "stop deceleration",
        "idle twist",
    ],
)
def test_a_nan_anywhere_latches(where):
    c = Cell()
    robot, cmd = c.sample(), speed(0.001)
    if where == "robot pose":
        robot = RobotSample(c.now, _nan_T(), c.twist)
    elif where == "robot twist":
        robot = RobotSample(c.now, c.T, np.array([0, 0, NAN, 0, 0, 0]))
    elif where == "robot time":
        robot = RobotSample(NAN, c.T, c.twist)
    elif where == "vision pose":
        c.gate.measure(Measurement(c.now, "degraded", _nan_T()), c.now)
    elif where == "robot report":
        c.gate.measure(Measurement(c.now, "ok", HOME, T_base_tool_robot=_nan_T()), c.now)
    elif where == "capture time":
        c.gate.measure(Measurement(NAN, "ok", HOME), c.now)
    elif where == "twist":
        cmd = speed(NAN)
    elif where == "acceleration":
        cmd = speed(0.001, acc=NAN)
    elif where == "servo target":
        cmd = servo(_nan_T())
    elif where == "stop deceleration":
        cmd = Command(CommandKind.STOP, acceleration=NAN)
    else:
        cmd = Command(CommandKind.IDLE, twist=np.full(6, NAN))
    out = c.cycle(cmd, robot=robot)
    assert_stop(out)
    assert c.gate.state == GateState.STOPPED
    assert "NaN" in c.gate.fault or "not finite" in c.gate.fault, c.gate.fault


def test_a_non_rigid_vision_pose_latches():
    c = Cell()
    c.pose(T=_scaled(HOME, 1.01))
    c.cycle()
    assert c.gate.fault.startswith("measurement vision pose: ")


def test_a_measurement_from_the_future_latches():
    c = Cell()
    c.gate.measure(Measurement(c.now + 5_000_000, "ok", HOME), c.now)
    assert c.gate.fault == "measurement from the future: 5 ms after now"


# ------------------------------------------------------------ jumps, disagreement


def test_consecutive_ok_poses_may_move_as_far_as_the_motion_allows():
    c = Cell()
    for _ in range(16):  # 32 ms later: allowed 0.25 m/s · 32 ms + 10 mm = 18 mm
        c.cycle()
    c.pose(T=at(x=0.0179))
    assert c.cycle().kind != CommandKind.STOP and c.gate.state == GateState.ARMED
    c.pose(T=at(x=0.0179 + 0.0106))  # 2 ms later: 0.5 mm + the 10 mm slack
    assert c.gate.state == GateState.STOPPED
    assert c.gate.fault == "pose jump: 10.6 mm in 2 ms > 10.5 mm"


def test_a_rotation_jump_latches():
    c = Cell()
    c.pose()  # a rearm starts a new track: this is its first pose
    for _ in range(5):
        c.cycle()
    c.pose(T=at(rv=(0.0, 0.0, 0.05 + 0.6 * 0.010 + 0.011)))
    assert c.gate.fault == "pose jump: 0.067 rad in 10 ms > 0.056 rad"


def test_a_new_track_after_rearm_is_not_a_jump():
    c = Cell()
    c.cycle(robot=None)
    c.cycle()
    assert c.gate.rearm(c.now)
    c.pose(T=at(x=0.03))
    assert c.gate.state == GateState.ARMED


def test_vision_and_robot_report_must_agree():
    c = Cell()
    c.pose(robot=at(x=0.049))
    assert c.gate.state == GateState.ARMED
    c.cycle()
    c.pose(robot=at(x=0.051))
    assert c.gate.fault == "vision and robot disagree: 51 mm > 50 mm"
    c.cycle()
    assert not c.gate.rearm(c.now)
    assert c.gate.refusal == c.gate.fault
    c.pose(robot=at(x=0.01))
    assert c.gate.rearm(c.now)


def test_vision_and_robot_rotation_must_agree():
    c = Cell()
    c.pose(robot=at(rv=(0.21, 0.0, 0.0)))
    assert c.gate.fault == "vision and robot disagree: 0.210 rad > 0.200 rad"


# ------------------------------------------------------------ SPEED limits


FAST = SafetyLimits(a_max=1e3, alpha_max=1e3)  # any change in a period, to isolate a limit


@pytest.mark.parametrize(
    ("limits", "cmd", "reason"),
    [
        (FAST, speed(0.31, acc=1.0), "speed 0.310 m/s > 0.250 m/s"),
        (FAST, speed(w=(0.0, 0.0, 0.7), acc=1.0), "speed 0.700 rad/s > 0.600 rad/s"),
        (LIM, speed(0.001, acc=1.5), "acceleration 1.500 m/s² not in (0, 1.000] m/s²"),
        (LIM, speed(0.001, acc=0.0), "acceleration 0.000 m/s² not in (0, 1.000] m/s²"),
        (LIM, speed(0.001, acc=-1.0), "acceleration -1.000 m/s² not in (0, 1.000] m/s²"),
        (LIM, speed(0.003), "speed change 1.500 m/s² > 1.000 m/s²"),
        (LIM, speed(w=(0.0, 0.005, 0.0)), "speed change 2.500 rad/s² > 2.000 rad/s²"),
    ],
)
def test_a_speed_over_a_limit_latches(limits, cmd, reason):
    c = Cell(limits)
    out = c.cycle(cmd)
    assert_stop(out)
    assert c.gate.fault == reason


def test_a_speed_ramp_at_the_acceleration_limit_passes_and_a_late_cycle_allows_more():
    c = Cell()
    for k in range(1, 101):
        if k % 10 == 0:
            c.pose()
        cmd = speed(LIM.a_max * P * k, acc=1.0)
        assert c.cycle(cmd) is cmd, c.gate.fault
    v = LIM.a_max * P * 100
    c.now += PNS  # a late cycle: 4 ms since the last command allow 4 mm/s more
    cmd = speed(v + LIM.a_max * 0.004, acc=1.0)
    assert c.cycle(cmd) is cmd, c.gate.fault
    assert c.cycle(speed(v + LIM.a_max * 0.004 + 0.005, acc=1.0)).kind == CommandKind.STOP
    assert c.gate.fault == "speed change 2.500 m/s² > 1.000 m/s²"


def test_a_speed_whose_stopping_point_leaves_the_box_latches():
    lim = SafetyLimits(a_max=1e3, alpha_max=1e3)
    # stopping point = x + 0.2 · (0.1 + 0.002) + 0.2² / 2 = x + 0.0404 m
    c = Cell(lim, T=at(x=0.9595))
    cmd = speed(0.2, acc=1.0)
    assert c.cycle(cmd) is cmd
    c = Cell(lim, T=at(x=0.9597))
    assert_stop(c.cycle(cmd))
    assert c.gate.fault == "stopping point outside the box: x 1.000 m not in [-1.000, 1.000] m"
    c = Cell(lim, T=at(z=0.015))  # 0.015 - 0.1 · 0.102 - 0.1² / 2 = -0.0002 m
    assert c.cycle(speed(vz=-0.1, acc=1.0)).kind == CommandKind.STOP
    assert c.gate.fault == "stopping point outside the box: z -0.000 m not in [0.000, 1.000] m"


# ------------------------------------------------------------ SERVO limits


def test_a_servo_ramp_at_the_limits_passes():
    c = Cell()
    a = 0.999 * LIM.a_max
    for k in range(1, 121):
        if k % 10 == 0:
            c.pose(T=c.T)
        target = at(x=0.5 * a * (k * P) ** 2)
        assert c.cycle(servo(target)).kind == CommandKind.SERVO, (k, c.gate.fault)
        c.T = target  # the arm follows the target exactly


def test_a_servo_ramp_over_the_acceleration_limit_latches():
    c = Cell()
    a = 1.01 * LIM.a_max
    for k in range(1, 4):
        c.cycle(servo(at(x=0.5 * a * (k * P) ** 2)))
    assert c.gate.state == GateState.STOPPED
    assert c.gate.fault == "servo speed change 1.010 m/s² > 1.000 m/s²"


@pytest.mark.parametrize(
    ("target", "kw", "reason"),
    [
        (at(x=1.01), {}, "servo target outside the box: x 1.010 m not in [-1.000, 1.000] m"),
        (at(x=0.001), {}, "servo speed 0.500 m/s > 0.250 m/s"),
        (at(rv=(0.0, 0.0, 0.002)), {}, "servo speed 1.000 rad/s > 0.600 rad/s"),
        (_scaled(HOME, 1.001), {}, "servo target: rotation part is not a rotation"),
        (HOME, {"lookahead_s": 0.5}, "servo lookahead 0.5 s not in [0.03, 0.2] s"),
        (HOME, {"gain": 50.0}, "servo gain 50 not in [100, 2000]"),
    ],
)
def test_a_servo_target_over_a_limit_latches(target, kw, reason):
    c = Cell(SafetyLimits(a_max=1e3, alpha_max=1e3))
    out = c.cycle(servo(target, **kw))
    assert_stop(out)
    assert c.gate.fault.startswith(reason), c.gate.fault


def test_a_servo_is_measured_from_the_previous_target_not_the_reported_tcp():
    c = Cell(SafetyLimits(a_max=1e3, alpha_max=1e3))
    for k in range(1, 6):  # 0.4 mm a period = 0.2 m/s, while the arm reports no motion
        assert c.cycle(servo(at(x=0.0004 * k))).kind == CommandKind.SERVO
    assert c.cycle(servo(at(x=0.0004 * 5 + 0.0006))).kind == CommandKind.STOP
    assert c.gate.fault == "servo speed 0.300 m/s > 0.250 m/s"


# ------------------------------------------------------------ proposed STOP / IDLE


def test_a_proposed_stop_passes_at_min_of_its_deceleration_and_a_max_never_zero():
    c = Cell()
    assert_stop(c.cycle(Command(CommandKind.STOP, acceleration=0.4)), 0.4)
    assert_stop(c.cycle(Command(CommandKind.STOP, acceleration=9.0)), LIM.a_max)
    assert_stop(c.cycle(Command(CommandKind.STOP, acceleration=0.0)), LIM.stop_deceleration)
    assert c.gate.state == GateState.ARMED
    c.cycle(robot=None)  # STOPPED: a proposed stop still passes, never softer than the gate's
    assert_stop(c.cycle(Command(CommandKind.STOP, acceleration=0.3)), LIM.stop_deceleration)


def test_the_arms_own_motion_must_stop_inside_the_box():
    # Moving at 0.2 m/s toward x = 1 (a slow proposed STOP, say): it stops at
    # x + 0.2 · 0.102 + 0.2² / 2 = x + 0.0404 m.
    c = Cell(T=at(x=0.9595))
    c.twist = np.array([0.2, 0, 0, 0, 0, 0])
    assert c.cycle(IDLE) is IDLE
    c.T = at(x=0.9597)
    assert_stop(c.cycle(IDLE))
    assert (
        c.gate.fault == "arm's stopping point outside the box: x 1.000 m not in [-1.000, 1.000] m"
    )


def test_a_proposed_idle_passes_but_after_a_motion_goes_out_as_a_stop():
    c = Cell()
    assert c.cycle(IDLE) is IDLE
    c.cycle(speed(0.001))
    out = c.cycle(IDLE)
    assert_stop(out)
    assert out.reason == "idle after motion"
    assert c.cycle(IDLE) is IDLE


def test_the_stop_is_repeated_while_the_reported_speed_does_not_come_down():
    c = Cell()
    c.twist = np.array([0.1, 0, 0, 0, 0, 0])
    c.robot_kw = {"program_running": False}
    assert_stop(c.cycle())
    c.twist = np.array([0.099, 0, 0, 0, 0, 0])
    assert c.cycle().kind == CommandKind.IDLE  # coming down
    c.twist = np.array([0.099, 0, 0, 0, 0, 0])
    assert_stop(c.cycle())  # not coming down: again
    c.twist = np.array([0.0005, 0, 0, 0, 0, 0])
    assert c.cycle().kind == CommandKind.IDLE
    assert c.cycle().kind == CommandKind.IDLE  # at rest: no more stops


# ------------------------------------------------------------ configuration


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"v_max": 0.0}, "safety limit v_max must be a finite number > 0, got 0.0"),
        ({"a_max": math.inf}, "safety limit a_max must be a finite number > 0, got inf"),
        ({"hold_max_s": True}, "safety limit hold_max_s must be a finite number > 0, got True"),
        ({"box_min": (0.0, 0.0)}, "safety limit box_min: expected 3, got 2"),
        ({"box_max": (1.0, 1.0, 0.0)}, "safety limit box: z min 0 m must be < max 0 m"),
        (
            {"stop_deceleration": 2.0},
            "safety limit stop_deceleration 2 m/s² must be ≤ a_max 1 m/s² (it is a command's "
            "acceleration)",
        ),
    ],
)
def test_bad_limits_are_refused_naming_the_field(kw, message):
    with pytest.raises(InputError) as e:
        SafetyLimits(**kw)
    assert str(e.value) == message


def test_a_bad_period_is_refused():
    with pytest.raises(InputError, match="period must be a finite number > 0, got 0"):
        SafetyGate(LIM, 0)


# ------------------------------------------------------------ independence


def test_the_gate_imports_only_the_command_records_checks_and_transforms():
    tree = ast.parse((REPO / "tracker/servo/safety.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module if node.module != "tracker" else "tracker.checks")
    allowed = {"__future__", "math", "dataclasses", "enum", "numpy", "tracker._types"}
    allowed |= {"tracker.checks", "tracker.errors", "tracker.servo.command", "tracker.transforms"}
    allowed |= {"tracker.servo.settings"}  # a field's doc and range, nothing else
    assert imported <= allowed, imported - allowed


def test_an_import_contract_forbids_the_law_ibvs_loop_and_targets():
    doc = tomllib.loads((REPO / "pyproject.toml").read_text())
    (c,) = [
        c
        for c in doc["tool"]["importlinter"]["contracts"]
        if c["source_modules"] == ["tracker.servo.safety"]
    ]
    assert c["type"] == "forbidden"
    # "tracker.servo.*" covers every sibling, present or future; only the records are let in.
    assert c["forbidden_modules"] == ["tracker.servo.*"]
    assert c["ignore_imports"] == [
        "tracker.servo.safety -> tracker.servo.command",
        "tracker.servo.safety -> tracker.servo.settings",
    ]

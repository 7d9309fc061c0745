"""One control cycle put together (tracker.servo.loop) against the pure arm model.

The arm (tracker.sim.ur_model.URModel) reports its TCP with a 5 mm / 1° kinematic
error; "vision" is the true tool pose, delivered every camera period with its capture
time, late by a latency. Everything runs on simulated time: no clock, no threads.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracker.servo.command import CommandKind, Measurement, RobotSample
from tracker.servo.law import LawConfig
from tracker.servo.loop import LoopConfig, Mode, ServoLoop
from tracker.servo.safety import GateState, SafetyLimits
from tracker.sim.ur_model import T_from_pose, URModel
from tracker.transforms import R_from_rotvec, pose_error

PERIOD = 0.002
T_TCP_TOOL = T_from_pose([0.0, 0.01, 0.05, 0.0, 0.0, 0.3])
HOME = T_from_pose([0.3, -0.2, 0.4, 0.0, 3.14, 0.0])
ERROR = np.array([0.005, 0.005, 0.005, 0.01, 0.01, 0.01]) / math.sqrt(3)  # 5 mm, 1°


def _t_ns(m: URModel) -> int:
    return round(m.t_s * 1e9)


def _sample(m: URModel) -> RobotSample:
    return RobotSample(t_ns=_t_ns(m), T_base_tcp=m.reported_T_base_tcp(), twist=m.twist.copy())


def _apply(m: URModel, cmd) -> None:
    if cmd.kind == CommandKind.SPEED:
        m.speed_l(cmd.twist, cmd.acceleration)
    elif cmd.kind == CommandKind.SERVO:
        from tracker.sim.ur_model import pose_from_T

        m.servo_l(pose_from_T(cmd.T_base_tcp), cmd.lookahead_s, cmd.gain)
    elif cmd.kind == CommandKind.STOP:
        m.stop(cmd.acceleration)


class Cell:
    """The arm, the loop and a camera at ``fps`` with ``latency_s``; ``see`` decides
    per frame what vision says (default: the true pose, ok)."""

    def __init__(self, mode=Mode.SPEED, fps=60.0, latency_s=0.008, limits=None, see=None):
        self.arm = URModel(T_base_tcp=HOME.copy())
        self.arm.set_offset(ERROR)
        self.arm.start_program()
        limits = limits or SafetyLimits(box_min=(-1, -1, 0), box_max=(1, 1, 1),
                                        pose_max_age_s=0.05)  # fmt: skip
        self.loop = ServoLoop(LoopConfig(period_s=PERIOD, T_tcp_tool=T_TCP_TOOL, mode=mode,
                                         law=LawConfig(), limits=limits))  # fmt: skip
        self.frame_every = round(1 / fps / PERIOD)
        self.lag = round(latency_s / PERIOD)
        self.see = see or (lambda k, T: ("ok", T))
        self.truth: list[tuple[int, np.ndarray]] = []
        self.commands: list = []
        self.k = 0

    def arm_now(self) -> bool:
        """Re-arm as the driver does: after a cycle showed the gate the arm's state."""
        self.run(PERIOD)
        return self.loop.rearm(_t_ns(self.arm))

    def true_tool(self) -> np.ndarray:
        return self.arm.T_base_tcp @ T_TCP_TOOL

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / PERIOD)):
            self.truth.append((_t_ns(self.arm), self.true_tool()))
            if self.k % self.frame_every == 0 and len(self.truth) > self.lag:
                t_cap, T = self.truth[-1 - self.lag]
                status, T_seen = self.see(self.k // self.frame_every, T)
                self.loop.on_measurement(Measurement(t_cap, status, T_seen, seq=self.k))
            cmd = self.loop.step(_sample(self.arm), _t_ns(self.arm))
            self.commands.append(cmd)
            _apply(self.arm, cmd)
            self.arm.step(PERIOD)
            self.k += 1


def _target_from(T_start_tool: np.ndarray) -> np.ndarray:
    T = T_start_tool.copy()
    T[:3, 3] += np.array([0.05, -0.05, 0.05]) / math.sqrt(3)
    T[:3, :3] = (
        R_from_rotvec(np.array([1.0, 1.0, 0.0]) / math.sqrt(2) * math.radians(10)) @ T[:3, :3]
    )
    return T


@pytest.mark.parametrize("mode", [Mode.SPEED, Mode.SERVO])
def test_converges_to_the_vision_target_despite_the_kinematic_error(mode):
    """From 5 cm / 10°, the TRUE tool ends on the target (vision is exact here), while
    the arm's reported tool is ≈ 5 mm / 1° off it: the open-loop miss."""
    cell = Cell(mode=mode)
    target = _target_from(cell.true_tool())
    cell.loop.on_target(target)
    assert cell.arm_now()
    cell.run(8.0)
    e_t, e_r = pose_error(cell.true_tool(), target)
    assert e_t < 1e-4 and math.degrees(e_r) < 0.02, (e_t, math.degrees(e_r))
    rep_t, rep_r = pose_error(cell.arm.reported_T_base_tcp() @ T_TCP_TOOL, target)
    assert 0.003 < rep_t < 0.008 and 0.5 < math.degrees(rep_r) < 1.5
    assert cell.loop.converged
    assert cell.loop.gate.state == GateState.ARMED


def test_the_prediction_between_frames_is_the_true_pose():
    """With a fixed kinematic error, correction @ reported = true at every cycle, also
    while the arm moves and no frame has come for a while."""
    cell = Cell(fps=10.0)
    target = _target_from(cell.true_tool())
    cell.loop.on_target(target)
    assert cell.arm_now()
    worst = 0.0
    for _ in range(300):
        cell.run(PERIOD)
        if cell.loop.T_base_tool_predicted is not None:
            # The truth at the cycle's start, when the loop read the arm's state.
            e_t, e_r = pose_error(cell.loop.T_base_tool_predicted, cell.truth[-1][1])
            worst = max(worst, float(e_t), float(e_r))
    assert cell.loop.T_base_tool_predicted is not None
    # Exact but for the interpolation of the reports at a capture time between cycles.
    assert worst < 1e-6


def test_a_lost_pose_holds_the_arm_and_an_ok_one_resumes_from_rest():
    """Frames 20–40 lost: STOP within the pose watchdog + one period of the last ok
    capture, no motion while holding, and the first command after is a slow start."""
    lost = range(20, 41)
    cell = Cell(see=lambda i, T: ("lost", None) if i in lost else ("ok", T))
    target = _target_from(cell.true_tool())
    cell.loop.on_target(target)
    assert cell.arm_now()
    cell.run(1.2)
    kinds = [c.kind for c in cell.commands]
    assert CommandKind.STOP in kinds
    first_stop = kinds.index(CommandKind.STOP)
    # The last ok frame before the gap (frame 19) was captured `lag` cycles before it came.
    last_ok_cycle = 19 * cell.frame_every - cell.lag
    assert (first_stop - last_ok_cycle) * PERIOD <= 0.05 + 2 * PERIOD
    resumed = next(i for i in range(first_stop, len(kinds)) if kinds[i] == CommandKind.SPEED)
    assert all(k != CommandKind.SPEED for k in kinds[first_stop:resumed])
    v = cell.commands[resumed].twist
    assert np.linalg.norm(v[:3]) <= LawConfig().a_max * PERIOD * 1.01 + 1e-12
    cell.run(6.0)
    e_t, _ = pose_error(cell.true_tool(), target)
    assert e_t < 1e-4


def test_no_target_keeps_the_arm_still_and_report_is_json_ready():
    import json

    cell = Cell()
    assert cell.arm_now()
    start = cell.true_tool()
    cell.run(0.5)
    e_t, _ = pose_error(cell.true_tool(), start)
    assert e_t < 1e-9
    r = cell.loop.report()
    json.dumps({k: v for k, v in r.items() if k != "command"})
    assert r["state"] == "armed" and r["T_base_target"] is None and r["fault"] is None
    assert 0.004 < r["vision_vs_robot_m"] < 0.006


def test_a_vision_pose_far_from_the_robot_report_latches_a_stop():
    """A mark 10 cm from where the arm says the tool is (a wrong calibration, another
    object): the gate stops and stays stopped."""
    shift = np.eye(4)
    shift[0, 3] = 0.1
    cell = Cell(see=lambda i, T: ("ok", shift @ T if i >= 10 else T))
    cell.loop.on_target(_target_from(cell.true_tool()))
    assert cell.arm_now()
    cell.run(1.0)
    assert cell.loop.gate.state == GateState.STOPPED
    after = [c.kind for c in cell.commands[round(0.4 / PERIOD) :]]
    assert CommandKind.SPEED not in after


def test_a_stop_request_mid_motion_stops_and_a_rearm_starts_again_from_rest():
    """An operator's stop (the driver's stop request) latches the gate: a STOP, then no
    motion; after a re-arm the law starts from rest and the gate takes that start (the
    command before the stop was never followed by one the gate did not see)."""
    cell = Cell()
    target = _target_from(cell.true_tool())
    cell.loop.on_target(target)
    assert cell.arm_now()
    cell.run(0.5)
    assert cell.commands[-1].kind == CommandKind.SPEED and np.any(cell.commands[-1].twist)
    n = len(cell.commands)
    cell.loop.stop(_t_ns(cell.arm), "stopped on request")
    cell.run(0.5)
    after = cell.commands[n:]
    assert after[0].kind == CommandKind.STOP
    assert not any(c.kind in (CommandKind.SPEED, CommandKind.SERVO) for c in after)
    report = cell.loop.report()
    assert (report["state"], report["fault"]) == ("stopped", "stopped on request")
    assert not np.any(cell.arm.twist)
    assert cell.arm_now()
    cell.run(0.5)
    assert cell.loop.gate.state == GateState.ARMED, cell.loop.gate.fault
    assert cell.commands[-1].kind == CommandKind.SPEED and np.any(cell.commands[-1].twist)

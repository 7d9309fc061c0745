"""Small cycle controllers for the streaming driver's tests (drivers.ur_control): in a
module of their own so the spawned streaming process can import them by name."""

from __future__ import annotations

import numpy as np

from tracker.servo.command import IDLE, Command, CommandKind, Measurement, RobotSample


class ConstantSpeed:
    """speedL at ``twist`` while armed; a sample that is not normal (or none) latches it
    into STOP until rearm(), as the servo loop does."""

    def __init__(self, twist: list[float], acceleration: float = 1.0) -> None:
        self.twist = np.array(twist, dtype=np.float64)
        self.acceleration = acceleration
        self.armed = True
        self.steps = 0
        self.measurements = 0
        self.targets = 0
        self._events: list[dict] = []

    def on_measurement(self, m: Measurement) -> None:
        self.measurements += 1

    def on_target(self, T_base_tool) -> None:
        self.targets += 1

    def rearm(self, now_ns: int) -> bool:
        self.armed = True
        return True

    def step(self, robot: RobotSample | None, now_ns: int) -> Command:
        self.steps += 1
        if self.armed and (robot is None or not robot.normal):
            self.armed = False
            self._events.append({"event": "latched", "t_ns": now_ns})
        if not self.armed:
            return Command(CommandKind.STOP, acceleration=2.0, reason="latched")
        return Command(CommandKind.SPEED, twist=self.twist, acceleration=self.acceleration)

    def pop_events(self) -> list[dict]:
        out, self._events = self._events, []
        return out

    def report(self) -> dict:
        return {"armed": self.armed, "steps": self.steps, "measurements": self.measurements,
                "targets": self.targets}  # fmt: skip


class Reckless(ConstantSpeed):
    """Commands speedL whatever it sees (records whether it saw a sample that was not
    normal): only the driver's own check stands between it and the arm."""

    def __init__(self, twist: list[float], acceleration: float = 1.0) -> None:
        super().__init__(twist, acceleration)
        self.saw_not_normal = False

    def step(self, robot: RobotSample | None, now_ns: int) -> Command:
        self.steps += 1
        if robot is not None and not robot.normal:
            self.saw_not_normal = True
        return Command(CommandKind.SPEED, twist=self.twist, acceleration=self.acceleration)

    def report(self) -> dict:
        return {**super().report(), "saw_not_normal": self.saw_not_normal}


class Scripted(ConstantSpeed):
    """Plays ``commands`` (one a step; a SERVO's pose relative to the first sample's
    TCP when ``relative``), then IDLE."""

    def __init__(self, commands: list[Command], relative: bool = True) -> None:
        super().__init__([0.0] * 6)
        self.commands = commands
        self.relative = relative
        self._T0 = None

    def step(self, robot: RobotSample | None, now_ns: int) -> Command:
        if self._T0 is None and robot is not None:
            self._T0 = robot.T_base_tcp
        if self.steps >= len(self.commands) or self._T0 is None:
            return IDLE
        cmd = self.commands[self.steps]
        self.steps += 1
        if cmd.kind == CommandKind.SERVO and self.relative and cmd.T_base_tcp is not None:
            T = self._T0.copy()
            T[:3, 3] += cmd.T_base_tcp[:3, 3]
            return Command(CommandKind.SERVO, T_base_tcp=T, lookahead_s=cmd.lookahead_s,
                           gain=cmd.gain)  # fmt: skip
        return cmd

"""What one control cycle passes around: the arm's state, a vision measurement, and the
command that goes to the arm. The contract between the servo law, the safety gate and
the streaming driver; plain records, no behaviour.

Frames and units: every pose is a 4×4 ``T_base_x`` in the robot base frame, metres; a
twist is (vx, vy, vz) m/s then (wx, wy, wz) rad/s about the base axes, of the TCP
(as UR's ``speedL`` takes it). Times are int ns of ``time.monotonic_ns()`` on the host
that runs the loop. Robot poses are the poses the controller *reports* (with its
kinematic error); vision poses are where the tool truly is, as well as vision knows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from tracker._types import F64

#: UR's safety_mode NORMAL and robot_mode RUNNING (RTDE numbering).
SAFETY_NORMAL = 1
ROBOT_RUNNING = 7


@dataclass(frozen=True)
class RobotSample:
    """The arm at one control cycle, as the streaming process read it.

    t_ns: when it was read. T_base_tcp: (4, 4) reported TCP pose. twist: (6,) reported
    TCP twist. connected: the RTDE link is up (False: the other fields are the last ones
    known). program_running: the control script runs (commands would be executed).
    robot_mode, safety_mode: UR's numbers (7 RUNNING; 1 NORMAL, 3 PROTECTIVE_STOP, …).
    """

    t_ns: int
    T_base_tcp: F64
    twist: F64
    connected: bool = True
    program_running: bool = True
    robot_mode: int = ROBOT_RUNNING
    safety_mode: int = SAFETY_NORMAL

    @property
    def normal(self) -> bool:
        """Connected, running, safety normal, the script running: it would move."""
        return (
            self.connected
            and self.program_running
            and self.robot_mode == ROBOT_RUNNING
            and self.safety_mode == SAFETY_NORMAL
        )


@dataclass(frozen=True)
class Measurement:
    """One vision pose, as the servo sees it.

    t_capture_ns: when the camera exposed the frame. status: the pose message's status
    (``ok``, ``degraded``, ``ambiguous``, ``lost``). T_base_tool: (4, 4) or None (no
    pose). seq: the frame's sequence number. T_base_tool_robot: (4, 4) the tool pose the
    robot *reported* at the capture time (reported TCP @ T_tcp_tool), or None when its
    history does not cover that time: vision and robot side by side, for the gate's
    consistency check and the loop's correction.
    """

    t_capture_ns: int
    status: str
    T_base_tool: F64 | None
    seq: int = 0
    T_base_tool_robot: F64 | None = None

    @property
    def ok(self) -> bool:
        """Status ``ok`` with a pose: the only measurement a command may be based on."""
        return self.status == "ok" and self.T_base_tool is not None


class CommandKind(StrEnum):
    """What goes to the arm this cycle."""

    #: Nothing but the watchdog kick: at rest, or a stop already sent and done.
    IDLE = "idle"
    #: ``speedL(twist, acceleration)``.
    SPEED = "speed"
    #: ``servoL(T_base_tcp, lookahead_s, gain)`` for one period.
    SERVO = "servo"
    #: Come to rest at the command's deceleration (the driver sends a zero ``speedL``:
    #: ``speedStop``/``servoStop`` block until the script answers).
    STOP = "stop"


@dataclass(frozen=True)
class Command:
    """One cycle's command. SPEED: ``twist`` (6,) of the TCP, reached at
    ``acceleration`` m/s² (the same number in rad/s² for the rotation, as URScript's
    ``speedl``). SERVO: ``T_base_tcp`` (4, 4) the next reported TCP pose, with
    ``lookahead_s`` and ``gain`` (UR's servoL). STOP: ``acceleration`` is the
    deceleration. ``reason``: why a STOP (or why IDLE), for the report."""

    kind: CommandKind
    twist: F64 = field(default_factory=lambda: np.zeros(6))
    acceleration: float = 0.0
    T_base_tcp: F64 | None = None
    lookahead_s: float = 0.1
    gain: float = 300.0
    reason: str | None = None


IDLE = Command(CommandKind.IDLE)

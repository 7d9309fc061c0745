"""The small typed protocols every driver implements, and the records they exchange.

- :class:`Camera`: frames with capture timestamps (OpenCV/V4L2, DepthAI, replay, sim).
- :class:`RobotLink`: the arm's state with timestamps and modes, its TCP pose at any
  recent time (the prior), health — :class:`drivers.ur_robot.URRobot` over ur-rtde.
- :class:`Robot`: the arm's command side — a process that streams a control loop's
  commands at the controller's rate (:class:`drivers.ur_control.URServo` over ur-rtde).
- :class:`PoseSink`: where each frame's ``tracker.pose/1`` goes (Zenoh; serial next).

The service builds drivers from a table (``tracker.app.service``), so a new driver is a
class that follows its protocol plus one entry there. Fault injection wraps any driver
(:mod:`drivers.faults`) instead of living inside one.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.timing import PoseAt

# ---------------------------------------------------------------------------- camera


class CameraError(RuntimeError):
    """The camera cannot deliver (bad device, bad recording)."""


class CameraDisconnected(CameraError):
    """The camera went away; ``open()`` again (with backoff) to reconnect."""


class EndOfStream(CameraError):
    """A finite source (a recording without loop) has no more frames."""


@dataclass(frozen=True)
class Frame:
    """One image and what is known about it.

    seq: frame counter of the source (strictly increasing; gaps are drops).
    t_ns: capture time on this process's ``time.monotonic_ns()`` clock.
    image: (H, W, 3) BGR or (H, W) grey, uint8.
    t_source_ns: the source's own timestamp (device clock, or the recording's t_ns).
    T_base_tcp: the robot's reported TCP pose at capture (4×4), when the source has it.
    T_cam_tool_true: ground truth (rendered recordings only).
    time_source: how ``t_ns`` was found (tracker.timing): ``"device_mid_exposure"`` (the
    device's stamp of the exposure's middle), ``"device"`` (its start), ``"read"`` (when
    the host got the frame, or a replay made it available: late by the transfer).
    """

    seq: int
    t_ns: int
    image: NDArray[np.uint8]
    t_source_ns: int | None = None
    T_base_tcp: NDArray[np.float64] | None = None
    T_cam_tool_true: NDArray[np.float64] | None = None
    time_source: str = "read"


@dataclass
class CameraHealth:
    """Counters a driver keeps; ``dropped`` counts frames the source had and lost."""

    connected: bool = False
    delivered: int = 0
    dropped: int = 0
    skipped: int = 0  # frames a read_latest() jumped over on purpose
    reconnects: int = 0
    last_error: str | None = None
    #: The source's frame interval from its own timestamps (median, and 95th − 5th
    #: percentile), ms; None where the source has no timestamps of its own.
    interval_ms: float | None = None
    interval_jitter_ms: float | None = None


@runtime_checkable
class Camera(Protocol):
    """Open, read frames (the next one in order, or the newest), close, report health."""

    def open(self) -> None: ...

    def read_next(self, timeout: float) -> Frame | None:
        """The next frame in order; None if none arrives within ``timeout`` seconds."""
        ...

    def read_latest(self, timeout: float) -> Frame | None:
        """The newest frame not yet read, skipping older ones (counted as ``skipped``)."""
        ...

    def close(self) -> None: ...

    def health(self) -> CameraHealth: ...


# ---------------------------------------------------------------------------- robot


class RobotError(RuntimeError):
    """The robot cannot be read or commanded (no controller, refused command)."""


class RobotDisconnected(RobotError):
    """The controller went away; ``connect()`` again (with backoff) to reconnect."""


class RobotMode(IntEnum):
    """The controller's robot mode (UR's numbering, as RTDE's ``robot_mode`` reports it)."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7
    UPDATING_FIRMWARE = 8


class SafetyMode(IntEnum):
    """The controller's safety mode (UR's numbering, RTDE's ``safety_mode``)."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11


@dataclass(frozen=True)
class RobotState:
    """One state report of the arm.

    t_ns: when this host received it (``time.monotonic_ns()``).
    t_controller_s: the controller's own timestamp (s since it started), for jitter and
        gaps; not comparable with ``t_ns``.
    T_base_tcp: (4, 4) actual TCP pose in the robot base frame, metres.
    q: (6,) joint positions, rad.
    tcp_twist: (6,) actual TCP velocity in the base frame, (vx, vy, vz) m/s then
        (wx, wy, wz) rad/s.
    robot_mode, safety_mode: the controller's modes.
    program_running: a program (or the driver's control script) is running.
    """

    t_ns: int
    t_controller_s: float
    T_base_tcp: F64
    q: F64
    tcp_twist: F64
    robot_mode: RobotMode
    safety_mode: SafetyMode
    program_running: bool

    @property
    def can_move(self) -> bool:
        """The arm would execute a motion command now."""
        return (
            self.robot_mode == RobotMode.RUNNING
            and self.safety_mode in (SafetyMode.NORMAL, SafetyMode.REDUCED)
            and self.program_running
        )


@dataclass
class RobotHealth:
    """Counters a robot driver keeps."""

    connected: bool = False
    states: int = 0  # state reports received
    commands: int = 0  # motion commands sent
    reconnects: int = 0
    #: Reports refused at the boundary (a non-finite number, a non-rigid pose, …): never used.
    refused: int = 0
    last_error: str | None = None
    #: Age (s) of the newest state report when health() was called; None before one.
    state_age_s: float | None = None


@runtime_checkable
class RobotLink(Protocol):
    """The read side of an arm: its state reports, its TCP pose at any recent time (for
    the prior), its health. What the tracker needs to use the robot as a prior."""

    def connect(self) -> None:
        """Start reading (in the background: returns at once; ``health()`` says when
        the link is up)."""
        ...

    def latest(self) -> RobotState | None:
        """The newest full state report, or None (none yet, or a source that sends poses
        only, without modes)."""
        ...

    def pose_at(self, t_ns: int) -> PoseAt:
        """``T_base_tcp`` at host time ``t_ns`` (monotonic ns), interpolated between
        reports, or why there is none (stale, a gap, not connected)."""
        ...

    def close(self) -> None: ...

    def health(self) -> RobotHealth: ...


@runtime_checkable
class Robot(Protocol):
    """The arm's command side: a control loop (a ``drivers.ur_control.CycleController``,
    :class:`tracker.servo.loop.ServoLoop` in production) run at the controller's rate
    somewhere that never waits for the vision pipeline, fed measurements and targets.

    Every call returns at once. Safety lives in the loop's gate and in the driver's own
    check (no motion while the arm is not normal); a stop is latched until
    :meth:`rearm`.
    """

    def start(self) -> None:
        """Connect and start streaming; RobotError (one line) if the arm does not answer."""
        ...

    def measure(self, m) -> None:
        """A vision measurement (``tracker.servo.command.Measurement``) for the loop."""
        ...

    def set_target(self, T_base_tool: F64 | None) -> None:
        """The tool's target (4, 4) in the base frame, or None (come to rest)."""
        ...

    def rearm(self) -> bool:
        """Ask to leave a latched stop; False if the request could not be handed on."""
        ...

    def stop(self) -> bool:
        """Stop the arm and stay stopped until :meth:`rearm`."""
        ...

    def report(self) -> dict:
        """The newest state of the streaming side (rates, latencies, the loop's report)."""
        ...

    def events(self) -> list[dict]:
        """What happened since the last call, oldest first."""
        ...

    def close(self) -> None:
        """Stop the arm, end the streaming, disconnect."""
        ...


# ---------------------------------------------------------------------------- pose sink


@dataclass
class SinkHealth:
    """Counters a pose sink keeps."""

    published: int = 0
    errors: int = 0  # messages the transport refused or could not send
    last_error: str | None = None


@runtime_checkable
class PoseSink(Protocol):
    """Where the daemon sends each frame's pose and its periodic status.

    ``publish_pose`` gets the ``tracker.pose/1`` message as a dict and its JSON encoding
    (made once per frame, for the sinks that send JSON); it must never block the frame
    path: a sink that cannot keep up drops and counts.
    """

    name: str

    def publish_pose(self, message: dict, payload: bytes) -> None: ...

    def publish_status(self, status: dict) -> None: ...

    def publish_robot(self, robot: dict) -> None:
        """The robot link's state (when the prior comes from a robot), periodically."""
        ...

    def close(self) -> None: ...

    def health(self) -> SinkHealth: ...

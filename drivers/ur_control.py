"""A Universal Robots arm over ur-rtde, the command side: a process that streams one
command per controller cycle (500 Hz e-Series, 125 Hz CB3) and never waits on vision.

``RTDEControlInterface`` and an ``RTDEReceiveInterface`` (the 500 Hz state) live in a
spawned child: their constructors hold the GIL while they connect. The child runs a
:class:`CycleController` (built there by a picklable factory; the servo loop in
production, small fakes in the tests) once per period between ``initPeriod`` and
``waitPeriod``. Measurements, targets and re-arm requests arrive through a pipe; a
measurement that arrives mid-period is acted on at once (an extra step), so the
measurement → command path does not wait for the next period. Reports (~10 Hz) and
events go back the same way. :class:`URServo` is the daemon's side; no call of it waits
on the child's cycle.

One child is one connection. ur-rtde's control interface reconnects by itself from its
receive thread and, in 1.6.5, never leaves that loop (and crashes when asked to
reconnect meanwhile), so a lost link ends the child instead; the parent starts a new one
with backoff. A new child starts latched: it commands nothing until :meth:`URServo.rearm`
(the driver re-arms nothing by itself). ``setWatchdog`` makes the arm stop by itself
1/watchdog_hz after the child stops writing (killed, hung, its host gone).

Independently of the controller, the driver sends no motion while the state shows the
link down, the state stale, the robot not RUNNING/NORMAL or the program not running
(it sends a stop instead, once, and latches), and refuses a command with a non-finite
number or an argument ur-rtde would reject.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import timedelta
from multiprocessing.connection import Connection
from typing import Any, Protocol

import numpy as np

from drivers.protocols import RobotError
from drivers.ur_robot import FIELDS, state_from_report
from tracker._types import F64
from tracker.servo.command import (
    ROBOT_RUNNING,
    SAFETY_NORMAL,
    Command,
    CommandKind,
    Measurement,
    RobotSample,
)
from tracker.transforms import rotvec_from_R

RTDE_PORT = 30004
_PLAYING = 2  # RTDE runtime_state of a running program
SAFETY_PROTECTIVE_STOP = 3
#: ur-rtde's own argument checks (it refuses outside these): servoL lookahead s, gain;
#: speedL acceleration m/s².
LOOKAHEAD_S = (0.03, 0.2)
GAIN = (100.0, 2000.0)
SPEED_ACC_MAX = 150.0
_RESTART_BACKOFF_S = (0.1, 2.0)
#: How long a re-arm waits for the re-uploaded control script to run (a real controller
#: takes well under a second; a loaded host running the simulator can take several).
RESTART_TIMEOUT_S = 5.0
_WINDOW = 1000  # samples kept for percentiles (2 s of cycles at 500 Hz)


class CycleController(Protocol):
    """What the streaming child runs once per cycle (``tracker.servo.loop.ServoLoop``).

    on_measurement/on_target: inputs, as they arrive. rearm(now_ns): leave a latched
    stop; False when it may not. step(robot, now_ns): this cycle's command (robot None:
    no usable state). pop_events: new event dicts. report: a JSON-able status.
    Optional: stop(now_ns, reason), called on a stop request (:meth:`URServo.stop`).
    """

    def on_measurement(self, m: Measurement) -> None: ...

    def on_target(self, T_base_tool: F64 | None) -> None: ...

    def rearm(self, now_ns: int) -> bool: ...

    def step(self, robot: RobotSample | None, now_ns: int) -> Command: ...

    def pop_events(self) -> list[dict]: ...

    def report(self) -> dict: ...


ControllerFactory = Callable[[], CycleController]


def controller_version(host: str, timeout_s: float = 2.0) -> tuple[int, int, int, int]:
    """The controller's version (major, minor, bugfix, build) from RTDE's own handshake
    (request protocol 2, then get version). OSError when it cannot be read."""
    with socket.create_connection((host, RTDE_PORT), timeout=timeout_s) as s:
        s.sendall(struct.pack(">HBH", 5, 86, 2))
        _read_package(s, 86)
        s.sendall(struct.pack(">HB", 3, 118))
        payload = _read_package(s, 118)
    if len(payload) < 16:
        raise OSError(f"{host}: short controller version answer ({len(payload)} bytes)")
    major, minor, bugfix, build = struct.unpack(">4I", payload[:16])
    return major, minor, bugfix, build


def _read_package(s: socket.socket, kind: int) -> bytes:
    while True:
        size, got = struct.unpack(">HB", _read_exact(s, 3))
        payload = _read_exact(s, size - 3) if size > 3 else b""
        if got == kind:
            return payload  # anything else (a text message) is skipped


def _read_exact(s: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        if not chunk:
            raise OSError("controller closed the RTDE connection")
        buf += chunk
    return buf


def frequency_for(version: tuple[int, ...]) -> float:
    """The controller cycle (Hz): 500 for e-Series (major > 3), 125 for CB3."""
    return 500.0 if version[0] > 3 else 125.0


def pose_vector(T: F64) -> list[float]:
    """UR pose vector [x, y, z, rx, ry, rz] (m, rotation vector rad) of a (4, 4) pose."""
    return [*map(float, T[:3, 3]), *map(float, rotvec_from_R(T[:3, :3]))]


@dataclass(frozen=True)
class StreamConfig:
    """How the child streams. frequency_hz: None → from the controller's version.
    watchdog_hz: ur-rtde ``setWatchdog`` (the arm stops 1/f s after the last write).
    deceleration: m/s² of the driver's own stops (and of close()). early_step: act on a
    measurement as soon as it arrives, not at the next period. late_tolerance: a cycle
    is late when it took more than (1 + this) periods. max_state_age_s: an older robot
    state allows no motion. link_timeout_s: no new state this long → the link is lost.
    latched: start latched (a restarted child). report_hz: reports to the parent.
    nice: the child's niceness (−20…19; below 0 needs root or CAP_SYS_NICE, else it is
    kept as it was and an event says so)."""

    frequency_hz: float | None = None
    watchdog_hz: float = 10.0
    deceleration: float = 2.0
    early_step: bool = True
    late_tolerance: float = 0.25
    max_state_age_s: float = 0.1
    link_timeout_s: float = 1.0
    latched: bool = False
    report_hz: float = 10.0
    nice: int = -10

    def problem(self) -> str | None:
        """What is wrong with the numbers, or None."""
        for name in ("watchdog_hz", "deceleration", "max_state_age_s", "link_timeout_s",
                     "report_hz"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                return f"{name} must be finite and > 0, got {v!r}"
        f = self.frequency_hz
        if f is not None and not (math.isfinite(f) and 1.0 <= f <= 1000.0):
            return f"frequency_hz must be 1–1000 Hz, got {f!r}"
        if (
            isinstance(self.nice, bool)
            or not isinstance(self.nice, int)
            or not -20 <= self.nice <= 19
        ):
            return f"nice must be an integer −20…19, got {self.nice!r}"
        return None


# ------------------------------------------------------------------ child: statistics


def _pcts_ms(values: deque) -> dict[str, float | int]:
    if not values:
        return {"n": 0}
    a = np.fromiter(values, dtype=np.float64) / 1e6
    return {
        "n": len(a),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


class _Stats:
    """The child's counters; windows of ns durations for percentiles."""

    def __init__(self) -> None:
        self.cycles = 0
        self.late = 0
        self.extra_steps = 0
        self.stops_sent = 0
        self.blocked = 0
        self.refused = 0
        self.refused_states = 0
        self.dropped_messages = 0
        self.measurements = 0
        self.commands = {k.value: 0 for k in CommandKind}
        self.cycle_ns: deque = deque(maxlen=_WINDOW)
        self.cycle_starts: deque = deque(maxlen=_WINDOW)
        self.latency_ns: deque = deque(maxlen=_WINDOW)
        self.capture_ns: deque = deque(maxlen=_WINDOW)
        self.stop_call_ns: deque = deque(maxlen=100)
        self.last_error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        starts = self.cycle_starts
        rate = None
        if len(starts) > 1 and starts[-1] > starts[0]:
            rate = round((len(starts) - 1) / ((starts[-1] - starts[0]) / 1e9), 2)
        return {
            "cycles": self.cycles,
            "cycle_rate_hz": rate,
            "late_cycles": self.late,
            "late_fraction": round(self.late / self.cycles, 5) if self.cycles else 0.0,
            "cycle_ms": _pcts_ms(self.cycle_ns),
            "extra_steps": self.extra_steps,
            "stops_sent": self.stops_sent,
            "blocked": self.blocked,
            "refused_commands": self.refused,
            "refused_states": self.refused_states,
            "dropped_messages": self.dropped_messages,
            "measurements": self.measurements,
            "commands": dict(self.commands),
            "latency_ms": _pcts_ms(self.latency_ns),
            "capture_latency_ms": _pcts_ms(self.capture_ns),
            "stop_call_ms": _pcts_ms(self.stop_call_ns),
            "last_error": self.last_error,
        }


# ------------------------------------------------------------------ child: the loop


#: Reported TCP speed (m/s, rad/s) under which the arm counts as at rest after a stop.
AT_REST = 1e-4


def _still_moving(s: RobotSample | None) -> bool:
    return s is not None and s.program_running and bool(np.any(np.abs(s.twist) > AT_REST))


class _LinkLost(Exception):
    """The RTDE link is gone: this child ends, the parent starts another."""


class _Streamer:
    """One connection's streaming loop, in the child process."""

    def __init__(self, host: str, controller: CycleController, cfg: StreamConfig,
                 conn: Connection, c: Any, r: Any, frequency_hz: float) -> None:  # fmt: skip
        self.host, self.ctl, self.cfg, self.conn = host, controller, cfg, conn
        self.c, self.r = c, r
        self.frequency_hz = frequency_hz
        self.period_ns = round(1e9 / frequency_hz)
        self.stats = _Stats()
        self.closing = False
        self.latched: str | None = "link was lost: rearm needed" if cfg.latched else None
        self.last_motion: CommandKind | None = None
        self.blocked_by: str | None = None
        self.pending: list[tuple[int, int]] = []  # (measure() ns, capture ns) unanswered
        self.events: list[dict] = []
        self._last_ts: float | None = None
        self._state_t_ns = time.monotonic_ns()
        self._sample: RobotSample | None = None
        self._next_report_ns = 0
        self._late_window: tuple[int, int] = (0, 0)  # (window start ns, late cycles in it)
        self._rearm_pending = False
        self._brake_dec: float | None = None  # a stop's deceleration while the arm brakes

    # ------------------------------------------------------------ pipe

    def send(self, msg: tuple) -> None:
        # Never block on the parent: a full socket (a parent that stopped reading)
        # drops the message and counts it.
        _, w, _ = select.select([], [self.conn.fileno()], [], 0)
        if not w:
            self.stats.dropped_messages += 1
            return
        self.conn.send(msg)

    def event(self, name: str, **fields: object) -> None:
        self.events.append({"event": name, "t_ns": time.monotonic_ns(), "source": "driver",
                            "host": self.host, **fields})  # fmt: skip

    def drain(self) -> bool:
        """Handle every waiting message; True when one was a measurement."""
        got = False
        try:
            while self.conn.poll(0):
                got |= self._handle(self.conn.recv())
        except (EOFError, OSError):  # the parent is gone: stop as for close()
            self.closing = True
        return got

    def _handle(self, msg: tuple) -> bool:
        kind = msg[0]
        if kind == "m":
            self.stats.measurements += 1
            m: Measurement = msg[1]
            self.ctl.on_measurement(m)
            self.pending.append((msg[2], m.t_capture_ns))
            return True
        if kind == "target":
            self.ctl.on_target(msg[1])
        elif kind == "rearm":
            self.rearm(time.monotonic_ns())
        elif kind == "stop":
            self._latch("stopped on request")
            self.event("stop requested", message="no motion until re-armed")
        elif kind == "close":
            self.closing = True
        return False

    # ------------------------------------------------------------ state

    def read(self, now_ns: int) -> RobotSample | None:
        """This cycle's robot sample (None: no usable state). Raises _LinkLost."""
        r = self.r
        if not (r.isConnected() and self.c.isConnected()):
            raise _LinkLost("RTDE connection lost")
        ts = r.getTimestamp()
        if ts == self._last_ts:
            if now_ns - self._state_t_ns > self.cfg.link_timeout_s * 1e9:
                raise _LinkLost(f"no robot state for {self.cfg.link_timeout_s:g} s")
            return self._sample
        report = (now_ns, ts, r.getActualTCPPose(), r.getActualQ(), r.getActualTCPSpeed(),
                  r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState())  # fmt: skip
        self._last_ts, self._state_t_ns = ts, now_ns
        try:
            s = state_from_report(report, now_ns)
        except ValueError as e:
            self.stats.refused_states += 1
            self.stats.last_error = str(e)
            self._sample = None
            return None
        self._sample = RobotSample(
            t_ns=now_ns, T_base_tcp=s.T_base_tcp, twist=s.tcp_twist, connected=True,
            program_running=s.program_running, robot_mode=int(s.robot_mode),
            safety_mode=int(s.safety_mode),
        )  # fmt: skip
        return self._sample

    def gate(self, s: RobotSample | None, now_ns: int) -> str | None:
        """Why the driver itself allows no motion now, or None."""
        if s is None:
            return "no usable robot state"
        if now_ns - s.t_ns > self.cfg.max_state_age_s * 1e9:
            return f"robot state stale ({(now_ns - s.t_ns) / 1e6:.0f} ms)"
        if s.safety_mode == SAFETY_PROTECTIVE_STOP:
            return "protective stop"
        if s.safety_mode != SAFETY_NORMAL:
            return f"safety mode {s.safety_mode}"
        if s.robot_mode != ROBOT_RUNNING:
            return f"robot mode {s.robot_mode}"
        if not s.program_running:
            return "program stopped"
        return self.latched

    def _latch(self, why: str) -> None:
        """No motion until re-armed — the controller stopped too (else its law and gate
        go on as if their commands went out, and after a re-arm the gate would take the
        law's fresh start from rest for a jump from the last, never sent, command); an
        earlier arm still waiting for the first state is void."""
        self.latched = f"{why}: rearm needed"
        self._rearm_pending = False
        stop = getattr(self.ctl, "stop", None)
        if stop is not None:
            with contextlib.suppress(Exception):  # a broken controller is latched anyway
                stop(time.monotonic_ns(), why)

    def _note_gate(self, reason: str | None) -> None:
        # Compare without the numbers in brackets: a stale state's age changes every
        # cycle, and it is one event, not one per cycle.
        key = None if reason is None else reason.split(" (")[0]
        if key == (None if self.blocked_by is None else self.blocked_by.split(" (")[0]):
            self.blocked_by = reason
            return
        if reason is not None and reason != self.latched:
            self._latch(reason)
            self.event(key, message=f"{reason}: no motion until re-armed")
        self.blocked_by = reason

    # ------------------------------------------------------------ commands

    def step(self, sample: RobotSample | None, now_ns: int) -> None:
        """One controller step and its command to the arm."""
        try:
            cmd = self.ctl.step(sample, now_ns)
        except Exception as e:  # a broken controller stops the arm
            self.stats.last_error = f"controller step failed: {e!r}"
            self._latch("controller error")
            self.event("controller error", message=str(e))
            cmd = Command(CommandKind.STOP, reason="controller error")
        self.execute(cmd, sample, now_ns)
        if self._rearm_pending and sample is not None:
            self._rearm_pending = False  # the controller has seen a state now
            self.rearm(now_ns)

    def execute(self, cmd: Command, sample: RobotSample | None, now_ns: int) -> None:
        reason = self.gate(sample, now_ns)
        self._note_gate(reason)
        kind = cmd.kind
        dec = cmd.acceleration if kind == CommandKind.STOP else 0.0
        if kind in (CommandKind.SPEED, CommandKind.SERVO):
            problem = reason or self._problem(cmd)
            if problem is not None:
                if reason is None:  # the command itself is bad
                    self._refuse(problem)
                self.stats.blocked += 1
                kind = CommandKind.STOP
        if kind == CommandKind.IDLE and self._brake_dec is not None and _still_moving(sample):
            # A stop is one zero speedL; a later write (the next cycle's kick, an extra
            # step) can replace it in the registers before the controller's cycle reads
            # it. So it goes out again every cycle until the arm is seen at rest.
            kind, dec = CommandKind.STOP, self._brake_dec
        if kind == CommandKind.STOP:
            if not (math.isfinite(dec) and dec > 0):
                dec = self.cfg.deceleration
            if not self._moving(sample):
                kind = CommandKind.IDLE  # nothing to stop: only the watchdog kick
        self._brake_dec = (
            dec
            if kind == CommandKind.STOP
            else (self._brake_dec if kind == CommandKind.IDLE and _still_moving(sample) else None)
        )
        self._send(kind, cmd, dec)

    def _problem(self, cmd: Command) -> str | None:
        if cmd.kind == CommandKind.SPEED:
            tw = np.asarray(cmd.twist, dtype=np.float64)
            if tw.shape != (6,) or not np.all(np.isfinite(tw)):
                return f"speedL twist not 6 finite numbers: {tw.tolist()}"
            if not (0 < cmd.acceleration <= SPEED_ACC_MAX):
                return f"speedL acceleration {cmd.acceleration!r} outside (0, {SPEED_ACC_MAX}]"
            return None
        T = cmd.T_base_tcp
        if T is None or np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
            return "servoL pose not a finite 4×4"
        if not LOOKAHEAD_S[0] <= cmd.lookahead_s <= LOOKAHEAD_S[1]:
            return f"servoL lookahead {cmd.lookahead_s!r} s outside {LOOKAHEAD_S}"
        if not GAIN[0] <= cmd.gain <= GAIN[1]:
            return f"servoL gain {cmd.gain!r} outside {GAIN}"
        return None

    def _refuse(self, problem: str) -> None:
        self.stats.refused += 1
        self.stats.last_error = f"command refused: {problem}"
        self._latch("command refused")
        self.event("command refused", message=problem)

    def _moving(self, s: RobotSample | None) -> bool:
        if s is not None and not s.program_running:
            return False  # the controller already halted it; a stop would be refused
        return self.last_motion is not None or (
            s is not None and bool(np.any(np.abs(s.twist) > 1e-6))
        )

    def _send(self, kind: CommandKind, cmd: Command, dec: float) -> None:
        c = self.c
        t = time.monotonic_ns()
        if kind == CommandKind.SPEED:
            ok = c.speedL([float(x) for x in cmd.twist], float(cmd.acceleration), 0.0)
        elif kind == CommandKind.SERVO:
            assert cmd.T_base_tcp is not None
            ok = c.servoL(pose_vector(cmd.T_base_tcp), 0.0, 0.0, self.period_ns / 1e9,
                          float(cmd.lookahead_s), float(cmd.gain))  # fmt: skip
        elif kind == CommandKind.STOP:
            # speedStop and servoStop wait for the script to say done (tens of ms on a
            # busy host: cycles without a watchdog kick); a zero speedL brakes at the
            # same rate and returns at once, after servoL too (the script switches).
            ok = c.speedL([0.0] * 6, dec, 0.0)
            self.stats.stop_call_ns.append(time.monotonic_ns() - t)
            self.stats.stops_sent += 1
        else:
            ok = c.kickWatchdog()
        done = time.monotonic_ns()
        self.stats.commands[kind.value] += 1
        if kind in (CommandKind.SPEED, CommandKind.SERVO):
            self.last_motion = kind
        elif kind == CommandKind.STOP:
            self.last_motion = None
        if ok is False and kind != CommandKind.IDLE:
            self.stats.last_error = f"ur-rtde refused {kind.value}"
        for t_sent, t_capture in self.pending:
            self.stats.latency_ns.append(done - t_sent)
            self.stats.capture_ns.append(done - t_capture)
        self.pending.clear()

    # ------------------------------------------------------------ re-arm

    def rearm(self, now_ns: int) -> None:
        s = self._sample
        if s is None and self.stats.cycles <= 1:
            # Asked before the first state came (right after start): judge it on that.
            self._rearm_pending = True
            return
        if s is None or s.safety_mode != SAFETY_NORMAL or s.robot_mode != ROBOT_RUNNING:
            why = "no robot state" if s is None else self.gate(s, now_ns)
            self.event("rearm refused", message=f"robot not normal: {why}")
            return
        if not s.program_running:
            # A protective stop, the watchdog or the pendant ended the script: start it
            # again (blocks this cycle for the upload) and set the watchdog anew.
            t0 = time.monotonic_ns()
            if not self._restart_script():
                self.event("rearm refused", message="control script did not restart "
                           f"within {RESTART_TIMEOUT_S:g} s")  # fmt: skip
                return
            self.event("script restarted", message=f"in {(time.monotonic_ns() - t0) / 1e6:.0f} ms")
            # The controller judges a re-arm by the last state it was stepped with, which
            # still says "program stopped" (a safety gate refuses on it): one cycle with
            # the state read now, still latched here (a stop or an idle goes out).
            self._last_ts = None
            now_ns = time.monotonic_ns()
            self.step(self.read(now_ns), now_ns)
        if not self.ctl.rearm(now_ns):
            self.event("rearm refused", message="the controller refused")
            return
        self.latched = None
        self.blocked_by = None
        self._last_ts = None  # read a fresh state: the program state changed
        self.event("rearmed")

    def _restart_script(self) -> bool:
        if not self.c.reuploadScript():
            return False
        # It returns before the script runs; a command before that is refused, and a
        # cycle reading the old state would latch again on "program stopped".
        deadline = time.monotonic() + RESTART_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.r.getRuntimeState() == _PLAYING and self.c.isProgramRunning():
                return bool(self.c.setWatchdog(self.cfg.watchdog_hz))
            time.sleep(self.period_ns / 1e9)
        return False

    # ------------------------------------------------------------ loop

    def run(self) -> None:
        """Stream until close (or the parent's end); raises _LinkLost."""
        period = timedelta(microseconds=self.period_ns / 1e3)
        grid: timedelta | None = None
        while not self.closing:
            now = self.c.initPeriod()
            # Cycles on a fixed grid (the next starts one period after the last one's
            # planned start, not its actual one), so a late cycle does not lower the
            # rate; a cycle more than two periods behind starts a new grid.
            grid = now if grid is None or now - grid > 2 * period else grid
            t0, grid = grid, grid + period
            start = time.monotonic_ns()
            self._count_cycle(start)
            self.drain()  # first: a re-arm changes what the state must show
            if self.closing:
                break
            # Stamped after the drain: a re-arm can block it for a script upload, and a
            # state stamped at the cycle's start would look that much older next cycle
            # (the link-loss gate latched right after a re-arm on a slow host).
            now_ns = time.monotonic_ns()
            self.step(self.read(now_ns), now_ns)
            self._forward(now_ns)
            self._wait(t0, start + self.period_ns)
        self._close()

    def _count_cycle(self, start: int) -> None:
        st = self.stats
        if st.cycle_starts:
            d = start - st.cycle_starts[-1]
            st.cycle_ns.append(d)
            if d > self.period_ns * (1.0 + self.cfg.late_tolerance):
                st.late += 1
                self._late_burst(start)
        st.cycle_starts.append(start)
        st.cycles += 1

    def _late_burst(self, now: int) -> None:
        w0, n = self._late_window
        if now - w0 > 1e9:
            w0, n = now, 0
        n += 1
        if n == max(5, round(0.01 * self.frequency_hz)):  # 1 % of a second's cycles
            self.event("late cycles", message=f"{n} late cycles within 1 s")
        self._late_window = (w0, n)

    def _wait(self, t0: Any, deadline_ns: int) -> None:
        if self.cfg.early_step:
            fd = self.conn.fileno()
            slack_ns = 500_000  # the last 0.5 ms: waitPeriod (it sleeps, then spins)
            while not self.closing:
                remaining = deadline_ns - slack_ns - time.monotonic_ns()
                if remaining <= 0 or not select.select([fd], [], [], remaining / 1e9)[0]:
                    break
                if self.drain() and not self.closing:
                    now = time.monotonic_ns()
                    self.stats.extra_steps += 1
                    self.step(self.read(now), now)
        self.c.waitPeriod(t0)

    def _forward(self, now: int) -> None:
        events = self.events + [dict(e, source="controller") for e in self.ctl.pop_events()]
        self.events = []
        if events:
            self.send(("events", events))
        if now >= self._next_report_ns:
            self._next_report_ns = now + round(1e9 / self.cfg.report_hz)
            self.send(("report", self.report(now)))

    def report(self, now: int) -> dict[str, Any]:
        s = self._sample
        robot = None if s is None else {
            "connected": s.connected, "normal": s.normal, "program_running": s.program_running,
            "robot_mode": s.robot_mode, "safety_mode": s.safety_mode,
            "state_age_ms": round((now - s.t_ns) / 1e6, 2),
        }  # fmt: skip
        try:
            ctl = self.ctl.report()
        except Exception as e:  # a report is not worth a stop
            ctl = {"error": repr(e)}
        return {
            "t_ns": now, "host": self.host, "frequency_hz": self.frequency_hz,
            "early_step": self.cfg.early_step, "latched": self.latched,
            "blocked_by": self.blocked_by, "robot": robot, **self.stats.as_dict(),
            "controller": ctl,
        }  # fmt: skip

    def _close(self) -> None:
        # Soft: stop at the configured deceleration, end the script, disconnect.
        with contextlib.suppress(RuntimeError):
            if self._moving(self._sample):
                self._send(CommandKind.STOP, Command(CommandKind.STOP), self.cfg.deceleration)
            self.c.stopScript()
        self.send(("report", self.report(time.monotonic_ns())))
        for iface in (self.c, self.r):
            with contextlib.suppress(RuntimeError):
                iface.disconnect()


def _connect(host: str, cfg: StreamConfig) -> tuple[Any, Any, float, tuple]:
    import rtde_control
    import rtde_receive

    try:
        version = controller_version(host)
    except OSError as e:
        raise RobotError(f"{host}: no RTDE controller: {e}") from None
    f = cfg.frequency_hz or frequency_for(version)
    try:
        c = rtde_control.RTDEControlInterface(host, f)
        r = rtde_receive.RTDEReceiveInterface(host, f, FIELDS)
    except RuntimeError as e:
        raise RobotError(f"{host}: ur-rtde cannot connect: {e}") from None
    if not c.isProgramRunning():
        raise RobotError(f"{host}: the control script does not run (robot not normal?)")
    if not c.setWatchdog(cfg.watchdog_hz):
        raise RobotError(f"{host}: setWatchdog({cfg.watchdog_hz:g}) refused")
    return c, r, f, version


def _renice(nice: int) -> str | None:
    """Give this process the niceness ``nice``: on a shared host the scheduler then
    wakes the streaming loop ahead of the CPU-bound work (the camera, the detector) when
    its period is due. Why not, or None. (Not SCHED_FIFO: measured here, a real-time
    loop starved ur-rtde's own receive thread into a 150 ms stall.)"""
    try:
        os.nice(nice - os.nice(0))
    except OSError as e:
        return f"nice {nice} refused ({e.strerror}): {os.nice(0)} kept"
    return None


def _child(host: str, factory: ControllerFactory, cfg: StreamConfig, conn: Connection) -> None:
    # ur-rtde prints from C++ straight to fd 1/2; what matters reaches the parent through
    # the pipe, so the daemon's stderr stays JSON lines.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        controller = factory()
        c, r, f, version = _connect(host, cfg)
    except Exception as e:  # every failure is one line to the parent
        conn.send(("fatal", str(e) if isinstance(e, RobotError) else f"{host}: {e!r}"))
        os._exit(2)
    s = _Streamer(host, controller, cfg, conn, c, r, f)
    problem = _renice(cfg.nice)
    if problem is not None:
        s.event("priority not raised", message=problem)
    conn.send(("ready", {"frequency_hz": f, "version": ".".join(map(str, version))}))
    try:
        s.run()
    except _LinkLost as e:
        s.event("link lost", message=f"{host}: {e}")
        s.send(("events", s.events))
        s.send(("report", s.report(time.monotonic_ns())))
        os._exit(3)  # the library's threads are wedged in their reconnect loop: no join
    except Exception as e:
        with contextlib.suppress(OSError):
            conn.send(("fatal", f"{host}: streaming failed: {e!r}"))
        os._exit(4)
    conn.send(("closed", None))
    os._exit(0)  # skip the library's destructors (they join threads that may hang)


# ------------------------------------------------------------------ parent


class URServo:
    """Streams a :class:`CycleController`'s commands to the arm at ``host`` from a child
    process (the :class:`drivers.protocols.Robot` protocol); see the module docstring.

    factory: picklable, builds the controller in the child. frequency_hz: None → from
    the controller's version. watchdog_hz: the arm stops 1/watchdog_hz s after the
    child stops writing. deceleration: m/s² of the driver's stops and of close().
    early_step: act on a measurement at once (True) or at the next period. nice: the
    streaming child's niceness.
    """

    def __init__(
        self,
        host: str,
        factory: ControllerFactory,
        frequency_hz: float | None = None,
        watchdog_hz: float = 10.0,
        connect_timeout_s: float = 10.0,
        deceleration: float = 2.0,
        early_step: bool = True,
        nice: int = -10,
    ) -> None:
        self.host, self.factory = host, factory
        self.cfg = StreamConfig(frequency_hz=frequency_hz, watchdog_hz=watchdog_hz,
                                deceleration=deceleration, early_step=early_step,
                                nice=nice)  # fmt: skip
        problem = self.cfg.problem()
        if problem is not None:
            raise RobotError(f"{host}: {problem}")
        self.connect_timeout_s = connect_timeout_s
        self._ctx = mp.get_context("spawn")  # no fork of a process with Zenoh's threads
        self._lock = threading.Lock()
        self._proc: Any = None
        self._conn: Connection | None = None
        self._ready = False
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._report: dict[str, Any] = {}
        self._events: deque[dict] = deque(maxlen=1000)
        self._target: F64 | None = None
        self._sessions = 0
        self._dropped = 0
        self._info: dict[str, Any] = {}

    @property
    def pid(self) -> int | None:
        """The streaming child's process id (None before start)."""
        p = self._proc
        return None if p is None else p.pid

    def start(self) -> None:
        """Spawn the child; return when the control script runs and the watchdog is set.
        RobotError (one line) when that does not happen within connect_timeout_s."""
        if self._thread is not None:
            return
        self._spawn(latched=False)
        msg = self._await_ready()
        if msg[0] != "ready":
            self._kill()
            raise RobotError(msg[1])
        self._thread = threading.Thread(target=self._receive, name="ur-servo", daemon=True)
        self._thread.start()

    def measure(self, m: Measurement) -> None:
        """A vision measurement for the controller (dropped while no child listens)."""
        self._send(("m", m, time.monotonic_ns()))

    def set_target(self, T_base_tool: F64 | None) -> None:
        """The target tool pose (4, 4) or None (hold); kept for a restarted child."""
        self._target = None if T_base_tool is None else np.array(T_base_tool, dtype=float)
        self._send(("target", self._target))

    def rearm(self) -> bool:
        """Ask the child to leave a latched stop (the result comes as an event); False
        when the request could not be handed on."""
        return self._send(("rearm",))

    def stop(self) -> bool:
        """Ask the child to stop the arm and stay stopped until :meth:`rearm`; False
        when the request could not be handed on (no child ready, its pipe full)."""
        return self._send(("stop",))

    def report(self) -> dict[str, Any]:
        """The newest report from the child, with the parent's own fields."""
        with self._lock:
            r = dict(self._report)
            r.update(self._info, sessions=self._sessions, parent_dropped=self._dropped,
                     alive=self._proc is not None and self._proc.is_alive(),
                     pid=self.pid, ready=self._ready,
                     config=asdict(self.cfg))  # fmt: skip
        if "t_ns" in r:
            r["report_age_s"] = round((time.monotonic_ns() - r["t_ns"]) / 1e9, 3)
        return r

    def events(self) -> list[dict]:
        """Events since the last call (driver's and controller's), oldest first."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the arm at the configured deceleration, end the script, disconnect; kill
        the child if it has not ended within ``timeout_s``."""
        self._closing.set()
        self._send(("close",))
        proc = self._proc
        if proc is not None:
            proc.join(timeout_s)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self._kill()

    # ------------------------------------------------------------ internals

    def _spawn(self, latched: bool) -> None:
        cfg = StreamConfig(**{**asdict(self.cfg), "latched": latched})
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_child, args=(self.host, self.factory, cfg, child),
                                 name=f"ur-servo {self.host}", daemon=True)  # fmt: skip
        proc.start()
        child.close()
        with self._lock:
            self._proc, self._conn, self._ready = proc, parent, False
            self._sessions += 1

    def _await_ready(self) -> tuple:
        deadline = time.monotonic() + self.connect_timeout_s
        conn, proc = self._conn, self._proc
        assert conn is not None and proc is not None
        while time.monotonic() < deadline and not self._closing.is_set():
            try:
                if conn.poll(0.05):
                    msg = conn.recv()
                    if msg[0] in ("ready", "fatal"):
                        self._on_message(msg)
                        return msg
                    continue
            except (EOFError, OSError):
                # The child is gone without a word (a crash in the library): say so now,
                # rather than spin on a closed pipe until the timeout.
                proc.join(1.0)
                return ("fatal", f"{self.host}: streaming process ended ({proc.exitcode})")
            if not proc.is_alive() and not conn.poll(0):
                return ("fatal", f"{self.host}: streaming process ended ({proc.exitcode})")
        return ("fatal", f"{self.host}: no control script within {self.connect_timeout_s:g} s")

    def _send(self, msg: tuple) -> bool:
        """Hand ``msg`` to the child if its pipe takes it now; False (counted) if not."""
        with self._lock:
            conn = self._conn if self._ready or msg[0] == "close" else None
            if conn is None:
                self._dropped += 1
                return False
            try:
                if select.select([], [conn.fileno()], [], 0)[1]:
                    conn.send(msg)
                    return True
            except (OSError, ValueError):
                pass
            self._dropped += 1
            return False

    def _on_message(self, msg: tuple) -> None:
        kind, payload = msg
        with self._lock:
            if kind == "report":
                self._report = payload
            elif kind == "events":
                self._events.extend(payload)
            elif kind == "ready":
                self._ready = True
                self._info = {"frequency_hz": payload["frequency_hz"],
                              "controller_version": payload["version"]}  # fmt: skip
            elif kind == "fatal":
                self._report = dict(self._report, last_error=payload)
        if kind == "ready" and self._sessions > 1:
            self._event("link up", message=f"{self.host}: streaming again, latched")
            if self._target is not None:
                self._send(("target", self._target))
        elif kind == "fatal":
            self._event("error", message=payload)

    def _event(self, name: str, **fields: object) -> None:
        self._events.append({"event": name, "t_ns": time.monotonic_ns(), "source": "driver",
                             "host": self.host, **fields})  # fmt: skip

    def _receive(self) -> None:
        backoff = _RESTART_BACKOFF_S[0]
        while not self._closing.is_set():
            if self._pump():
                continue
            # The child ended: closed, its link lost, a crash or a kill.
            proc = self._proc
            code = None if proc is None else proc.exitcode
            with self._lock:
                self._ready = False
            if self._closing.is_set():
                return
            self._event("streaming process ended", exitcode=code)
            if self._closing.wait(backoff):
                return
            self._spawn(latched=True)
            msg = self._await_ready()
            if msg[0] == "ready":
                backoff = _RESTART_BACKOFF_S[0]
            else:
                self._kill()
                backoff = min(2 * backoff, _RESTART_BACKOFF_S[1])

    def _pump(self) -> bool:
        """Receive what the child sent for up to 0.1 s; False when it has ended."""
        conn, proc = self._conn, self._proc
        try:
            if conn is not None and conn.poll(0.1):
                self._on_message(conn.recv())
                return True
        except (EOFError, OSError):
            return False
        return proc is not None and proc.is_alive()

    def _kill(self) -> None:
        proc = self._proc
        if proc is not None and proc.is_alive():
            proc.kill()
            proc.join(2.0)

"""A Universal Robots arm over ur-rtde, the read side: a :class:`drivers.protocols.RobotLink`.

``RTDEReceiveInterface`` runs in a child process. Its constructor holds the GIL while it
connects — seconds, to an arm that is switched off — and in a thread of the daemon that
would freeze the frame path on every reconnect. The child polls the interface, sends
each new report through a pipe, and reconnects with backoff; a thread here receives the
reports (a blocking ``recv`` releases the GIL), puts the controller's timestamps on this
host's clock (:class:`tracker.timing.ClockMap`) and keeps a short
:class:`tracker.timing.PoseHistory`, so the prior for a frame is the TCP pose
interpolated at the frame's capture time. A report with a non-finite number, a pose
that is no rigid transform, or an unknown mode is refused (:func:`state_from_report`),
counted in ``health().refused`` and logged (the first, then once per 10 s with the
count), never used.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import threading
import time
from dataclasses import replace
from multiprocessing.connection import Connection

import numpy as np

from drivers.protocols import RobotHealth, RobotMode, RobotState, SafetyMode
from tracker.checks import Refusals, number_problem, numbers_problem, rigid_problem
from tracker.timing import DevicePoses, PoseAt, PoseHistory
from tracker.transforms import T_from_rotvec

log = logging.getLogger("drivers.ur_robot")

#: What the child asks the controller for (RTDE output names).
FIELDS = [
    "timestamp",
    "actual_TCP_pose",
    "actual_q",
    "actual_TCP_speed",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "safety_status_bits",
]
_PLAYING = 2  # RTDE runtime_state of a running program
_BACKOFF_S = (0.1, 2.0)


def _reader(host: str, frequency_hz: float, conn: Connection, stop) -> None:  # child process
    # ur-rtde prints its own complaints from C++ straight to fd 1/2; what matters reaches
    # the parent through the pipe (and its log), so the daemon's stderr stays JSON lines.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    import rtde_receive

    backoff = _BACKOFF_S[0]
    poll_s = 0.5 / frequency_hz  # twice the report rate: a new report waits ≤ half a period
    while not stop.is_set():
        try:
            r = rtde_receive.RTDEReceiveInterface(host, frequency_hz, FIELDS)
        except RuntimeError as e:
            conn.send(("error", f"cannot connect to {host}: {e}"))
            stop.wait(backoff)
            backoff = min(2 * backoff, _BACKOFF_S[1])
            continue
        conn.send(("up", None))
        backoff, last_ts = _BACKOFF_S[0], None
        while not stop.is_set():
            if not r.isConnected():
                conn.send(("down", "connection lost"))
                break
            ts = r.getTimestamp()
            if ts == last_ts:
                time.sleep(poll_s)
                continue
            host_ns = time.monotonic_ns()
            report = (
                host_ns, ts, r.getActualTCPPose(), r.getActualQ(), r.getActualTCPSpeed(),
                r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState(),
            )  # fmt: skip
            if r.getTimestamp() != ts:
                continue  # a newer package arrived between the reads: read it whole
            conn.send(("state", report))
            last_ts = ts
        with contextlib.suppress(RuntimeError):  # already gone
            r.disconnect()
    conn.send(("stopped", None))


#: The controller's timestamp (s since it started): finite, 0 to 1e9 s (30 years).
MAX_CONTROLLER_S = 1e9


def state_from_report(report: tuple, t_ns: int) -> RobotState:
    """A :class:`RobotState` from the child's raw report; ValueError (nothing else) if a
    field has the wrong shape, a number is not finite, the timestamp is outside
    0–:data:`MAX_CONTROLLER_S`, the TCP pose is no rigid transform
    (:func:`tracker.checks.rigid_problem`: a translation beyond 1 km, a rotation vector
    too large to turn into one) or a mode is unknown."""
    if not isinstance(report, tuple | list) or len(report) != 8:
        raise ValueError("robot report: expected 8 fields")
    _, ts, pose, q, speed, robot_mode, safety_mode, runtime_state = report
    for name, v in (("actual_TCP_pose", pose), ("actual_q", q), ("actual_TCP_speed", speed)):
        problem = numbers_problem(v, (6,))
        if problem is not None:
            raise ValueError(f"robot report: {name}: {problem}")
    problem = number_problem(ts)
    if problem is None and not 0.0 <= ts <= MAX_CONTROLLER_S:
        problem = f"{ts:g} s, outside 0–{MAX_CONTROLLER_S:g} s"
    if problem is not None:
        raise ValueError(f"robot report: timestamp: {problem}")
    with np.errstate(all="ignore"):  # a huge rotation vector: the check below says so
        T_base_tcp = T_from_rotvec(pose[3:], pose[:3])
    problem = rigid_problem(T_base_tcp)
    if problem is not None:
        raise ValueError(f"robot report: actual_TCP_pose: {problem}")
    modes = []
    for name, v, kind in (("robot_mode", robot_mode, RobotMode),
                          ("safety_mode", safety_mode, SafetyMode)):  # fmt: skip
        if not isinstance(v, int) or isinstance(v, bool) or v not in kind._value2member_map_:
            raise ValueError(f"robot report: {name}: {v!r} is not a known {kind.__name__}")
        modes.append(kind(v))
    return RobotState(
        t_ns=t_ns,
        t_controller_s=float(ts),
        T_base_tcp=T_base_tcp,
        q=np.array(q, dtype=np.float64),
        tcp_twist=np.array(speed, dtype=np.float64),
        robot_mode=modes[0],
        safety_mode=modes[1],
        program_running=runtime_state == _PLAYING,
    )


class URRobot:
    """The arm at ``host`` through ur-rtde: state reports, the TCP pose at a time, health.

    max_age_s: a pose older than this at the time asked is stale and refused.
    history_s: how much of the past is kept for interpolation.
    """

    def __init__(
        self,
        host: str,
        frequency_hz: float = 500.0,
        max_age_s: float = 0.1,
        history_s: float = 2.0,
    ) -> None:
        self.host = host
        self.frequency_hz = frequency_hz
        history = PoseHistory(
            capacity=max(2, int(history_s * frequency_hz)),
            max_gap_ns=int(max(0.05, 5.0 / frequency_hz) * 1e9),
            max_extrapolation_ns=int(2.0 / frequency_hz * 1e9),
            max_age_ns=int(max_age_s * 1e9),
        )
        self._poses = DevicePoses(history, clock_window=max(1, int(10 * frequency_hz)))
        self._health = RobotHealth()
        self._refusals = Refusals()
        self._latest: RobotState | None = None
        self._cond = threading.Condition()
        self._ctx = mp.get_context("spawn")  # no fork of a process with Zenoh's threads
        self._stop = self._ctx.Event()
        self._proc = None
        self._thread: threading.Thread | None = None
        self._closing = False

    # ------------------------------------------------------------------ protocol

    def connect(self) -> None:
        if self._thread is not None:
            return
        self._closing = False
        self._restart_s = _BACKOFF_S[0]
        self._start_child()
        self._thread = threading.Thread(target=self._receive, name="robot", daemon=True)
        self._thread.start()

    def read_state(self, timeout: float) -> RobotState | None:
        with self._cond:
            seen = self._latest
            self._cond.wait_for(lambda: self._latest is not seen, timeout)
            return None if self._latest is seen else self._latest

    def latest(self) -> RobotState | None:
        """The newest state report (no waiting)."""
        with self._cond:
            return self._latest

    def pose_at(self, t_ns: int) -> PoseAt:
        with self._cond:
            if not self._health.connected:
                return PoseAt(None, "disconnected")
            return self._poses.at(t_ns)

    def health(self) -> RobotHealth:
        with self._cond:
            return replace(self._health, state_age_s=self._poses.age_s(time.monotonic_ns()))

    def close(self) -> None:
        self._closing = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None
        if self._proc is not None:
            self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=2.0)
            self._proc = None
        with self._cond:
            self._health.connected = False

    # ------------------------------------------------------------------ internals

    def _start_child(self) -> None:
        self._conn, child = self._ctx.Pipe(duplex=False)
        self._proc = self._ctx.Process(
            target=_reader,
            args=(self.host, self.frequency_hz, child, self._stop),
            name=f"ur-rtde {self.host}",
            daemon=True,
        )
        self._proc.start()
        child.close()

    def _receive(self) -> None:
        while not self._closing:
            try:
                if not self._conn.poll(0.1):
                    if not self._proc.is_alive() and not self._closing:
                        self._child_died()
                    continue
                kind, payload = self._conn.recv()
            except (EOFError, OSError):
                if not self._closing:
                    self._child_died()
                continue
            if kind == "state":
                self._on_state(payload)
            elif kind == "up":
                self._restart_s = _BACKOFF_S[0]
                self._on_link(True, None)
            elif kind in ("down", "error"):
                self._on_link(False, payload)
            elif kind == "stopped":
                return

    def _on_state(self, report: tuple) -> None:
        try:
            state = state_from_report(report, t_ns=0)  # checks every number, ts included
        except ValueError as e:
            with self._cond:
                self._health.last_error = str(e)
                self._health.refused += 1
                n = self._refusals.refuse(str(e), time.monotonic_ns())
            if n is not None:  # the first of a burst, then one line per interval
                log.warning("robot report refused", extra={"fields": {
                    "host": self.host, "error": str(e), "refused_since_last": n,
                    "refused": self._refusals.count}})  # fmt: skip
            return
        with self._cond:
            t_ns = self._poses.add(state.t_controller_s, report[0], state.T_base_tcp)
            self._latest = replace(state, t_ns=t_ns)
            self._health.states += 1
            self._cond.notify_all()

    def _on_link(self, up: bool, error: str | None) -> None:
        with self._cond:
            was = self._health.connected
            self._health.connected = up
            if up and self._health.states:
                self._health.reconnects += 1
            if error:
                self._health.last_error = error
            if up:
                # A controller that restarted starts its clock again.
                self._poses.clear()
        if up != was:
            fields = {"host": self.host, **({"error": error} if error else {})}
            log.log(
                logging.INFO if up else logging.WARNING,
                "robot link up" if up else "robot link down",
                extra={"fields": fields},
            )

    def _child_died(self) -> None:
        # A reader that keeps dying (ur-rtde missing, a crash) is restarted ever slower.
        self._on_link(False, "reader process ended")
        time.sleep(self._restart_s)
        self._restart_s = min(2 * self._restart_s, _BACKOFF_S[1])
        if not self._closing:
            self._start_child()

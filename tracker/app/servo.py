"""`tracker servo`: the daemon, plus corrections streamed to the arm.

Wiring only. The daemon (:class:`tracker.app.service.Daemon`) measures the tool; an
observer hands each frame's pose to the streaming process (:class:`drivers.ur_control.
URServo`), which runs :class:`tracker.servo.loop.ServoLoop` — prediction, law, safety
gate — at the controller's rate on its own, never waiting for a frame. Targets come
from the config, the command line or a Zenoh stream; the loop's reports go to
``tracker/<camera>/servo``, its events to the log, its trace to a JSON-lines file and a
PNG plot at the end.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracker._types import F64
from tracker.app.config import Config
from tracker.app.logs import event
from tracker.app.servo_config import parse_servo_target
from tracker.errors import InputError
from tracker.schema import Status, keys, new_run_id
from tracker.servo.command import IDLE, Measurement
from tracker.servo.loop import LoopConfig, ServoLoop
from tracker.servo.loop import Mode as ServoMode
from tracker.servo.messages import servo_keys, servo_message
from tracker.servo.targets import Target, TargetSpec, other_camera, resolve

log = logging.getLogger("tracker.servo")

#: The streaming driver's events that are no trouble (the rest are logged as warnings).
GOOD_NEWS = ("rearmed", "script restarted", "link up")
#: A streaming process silent this long is reported stopped, s.
STALE_REPORT_S = 1.0
#: How often the status goes out and the trace is sampled, s.
REPORT_EVERY_S = 0.1


def loop_config(cfg: Config, frequency_hz: float) -> LoopConfig:
    """The loop's settings from the config's ``[servo]`` at the command rate."""
    s = cfg.servo
    assert s is not None and cfg.T_tcp_tool is not None
    return LoopConfig(
        period_s=1.0 / frequency_hz,
        T_tcp_tool=np.asarray(cfg.T_tcp_tool, dtype=np.float64),
        mode=s.mode,
        law=s.law,
        limits=s.limits,
        lookahead_s=s.lookahead_s,
        servo_gain=s.gain,
    )


def measurement(frame, result) -> Measurement:
    """A daemon frame's pose as the servo takes it (capture time, status, T_base_tool)."""
    return Measurement(
        t_capture_ns=int(frame.t_ns),
        status=str(result.status),
        T_base_tool=result.T_base_tool,
        seq=int(result.seq),
    )


@dataclass
class Trace:
    """The run's samples (for the trajectory file and the plot), one per report."""

    t0_ns: int = field(default_factory=time.monotonic_ns)
    samples: list[dict] = field(default_factory=list)

    def add(self, report: dict, now_ns: int) -> dict:
        cmd = report.get("command")
        twist = np.zeros(6) if cmd is None else np.asarray(cmd.twist, dtype=np.float64)
        e_m, e_rad = report.get("error_m"), report.get("error_rad")
        s = {
            "t_s": round((now_ns - self.t0_ns) / 1e9, 4),
            "state": report.get("state"),
            "error_mm": None if e_m is None else round(e_m * 1e3, 5),
            "error_deg": None if e_rad is None else round(math.degrees(e_rad), 5),
            "v_mm_s": round(float(np.linalg.norm(twist[:3])) * 1e3, 4),
            "w_deg_s": round(math.degrees(float(np.linalg.norm(twist[3:]))), 4),
            "command": None if cmd is None else str(cmd.kind),
            "converged": report.get("converged"),
        }
        self.samples.append(s)
        return s


class Servo:
    """The streaming process for one daemon: frames in, reports and events out.

    ``urservo``: a started :class:`drivers.ur_control.URServo`. ``publish``: called with
    each status report (dict), e.g. the Zenoh servo publisher's; ``on_sample``: with
    each trace sample (the progress line); ``on_frame``: after each frame's pose."""

    def __init__(self, urservo, publish=None, on_sample=None, on_frame=None) -> None:
        self.urservo = urservo
        self.on_frame = on_frame
        self.publish = publish
        self.on_sample = on_sample
        self.trace = Trace()
        #: The streaming process's newest report, and its loop's part (the state as
        #: the driver has it: its own stop wins).
        self.last_report: dict = {}
        self.loop_report: dict = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._report_loop, name="servo-report",
                                        daemon=True)  # fmt: skip

    def start(self) -> None:
        self._thread.start()

    def observe(self, report) -> None:
        """A daemon observer: each processed frame's pose to the streaming process (and
        ``on_frame``: a target that follows another mark is placed again)."""
        self.urservo.measure(measurement(report.frame, report.result))
        if self.on_frame is not None:
            self.on_frame()

    def _report_loop(self) -> None:
        while not self._stop.wait(REPORT_EVERY_S):
            try:
                self._report_once()
            except Exception as e:  # the status must go on: say what broke, once a cycle
                event(log, "error", "servo report failed", error=repr(e))

    def _report_once(self) -> None:
        for e in self.urservo.events():
            # The loop's events say a state and why; the driver's name what happened.
            what = e.get("reason") or e.get("event") or "event"
            bad = e.get("state") in ("stopped", "holding") or (
                e.get("source") == "driver" and what not in GOOD_NEWS
            )
            level = "info" if e.get("loop") or not bad else "warning"
            extra = {k: v for k, v in e.items() if k not in ("reason", "event", "t_ns")}
            event(log, level, f"servo: {what}", **extra)
        r = self.urservo.report()
        if not r:
            return
        self.last_report = r
        self.loop_report = loop = loop_part(r)
        sample = self.trace.add(loop, time.monotonic_ns())
        if self.on_sample is not None:
            self.on_sample(sample)
        if self.publish is not None:
            try:
                self.publish(r)
            except Exception as e:  # a status is not worth stopping the servo for
                event(log, "warning", "servo status not sent", error=repr(e))

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._report_once()
        self.urservo.close()


def write_trace(
    samples: list[dict], path: Path | None, plot: Path | None, title: str
) -> str | None:
    """The trajectory (JSON lines) and the PNG plot of a run's samples (:class:`Trace`),
    each only if asked; returns a note when the plot could not be made (no matplotlib)."""
    from tracker.app.files import write_all

    files: dict[Path, bytes] = {}
    if path is not None:
        files[path] = "".join(json.dumps(s) + "\n" for s in samples).encode()
    note = None
    if plot is not None:
        try:
            from tracker.app.servo_plot import plot_png
        except ImportError:
            note = "no plot: matplotlib is not installed (pip install '.[plots]')"
        else:
            files[plot] = plot_png(samples, title, bounds=(0.5, 0.2))
    if files:
        write_all(files)
    return note


def command_rate(cfg: Config) -> float:
    """The command rate: ``[servo] frequency_hz``, else the controller's (its version
    over RTDE: 125 Hz CB3, 500 Hz e-Series); InputError when no controller answers."""
    from drivers.ur_control import controller_version, frequency_for

    assert cfg.servo is not None and cfg.robot is not None
    if cfg.servo.frequency_hz is not None:
        return cfg.servo.frequency_hz
    try:
        return frequency_for(controller_version(cfg.robot.host))
    except OSError as e:
        raise InputError(
            f"{cfg.path}: robot.host: no controller at {cfg.robot.host} ({e})"
        ) from None


def streaming(cfg: Config, frequency_hz: float):
    """The streaming process for ``cfg`` (a :class:`drivers.ur_control.URServo`, not
    started) running the servo loop at ``frequency_hz``."""
    from drivers.ur_control import URServo

    assert cfg.servo is not None and cfg.robot is not None
    s = cfg.servo
    # No early step in servo mode: each servoL target is one period ahead, so a second
    # step within a period would move it faster than the gate (one period a target) sees.
    # ServoLoop and its config pickle: the child builds the loop itself.
    return URServo(cfg.robot.host, functools.partial(ServoLoop, loop_config(cfg, frequency_hz)),
                   frequency_hz=frequency_hz, watchdog_hz=s.watchdog_hz, nice=s.nice,
                   deceleration=s.limits.stop_deceleration,
                   early_step=s.mode != ServoMode.SERVO,
                   connect_timeout_s=cfg.robot.connect_timeout_s)  # fmt: skip


def box_problem(cfg: Config, T_base_tool: F64) -> str | None:
    """Why a target cannot be handed to the loop — its TCP outside the workspace box —
    or None."""
    assert cfg.servo is not None and cfg.T_tcp_tool is not None
    T_tcp = np.asarray(T_base_tool) @ np.linalg.inv(np.asarray(cfg.T_tcp_tool))
    lim = cfg.servo.limits
    p = T_tcp[:3, 3]
    lo, hi = np.array(lim.box_min), np.array(lim.box_max)
    if np.all(p >= lo) and np.all(p <= hi):
        return None
    return (
        f"the target puts the TCP at ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m, "
        f"outside servo.limits' box {lo.tolist()}–{hi.tolist()}"
    )


# ---------------------------------------------------------------------------- targets


def target_spec(cfg: Config, args) -> TargetSpec:
    """Where the target comes from: ``--target`` (six numbers), ``--target-file`` (a
    taught file), else the config's ``[servo.target]``; InputError when none is given."""
    if args.target is not None and args.target_file is not None:
        raise InputError("servo: --target and --target-file: give one of them")
    if args.target is not None:
        try:
            pose = [float(x) for x in args.target]
        except ValueError:
            pose = []
        if len(pose) != 6:
            raise InputError(
                f"servo: --target: expected 6 numbers X Y Z RX RY RZ (m, rad), got "
                f"{' '.join(args.target)}"
            )
        if not all(math.isfinite(x) for x in pose):
            raise InputError(f"servo: --target: not finite: {args.target}")
        return parse_servo_target({"pose": pose}, "--target", Path.cwd())
    if args.target_file is not None:
        return parse_servo_target({"file": args.target_file}, "--target-file", Path.cwd())
    if cfg.servo_target is None:
        raise InputError(
            f"{cfg.path}: servo.target: missing (or give --target X Y Z RX RY RZ, or "
            "--target-file from `tracker servo teach`)"
        )
    return cfg.servo_target


class Targets:
    """Keeps the streaming process's target where the spec says, as it moves: a fixed
    target once, a stream's newest, a target relative to another mark each time that
    mark's pose comes. A target that cannot be placed (the other mark not seen, or
    stale) or whose TCP would leave the workspace box is withheld: the loop comes to
    rest, and the reason is in the status."""

    def __init__(self, cfg: Config, spec: TargetSpec, set_target, session=None) -> None:
        from drivers import zenoh_servo as zs

        self.cfg, self.spec, self._set = cfg, spec, set_target
        self._session = session
        self.current: Target | None = spec.target
        self.T_base: F64 | None = None
        self.problem: str | None = None
        self._subs: list = []
        self._marks: dict[str, zs.MarkSubscriber] = {}
        self._lock = threading.Lock()
        prefix = cfg.zenoh.key_prefix
        if spec.source == "stream":
            key = spec.key or servo_keys(prefix, cfg.camera.name)["target"]
            self._subs.append(zs.TargetSubscriber(session, key, self._on_target))
        if spec.target is not None:
            self._watch_mark(spec.target)

    def _watch_mark(self, target: Target) -> None:
        from drivers import zenoh_servo as zs

        other = other_camera(target.frame)
        if other is not None and other not in self._marks and self._session is not None:
            key = keys(self.cfg.zenoh.key_prefix, other)["pose"]
            self._marks[other] = zs.MarkSubscriber(self._session, key)

    def _on_target(self, target: Target) -> None:  # Zenoh's thread: keep it short
        with self._lock:
            self.current = target

    def update(self, now_ns: int) -> None:
        """Place the current target in the base frame and hand it on (call ~10×/s, and
        more often for a target that follows another mark)."""
        with self._lock:
            target = self.current
        if target is None:
            self._place(None, "no target yet")
            return
        self._watch_mark(target)  # a streamed target relative to a mark not yet watched
        marks = {name: m.latest() for name, m in self._marks.items()}
        T, why = resolve(target, self.spec.T_base_rect, {k: v for k, v in marks.items() if v},
                         now_ns, self.spec.max_age_s)  # fmt: skip
        if T is not None and (outside := box_problem(self.cfg, T)) is not None:
            T, why = None, outside
        self._place(T, why)

    def _place(self, T: F64 | None, why: str | None) -> None:
        changed = (T is None) != (self.T_base is None) or (
            T is not None and not np.array_equal(T, self.T_base)
        )
        if why != self.problem and why is not None:
            event(log, "warning", "servo target withheld", reason=why)
        self.problem = why
        if changed:
            self.T_base = None if T is None else np.array(T)
            self._set(self.T_base)

    def close(self) -> None:
        for s in [*self._subs, *self._marks.values()]:
            s.close()


# ---------------------------------------------------------------------------- command


def loop_part(r: dict) -> dict:
    """The loop's report inside the streaming process's report ``r``, with the state as
    the driver has it: the driver's own stop (the arm, the link, a request), a process
    that is gone or has gone silent, make it ``stopped`` whatever the loop last said."""
    loop = dict(r.get("controller") or {})
    loop.setdefault("state", "stopped")
    fault = None
    if r.get("latched"):
        fault = r["latched"]
    if not r.get("alive", True):
        fault = "the streaming process is not running"
    elif (r.get("report_age_s") or 0.0) > STALE_REPORT_S:
        # Whatever its last word was: the RTDE watchdog has stopped the arm by then.
        fault = f"no report from the streaming process for {r['report_age_s']:.1f} s"
    if fault is not None:
        loop.update(state="stopped", fault=fault)
    return loop


def status_report(cfg: Config, run_id: str, targets: Targets | None, r: dict, now_ns: int) -> dict:
    """The ``tracker.servo.messages`` report from the streaming process's report ``r``."""
    ctl = loop_part(r)
    target = None if targets is None else targets.current
    state, fault, reason = ctl["state"], ctl.get("fault"), ctl.get("reason")
    if state == "armed" and targets is not None and targets.problem:
        # No target placed: the loop comes to rest, which the message calls holding (an
        # armed status with a reason is refused: it would never be sent).
        state, reason = "holding", targets.problem
    return {
        "camera": cfg.camera.name,
        "run_id": run_id,
        "t_ns": now_ns,
        "time_unix_ns": time.time_ns(),
        "state": state,
        "fault": (fault or "stopped") if state == "stopped" else None,
        "reason": reason if state != "stopped" else None,
        "target": target,
        "T_base_target": ctl.get("T_base_target"),
        "error_m": ctl.get("error_m"),
        "error_rad": ctl.get("error_rad"),
        "command": ctl.get("command") or IDLE,
        "cycles": r.get("cycles", 0),
        "late_cycles": r.get("late_cycles", 0),
        "stops": r.get("stops_sent", 0),
        "commands": r.get("commands") or {},
        "latency_ms": r.get("capture_latency_ms") or {"n": 0},
    }


def _progress(sample: dict, last: list[float]) -> None:
    now = time.monotonic()
    if last and now - last[0] < 0.5:
        return
    last[:] = [now]
    e_mm, e_deg = sample.get("error_mm"), sample.get("error_deg")
    err = "—" if e_mm is None else f"{e_mm:8.3f} mm {e_deg:7.3f}°"
    print(f"servo {sample['t_s']:7.1f} s  {sample['state'] or '?':8} error {err}  "
          f"v {sample['v_mm_s']:6.1f} mm/s  w {sample['w_deg_s']:5.1f}°/s",
          file=sys.stderr, flush=True)  # fmt: skip


def main(args) -> int:
    """`tracker servo --config FILE [--target … | --target-file …]`."""
    from drivers.protocols import RobotError
    from tracker.app import config as cfgmod
    from tracker.app import logs
    from tracker.app.service import Daemon
    from tracker.app.signals import StopSignals

    if args.config is None:
        raise InputError("servo: --config: missing (a TOML config with [robot] and [servo])")
    signals = StopSignals().install()
    cfg = cfgmod.load(args.config)
    if cfg.servo is None:
        raise InputError(f"{cfg.path}: servo: missing section ([servo] and its limits)")
    spec = target_spec(cfg, args)  # bad input stops here: nothing started yet
    logs.configure(cfg.log_level)
    freq = command_rate(cfg)
    daemon = Daemon(cfg, signals.first_name)
    urservo = streaming(cfg, freq)
    try:
        urservo.start()
    except RobotError as e:
        daemon._close_links()
        raise InputError(f"{cfg.path}: robot.host: the servo cannot start: {e}") from None
    # Undone in reverse, whatever fails on the way; the daemon's links until it runs
    # (its run closes them itself).
    closing: list = [daemon._close_links, urservo.close]
    try:
        servo, rc = _serve(cfg, args, spec, daemon, urservo, freq, signals, closing)
    finally:
        for close in reversed(closing):
            try:
                close()
            except Exception as e:  # close the others anyway
                event(log, "error", "servo close failed", error=repr(e))
    note = write_trace(servo.trace.samples, _path(args.trajectory), _path(args.plot),
                       f"tracker servo: {cfg.path.name}, camera {cfg.camera.name}")  # fmt: skip
    if note:
        print(f"tracker servo: {note}", file=sys.stderr)
    return rc


def _serve(cfg, args, spec, daemon, urservo, freq, signals, closing) -> tuple:
    """Wire the started streaming process to the daemon and run it; every part that
    needs closing goes on ``closing`` as soon as it exists."""
    from drivers.zenoh_servo import ServoControl, ServoPublisher
    from tracker.app.service import run_until_signal

    session = daemon.sink("zenoh").session
    skeys = servo_keys(cfg.zenoh.key_prefix, cfg.camera.name)
    run_id = new_run_id()
    pub = ServoPublisher(session, skeys["servo"])
    closing.append(pub.close)
    targets = Targets(cfg, spec, urservo.set_target, session)
    closing.append(targets.close)

    def publish(r: dict) -> None:
        targets.update(time.monotonic_ns())
        pub.publish(servo_message(status_report(cfg, run_id, targets, r, time.monotonic_ns())))

    def control(word: str) -> str:
        # Logged as asked: the servo's own events then say what came of it, and when.
        event(log, "info", f"{word} requested", source="operator")
        if word == "arm":
            if not urservo.rearm():
                return "error: the streaming process did not take the request (not ready)"
            return "arm requested: the servo status says whether it armed"
        if not urservo.stop():
            return "error: the streaming process did not take the stop (not ready)"
        return "stopped: it stays stopped until armed"

    armed = threading.Event()

    def on_frame() -> None:
        targets.update(time.monotonic_ns())
        # Armed once vision has a pose: a camera slow to start must not run the gate's
        # hold time out (it would latch "no pose" before the first frame).
        if not armed.is_set() and daemon.stats.by_status.get(Status.OK, 0):
            armed.set()
            urservo.rearm()

    last: list[float] = []
    servo = Servo(urservo, publish=publish, on_sample=lambda s: _progress(s, last),
                  on_frame=on_frame)  # fmt: skip
    closing.append(servo.close)
    ctl = ServoControl(session, skeys["servo"] + "/control", control)
    closing.append(ctl.close)
    daemon.observers.append(servo.observe)
    targets.update(time.monotonic_ns())
    servo.start()
    event(log, "info", "servo started", host=cfg.robot.host, frequency_hz=freq,
          mode=str(cfg.servo.mode), key=skeys["servo"])  # fmt: skip
    closing.remove(daemon._close_links)  # from here its run closes them
    return servo, run_until_signal(daemon, args.seconds, signals)


def _path(p: str | None) -> Path | None:
    return None if p is None else Path(p)


def remote(args) -> int:
    """`tracker servo arm|stop --camera NAME`: ask a running servo over Zenoh."""
    from drivers.zenoh_servo import ask_servo

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise InputError(f"servo {args.servo_command}: --timeout must be > 0, got {args.timeout}")
    key = servo_keys(args.prefix, args.camera)["servo"] + "/control"
    answer = ask_servo(args.connect, key, args.servo_command, args.timeout)
    if answer is None:
        raise InputError(f"servo {args.servo_command}: no servo answers on {key}")
    print(answer)
    return 1 if answer.startswith("error:") else 0

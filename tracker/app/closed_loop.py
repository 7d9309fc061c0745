"""The closed loop in simulation (`tracker demo --closed-loop`, `tracker bench servo`).

The UR controller simulator reports its TCP with a kinematic error; a camera renders
the mark where the TCP truly is; the daemon measures it. The run:

1. *teach*: the arm is turned ``roll_deg`` about the mark's normal and left at rest;
   the mean of ``teach_frames`` ok vision poses there is the target — a pose vision
   measured, as `tracker servo teach` would store it. (Why the roll: with the
   simulator's home pose one side of the triangle lies along the image rows, where the
   detector's vertices are biased by ~0.1 px, a 0.77 mm depth bias at 0.5 m — a
   measured limit of the detector, not of the servo; 20° off it the bias is 0.06 mm.);
2. the arm is put ``start_m`` / ``start_deg`` away from it (the simulator's
   ``teleport``);
3. the servo streams corrections until the loop reports ``converged`` for ``hold_s``
   (or ``timeout_s`` passes);
4. the simulator's *true* tool pose is compared with the target — and so is the pose
   the arm reports, which is where moving the arm by its own reckoning would have put
   the tool.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, fields, is_dataclass

import numpy as np

from tracker._types import F64
from tracker.app.config import Config
from tracker.app.demo import Dashboard
from tracker.app.service import Daemon
from tracker.app.servo import Servo, command_rate, loop_part, streaming
from tracker.errors import InputError
from tracker.servo.targets import pose_mean
from tracker.sim.ur_model import T_from_pose, pose_from_T
from tracker.transforms import R_from_rotvec, inv, pose_error

#: The convergence the issue asks for: within this of the vision-measured target.
BOUND_MM, BOUND_DEG = 0.5, 0.2


@dataclass(frozen=True)
class Plan:
    """start_m, start_deg: how far from the target the arm starts (translation along
    ``(1, -1, 1)/√3``, rotation about ``(1, 1, 0)/√2`` at the tool). roll_deg: the turn
    about the mark's normal where the target is taught. teach_frames: ok poses averaged
    for the target. hold_s: converged this long ends the run."""

    start_m: float = 0.05
    start_deg: float = 10.0
    roll_deg: float = 20.0
    teach_frames: int = 30
    hold_s: float = 1.0
    timeout_s: float = 30.0


def start_pose(T_target: F64, start_m: float, start_deg: float) -> F64:
    """The tool pose ``start_m`` and ``start_deg`` away from ``T_target`` (4, 4)."""
    T = T_target.copy()
    T[:3, 3] += start_m * np.array([1.0, -1.0, 1.0]) / math.sqrt(3.0)
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    T[:3, :3] = R_from_rotvec(axis * math.radians(start_deg)) @ T[:3, :3]
    return T


class _Collector:
    """A daemon observer keeping the ok T_base_tool poses while ``on``."""

    def __init__(self) -> None:
        self.on = False
        self.poses: list[F64] = []
        self.frames = 0

    def __call__(self, report) -> None:
        self.frames += 1
        r = report.result
        if self.on and str(r.status) == "ok" and r.T_base_tool is not None:
            self.poses.append(r.T_base_tool)


def _teleport(dash: Dashboard, T_base_tcp: F64) -> None:
    reply = dash.ask("sim teleport " + " ".join(f"{x:.9f}" for x in pose_from_T(T_base_tcp)))
    if reply != "ok":
        raise RuntimeError(f"closed loop: the simulator refused the pose: {reply}")


def _wait(pred, timeout_s: float, what: str, alive=lambda: True) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline or not alive():
            raise RuntimeError(f"closed loop: {what} within {timeout_s:g} s")
        time.sleep(0.02)


def run(cfg: Config, plan: Plan, on_sample=None, publish=None) -> dict:
    """The closed loop against the simulator at ``cfg.robot.host`` (running, its
    kinematic error set); returns the result (errors in mm and degrees, times in s, the
    servo's last report, the trace)."""
    if cfg.servo is None or cfg.T_tcp_tool is None or cfg.robot is None:
        raise InputError(f"{cfg.path}: the closed loop needs [servo], [robot] and T_tcp_tool")
    T_tcp_tool = np.asarray(cfg.T_tcp_tool)
    dash = Dashboard(cfg.robot.host)
    try:
        daemon = Daemon(cfg)
    except BaseException:
        dash.close()
        raise
    seen = _Collector()
    daemon.observers.append(seen)
    t_daemon = threading.Thread(target=daemon.run, name="daemon", daemon=True)
    t_daemon.start()
    servo = urservo = None
    try:
        T_home_tcp = dash.pose("true_pose")
        roll = T_from_pose([0, 0, 0, 0, 0, math.radians(plan.roll_deg)])
        _teleport(dash, T_home_tcp @ T_tcp_tool @ roll @ inv(T_tcp_tool))
        n0 = seen.frames
        _wait(lambda: seen.frames >= n0 + 3, 5.0, "no frame after the teach pose")
        seen.on = True
        _wait(lambda: len(seen.poses) >= plan.teach_frames, 20.0, "no target taught",
              t_daemon.is_alive)  # fmt: skip
        seen.on = False
        taught = pose_mean(np.array(seen.poses[: plan.teach_frames]))
        T_target = taught.T
        spread = {"n": taught.n, "max_mm": round(taught.max_mm, 4),
                  "max_deg": round(taught.max_deg, 4)}  # fmt: skip
        T_home_true = dash.pose("true_pose") @ T_tcp_tool
        T_start_tool = start_pose(T_target, plan.start_m, plan.start_deg)
        # The teleport moves the TRUE TCP: the tool where vision would put it.
        _teleport(dash, T_start_tool @ inv(T_tcp_tool))
        n0 = seen.frames
        _wait(lambda: seen.frames >= n0 + 3, 5.0, "no frame after the start pose")
        urservo = streaming(cfg, command_rate(cfg))
        urservo.start()

        def with_truth(sample: dict) -> None:
            # The simulator knows where the tool truly is: put it beside the estimate.
            e_t, e_r = pose_error(dash.pose("true_pose") @ T_tcp_tool, T_target)
            sample["true_error_mm"] = round(float(e_t) * 1e3, 5)
            sample["true_error_deg"] = round(math.degrees(float(e_r)), 5)
            if on_sample is not None:
                on_sample(sample)

        servo = Servo(urservo, publish=publish, on_sample=with_truth)
        daemon.observers.append(servo.observe)
        urservo.set_target(T_target)
        urservo.rearm()
        servo.start()
        t0 = time.monotonic()
        converged_at = None
        while time.monotonic() - t0 < plan.timeout_s and t_daemon.is_alive():
            r = servo.loop_report
            if r.get("converged"):
                converged_at = converged_at or time.monotonic()
                if time.monotonic() - converged_at >= plan.hold_s:
                    break
            else:
                converged_at = None
            if r.get("state") == "stopped" and time.monotonic() - t0 > 1.0:
                break
            time.sleep(0.02)
        t_end = time.monotonic() - t0
        T_true = dash.pose("true_pose") @ T_tcp_tool
        T_reported = dash.pose("reported_pose") @ T_tcp_tool
    finally:
        if servo is not None:
            servo.close()  # the streaming process with it
        elif urservo is not None:
            urservo.close()
        daemon.stop()
        t_daemon.join(timeout=5.0)
        dash.close()

    def err(Ta: F64, Tb: F64) -> dict:
        e_t, e_r = pose_error(Ta, Tb)
        return {"mm": round(float(e_t) * 1e3, 4), "deg": round(math.degrees(float(e_r)), 4)}

    report = jsonable(servo.last_report) if servo is not None else {}
    loop = report.get("controller") or {}
    trace = servo.trace.samples if servo is not None else []
    return {
        "target_spread": spread,
        "start_vs_target": err(T_start_tool, T_target),
        "final_true_vs_target": err(T_true, T_target),
        "final_true_vs_taught_place": err(T_true, T_home_true),
        "target_vs_taught_place": err(T_target, T_home_true),
        "final_reported_vs_target": err(T_reported, T_target),
        "converged": bool(loop.get("converged")),
        "settling_s": settling_s(trace, BOUND_MM, BOUND_DEG),
        "seconds": round(t_end, 3),
        "report": report,
        "trace": trace,
    }


def jsonable(x):
    """``x`` with numpy arrays as lists and records (a Command) as their fields."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if is_dataclass(x):
        return {f.name: jsonable(getattr(x, f.name)) for f in fields(x)}
    return x


def settling_s(trace: list[dict], mm: float, deg: float) -> float | None:
    """The first time from which every later sample's error is within ``mm`` and
    ``deg`` (the loop's own estimate of the error), or None if it never settles."""
    t = None
    for s in trace:
        e_mm, e_deg = s.get("error_mm"), s.get("error_deg")
        inside = e_mm is not None and e_deg is not None and e_mm <= mm and e_deg <= deg
        if not inside:
            t = None
        elif t is None:
            t = s["t_s"]
    return t


def table(result: dict) -> str:
    """The run as a table (what `tracker demo --closed-loop` prints)."""
    r = loop_part(result["report"])
    rows = [
        ("start, from the target", result["start_vs_target"]),
        ("target (vision, taught) vs the taught place (truth)", result["target_vs_taught_place"]),
        ("end: true tool vs target", result["final_true_vs_target"]),
        ("end: true tool vs the taught place", result["final_true_vs_taught_place"]),
        ("end: the arm's REPORTED tool vs target", result["final_reported_vs_target"]),
    ]
    w = max(len(k) for k, _ in rows)
    lines = [f"{'':{w}}  {'mm':>9}  {'deg':>8}"]
    lines += [f"{k:{w}}  {v['mm']:9.3f}  {v['deg']:8.3f}" for k, v in rows]
    settle = result["settling_s"]
    lines.append(
        f"converged: {'yes' if result['converged'] else 'NO'}; within {BOUND_MM} mm / "
        f"{BOUND_DEG}° (the loop's estimate) from "
        f"{'never' if settle is None else f'{settle:.2f} s'}; run {result['seconds']:.2f} s; "
        f"gate {r.get('state')}{' (' + r['fault'] + ')' if r.get('fault') else ''}"
    )
    return "\n".join(lines)


def main(args) -> int:
    """`tracker demo --closed-loop`: the run above against a simulator it starts; prints
    the table, writes the trajectory, the plot and the JSON result where asked. Exit 0
    when the tool truly ended within the bounds of the target, 1 otherwise."""
    import json
    import signal
    import sys
    from dataclasses import replace
    from pathlib import Path

    from tracker.app import logs
    from tracker.app.demo import demo_config, start_simulator, stop_simulator
    from tracker.app.files import write_all
    from tracker.app.servo import _progress, write_trace

    def interrupted(signum, _frame):
        # SIGTERM as Ctrl-C: the simulator and the streaming process are stopped on the
        # way out (the default action would leave the simulator running).
        raise KeyboardInterrupt(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, interrupted)
    cfg = demo_config(args.config, args.host, args.port)
    # Nothing to look at but the table and the plot: the CPU goes to the loop.
    cfg = replace(cfg, view=replace(cfg.view, enabled=False))
    if cfg.servo is None:
        raise InputError(f"{cfg.path}: demo --closed-loop needs a [servo] section")
    logs.configure(cfg.log_level)
    plan = Plan(timeout_s=args.seconds or Plan.timeout_s)
    sim = start_simulator(args.host)
    last: list[float] = []
    try:
        result = run(cfg, plan, on_sample=lambda s: _progress(s, last))
    finally:
        stop_simulator(sim)
    print(table(result), flush=True)
    note = write_trace(result["trace"], Path(args.trajectory) if args.trajectory else None,
                       Path(args.plot) if args.plot else None,
                       "tracker demo --closed-loop: from 5 cm / 10° to a vision-taught target, "
                       "5 mm / 1° kinematic error")  # fmt: skip
    if note:
        print(f"tracker demo: {note}", file=sys.stderr)
    if args.json:
        body = {k: v for k, v in result.items() if k != "trace"}
        write_all({Path(args.json): (json.dumps(body, indent=1) + "\n").encode()})
    f = result["final_true_vs_target"]
    return 0 if f["mm"] <= BOUND_MM and f["deg"] <= BOUND_DEG else 1

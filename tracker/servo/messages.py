"""The ``tracker.servo/1`` status message, on ``<p>/<cell>/servo``: what the servo loop
is doing, built from the plain dict its ``report()`` returns.

The report (every key required; SI units; the loop produces exactly these)::

    {"camera": str,             # the cell: the camera name, as in the pose keys
     "run_id": str,             # 16 lowercase hex digits, new at every servo start
     "t_ns": int,               # when the report was made, time.monotonic_ns()
     "time_unix_ns": int,       # the same instant, time.time_ns()
     "state": "armed" | "holding" | "stopped",
     "fault": str | None,       # why it stopped (latched until re-armed); None unless stopped
     "reason": str | None,      # why it holds this cycle (e.g. "stale_pose"); None when armed
     "target": Target | None,   # tracker.servo.targets.Target, as received/configured
     "T_base_target": 4×4 | None,  # that target in the base frame (resolve), if placed
     "error_m": float | None,   # distance of the measured tool from T_base_target (m)
     "error_rad": float | None, # angle between them (rad)
     "command": Command,        # tracker.servo.command.Command of the last cycle
     "cycles": int, "late_cycles": int, "stops": int,
     "commands": {kind: int},   # cycles by CommandKind value (idle, speed, servo, stop)
     "latency_ms": {"n": int, "p50": float, "p99": float}}  # capture → command sent,
                                  # over the streaming process's window (its last 1000
                                  # commands); p50/p99 absent or None when n is 0

:func:`servo_message` turns it into the message (lengths in mm, angles in degrees,
latency percentiles in ms; ``docs/servo.md`` has the table) and refuses a report that
lacks a key or carries a non-finite number (ValueError naming the key): the status of a
safety-relevant loop is never half-filled. :func:`validate_servo` checks a received one.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from tracker.checks import brief, number_problem, numbers_problem, rigid_problem
from tracker.servo.command import Command, CommandKind
from tracker.servo.targets import MAX_INT, Target, frame_problem
from tracker.transforms import quat_xyzw

SERVO_SCHEMA = "tracker.servo/1"
STATES = ("armed", "holding", "stopped")
KINDS = tuple(k.value for k in CommandKind)
_RUN_ID = re.compile(r"[0-9a-f]{16}")
_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
#: Longest fault or reason text (characters).
MAX_TEXT = 256
REPORT_KEYS = (
    "camera", "run_id", "t_ns", "time_unix_ns", "state", "fault", "reason", "target",
    "T_base_target", "error_m", "error_rad", "command", "cycles", "late_cycles", "stops",
    "commands", "latency_ms",
)  # fmt: skip
_COUNTERS = ("cycles", "late_cycles", "stops")


def servo_keys(prefix: str, camera: str) -> dict[str, str]:
    """The servo's Zenoh keys for one cell (``camera``: its name, as in
    :func:`tracker.schema.keys`): ``target`` (``tracker.target/1`` in), ``servo`` (this
    message out)."""
    return {"target": f"{prefix}/{camera}/target", "servo": f"{prefix}/{camera}/servo"}


def _latency_part(latency: Any) -> dict:
    """p50, p99 (ms) and n of the streaming process's window; the percentiles null when
    n is 0. ValueError for a negative or non-finite number."""
    if not isinstance(latency, dict):
        raise ValueError(f"latency_ms: expected a dict with n, p50, p99, got {brief(latency)}")
    n = latency.get("n", 0)
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise ValueError(f"latency_ms.n: expected an integer ≥ 0, got {brief(n)}")
    if n == 0:
        return {"p50": None, "p99": None, "n": 0}
    out = {}
    for k in ("p50", "p99"):
        v = latency.get(k)
        if (p := number_problem(v)) is not None or v < 0:
            raise ValueError(f"latency_ms.{k}: {p or f'{v} < 0'}")
        out[k] = float(v)
    return {**out, "n": n}


def _target_part(target: Target | None, T_base_target: Any) -> dict | None:
    if target is None:
        return None
    placed = None
    if T_base_target is not None:
        if (p := rigid_problem(T_base_target)) is not None:
            raise ValueError(f"T_base_target: {p}")
        T = np.asarray(T_base_target, dtype=np.float64)
        placed = {"position": T[:3, 3].tolist(), "quaternion_xyzw": quat_xyzw(T[:3, :3]),
                  "T_base_tool": T.tolist()}  # fmt: skip
    return {"frame": target.frame, "source": target.source, "seq": int(target.seq),
            "base": placed}  # fmt: skip


def _error_part(report: dict) -> dict | None:
    e_m, e_rad = report["error_m"], report["error_rad"]
    if e_m is None and e_rad is None:
        return None
    for key, v in (("error_m", e_m), ("error_rad", e_rad)):
        if (p := number_problem(v)) is not None:
            raise ValueError(f"{key}: {p}")
    return {"translation_mm": float(e_m) * 1e3, "rotation_deg": math.degrees(float(e_rad))}


def _command_part(cmd: Any) -> dict:
    if not isinstance(cmd, Command):
        raise ValueError(f"command: expected a Command, got {brief(cmd)}")
    if (p := numbers_problem(cmd.twist, (6,))) is not None:
        raise ValueError(f"command.twist: {p}")
    if (p := number_problem(cmd.acceleration)) is not None:
        raise ValueError(f"command.acceleration: {p}")
    return {"kind": CommandKind(cmd.kind).value,
            "twist": np.asarray(cmd.twist, dtype=np.float64).tolist(),
            "acceleration": float(cmd.acceleration), "reason": cmd.reason}  # fmt: skip


def servo_message(report: dict) -> dict:
    """The ``tracker.servo/1`` message of a loop report (module docstring); ValueError
    naming the key for a missing key or a bad value."""
    missing = [k for k in REPORT_KEYS if k not in report]
    if missing:
        raise ValueError(f"servo report: missing {', '.join(missing)}")
    commands = report["commands"]
    if not isinstance(commands, dict) or not set(commands) <= set(KINDS):
        raise ValueError(f"servo report: commands: expected a dict by {', '.join(KINDS)}")
    msg = {
        "schema": SERVO_SCHEMA,
        "camera": report["camera"],
        "run_id": report["run_id"],
        "t_ns": report["t_ns"],
        "time_unix_ns": report["time_unix_ns"],
        "state": report["state"],
        "fault": report["fault"],
        "reason": report["reason"],
        "target": _target_part(report["target"], report["T_base_target"]),
        "error": _error_part(report),
        "command": _command_part(report["command"]),
        "counters": {
            **{k: report[k] for k in _COUNTERS},
            "commands": {k: commands.get(k, 0) for k in KINDS},  # StrEnum keys match too
        },
        "latency_ms": _latency_part(report["latency_ms"]),
    }
    problems = validate_servo(msg)
    if problems:
        raise ValueError(f"servo report: {problems[0]}")
    return msg


# ----------------------------------------------------------------------------- checks


def _count_problem(key: str, v: Any) -> str | None:
    if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= MAX_INT:
        return f"{key}: expected an integer 0 to 2^63 − 1, got {brief(v)}"
    return None


def _text_problem(key: str, v: Any) -> str | None:
    if v is None or (isinstance(v, str) and 0 < len(v) <= MAX_TEXT):
        return None
    return f"{key}: expected null or a text of 1–{MAX_TEXT} characters, got {brief(v)}"


def _header_problems(msg: dict) -> list[str]:
    errs = []
    if msg.get("schema") != SERVO_SCHEMA:
        errs.append(f"schema: expected {SERVO_SCHEMA!r}, got {brief(msg.get('schema'))}")
    if not isinstance(msg.get("camera"), str) or not _NAME.fullmatch(msg["camera"]):
        errs.append(
            f"camera: expected 1–64 letters, digits, - or _, got {brief(msg.get('camera'))}"
        )
    if not isinstance(msg.get("run_id"), str) or not _RUN_ID.fullmatch(msg["run_id"]):
        errs.append(f"run_id: {brief(msg.get('run_id'))} (expected 16 lowercase hex digits)")
    errs += [p for k in ("t_ns", "time_unix_ns") if (p := _count_problem(k, msg.get(k)))]
    return errs


def _state_problems(msg: dict) -> list[str]:
    state = msg.get("state")
    if state not in STATES:
        return [f"state: expected one of {', '.join(STATES)}, got {brief(state)}"]
    errs = [p for k in ("fault", "reason") if (p := _text_problem(k, msg.get(k)))]
    if errs:
        return errs
    if (state == "stopped") != (msg.get("fault") is not None):
        errs.append(f"fault: given exactly when stopped (state {state})")
    if state == "armed" and msg.get("reason") is not None:
        errs.append("reason: null when armed (it says why the loop holds)")
    return errs


def _target_problems(target: Any) -> list[str]:
    if target is None:
        return []
    if not isinstance(target, dict):
        return [f"target: expected an object or null, got {brief(target)}"]
    errs = []
    if (p := frame_problem(target.get("frame"))) is not None:
        errs.append(f"target.frame: {p}")
    if target.get("source") not in ("config", "file", "stream"):
        errs.append(
            f"target.source: expected config, file or stream, got {brief(target.get('source'))}"
        )
    if (p := _count_problem("target.seq", target.get("seq"))) is not None:
        errs.append(p)
    base = target.get("base")
    if base is not None:
        if not isinstance(base, dict):
            return [*errs, f"target.base: expected an object or null, got {brief(base)}"]
        if (p := rigid_problem(base.get("T_base_tool"))) is not None:
            errs.append(f"target.base.T_base_tool: {p}")
        for key, n in (("position", 3), ("quaternion_xyzw", 4)):
            if (p := numbers_problem(base.get(key), (n,))) is not None:
                errs.append(f"target.base.{key}: {p}")
    return errs


def _numbers_in(obj: Any, path: str, keys: tuple[str, ...], nullable: bool) -> list[str]:
    if not isinstance(obj, dict):
        return [f"{path}: expected an object, got {brief(obj)}"]
    return [
        f"{path}.{k}: {p}"
        for k in keys
        if not (nullable and obj.get(k) is None) and (p := number_problem(obj.get(k)))
    ]


def _command_problems(cmd: Any) -> list[str]:
    if not isinstance(cmd, dict):
        return [f"command: expected an object, got {brief(cmd)}"]
    errs = []
    if cmd.get("kind") not in KINDS:
        errs.append(
            f"command.kind: expected one of {', '.join(KINDS)}, got {brief(cmd.get('kind'))}"
        )
    if (p := numbers_problem(cmd.get("twist"), (6,))) is not None:
        errs.append(f"command.twist: {p}")
    if (p := number_problem(cmd.get("acceleration"))) is not None:
        errs.append(f"command.acceleration: {p}")
    if (p := _text_problem("command.reason", cmd.get("reason"))) is not None:
        errs.append(p)
    return errs


def _counter_problems(counters: Any) -> list[str]:
    if not isinstance(counters, dict):
        return [f"counters: expected an object, got {brief(counters)}"]
    errs = [p for k in _COUNTERS if (p := _count_problem(f"counters.{k}", counters.get(k)))]
    by_kind = counters.get("commands")
    if not isinstance(by_kind, dict) or set(by_kind) != set(KINDS):
        return [*errs, f"counters.commands: expected an object of {', '.join(KINDS)}"]
    errs += [p for k in KINDS if (p := _count_problem(f"counters.commands.{k}", by_kind[k]))]
    return errs


def validate_servo(msg: Any) -> list[str]:
    """Problems with a received ``tracker.servo/1`` message (empty if it follows
    ``docs/servo.md``); never raises, whatever ``msg`` is."""
    if not isinstance(msg, dict):
        return ["not a JSON object"]
    errs = _header_problems(msg) + _state_problems(msg) + _target_problems(msg.get("target"))
    error = msg.get("error")
    if error is not None:
        errs += _numbers_in(error, "error", ("translation_mm", "rotation_deg"), False)
    errs += _command_problems(msg.get("command")) + _counter_problems(msg.get("counters"))
    latency = msg.get("latency_ms")
    errs += _numbers_in(latency, "latency_ms", ("p50", "p99"), True)
    if isinstance(latency, dict) and (p := _count_problem("latency_ms.n", latency.get("n"))):
        errs.append(p)
    return errs

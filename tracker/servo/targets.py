"""Where the tool should go: the servo's target, from the config, a taught file, or a
stream of ``tracker.target/1`` messages, in one of three frames.

A :class:`Target` is a tool pose ``T_frame_tool*`` in its ``frame``:

* ``"base"``: the robot base frame, used as it is;
* ``"rect"``: the base rectangle's frame (what ``tracker calibrate extrinsics``
  measures: the base frame at the rectangle's centre unless composed), through a
  configured ``T_base_rect`` (identity by default);
* ``"tool:<camera>"``: relative to another tracked mark, ``T_base_tool* = T_base_other
  @ T_other_tool*`` with the other mark's newest ok pose (on ``<p>/<camera>/pose``).

:func:`resolve` turns one into the ``T_base_tool*`` the law servos to (or says why it
cannot this cycle). :func:`target_from_message` reads the message strictly;
:func:`target_message` writes it. :func:`pose_mean` is the SE(3) mean of a set of
poses with their spread (``tracker servo teach``). Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tracker._types import F64
from tracker.checks import brief, numbers_problem, rigid_problem
from tracker.transforms import R_from_quat, pose_error, quat_xyzw

TARGET_SCHEMA = "tracker.target/1"
#: The frames a target may be in (``tool:<camera>`` is :data:`TOOL_PREFIX` + a name).
BASE, RECT, TOOL_PREFIX = "base", "rect", "tool:"
#: A camera name as the config allows it (letters, digits, - and _), at most 64 long.
_CAMERA = re.compile(r"[A-Za-z0-9_-]{1,64}")
#: Integers of a message (seq, t_ns): int64 ≥ 0, as ``time.monotonic_ns()`` is.
MAX_INT = 2**63 - 1
#: A quaternion's norm within this of 1 (as the pose message's); its position and matrix,
#: when both are given, agree to ``POSITION_AGREE_M`` and ``1 − |q·q_R| ≤ QUAT_AGREE``.
QUAT_NORM_TOL, POSITION_AGREE_M, QUAT_AGREE = 1e-6, 1e-6, 1e-9
_MESSAGE_KEYS = {"schema", "frame", "seq", "t_ns", "position", "quaternion_xyzw", "matrix"}


def frame_problem(frame: object) -> str | None:
    """Why ``frame`` is not ``"base"``, ``"rect"`` or ``"tool:<camera>"``, or None."""
    if frame in (BASE, RECT):
        return None
    if isinstance(frame, str) and frame.startswith(TOOL_PREFIX):
        if _CAMERA.fullmatch(frame.removeprefix(TOOL_PREFIX)):
            return None
        return f"{brief(frame)}: the camera after tool: must be 1–64 letters, digits, - or _"
    return f"expected base, rect or tool:<camera>, got {brief(frame)}"


def other_camera(frame: str) -> str | None:
    """The camera of a ``tool:<camera>`` frame, None for ``base`` and ``rect``."""
    return frame.removeprefix(TOOL_PREFIX) if frame.startswith(TOOL_PREFIX) else None


@dataclass(frozen=True)
class Target:
    """A target tool pose in its frame.

    T_frame_tool: (4, 4) ``T_<frame>_tool*``, metres; in the base frame (``frame ==
    "base"``) it is ``T_base_tool*`` itself. frame: ``"base"``, ``"rect"`` or
    ``"tool:<camera>"`` (module docstring). source: where it came from — ``"config"``
    (a pose or matrix in the config), ``"file"`` (a taught file), ``"stream"`` (a
    ``tracker.target/1`` message). seq: the message's sequence number (0 otherwise).
    t_ns: the message's stamp, ns of the sender's ``time.monotonic_ns()`` (0 otherwise).
    """

    T_frame_tool: F64
    frame: str = BASE
    source: str = "config"
    seq: int = 0
    t_ns: int = 0


@dataclass(frozen=True)
class TargetSpec:
    """The ``[servo.target]`` config table, checked (``tracker.app.servo_config``).

    source: ``"fixed"`` (:attr:`target` is the target) or ``"stream"`` (targets come as
    ``tracker.target/1`` on :attr:`key`; None: ``<p>/<camera>/target``, the lead's
    default). T_base_rect: (4, 4) the base rectangle in the base frame, for targets in
    the ``rect`` frame. max_age_s: for a ``tool:<camera>`` target, the other mark's pose
    is used only while at most this old (s). file: the taught file it was read from.
    """

    source: str
    target: Target | None = None
    T_base_rect: F64 = field(default_factory=lambda: np.eye(4))
    key: str | None = None
    max_age_s: float = 0.1
    file: Path | None = None


@dataclass(frozen=True)
class MarkPose:
    """Another mark's newest ok pose: T_base_tool (4, 4), when captured (ns, the clock
    of the loop), its seq."""

    T_base_tool: F64
    t_capture_ns: int
    seq: int = 0


def resolve(
    target: Target,
    T_base_rect: F64,
    marks: Mapping[str, MarkPose],
    now_ns: int,
    max_age_s: float = 0.1,
) -> tuple[F64 | None, str | None]:
    """``(T_base_tool*, None)`` for this cycle, or ``(None, reason)`` when a relative
    target cannot be placed: ``no_mark_pose`` (no ok pose of the other mark yet),
    ``mark_stale`` (its newest is older than ``max_age_s`` at ``now_ns``).
    T_base_rect (4, 4); marks: the newest ok pose of each other camera by name."""
    if target.frame == BASE:
        return target.T_frame_tool, None
    if target.frame == RECT:
        return T_base_rect @ target.T_frame_tool, None
    other = marks.get(other_camera(target.frame) or "")
    if other is None:
        return None, "no_mark_pose"
    # A pose from the future (the other host's clock ahead) is as unusable as an old one.
    if abs(now_ns - other.t_capture_ns) > max_age_s * 1e9:
        return None, "mark_stale"
    return other.T_base_tool @ target.T_frame_tool, None


# ----------------------------------------------------------------------------- message


def target_message(T_frame_tool: F64, frame: str = BASE, seq: int = 0, t_ns: int = 0) -> dict:
    """The ``tracker.target/1`` message of a target (both forms of the pose)."""
    T = np.asarray(T_frame_tool, dtype=np.float64)
    return {
        "schema": TARGET_SCHEMA,
        "frame": frame,
        "seq": int(seq),
        "t_ns": int(t_ns),
        "position": T[:3, 3].tolist(),
        "quaternion_xyzw": quat_xyzw(T[:3, :3]),
        "matrix": T.tolist(),
    }


def _int_problem(msg: dict, key: str) -> str | None:
    v = msg.get(key, 0)
    if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= MAX_INT:
        return f"{key}: expected an integer 0 to 2^63 − 1, got {brief(v)}"
    return None


def _header_problem(msg: Any) -> str | None:
    """The schema, the keys, the frame and the integers of a message."""
    if not isinstance(msg, dict):
        return f"expected a JSON object, got {brief(msg)}"
    schema = msg.get("schema")
    if schema != TARGET_SCHEMA:
        if isinstance(schema, str) and schema.startswith("tracker.target/"):
            return f"schema: {brief(schema)} is another version (this reads {TARGET_SCHEMA})"
        return f"schema: expected {TARGET_SCHEMA!r}, got {brief(schema)}"
    unknown = sorted(str(k)[:40] for k in msg if k not in _MESSAGE_KEYS)
    if unknown:
        return f"unknown field {unknown[0]!r} (known: {', '.join(sorted(_MESSAGE_KEYS))})"
    if (p := frame_problem(msg.get("frame"))) is not None:
        return f"frame: {p}"
    return _int_problem(msg, "seq") or _int_problem(msg, "t_ns")


def _pose_of(msg: dict) -> F64:
    """The pose of a message whose header checks: ValueError naming the field."""
    has_m, has_p, has_q = (k in msg for k in ("matrix", "position", "quaternion_xyzw"))
    if has_p != has_q:
        raise ValueError("position and quaternion_xyzw: both or neither")
    if not (has_m or has_p):
        raise ValueError("no pose: give position + quaternion_xyzw, or matrix")
    T = None
    if has_m:
        if (p := rigid_problem(msg["matrix"])) is not None:
            raise ValueError(f"matrix: {p}")
        T = np.array(msg["matrix"], dtype=np.float64)
    if has_p:
        Tq = _pose_from_quaternion(msg["position"], msg["quaternion_xyzw"])
        if T is not None:
            dt, _ = pose_error(T, Tq)
            dq = 1.0 - abs(float(np.dot(quat_xyzw(T[:3, :3]), quat_xyzw(Tq[:3, :3]))))
            if dt > POSITION_AGREE_M or dq > QUAT_AGREE:
                raise ValueError("matrix: not the pose of position and quaternion_xyzw")
        T = Tq
    return T


def _pose_from_quaternion(position: Any, q: Any) -> F64:
    if (p := numbers_problem(position, (3,))) is not None:
        raise ValueError(f"position: {p}")
    if (p := numbers_problem(q, (4,))) is not None:
        raise ValueError(f"quaternion_xyzw: {p}")
    norm = math.hypot(*(float(x) for x in q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ValueError(f"quaternion_xyzw: norm {norm:.9g}, not 1 (a rotation has norm 1)")
    T = np.eye(4)
    T[:3, :3] = R_from_quat(np.array(q, dtype=np.float64))
    T[:3, 3] = np.array(position, dtype=np.float64)
    if (p := rigid_problem(T)) is not None:
        raise ValueError(f"position: {p}")
    return T


def target_from_message(msg: Any) -> Target:
    """A received ``tracker.target/1`` message (decoded JSON) as a stream
    :class:`Target`; ValueError with a one-line reason, nothing else, whatever ``msg``
    is. Checked: the schema name and version, no unknown field, the frame (base, rect,
    tool:<camera>), seq and t_ns (int 0 … 2^63 − 1, default 0), the pose — position (m)
    + unit quaternion (x, y, z, w), or a rigid 4×4 ``matrix``, or both agreeing —
    finite, the rotation a rotation, translation within ±1 km."""
    if (p := _header_problem(msg)) is not None:
        raise ValueError(p)
    T = _pose_of(msg)
    return Target(T, msg["frame"], "stream", msg.get("seq", 0), msg.get("t_ns", 0))


# ----------------------------------------------------------------------------- teach


@dataclass(frozen=True)
class PoseMean:
    """The SE(3) mean of N poses and how far they are from it.

    T: (4, 4) the mean (arithmetic mean translation; chordal L2 mean rotation: the
    rotation nearest ΣRᵢ in the Frobenius norm). n: poses averaged. max_mm, rms_mm: the
    largest and RMS distance of a pose's origin from the mean's (mm); max_deg, rms_deg:
    of its rotation angle from the mean rotation (degrees).
    """

    T: F64
    n: int
    max_mm: float
    rms_mm: float
    max_deg: float
    rms_deg: float


def pose_mean(poses: Sequence[F64] | F64) -> PoseMean:
    """The :class:`PoseMean` of poses (N, 4, 4) of one frame; ValueError for none, or
    for rotations spread so widely (about 180° apart) that no mean is defined."""
    Ts = np.asarray(poses, dtype=np.float64)
    if Ts.ndim != 3 or Ts.shape[1:] != (4, 4) or len(Ts) == 0:
        raise ValueError(f"pose_mean: expected (N, 4, 4) with N ≥ 1, got {Ts.shape}")
    if not np.all(np.isfinite(Ts)):
        raise ValueError("pose_mean: the poses contain NaN or infinity")
    t = Ts[:, :3, 3].mean(axis=0)
    M = Ts[:, :3, :3].sum(axis=0)
    U, s, Vt = np.linalg.svd(M)
    # ΣRᵢ of rotations within 90° of one another has no small singular value; one near
    # zero means they straddle half a turn and the "mean" is arbitrary.
    if s[-1] < 1e-6 * len(Ts):
        raise ValueError("pose_mean: rotations too far apart for a mean")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    T = np.eye(4)
    T[:3, :3] = U @ D @ Vt
    T[:3, 3] = t
    dt, dr = pose_error(T[None], Ts)
    dt_mm, dr_deg = dt * 1e3, np.degrees(dr)
    return PoseMean(
        T=T,
        n=len(Ts),
        max_mm=float(dt_mm.max()),
        rms_mm=float(np.sqrt(np.mean(dt_mm**2))),
        max_deg=float(dr_deg.max()),
        rms_deg=float(np.sqrt(np.mean(dr_deg**2))),
    )

"""The ``tracker.pose/1`` message: one JSON object per frame, per camera.

::

    {"schema": "tracker.pose/1", "camera": str,
     "run_id": str,         # 16 hex digits, new at every daemon start (see new_run_id)
     "seq": int,            # frame number of this run: restarts with the daemon
     "t_capture_ns": int,   # capture, time.monotonic_ns() of the tracker's host
     "t_publish_ns": int,   # publication, same clock
     "status": "ok" | "degraded" | "ambiguous" | "lost",
     "T_cam_tool": 4×4 | null, "T_base_tool": 4×4 | null,
     "position": [x, y, z] | null,          # of T_base_tool when known, else of T_cam_tool
     "quaternion_xyzw": [x, y, z, w] | null,
     "frame": "base" | "camera" | null,     # which of the two position/quaternion are in
     "vertices_px": [[u, v] × 3] | null,     # P0, P1, P2 in the distorted image
     "candidates": [4×4, ...],              # T_cam_tool of every candidate when ambiguous
     "quality": {...}}                      # singularity record, residuals, scores

Matrices are nested lists, row-major, metres. Nothing chosen silently: ``ambiguous``
carries no pose, only candidates. The daemon's periodic ``tracker.status/1`` message
starts with the same ``camera`` and ``run_id`` (:func:`status_header`). Every field is in
``docs/pose-schema.md``.
"""

from __future__ import annotations

import json
import re
import secrets
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from tracker.transforms import quat_xyzw

if TYPE_CHECKING:
    from tracker.pipeline import PoseResult

SCHEMA = "tracker.pose/1"
STATUS_SCHEMA = "tracker.status/1"
DEFAULT_PREFIX = "tracker"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class Status(StrEnum):
    """What a frame gave: a pose (``OK``, or ``DEGRADED`` — near a singular
    configuration or a weak detection), candidates only (``AMBIGUOUS``), nothing (``LOST``)."""

    OK = "ok"
    DEGRADED = "degraded"
    AMBIGUOUS = "ambiguous"
    LOST = "lost"

    @property
    def chosen(self) -> bool:
        """A pose was chosen."""
        return self in (Status.OK, Status.DEGRADED)


STATUSES = tuple(s.value for s in Status)

_RUN_ID = re.compile(r"[0-9a-f]{16}")


def new_run_id() -> str:
    """A fresh run id: 16 random lowercase hex digits (64 bits), made once per daemon
    start, so a restart (after which ``seq`` starts again) shows as a new id."""
    return secrets.token_hex(8)


#: The run id of messages built without one (``tracker replay``: one run per process).
PROCESS_RUN_ID = new_run_id()


def keys(prefix: str, camera: str) -> dict[str, str]:
    """The Zenoh keys of one camera's daemon (see ``docs/pose-schema.md``)."""
    base = f"{prefix}/{camera}"
    return {
        "pose": f"{base}/pose",
        "status": f"{base}/status",
        "alive": f"{base}/alive",
        "robot": f"{base}/robot",
        "latest": f"{base}/pose/latest",
        "calibration": f"{base}/calibration",
    }


def listed(a: np.ndarray | None) -> list | None:
    """An array as nested lists of floats (JSON), None as None."""
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def pose_message(
    result: PoseResult, camera: str, t_publish_ns: int, run_id: str = PROCESS_RUN_ID
) -> dict:
    """The message for a :class:`tracker.pipeline.PoseResult`; ``run_id`` is the daemon's
    (:func:`new_run_id`)."""
    # The published pose is in the base frame when the extrinsics are known.
    if result.T_base_tool is not None:
        T_frame_tool, frame = result.T_base_tool, "base"
    elif result.T_cam_tool is not None:
        T_frame_tool, frame = result.T_cam_tool, "camera"
    else:
        T_frame_tool, frame = None, None
    return {
        "schema": SCHEMA,
        "camera": camera,
        "run_id": run_id,
        "seq": int(result.seq),
        "t_capture_ns": int(result.t_capture_ns),
        "t_publish_ns": int(t_publish_ns),
        "status": str(result.status),
        "T_cam_tool": listed(result.T_cam_tool),
        "T_base_tool": listed(result.T_base_tool),
        "position": None if T_frame_tool is None else np.asarray(T_frame_tool)[:3, 3].tolist(),
        "quaternion_xyzw": None
        if T_frame_tool is None
        else quat_xyzw(np.asarray(T_frame_tool)[:3, :3]),
        "frame": frame,
        "vertices_px": listed(result.vertices_px),
        "candidates": [listed(c) for c in result.candidates],
        "quality": result.quality,
    }


def status_header(camera: str, run_id: str, t_ns: int, time_unix_ns: int) -> dict:
    """The fields a ``tracker.status/1`` message starts with: ``t_ns`` when it was made
    (``time.monotonic_ns()`` of the daemon's host, the clock of the pose times) and
    ``time_unix_ns`` (``time.time_ns()``, wall clock: comparable across hosts as far as
    their clocks agree)."""
    return {"schema": STATUS_SCHEMA, "camera": camera, "run_id": run_id, "t_ns": int(t_ns),
            "time_unix_ns": int(time_unix_ns)}  # fmt: skip


def encode(msg: dict) -> bytes:
    """Compact JSON bytes (NaN and infinity refused: JSON has none)."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


def _is_matrix4(v: Any) -> bool:
    return (
        isinstance(v, list)
        and len(v) == 4
        and all(isinstance(r, list) and len(r) == 4 for r in v)
        and all(isinstance(x, int | float) and not isinstance(x, bool) for r in v for x in r)
    )


def _field_problems(msg: dict, schema: str, fields: tuple[tuple[str, type], ...]) -> list[str]:
    """The schema name, the run id and the typed ``fields`` of a message."""
    errs = []
    if msg.get("schema") != schema:
        errs.append(f"schema is {msg.get('schema')!r}")
    run_id = msg.get("run_id")
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        errs.append(f"run_id: {run_id!r} (expected 16 lowercase hex digits)")
    for key, kind in fields:
        v = msg.get(key)
        if not isinstance(v, kind) or isinstance(v, bool):
            errs.append(f"{key}: {v!r}")
    return errs


def validate(msg: Any) -> list[str]:
    """Problems with a received ``tracker.pose/1`` message (empty if it follows the schema)."""
    if not isinstance(msg, dict):
        return ["not a JSON object"]
    errs = _field_problems(
        msg, SCHEMA,
        (("camera", str), ("seq", int), ("t_capture_ns", int), ("t_publish_ns", int),
         ("status", str)),
    )  # fmt: skip
    if msg.get("status") not in STATUSES:
        errs.append(f"status: {msg.get('status')!r}")
    for key in ("T_cam_tool", "T_base_tool"):
        v = msg.get(key, "absent")
        if v is not None and not _is_matrix4(v):
            errs.append(f"{key}: not 4×4 numbers or null")
    chosen = msg.get("status") in (Status.OK, Status.DEGRADED)
    if chosen != (msg.get("T_cam_tool") is not None):
        errs.append("T_cam_tool must be present exactly when status is ok or degraded")
    if msg.get("status") == Status.AMBIGUOUS and not msg.get("candidates"):
        errs.append("ambiguous without candidates")
    if not isinstance(msg.get("quality"), dict):
        errs.append("quality: not an object")
    if msg.get("frame") not in ("base", "camera", None):
        errs.append(f"frame: {msg.get('frame')!r}")
    return errs


def validate_status(msg: Any) -> list[str]:
    """Problems with the header of a received ``tracker.status/1`` message (empty if
    fine); the counters after it are informative and not checked."""
    if not isinstance(msg, dict):
        return ["not a JSON object"]
    return _field_problems(
        msg, STATUS_SCHEMA, (("camera", str), ("t_ns", int), ("time_unix_ns", int))
    )


@dataclass(frozen=True)
class Pose:
    """One ``tracker.pose/1`` message, matrices as arrays.

    ``position`` (m) and ``quaternion_xyzw`` are of the tool in ``frame``: ``"base"``
    (``T_base_tool``) when the daemon knows its extrinsics, else ``"camera"``
    (``T_cam_tool``); all three are None when no pose was chosen.

    ``run_id`` names the daemon's run: ``seq`` counts frames within one run and starts
    again when the daemon restarts, so a pose whose ``run_id`` differs from the previous
    one's comes from a new run (its continuity, its ``seq`` and its clock offsets are new).
    """

    camera: str
    run_id: str
    seq: int
    t_capture_ns: int
    t_publish_ns: int
    status: Status
    frame: str | None
    T_cam_tool: np.ndarray | None
    T_base_tool: np.ndarray | None
    position: np.ndarray | None
    quaternion_xyzw: np.ndarray | None
    candidates: list[np.ndarray]
    quality: dict
    raw: dict

    @property
    def ok(self) -> bool:
        """A pose was chosen (status ok or degraded)."""
        return self.T_cam_tool is not None

    @classmethod
    def from_message(cls, msg: dict) -> Pose:
        """Parse a message dict; ValueError if it does not follow ``tracker.pose/1``."""
        problems = validate(msg)
        if problems:
            raise ValueError(f"not a valid {SCHEMA} message: {problems[0]}")

        def arr(v):
            return None if v is None else np.array(v, dtype=np.float64)

        return cls(
            camera=msg["camera"], run_id=msg["run_id"], seq=msg["seq"],
            t_capture_ns=msg["t_capture_ns"], t_publish_ns=msg["t_publish_ns"],
            status=Status(msg["status"]),
            frame=msg.get("frame"),
            T_cam_tool=arr(msg.get("T_cam_tool")), T_base_tool=arr(msg.get("T_base_tool")),
            position=arr(msg.get("position")), quaternion_xyzw=arr(msg.get("quaternion_xyzw")),
            candidates=[np.array(c) for c in msg.get("candidates", [])],
            quality=msg.get("quality", {}), raw=msg,
        )  # fmt: skip


ROBOT_POSE_SCHEMA = "tracker.robot_pose/1"


def robot_pose_from_message(msg: Any) -> tuple[float, np.ndarray]:
    """``(t_s, T_base_tcp)`` of a ``tracker.robot_pose/1`` message::

        {"schema": "tracker.robot_pose/1", "t_s": float, "T_base_tcp": 4×4}

    ``t_s``: when the pose was measured, in seconds on the sender's own steady clock
    (any epoch; the tracker maps it onto its clock by the least-delayed message).
    ValueError naming what is wrong."""
    from tracker.transforms import rigid_problem

    if not isinstance(msg, dict) or msg.get("schema") != ROBOT_POSE_SCHEMA:
        raise ValueError(f"not a {ROBOT_POSE_SCHEMA} message")
    t_s = msg.get("t_s")
    if not isinstance(t_s, int | float) or isinstance(t_s, bool) or not np.isfinite(t_s):
        raise ValueError(f"t_s: expected a finite number, got {t_s!r}")
    problem = rigid_problem(msg.get("T_base_tcp"))
    if problem is not None:
        raise ValueError(f"T_base_tcp: {problem}")
    return float(t_s), np.array(msg["T_base_tcp"], dtype=np.float64)

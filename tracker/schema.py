"""The ``tracker.pose/1`` message: one JSON object per frame, per camera.

::

    {"schema": "tracker.pose/1", "camera": str, "seq": int,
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
carries no pose, only candidates.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from tracker.transforms import quat_xyzw

SCHEMA = "tracker.pose/1"
STATUSES = ("ok", "degraded", "ambiguous", "lost")


def _m(a: np.ndarray | None) -> list | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def pose_message(result: Any, camera: str, t_publish_ns: int) -> dict:
    """The message for a :class:`tracker.pipeline.PoseResult`."""
    T = result.T_base_tool if result.T_base_tool is not None else result.T_cam_tool
    frame = None
    if T is not None:
        frame = "base" if result.T_base_tool is not None else "camera"
    return {
        "schema": SCHEMA,
        "camera": camera,
        "seq": int(result.seq),
        "t_capture_ns": int(result.t_capture_ns),
        "t_publish_ns": int(t_publish_ns),
        "status": result.status,
        "T_cam_tool": _m(result.T_cam_tool),
        "T_base_tool": _m(result.T_base_tool),
        "position": None if T is None else np.asarray(T)[:3, 3].tolist(),
        "quaternion_xyzw": None if T is None else quat_xyzw(np.asarray(T)[:3, :3]),
        "frame": frame,
        "vertices_px": _m(result.vertices_px),
        "candidates": [_m(c) for c in result.candidates],
        "quality": result.quality,
    }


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


def validate(msg: Any) -> list[str]:
    """Problems with a received message (empty if it follows the schema)."""
    errs = []
    if not isinstance(msg, dict):
        return ["not a JSON object"]
    if msg.get("schema") != SCHEMA:
        errs.append(f"schema is {msg.get('schema')!r}")
    for key, kinds in (
        ("camera", str),
        ("seq", int),
        ("t_capture_ns", int),
        ("t_publish_ns", int),
        ("status", str),
    ):
        v = msg.get(key)
        if not isinstance(v, kinds) or isinstance(v, bool):
            errs.append(f"{key}: {v!r}")
    if msg.get("status") not in STATUSES:
        errs.append(f"status: {msg.get('status')!r}")
    for key in ("T_cam_tool", "T_base_tool"):
        v = msg.get(key, "absent")
        if v is not None and not _is_matrix4(v):
            errs.append(f"{key}: not 4×4 numbers or null")
    chosen = msg.get("status") in ("ok", "degraded")
    if chosen != (msg.get("T_cam_tool") is not None):
        errs.append("T_cam_tool must be present exactly when status is ok or degraded")
    if msg.get("status") == "ambiguous" and not msg.get("candidates"):
        errs.append("ambiguous without candidates")
    if not isinstance(msg.get("quality"), dict):
        errs.append("quality: not an object")
    return errs

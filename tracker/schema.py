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
     "vertex_cov_px": [2×2 × 3] | null,      # their covariance, undistorted px² (optional)
     "covariance": [36 numbers] | null,     # of position/quaternion: ROS PoseWithCovariance
     "candidates": [4×4, ...],              # T_cam_tool of every candidate when ambiguous
     "quality": {...}}                      # singularity record, residuals, scores

Matrices are nested lists, row-major, metres. Nothing chosen silently: ``ambiguous``
carries no pose, only candidates. The daemon's periodic ``tracker.status/1`` message
starts with the same ``camera`` and ``run_id`` (:func:`status_header`). Every field is in
``docs/pose-schema.md``.
"""

from __future__ import annotations

import json
import math
import re
import secrets
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from tracker import jit
from tracker.checks import brief, is_number, number_problem, numbers_problem, rigid_problem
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
        "vertex_cov_px": listed(result.vertex_cov_px),
        "covariance": _published_covariance(result, frame),
        "candidates": [listed(c) for c in result.candidates],
        "quality": result.quality,
    }


def _published_covariance(result: PoseResult, frame: str | None) -> list[float] | None:
    """The pose's covariance in ``frame`` as 36 numbers, row-major (ROS
    ``PoseWithCovariance.covariance``: x, y, z in m², then rotations about the frame's
    fixed X, Y, Z axes in rad²); None without one or where it is not finite (a direction
    nothing measures). In the base frame both blocks turn with the camera's rotation;
    the extrinsics' own uncertainty is not in it."""
    cov = result.covariance
    if cov is None or frame is None:
        return None
    cov = np.asarray(cov, dtype=np.float64)
    if jit.enabled():
        # One kernel for the finite test, the turn, the symmetry and the definiteness
        # test (measured 9 µs against the NumPy calls' 24); its Cholesky also refuses a pivot
        # lost to rounding (below 1e-14 of its diagonal), NumPy's only a non-positive one.
        base = frame == "base"
        T_cam = jit.array_arg(result.T_cam_tool)
        T_base = jit.array_arg(result.T_base_tool) if base else T_cam
        out = np.empty((6, 6))
        if _pose_kernels().published_cov_kernel(jit.array_arg(cov), T_base, T_cam, base, out):
            return None
        return out.ravel().tolist()
    if not np.all(np.isfinite(cov)):
        return None
    if frame == "base":
        R = np.asarray(result.T_base_tool)[:3, :3] @ np.asarray(result.T_cam_tool)[:3, :3].T
        B = np.zeros((6, 6))
        B[:3, :3] = B[3:, 3:] = R
        cov = B @ cov @ B.T
    cov = 0.5 * (cov + cov.T)
    try:  # what a receiver's validate() asks of it, with margin: positive definite
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return None  # nearly singular (a direction barely seen): rounded past definite
    return cov.ravel().tolist()


def status_header(camera: str, run_id: str, t_ns: int, time_unix_ns: int) -> dict:
    """The fields a ``tracker.status/1`` message starts with: ``t_ns`` when it was made
    (``time.monotonic_ns()`` of the daemon's host, the clock of the pose times) and
    ``time_unix_ns`` (``time.time_ns()``, wall clock: comparable across hosts as far as
    their clocks agree)."""
    return {"schema": STATUS_SCHEMA, "camera": camera, "run_id": run_id, "t_ns": int(t_ns),
            "time_unix_ns": int(time_unix_ns)}  # fmt: skip


def encode(msg: dict) -> bytes:
    """Compact JSON bytes (NaN and infinity refused: JSON has none)."""
    return _ENCODER.encode(msg).encode()


# One encoder for every message: json.dumps with these options builds one per call.
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


#: Largest payload a receiver parses (bytes); a pose message is about 1–3 kB.
MAX_MESSAGE_BYTES = 1 << 20
#: Most top-level fields, quality entries and candidates a pose message may have.
MAX_FIELDS, MAX_QUALITY, MAX_CANDIDATES = 64, 64, 64
#: Longest camera name, quality key and quality string value (characters).
MAX_NAME, MAX_TEXT = 256, 1024
#: Integers (seq, times in ns) are int64 ≥ 0, as ``time.monotonic_ns()`` is.
MAX_INT = 2**63 - 1
#: A chosen pose's ``position`` agrees with its matrix to this (m), its quaternion to
#: ``1 − |q·q_R| ≤ QUAT_AGREE`` (about 1e-4 rad); the quaternion has unit norm to 1e-6.
POSITION_AGREE_M, QUAT_AGREE, QUAT_NORM_TOL = 1e-6, 1e-9, 1e-6


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _finite_float(text: str) -> float:
    f = float(text)
    if not math.isfinite(f):
        raise ValueError(f"number {text[:20]} overflows a float")
    return f


def decode(payload: bytes | str) -> Any:
    """A received payload as JSON, strictly: ValueError (never anything else) if it is
    over :data:`MAX_MESSAGE_BYTES`, not UTF-8, not JSON, has NaN or Infinity (which
    Python's json reads but JSON has not), a number beyond a float (``1e999``) or an
    integer of more than 4300 digits, or nesting too deep for the parser."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise ValueError(f"{len(payload)} bytes, over the {MAX_MESSAGE_BYTES} a message may have")
    try:
        return json.loads(payload, parse_constant=_refuse_constant, parse_float=_finite_float)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def _int_problem(key: str, v: Any) -> str | None:
    if not isinstance(v, int) or isinstance(v, bool):
        return f"{key}: expected an integer, got {brief(v)}"
    if not 0 <= v <= MAX_INT:
        return f"{key}: expected 0 to 2^63 − 1, got {brief(v)}"
    return None


def _header_problems(msg: dict, schema: str, ints: tuple[str, ...]) -> list[str]:
    """The schema name, the camera, the run id and the integer ``ints`` of a message."""
    errs = []
    if len(msg) > MAX_FIELDS:
        errs.append(f"{len(msg)} fields, at most {MAX_FIELDS}")
    if msg.get("schema") != schema:
        errs.append(f"schema is {brief(msg.get('schema'))}")
    camera = msg.get("camera")
    if not isinstance(camera, str) or not 0 < len(camera) <= MAX_NAME:
        errs.append(f"camera: expected a name of 1–{MAX_NAME} characters, got {brief(camera)}")
    run_id = msg.get("run_id")
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id):
        errs.append(f"run_id: {brief(run_id)} (expected 16 lowercase hex digits)")
    errs += [p for p in (_int_problem(k, msg.get(k)) for k in ints) if p is not None]
    return errs


def _optional(msg: dict, key: str, shape: tuple[int, ...]) -> str | None:
    """``msg[key]`` absent or null, or finite numbers of ``shape``."""
    v = msg.get(key)
    if v is None:
        return None
    p = numbers_problem(v, shape)
    return None if p is None else f"{key}: {p}"


def _matrix_problems(msg: dict) -> list[str]:
    """Every matrix and vector field: present where required, the right shape, finite,
    rigid (poses and candidates)."""
    errs = []
    for key in ("T_cam_tool", "T_base_tool"):
        if key not in msg:
            errs.append(f"{key}: missing (null when there is no pose)")
        elif msg[key] is not None and (p := rigid_problem(msg[key])) is not None:
            errs.append(f"{key}: {p}")
    shapes = {"position": (3,), "quaternion_xyzw": (4,), "vertices_px": (3, 2), "covariance": (36,),
              "vertex_cov_px": (3, 2, 2)}  # fmt: skip
    for key, shape in shapes.items():
        if (p := _optional(msg, key, shape)) is not None:
            errs.append(p)
    cov = msg.get("covariance")
    if cov is not None and numbers_problem(cov, (36,)) is None:
        errs += _covariance_problems([float(x) for x in cov])
    q = msg.get("quaternion_xyzw")
    if q is not None and numbers_problem(q, (4,)) is None:
        norm = math.hypot(*(float(x) for x in q))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            errs.append(f"quaternion_xyzw: norm {norm:.9g}, not 1")
    cands = msg.get("candidates")
    if not isinstance(cands, list) or len(cands) > MAX_CANDIDATES:
        errs.append(f"candidates: expected a list of at most {MAX_CANDIDATES}, got {brief(cands)}")
    else:
        for i, c in enumerate(cands):
            if (p := rigid_problem(c)) is not None:
                errs.append(f"candidates[{i}]: {p}")
                break
    return errs


def _covariance_problems(c: list[float]) -> list[str]:
    """A covariance (36 numbers, row-major 6×6): symmetric, a positive diagonal, and
    every correlation within ±1 (cheap necessary conditions of positive definiteness)."""
    for i in range(6):
        if not c[7 * i] > 0.0:
            return [f"covariance: diagonal element {i} is {c[7 * i]!r}, not > 0"]
        for j in range(i):
            a, b = c[6 * i + j], c[6 * j + i]
            if abs(a - b) > 1e-9 * (abs(a) + abs(b)) + 1e-300:
                return [f"covariance: not symmetric at ({i}, {j})"]
            if a * a > c[7 * i] * c[7 * j] * (1.0 + 1e-9):
                return [f"covariance: correlation of {i} and {j} beyond ±1"]
    return []


def _agreement_problems(msg: dict) -> list[str]:
    """A chosen pose's ``position`` and ``quaternion_xyzw`` are those of its matrix in
    ``frame`` (called once every field checks on its own, so all are finite numbers)."""
    T = [
        [float(x) for x in row]
        for row in msg["T_base_tool" if msg["frame"] == "base" else "T_cam_tool"]
    ]
    errs = []
    position = [float(x) for x in msg["position"]]
    if max(abs(p - row[3]) for p, row in zip(position, T, strict=False)) > POSITION_AGREE_M:
        errs.append(f"position: not the translation of the {msg['frame']} pose")
    q = [float(x) for x in msg["quaternion_xyzw"]]
    q_R = quat_xyzw([row[:3] for row in T[:3]])
    if 1.0 - abs(sum(a * b for a, b in zip(q, q_R, strict=True))) / math.hypot(*q) > QUAT_AGREE:
        errs.append(f"quaternion_xyzw: not the rotation of the {msg['frame']} pose")
    return errs


def _status_problems(msg: dict) -> list[str]:
    """Which fields a status has: ok/degraded a pose (and no candidates), ambiguous
    candidates (and no pose), lost neither."""
    status = msg.get("status")
    if not isinstance(status, str) or status not in STATUSES:
        return [f"status: expected one of {', '.join(STATUSES)}, got {brief(status)}"]
    frame = msg.get("frame")
    if frame not in ("base", "camera", None):
        return [f"frame: expected base, camera or null, got {brief(frame)}"]
    pose_keys = ("T_cam_tool", "position", "quaternion_xyzw", "frame")
    if Status(status).chosen:
        missing = [k for k in pose_keys if msg.get(k) is None]
        if missing:
            return [f"{', '.join(missing)}: null, but status is {status} (a chosen pose)"]
        if (frame == "base") != (msg.get("T_base_tool") is not None):
            return ["frame: base exactly when T_base_tool is given"]
        if msg.get("candidates"):
            return [f"candidates: given with a chosen pose (status {status})"]
        return []
    given = [k for k in (*pose_keys, "T_base_tool", "covariance") if msg.get(k) is not None]
    if given:
        return [f"{', '.join(given)}: given, but status is {status} (no pose chosen)"]
    if (status == Status.AMBIGUOUS) != bool(msg.get("candidates")):
        return [f"candidates: ambiguous exactly when there are candidates (status {status})"]
    return []


def _quality_problems(quality: Any) -> list[str]:
    """``quality``: an object of at most :data:`MAX_QUALITY` entries, each a null, a
    bool, a finite number, a short string, or a short list of those."""
    if not isinstance(quality, dict):
        return [f"quality: expected an object, got {brief(quality)}"]
    if len(quality) > MAX_QUALITY:
        return [f"quality: {len(quality)} entries, at most {MAX_QUALITY}"]
    for k, v in quality.items():
        if not isinstance(k, str) or len(k) > MAX_NAME:
            return [f"quality: a key {brief(k)}"]
        items = v if isinstance(v, list) and len(v) <= MAX_QUALITY else (v,)
        for x in items:
            if type(x) is float and math.isfinite(x):
                continue  # the common case, cheaply
            if not (
                x is None
                or isinstance(x, bool)
                or (isinstance(x, str) and len(x) <= MAX_TEXT)
                or (is_number(x) and number_problem(x) is None)
            ):
                return [f"quality.{k[:40]}: {brief(x)} (a null, bool, finite number or text)"]
    return []


def validate(msg: Any) -> list[str]:
    """Problems with a received ``tracker.pose/1`` message (empty if it follows the
    schema); never raises, whatever ``msg`` is. Checked: every field's type and shape,
    finite numbers, rigid matrices (orthonormal to 1e-5, det +1,
    :func:`tracker.checks.rigid_problem`), which fields each status has, a chosen pose's
    position and quaternion against its matrix, and sizes (fields, candidates, quality,
    names). A message that validates parses into :class:`Pose` without error."""
    if not isinstance(msg, dict):
        return ["not a JSON object"]
    errs = _header_problems(msg, SCHEMA, ("seq", "t_capture_ns", "t_publish_ns"))
    shapes = _matrix_problems(msg)
    errs += shapes + _status_problems(msg) + _quality_problems(msg.get("quality"))
    if not errs and Status(msg["status"]).chosen:
        errs += _agreement_problems(msg)
    return errs


def validate_status(msg: Any) -> list[str]:
    """Problems with the header of a received ``tracker.status/1`` message (empty if
    fine); the counters after it are informative and not checked (a strict
    :func:`decode` has already refused NaN and infinity)."""
    if not isinstance(msg, dict):
        return ["not a JSON object"]
    return _header_problems(msg, STATUS_SCHEMA, ("t_ns", "time_unix_ns"))


def validate_on_key(key: str, msg: Any) -> list[str]:
    """Problems with a message received on ``key``: :func:`validate` on a pose key
    (``…/pose``, ``…/pose/latest``), :func:`validate_status` on ``…/status``; on any
    other key only that it is JSON (which :func:`decode` has checked)."""
    if key.endswith("/pose") or key.endswith("/pose/latest"):
        return validate(msg)
    if key.endswith("/status"):
        return validate_status(msg)
    return []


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
    #: (6, 6) of position and rotation in ``frame`` (m², rad²; ROS PoseWithCovariance
    #: order), None when not published.
    covariance: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        """A pose was chosen (status ok or degraded)."""
        return self.T_cam_tool is not None

    @classmethod
    def from_message(cls, msg: dict) -> Pose:
        """Parse a message dict; ValueError if it does not follow ``tracker.pose/1``
        (:func:`validate`), nothing else."""
        problems = validate(msg)
        if problems:
            raise ValueError(f"not a valid {SCHEMA} message: {problems[0]}")
        return cls._from_valid(msg)

    @classmethod
    def _from_valid(cls, msg: dict) -> Pose:
        """A message that :func:`validate` accepted (so nothing here can fail)."""

        def arr(v):
            return None if v is None else np.array(v, dtype=np.float64)

        return cls(
            camera=msg["camera"], run_id=msg["run_id"], seq=msg["seq"],
            t_capture_ns=msg["t_capture_ns"], t_publish_ns=msg["t_publish_ns"],
            status=Status(msg["status"]),
            frame=msg.get("frame"),
            T_cam_tool=arr(msg["T_cam_tool"]), T_base_tool=arr(msg["T_base_tool"]),
            position=arr(msg.get("position")), quaternion_xyzw=arr(msg.get("quaternion_xyzw")),
            candidates=[np.array(c, dtype=np.float64) for c in msg["candidates"]],
            quality=msg["quality"], raw=msg,
            covariance=None if msg.get("covariance") is None
            else np.array(msg["covariance"], dtype=np.float64).reshape(6, 6),
        )  # fmt: skip


def pose_from_payload(payload: bytes | str) -> tuple[Pose | None, str | None]:
    """A received payload as a :class:`Pose`, or None and why not (never raises)."""
    try:
        msg = decode(payload)
    except ValueError as e:
        return None, f"not JSON ({e})"
    problems = validate(msg)
    if problems:
        return None, problems[0]
    return Pose._from_valid(msg), None


ROBOT_POSE_SCHEMA = "tracker.robot_pose/1"


#: ``t_s`` of a robot pose: within ±1e11 s (3000 years: any epoch in seconds; a time in
#: ms or ns since 1970 is refused).
MAX_ROBOT_T_S = 1e11


def robot_pose_from_message(msg: Any) -> tuple[float, np.ndarray]:
    """``(t_s, T_base_tcp)`` of a ``tracker.robot_pose/1`` message::

        {"schema": "tracker.robot_pose/1", "t_s": float, "T_base_tcp": 4×4}

    ``t_s``: when the pose was measured, in seconds on the sender's own steady clock
    (any epoch; the tracker maps it onto its clock by the least-delayed message), finite
    and within ±:data:`MAX_ROBOT_T_S`. ``T_base_tcp``: a rigid transform
    (:func:`tracker.checks.rigid_problem`). ValueError naming what is wrong, nothing else."""
    if not isinstance(msg, dict) or msg.get("schema") != ROBOT_POSE_SCHEMA:
        raise ValueError(f"not a {ROBOT_POSE_SCHEMA} message")
    t_s = msg.get("t_s")
    problem = number_problem(t_s)
    if problem is None and abs(float(t_s)) > MAX_ROBOT_T_S:
        problem = f"{float(t_s):g} s, beyond ±{MAX_ROBOT_T_S:g} s (seconds expected)"
    if problem is not None:
        raise ValueError(f"t_s: {problem}")
    problem = rigid_problem(msg.get("T_base_tcp"))
    if problem is not None:
        raise ValueError(f"T_base_tcp: {problem}")
    return float(t_s), np.array(msg["T_base_tcp"], dtype=np.float64)


#: :mod:`tracker.pose_jit`, imported at the first message that needs it.
_pose_kernels = jit.lazy_module("tracker.pose_jit")

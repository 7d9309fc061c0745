"""The ``[servo.target]`` config table → a :class:`tracker.servo.targets.TargetSpec`.

::

    [servo.target]
    source = "fixed"            # fixed (default) | stream
    frame = "base"              # base (default) | rect | tool:<camera>; fixed only
    pose = [x, y, z, rx, ry, rz]    # m, UR rotation vector (rad) — or:
    # matrix = [[...4], [...4], [...4], [0, 0, 0, 1]]   — or:
    # file = "target.toml"      # as `tracker servo teach` writes it (relative: this folder)
    T_base_rect = [[...4] × 4]  # the base rectangle in the base frame (default identity)
    max_age_s = 0.1             # tool:<camera>: the other mark's pose at most this old
    # key = "tracker/demo/target"   # stream: default <p>/<camera>/target

A fixed target has ``pose``, ``matrix`` (both only if they agree: a taught file merged
in has both) or ``file``. The taught file holds a ``[servo.target]`` table of its own
(frame, pose, matrix, and a ``[servo.target.taught]`` table saying how it was taught).
Every key is checked; an error is one line naming the file and the key
(:class:`tracker.errors.InputError`).
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from tracker.checks import brief, numbers_problem, rigid_problem
from tracker.errors import InputError
from tracker.servo.targets import BASE, RECT, Target, TargetSpec, frame_problem, other_camera
from tracker.transforms import R_from_rotvec, pose_error

SOURCES = ("fixed", "stream")
#: Largest target file read (bytes): a taught file is about 1 kB.
MAX_FILE_BYTES = 1 << 20
#: ``pose`` and ``matrix`` given together agree to this (m, rad).
AGREE_M, AGREE_RAD = 1e-6, 1e-6
#: ``max_age_s``: the other mark's pose, at most this old (s).
MAX_AGE_RANGE = (0.001, 10.0)
_KEY = re.compile(r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*")
_TABLE_KEYS = {"source", "frame", "pose", "matrix", "file", "T_base_rect", "max_age_s", "key",
               "taught"}  # fmt: skip
_FILE_KEYS = {"source", "frame", "pose", "matrix", "taught"}
#: What ``tracker servo teach`` records about a taught target, with each value's type.
TAUGHT_KEYS: dict[str, type | tuple[type, ...]] = {
    "camera": str, "run_id": str, "taught_at": str, "time_unix_ns": int, "count": int,
    "spread_max_mm": (int, float), "spread_rms_mm": (int, float),
    "spread_max_deg": (int, float), "spread_rms_deg": (int, float),
}  # fmt: skip


class _Table:
    """One ``[servo.target]`` table of ``src``: errors name the file and the key."""

    def __init__(self, table: Any, src: str, allowed: set[str]) -> None:
        if not isinstance(table, dict):
            raise self._err(src, "", f"expected a table, got {brief(table)}")
        self.t, self.src = table, src
        for k in table:
            if k not in allowed:
                raise self.err(str(k)[:40], "unknown key")

    @staticmethod
    def _err(src: str, key: str, what: str) -> InputError:
        return InputError(f"{src}: servo.target{'.' + key if key else ''}: {what}")

    def err(self, key: str, what: str) -> InputError:
        return self._err(self.src, key, what)

    def choice(self, key: str, options: tuple[str, ...], default: str) -> str:
        v = self.t.get(key, default)
        if v not in options:
            raise self.err(key, f"expected one of {', '.join(options)}, got {brief(v)}")
        return v

    def frame(self) -> str:
        v = self.t.get("frame", BASE)
        if (p := frame_problem(v)) is not None:
            raise self.err("frame", p)
        return v

    def rigid(self, key: str) -> np.ndarray:
        if (p := rigid_problem(self.t[key])) is not None:
            raise self.err(key, p)
        return np.array(self.t[key], dtype=np.float64)

    def pose(self) -> np.ndarray | None:
        """``pose`` and/or ``matrix`` as one 4×4, None when neither is given."""
        T_pose = T_matrix = None
        if "pose" in self.t:
            v = self.t["pose"]
            if (p := numbers_problem(v, (6,))) is not None:
                raise self.err("pose", f"{p} (x, y, z in m, then rx, ry, rz: a rotation vector)")
            x = [float(a) for a in v]
            T_pose = np.eye(4)
            T_pose[:3, :3], T_pose[:3, 3] = R_from_rotvec(x[3:]), x[:3]
            if (p := rigid_problem(T_pose)) is not None:
                raise self.err("pose", p)
        if "matrix" in self.t:
            T_matrix = self.rigid("matrix")
        if T_pose is not None and T_matrix is not None:
            dt, dr = pose_error(T_pose, T_matrix)
            if dt > AGREE_M or dr > AGREE_RAD:
                raise self.err(
                    "matrix",
                    f"not the pose given by pose ({dt * 1e3:.3g} mm, {math.degrees(dr):.3g}° "
                    "apart): give one of them",
                )
        return T_pose if T_pose is not None else T_matrix

    def taught(self) -> None:
        """``taught``: informational, but typed like everything else."""
        if "taught" not in self.t:
            return
        t = self.t["taught"]
        if not isinstance(t, dict):
            raise self.err("taught", f"expected a table, got {brief(t)}")
        for k, v in t.items():
            tp = TAUGHT_KEYS.get(k)
            if tp is None:
                raise self.err(f"taught.{str(k)[:40]}", "unknown key")
            bad = not isinstance(v, tp) or isinstance(v, bool)
            if not bad and isinstance(v, float) and not math.isfinite(v):
                bad = True
            if bad:
                raise self.err(f"taught.{k}", f"expected {_kind(tp)}, got {brief(v)}")


def _kind(tp: type | tuple[type, ...]) -> str:
    return {str: "a string", int: "an integer"}.get(tp, "a finite number")  # type: ignore[arg-type]


def _read_file(path: Path, src: str) -> dict:
    """The ``[servo.target]`` table of a taught file; errors name it (or ``src``'s
    ``file`` key when it cannot be read at all)."""
    try:
        data = path.read_bytes()
        if len(data) > MAX_FILE_BYTES:
            raise InputError(f"{path}: larger than {MAX_FILE_BYTES >> 20} MiB: not a target file")
        doc = tomllib.loads(data.decode("utf-8"))
    except FileNotFoundError:
        raise _Table._err(src, "file", f"{path}: no such file") from None
    except IsADirectoryError:
        raise _Table._err(src, "file", f"{path}: a folder, not a file") from None
    except OSError as e:
        raise _Table._err(src, "file", f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:
        raise InputError(f"{path}: not valid TOML (nested too deep)") from None
    table = doc.get("servo", {}).get("target") if isinstance(doc.get("servo"), dict) else None
    if table is None:
        raise InputError(f"{path}: servo.target: missing (not a target file?)")
    return table


def _fixed_from_file(t: _Table, base_dir: Path) -> tuple[Target, Path]:
    v = t.t["file"]
    if not isinstance(v, str) or not v:
        raise t.err("file", f"expected a path, got {brief(v)}")
    for k in ("pose", "matrix"):
        if k in t.t:
            raise t.err(k, "given with file: the file is the target (give one)")
    path = (base_dir / v).resolve()
    f = _Table(_read_file(path, t.src), str(path), _FILE_KEYS)
    if f.choice("source", SOURCES, "fixed") != "fixed":
        raise f.err("source", "a target file holds a fixed target")
    frame = f.frame()
    if "frame" in t.t and t.frame() != frame:
        raise t.err("frame", f"{t.t['frame']!r}, but {path} is in frame {frame!r}")
    T = f.pose()
    if T is None:
        raise f.err("pose", "missing (pose or matrix)")
    f.taught()
    return Target(T, frame, "file"), path


def parse_servo_target(table: dict, where: str, base_dir: Path) -> TargetSpec:
    """The checked ``[servo.target]`` table (module docstring). ``where``: the config
    file as the error lines name it; ``base_dir``: the folder a relative ``file`` is
    taken from (the config's). Raises :class:`tracker.errors.InputError`."""
    t = _Table(table, where, _TABLE_KEYS)
    source = t.choice("source", SOURCES, "fixed")
    T_base_rect = t.rigid("T_base_rect") if "T_base_rect" in table else np.eye(4)
    max_age_s = table.get("max_age_s", 0.1)
    lo, hi = MAX_AGE_RANGE
    if (
        isinstance(max_age_s, bool)
        or not isinstance(max_age_s, int | float)
        or not (lo <= max_age_s <= hi)
    ):
        raise t.err("max_age_s", f"expected {lo:g}–{hi:g} s, got {brief(max_age_s)}")
    key = table.get("key")
    if source == "stream":
        for k in ("frame", "pose", "matrix", "file", "taught"):
            if k in table:
                raise t.err(k, "not with source = stream (each message says its pose and frame)")
        if key is not None and (not isinstance(key, str) or not _KEY.fullmatch(key)):
            raise t.err("key", f"expected a Zenoh key (no wildcards), got {brief(key)}")
        return TargetSpec("stream", None, T_base_rect, key, float(max_age_s))
    if key is not None:
        raise t.err("key", "only with source = stream")
    path = None
    if "file" in table:
        target, path = _fixed_from_file(t, base_dir)
    else:
        frame = t.frame()
        T = t.pose()
        if T is None:
            raise t.err("pose", "missing (a fixed target needs pose, matrix or file)")
        t.taught()
        target = Target(T, frame, "config")
    if other_camera(target.frame) is None and "max_age_s" in table:
        raise t.err(
            "max_age_s", f"only for a target relative to another mark (frame {target.frame})"
        )
    if target.frame != RECT and "T_base_rect" in table:
        raise t.err("T_base_rect", f"only for a target in the rect frame (frame {target.frame})")
    return TargetSpec("fixed", target, T_base_rect, None, float(max_age_s), path)

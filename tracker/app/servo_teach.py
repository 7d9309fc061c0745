"""`tracker servo teach`: the tool's pose, as the running daemon measures it now, stored
as a servo target.

It reads the daemon's poses (:class:`tracker.client.TrackerClient`, every pose in
order), keeps the ``ok`` ones in the base frame, averages ``--frames`` of them
(:func:`tracker.servo.targets.pose_mean`: the mean translation, the chordal mean
rotation) and writes a ``[servo.target]`` TOML fragment — the pose both as ``pose``
(x, y, z, UR rotation vector) and as ``matrix``, the frame, and a
``[servo.target.taught]`` table: camera, run, count, spread, when — atomically
(:func:`tracker.app.files.write_all`). A config reads it with ``[servo.target] file =
"target.toml"``, or takes the table merged in. Too few ok poses within ``--timeout``, or
poses spread wider than ``--max-spread-mm``/``--max-spread-deg`` (the tool moving, a
flickering detection): one line, exit 2, nothing written.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from tracker.app.files import write_all
from tracker.errors import InputError
from tracker.schema import DEFAULT_ENDPOINT, DEFAULT_PREFIX, Pose, Status
from tracker.servo.targets import BASE, PoseMean, pose_mean
from tracker.transforms import rotvec_from_R

#: Limits of the arguments: frames averaged, seconds waited.
MAX_FRAMES, MAX_TIMEOUT_S = 100_000, 3600.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command's arguments."""
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        help=f"the daemon's Zenoh endpoint (repeatable; default {DEFAULT_ENDPOINT})",
    )
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="the daemon's key prefix")
    p.add_argument("--camera", required=True, help="the daemon's camera name (its pose key)")
    p.add_argument("--out", type=Path, default=Path("target.toml"), help="the file to write")
    p.add_argument("--frames", type=int, default=30, help="ok poses to average (default 30)")
    p.add_argument(
        "--timeout", type=float, default=5.0, help="give up after S s without enough (default 5)"
    )
    p.add_argument(
        "--max-spread-mm",
        type=float,
        default=0.5,
        help="refuse if a pose's origin is farther than this from the mean (default 0.5)",
    )
    p.add_argument(
        "--max-spread-deg",
        type=float,
        default=0.2,
        help="refuse if a pose's rotation is farther than this from the mean (default 0.2)",
    )


def _check(args: argparse.Namespace) -> None:
    if not 1 <= args.frames <= MAX_FRAMES:
        raise InputError(f"servo teach: --frames: {args.frames} (expected 1–{MAX_FRAMES})")
    if not 0 < args.timeout <= MAX_TIMEOUT_S:
        raise InputError(
            f"servo teach: --timeout: {args.timeout:g} (expected 0–{MAX_TIMEOUT_S:g} s)"
        )
    for name in ("max_spread_mm", "max_spread_deg"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"servo teach: --{name.replace('_', '-')}: {v:g} (expected > 0)")
    if not args.out.parent.is_dir():
        raise InputError(f"{args.out}: --out: no folder {args.out.parent}")
    if args.out.is_dir():
        raise InputError(f"{args.out}: --out: a folder, not a file")


def _collect(args: argparse.Namespace) -> tuple[list[Pose], Counter, str | None]:
    """Up to ``--frames`` ok base-frame poses within ``--timeout``; what else came (by
    status, ``camera`` for poses without extrinsics); why it ended early."""
    from tracker.client import TrackerClient, TrackerUnavailable

    poses: list[Pose] = []
    other: Counter = Counter()
    why = None
    deadline = time.monotonic() + args.timeout
    with TrackerClient(connect=args.connect or [DEFAULT_ENDPOINT], key_prefix=args.prefix) as c:
        try:
            with c.poses(args.camera, timeout=args.timeout, every=True) as stream:
                for pose in stream:
                    if pose.status == Status.OK and pose.frame == BASE:
                        poses.append(pose)
                    else:
                        other["camera frame" if pose.frame == "camera" else pose.status] += 1
                    if len(poses) >= args.frames or time.monotonic() > deadline:
                        break
        except TrackerUnavailable as e:
            why = str(e)
    return poses, other, why


def _too_few(args: argparse.Namespace, poses: list, other: Counter, why: str | None) -> str:
    msg = (
        f"servo teach: {len(poses)} ok pose(s) of camera {args.camera!r} in the base frame "
        f"within {args.timeout:g} s, {args.frames} needed"
    )
    if other:
        msg += " (also: " + ", ".join(f"{n} {k}" for k, n in sorted(other.items())) + ")"
    if other.get("camera frame"):
        msg += "; the daemon has no extrinsics, so no base-frame pose"
    if why:
        msg += f"; {why}"
    return msg


def _fmt(x: float) -> str:
    return repr(float(x))  # the shortest text that reads back as the same float


def target_toml(mean: PoseMean, camera: str, run_id: str, when: datetime) -> str:
    """The taught file: a ``[servo.target]`` table (frame, pose, matrix) and
    ``[servo.target.taught]`` (how), with a comment saying how to use it."""
    T = mean.T
    pose = [*T[:3, 3], *rotvec_from_R(T[:3, :3])]
    rows = ",\n".join("  [" + ", ".join(_fmt(v) for v in row) + "]" for row in T)
    stamp = when.isoformat(timespec="seconds").replace("+00:00", "Z")
    return (
        f"# Taught by tracker servo teach: the mean of {mean.n} ok poses of camera {camera},\n"
        f"# spread max {mean.max_mm:.4f} mm / {mean.max_deg:.4f}°, RMS {mean.rms_mm:.4f} mm / "
        f"{mean.rms_deg:.4f}°; {stamp}.\n"
        f'# Use it: [servo.target] file = "<this file>" in the servo\'s config, or merge it.\n'
        "[servo.target]\n"
        f'frame = "{BASE}"\n'
        f"pose = [{', '.join(_fmt(v) for v in pose)}]   # m, then UR's rotation vector (rad)\n"
        f"matrix = [\n{rows},\n]\n\n"
        "[servo.target.taught]\n"
        f'camera = "{camera}"\n'
        f'run_id = "{run_id}"\n'
        f'taught_at = "{stamp}"\n'
        f"time_unix_ns = {int(when.timestamp() * 1e9)}\n"
        f"count = {mean.n}\n"
        f"spread_max_mm = {_fmt(mean.max_mm)}\n"
        f"spread_rms_mm = {_fmt(mean.rms_mm)}\n"
        f"spread_max_deg = {_fmt(mean.max_deg)}\n"
        f"spread_rms_deg = {_fmt(mean.rms_deg)}\n"
    )


def run(args: argparse.Namespace) -> int:
    """Teach: collect, average, check the spread, write. InputError (exit 2) with one
    line for too few poses or too wide a spread; nothing is written then."""
    _check(args)
    poses, other, why = _collect(args)
    if len(poses) < args.frames:
        raise InputError(_too_few(args, poses, other, why))
    mean = pose_mean(np.stack([p.T_base_tool for p in poses]))
    if mean.max_mm > args.max_spread_mm or mean.max_deg > args.max_spread_deg:
        raise InputError(
            f"servo teach: the {mean.n} poses spread up to {mean.max_mm:.3f} mm / "
            f"{mean.max_deg:.3f}° from their mean (RMS {mean.rms_mm:.3f} mm / "
            f"{mean.rms_deg:.3f}°), over --max-spread-mm {args.max_spread_mm:g} / "
            f"--max-spread-deg {args.max_spread_deg:g}: is the tool still?"
        )
    text = target_toml(mean, args.camera, poses[-1].run_id, datetime.now(UTC))
    write_all({args.out: text.encode()})
    x, y, z = mean.T[:3, 3]
    print(
        f"taught {args.out}: {mean.n} poses of {args.camera}, at ({x:.4f}, {y:.4f}, {z:.4f}) m "
        f"in the base frame; spread max {mean.max_mm:.3f} mm / {mean.max_deg:.3f}°"
    )
    return 0

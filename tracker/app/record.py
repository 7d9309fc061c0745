"""`tracker record`: a camera from a config, written as a ``tracker-recording/1``.

Frames are read as the camera delivers them (``read_next``) and queued to the writer's
thread; if the disk cannot keep up, frames are dropped and counted, never blocking the
camera. Stops after ``--frames`` / ``--seconds`` or on SIGINT/SIGTERM; what was written
is a valid recording either way. Progress (frames with ``--frames``, else seconds) goes
to stderr.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np

from tracker.app.config import PriorSource, load
from tracker.app.progress import Progress
from tracker.app.service import build_camera, connect_robot, open_camera
from tracker.errors import InputError


def record(config: str, out: str, frames: int | None, seconds: float | None) -> str:
    from drivers.protocols import CameraError, EndOfStream
    from drivers.recording import Marker, RecordingWriter

    cfg = load(config)
    out_path = Path(out)
    if out_path.exists():
        raise InputError(f"{out_path}: exists (choose a new directory)")
    setup = build_camera(cfg)
    camera = setup.camera
    # With a robot configured, each frame keeps the robot's pose at its capture time, so
    # the session replays with its prior.
    robot = connect_robot(cfg) if cfg.prior == PriorSource.ROBOT else None
    no_robot_pose = 0
    stop = {"flag": False}

    def on_signal(signum, _frame) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    marker = Marker(np.array(cfg.marker.points), cfg.marker.color_bgr)
    by_frames = frames is not None
    t0 = time.monotonic()
    n = 0
    writer = None
    try:
        open_camera(cfg, camera)
        writer = RecordingWriter(
            out_path, setup.model, marker=marker, T_base_cam=setup.T_base_cam,
            T_tcp_tool=setup.T_tcp_tool,
            source=cfg.camera.driver,
        )  # fmt: skip
        with writer, Progress(
            "record", frames if by_frames else seconds, "frames" if by_frames else "s"
        ) as progress:  # fmt: skip
            while not stop["flag"]:
                progress.set(n if by_frames else math.floor(10 * (time.monotonic() - t0)) / 10)
                if frames is not None and n >= frames:
                    break
                if seconds is not None and time.monotonic() - t0 >= seconds:
                    break
                try:
                    f = camera.read_next(0.2)
                except EndOfStream:
                    break
                except CameraError as e:
                    raise InputError(f"{cfg.path}: camera: {e}") from None
                if f is None:
                    continue
                if writer.error is not None:
                    break  # a full or lost disk: stop here, close() says why
                T_base_tcp = f.T_base_tcp
                if robot is not None:
                    T_base_tcp = robot.pose_at(f.t_ns).T
                    no_robot_pose += T_base_tcp is None
                writer.write(f.image, f.t_ns, seq=f.seq, T_base_tcp=T_base_tcp)
                n += 1
        dropped = writer.dropped
    except OSError as e:  # the writer's: a full disk, a lost drive, no permission
        n_ok = 0 if writer is None else writer.written
        kept = f" after {n_ok} frames (those are kept)" if n_ok else " before its first frame"
        raise InputError(f"{out_path}: recording stopped{kept}: {e}") from None
    finally:
        camera.close()
        if robot is not None:
            robot.close()
        for s, h in old.items():
            signal.signal(s, h)
    elapsed = time.monotonic() - t0
    robot_note = f"; {no_robot_pose} without a robot pose" if robot is not None else ""
    return (
        f"recorded {n - dropped} frames ({dropped} dropped by the writer) in {elapsed:.1f} s "
        f"to {out_path}{robot_note}"
    )

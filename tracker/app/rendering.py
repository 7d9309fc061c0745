"""`tracker render`: a preset of :mod:`tracker.sim.scenes` written as a recording."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from tracker.app.progress import Progress
from tracker.errors import InputError
from tracker.marks import MARK_BGR, TOOL_TRIANGLE
from tracker.sim.scenes import RenderOptions, demo_camera, frames, rig_for


def render_recording(out: str | os.PathLike[str], opt: RenderOptions, force: bool = False) -> dict:
    """Render ``opt`` into the recording ``out``; returns timing figures.

    Written to a sibling temporary directory and renamed into place at the end, so
    ``out`` is either absent or complete. Progress (frames) goes to stderr.
    """
    from drivers.recording import Marker, RecordingWriter

    out = Path(out)
    if out.exists() and not force:
        raise InputError(f"{out}: exists (use --force to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    cam = demo_camera(opt.width, opt.height, opt.distortion)
    rig = rig_for(opt)
    render_s = 0.0
    t_start = time.perf_counter()
    try:
        writer = RecordingWriter(
            tmp, cam, marker=Marker(TOOL_TRIANGLE, MARK_BGR),
            T_base_cam=rig.T_base_cam, T_tcp_tool=rig.T_tcp_tool, source="render",
        )  # fmt: skip
        with writer, Progress("render", opt.frames, "frames") as progress:
            it = frames(opt, cam, rig)
            while True:
                t0 = time.perf_counter()
                try:
                    image, t_ns, T_tcp, T_true = next(it)
                except StopIteration:
                    break
                render_s += time.perf_counter() - t0
                # Offline: wait for the writer rather than drop a frame.
                writer.write(image, t_ns, T_base_tcp=T_tcp, T_cam_tool_true=T_true, block=True)
                progress.update()
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    total = time.perf_counter() - t_start
    return {
        "frames": opt.frames,
        "size": f"{opt.width}×{opt.height}",
        "render_fps": opt.frames / render_s if render_s > 0 else float("inf"),
        "total_fps": opt.frames / total,
        "seconds": total,
    }

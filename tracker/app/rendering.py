"""`tracker render`: a preset of :mod:`tracker.sim.scenes` written as a recording, or
(``--stereo``) as two recordings of one motion seen by a stereo pair."""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from tracker.app.progress import Progress
from tracker.errors import InputError
from tracker.marks import MARK_BGR, TOOL_TRIANGLE
from tracker.sim.scenes import RenderOptions, demo_camera, frames, rig_for
from tracker.sim.stereo import camera1_pose, stereo_frames
from tracker.transforms import inv


@contextlib.contextmanager
def _new_directory(out: Path, force: bool) -> Iterator[Path]:
    """A sibling temporary directory to write ``out`` in, renamed into place when the
    block ends and removed when it fails: ``out`` is either absent (or as it was) or
    complete. InputError if ``out`` exists and not ``force``."""
    if out.exists() and not force:
        raise InputError(f"{out}: exists (use --force to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        yield tmp
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def render_recording(out: str | os.PathLike[str], opt: RenderOptions, force: bool = False) -> dict:
    """Render ``opt`` into the recording ``out``; returns timing figures.

    Written to a sibling temporary directory and renamed into place at the end, so
    ``out`` is either absent or complete. Progress (frames) goes to stderr.
    """
    from drivers.recording import Marker, RecordingWriter

    cam = demo_camera(opt.width, opt.height, opt.distortion)
    rig = rig_for(opt)
    render_s = 0.0
    t_start = time.perf_counter()
    with _new_directory(Path(out), force) as tmp:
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
    total = time.perf_counter() - t_start
    return {
        "frames": opt.frames,
        "size": f"{opt.width}×{opt.height}",
        "render_fps": opt.frames / render_s if render_s > 0 else float("inf"),
        "total_fps": opt.frames / total,
        "seconds": total,
    }


def render_stereo(
    out: str | os.PathLike[str],
    opt: RenderOptions,
    baseline_m: float = 0.2,
    converge_m: float = 0.5,
    force: bool = False,
) -> dict:
    """Render ``opt`` as a stereo pair (:mod:`tracker.sim.stereo`: camera 1
    ``baseline_m`` to the right of camera 0, turned in to meet its axis ``converge_m``
    ahead) into ``out``: ``cam0/`` and ``cam1/`` (recordings with the same capture times,
    each camera's truth in its own frame, camera 1's ``T_base_cam`` through the pair) and
    ``stereo.toml`` (``[stereo] T_cam0_cam1``, as `tracker calibrate stereo` writes it,
    for ``fuse.stereo``). All or nothing, as :func:`render_recording`; returns its figures.
    """
    from drivers.recording import Marker, RecordingWriter

    cam = demo_camera(opt.width, opt.height, opt.distortion)
    rig = rig_for(opt)
    T01 = camera1_pose(baseline_m, converge_m)
    T_base_cams = (rig.T_base_cam, rig.T_base_cam @ T01)
    t_start = time.perf_counter()
    with _new_directory(Path(out), force) as tmp:
        writers = [
            RecordingWriter(tmp / f"cam{k}", cam, marker=Marker(TOOL_TRIANGLE, MARK_BGR),
                            T_base_cam=T_base_cams[k], T_tcp_tool=rig.T_tcp_tool,
                            source="render")
            for k in range(2)
        ]  # fmt: skip
        with writers[0], writers[1], Progress("render", opt.frames, "frames") as progress:
            for f in stereo_frames(opt, (cam, cam), rig, T01):
                for k, T in enumerate((f.T_cam0_tool, inv(T01) @ f.T_cam0_tool)):
                    writers[k].write(f.images[k], f.t_ns, T_base_tcp=f.T_base_tcp,
                                     T_cam_tool_true=T, block=True)  # fmt: skip
                progress.update()
        rows = ", ".join("[" + ", ".join(repr(x) for x in r) + "]" for r in T01.tolist())
        (tmp / "stereo.toml").write_text(
            f"# rendered: camera 1 {baseline_m} m right of camera 0, axes meeting "
            f"{converge_m} m ahead\n[stereo]\nT_cam0_cam1 = [{rows}]\n"
        )
    total = time.perf_counter() - t_start
    return {"frames": opt.frames, "size": f"{opt.width}×{opt.height} ×2",
            "seconds": total, "total_fps": opt.frames / total}  # fmt: skip

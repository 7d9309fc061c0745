"""`tracker replay`: the daemon's pipeline over a recording, as fast as it goes.

Writes one ``tracker.pose/1`` object per frame (optional), the frames with the detection
drawn (optional: a video or a PNG folder, :mod:`tracker.app.overlay`) and, when the
recording has ground truth, an accuracy summary: position error (mm) and rotation error
(deg) of the chosen poses, how often the chosen branch was the right one (the candidate
nearest the truth), how often the frame was ambiguous, and how many poses were wrong yet
``ok``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from tracker.app.progress import each
from tracker.detect import DetectorConfig
from tracker.errors import InputError
from tracker.pipeline import Pipeline
from tracker.schema import Status, encode, pose_message
from tracker.transforms import pose_error, rotation_angle

#: A chosen pose further than this from the truth counts as a wrong branch even if it is
#: the nearest candidate (a detection gone wrong, not a choice gone wrong).
WRONG_ROT = np.radians(5.0)


class _Overlay:
    """``--overlay``: each frame with its result drawn, to a video or a PNG folder
    (:class:`tracker.app.framewriter.FrameWriter`); does nothing when ``out`` is None."""

    def __init__(self, out: str | None, rec, points: np.ndarray) -> None:
        self.writer = None
        if out is not None:
            from tracker.app.framewriter import FrameWriter
            from tracker.app.overlay import axis_length_for

            fps = (len(rec) - 1) / rec.duration_s if rec.duration_s > 0 else 30.0
            self.writer = FrameWriter(out, fps)
            self.camera, self.axis_m = rec.camera, axis_length_for(points)

    def add(self, image: np.ndarray, result) -> None:
        if self.writer is not None:
            from tracker.app.overlay import draw

            self.writer.write(draw(image, self.camera, result, axis_length_m=self.axis_m))

    def commit(self) -> None:
        if self.writer is not None:
            self.writer.commit()

    def discard(self) -> None:
        if self.writer is not None:
            self.writer.discard()

    def summary(self) -> list[str]:
        w = self.writer
        return [] if w is None else [f"overlay: {w.frames} frames to {w.out}"]


def replay_recording(
    recording: str, config: str | None, out: str | None, prior: str, overlay: str | None = None
) -> str:
    """Run the pipeline over ``recording``; the summary's lines. out: JSON lines of the
    poses; overlay: the overlaid frames (.mp4/.avi: a video, else a PNG folder)."""
    from drivers.recording import Recording

    rec = Recording(recording)
    if config is not None:
        from tracker.app import config as cfgmod

        cfg = cfgmod.load(config)
        points, det = np.array(cfg.marker.points), cfg.marker.detector_config()
        name = cfg.camera.name
    else:
        if rec.marker is None:
            from tracker.marks import MARK_BGR, TOOL_TRIANGLE

            points, color = TOOL_TRIANGLE, MARK_BGR
        else:
            points, color = rec.marker.tool_points, rec.marker.color_bgr
        det = DetectorConfig(color_bgr=color, model_points=tuple(map(tuple, points)))
        name = rec.camera.name
    if prior == "robot" and (rec.T_base_cam is None or rec.T_tcp_tool is None):
        raise InputError(
            f"{recording}: --prior robot needs T_base_cam and T_tcp_tool in recording.json"
        )
    pl = Pipeline(rec.camera, points, det, T_base_cam=rec.T_base_cam, T_tcp_tool=rec.T_tcp_tool)
    sink = None
    if out is not None:
        out_path = Path(out)
        tmp = out_path.with_name(f".{out_path.name}.tmp")
        sink = open(tmp, "w", encoding="utf-8")  # noqa: SIM115 - renamed into place below
    frames_out = _Overlay(overlay, rec, points)
    counts = dict.fromkeys(Status, 0)
    pos_err, rot_err = [], []
    branch_ok = branch_n = wrong_ok = 0
    t0 = time.perf_counter()
    try:
        for fr, img in each(rec, "replay", len(rec), "frames"):
            res = pl.process(img, fr.t_ns, fr.seq, fr.T_base_tcp if prior == "robot" else None)
            counts[res.status] += 1
            frames_out.add(img, res)
            if sink is not None:
                sink.write(encode(pose_message(res, name, time.monotonic_ns())).decode() + "\n")
            truth = fr.T_cam_tool_true
            if truth is None or res.T_cam_tool is None:
                continue
            dt, dr = pose_error(res.T_cam_tool, truth)
            pos_err.append(dt)
            rot_err.append(dr)
            nearest = min(
                res.all_candidates, key=lambda T: rotation_angle(T[:3, :3].T @ truth[:3, :3])
            )
            right = np.allclose(nearest, res.T_cam_tool) and dr < WRONG_ROT
            branch_n += 1
            branch_ok += right
            wrong_ok += (not right) and res.status == Status.OK
        frames_out.commit()
        if sink is not None:
            sink.close()
            os.replace(tmp, out_path)
    except BaseException:
        frames_out.discard()
        if sink is not None:
            sink.close()
            tmp.unlink(missing_ok=True)
        raise
    elapsed = time.perf_counter() - t0
    n = len(rec)
    lines = [
        f"{recording}: {n} frames in {elapsed:.2f} s ({n / elapsed:.0f} frames/s), prior: {prior}",
        "status: " + ", ".join(f"{k} {v} ({100 * v / n:.1f} %)" for k, v in counts.items()),
    ]
    if pos_err:
        pe, re = np.array(pos_err) * 1e3, np.degrees(rot_err)
        lines.append(
            f"position error mm: median {np.median(pe):.3f}, p95 {np.percentile(pe, 95):.3f}; "
            f"rotation error deg: median {np.median(re):.3f}, p95 {np.percentile(re, 95):.3f}"
        )
        lines.append(
            f"branch correct: {100 * branch_ok / branch_n:.1f} % of {branch_n} chosen poses; "
            f"wrong but ok: {wrong_ok}; ambiguous: {100 * counts['ambiguous'] / n:.1f} %"
        )
    elif any(f.T_cam_tool_true is not None for f in rec.frames):
        lines.append(f"no pose chosen; ambiguous: {100 * counts['ambiguous'] / n:.1f} %")
    lines += frames_out.summary()
    return "\n".join(lines)

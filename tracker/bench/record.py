"""`tracker bench record`: the frame rate the recorder holds, lossless, at 640×480 and
1280×720.

Rendered noisy frames (noise σ = 2 over the cluttered background: sensor noise is what
makes a lossless frame expensive) are handed to the recorder (``RecordingWriter``, PNG)
at a fixed rate, as ``tracker record`` gets them from a camera, for a few seconds each,
with one and with two encoder threads and a queue of :data:`QUEUE_MB`. A frame the
writer has no room for is dropped, never waited for: the rows say how many, and the
rate that was written. The encode cost of one frame in this process (no thread beside
it) is printed beside.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from drivers.recording import PNG_PARAMS, RecordingWriter
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera

#: Distinct frames rendered per resolution (handed out in turn).
FRAMES = 8
RESOLUTIONS = ((640, 480), (1280, 720))
ENCODERS = (1, 2)
#: The writer's queue here (MB): a second or less of frames, so that the rows show the
#: rate it sustains rather than how much RAM can hide (``tracker record`` queues 512 MB).
QUEUE_MB = 100.0
#: Progress stages: per resolution, rendering and a row per encoder count.
STAGES = len(RESOLUTIONS) * (1 + len(ENCODERS))


def _frames(width: int, height: int) -> list[np.ndarray]:
    cam = demo_camera(width, height)
    T = tj.smooth_random(FRAMES, 60.0, seed=2, depth=(0.4, 0.6), lateral=0.12, max_tilt=0.8)
    bg = rd.clutter(width, height, 1)
    fx = [rd.Effects(noise_sigma=2.0, seed=i) for i in range(FRAMES)]
    return [
        rd.render(rd.Scene(cam, T_cam_tool=t, background=bg, effects=e))
        for t, e in zip(T, fx, strict=True)
    ]


def _encode_ms(frames: list[np.ndarray]) -> float:
    times = []
    for img in frames:
        t0 = time.perf_counter()
        cv2.imencode(".png", img, PNG_PARAMS)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _record(frames: list[np.ndarray], fps: float, seconds: float, encoders: int) -> dict:
    """Hand frames to a writer at ``fps`` for ``seconds``; what it wrote and dropped."""
    width, height = frames[0].shape[1], frames[0].shape[0]
    n = int(fps * seconds)
    with tempfile.TemporaryDirectory() as tmp:
        w = RecordingWriter(
            Path(tmp) / "rec", demo_camera(width, height), encoders=encoders, queue_mb=QUEUE_MB
        )
        period = 1.0 / fps
        t0 = time.perf_counter()
        for k in range(n):
            while (d := t0 + k * period - time.perf_counter()) > 0:
                time.sleep(d)
            w.write(frames[k % len(frames)], time.monotonic_ns())
        t_fed = time.perf_counter() - t0
        w.close()
        t_all = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in (Path(tmp) / "rec" / "frames").iterdir())
    return {
        "frames": n,
        "written": w.written,
        "dropped": w.dropped,
        "fps_written": w.written / t_all,
        "drain_s": t_all - t_fed,
        "kb": size / max(w.written, 1) / 1e3,
    }


def main(fps: float = 60.0, seconds: float = 5.0) -> str:
    from tracker.app.progress import Progress

    rows = []
    with Progress("bench record", STAGES, "stages") as progress:
        for width, height in RESOLUTIONS:
            progress.stage(f"{width}×{height}: rendering {FRAMES} frames")
            frames = _frames(width, height)
            encode = _encode_ms(frames)
            for encoders in ENCODERS:
                progress.stage(f"{width}×{height}: {encoders} encoder(s) at {fps:g} fps")
                r = _record(frames, fps, seconds, encoders)
                rows.append((f"{width}×{height}", encoders, encode, r))
    head = (
        f"{'frames':10s} {'encoders':>8s} {'encode ms':>9s} {'fed':>6s} {'written':>7s} "
        f"{'dropped':>7s} {'drop %':>6s} {'fps written':>11s} {'kB/frame':>8s} {'drain s':>7s}"
    )
    lines = [
        f"record, lossless PNG (tracker.recording's), frames handed over at {fps:g} fps for "
        f"{seconds:g} s, noise σ 2; queue {QUEUE_MB:g} MB; {cv2.getNumThreads()} OpenCV threads",
        head,
        "-" * len(head),
    ]
    for size, encoders, encode, r in rows:
        lines.append(
            f"{size:10s} {encoders:8d} {encode:9.1f} {r['frames']:6d} {r['written']:7d} "
            f"{r['dropped']:7d} {100 * r['dropped'] / r['frames']:6.1f} "
            f"{r['fps_written']:11.1f} {r['kb']:8.0f} {r['drain_s']:7.2f}"
        )
    return "\n".join(lines)

"""`tracker bench detect`: this project's triangle detector against OpenCV ArUco.

The same smooth trajectory is rendered twice per resolution — once with the tool
triangle, once with a 5 cm ArUco marker (DICT_4X4_50) in its place at the same poses —
over the same cluttered background, with noise σ = 2 and the demo lens distortion.
Both resolutions use f = 800 px, so the marks have the same size in pixels and only the
image size changes. Single thread (cv2.setNumThreads(1)).

Rows: our detector tracking through the sequence, our detector with no track (full-frame
acquisition every frame), ArUco with subpixel corner refinement, and ArUco with the
Aruco3 speed-ups. Errors are against the exact projections of the vertices/corners,
after matching labels (cyclically); "labels%" says how often the detector's own labels
were the right ones — ArUco's code fixes its corners, a plain triangle's outline can't.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from tracker.camera import CameraModel
from tracker.detect import TriangleDetector
from tracker.sim import render as rd
from tracker.sim import trajectory as tj


def bench_camera(width: int, height: int) -> CameraModel:
    K = np.array([[800.0, 0, (width - 1) / 2], [0, 800.0, (height - 1) / 2], [0, 0, 1]])
    return CameraModel(K=K, D=np.array([-0.08, 0.02, 0, 0, 0]), width=width, height=height)


@dataclass
class Result:
    name: str
    times_ms: np.ndarray
    errors: list  # per detected frame: (k, 2) error vectors, after matching labels
    radial: list  # per detected frame: (k,) signed radial errors
    detected: int
    frames: int
    labels_ok: int = 0  # detections whose labels matched the truth without matching


def _match(found: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, bool]:
    """Errors (k, 2) under the cyclic relabelling that fits best, and whether that was
    the detector's own labelling. (Accuracy and labelling are reported apart.)"""
    k = len(truth)
    errs = [np.roll(found, -r, axis=0) - truth for r in range(k)]
    best = int(np.argmin([np.abs(e).max() for e in errs]))
    return errs[best], best == 0


def _radial(truth: np.ndarray, err: np.ndarray) -> np.ndarray:
    r = truth - truth.mean(axis=0)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", err, r)


def _aruco_detector(aruco3: bool) -> cv2.aruco.ArucoDetector:
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    if aruco3:
        p.useAruco3Detection = True
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), p)


def _no_stage(name: str) -> None:
    pass


def run_resolution(
    width: int, height: int, n: int, seed: int = 0, stage: Callable[[str], None] = _no_stage
) -> tuple[list[Result], CameraModel, list[np.ndarray]]:
    """The four rows at one resolution, plus the camera and the triangle frames;
    ``stage(name)`` is told as rendering and each row start."""
    stage(f"{width}×{height}: rendering {n} frames twice")
    cam = bench_camera(width, height)
    T = tj.smooth_random(
        n, 60.0, seed=seed, depth=(0.4, 0.6), lateral=0.12, max_tilt=np.radians(50)
    )
    bg = rd.clutter(width, height, seed + 1)
    marker = rd.ArucoMark(side=0.05)
    tri, aru, t_tri, t_aru = [], [], [], []
    for i in range(n):
        fx = rd.Effects(noise_sigma=2.0, seed=seed * 7919 + i)
        tri.append(rd.render(rd.Scene(cam, T_cam_tool=T[i], background=bg, effects=fx)))
        aru.append(
            rd.render(rd.Scene(cam, T_cam_tool=T[i], background=bg, effects=fx, aruco=marker))
        )
        t_tri.append(rd.project_points(cam, T[i], rd.TOOL_TRIANGLE))
        t_aru.append(rd.project_points(cam, T[i], marker.corners()))
    results = []

    def ours(name: str, track: bool) -> Result:
        det = TriangleDetector(camera=cam)
        det.detect(tri[0])  # warm-up
        det.reset()
        times, errs, rad = [], [], []
        found = labels = 0
        for img, truth in zip(tri, t_tri, strict=True):
            if not track:
                det.reset()
            t0 = time.perf_counter_ns()
            d = det.detect(img)
            times.append((time.perf_counter_ns() - t0) / 1e6)
            if d is not None:
                found += 1
                e, ok = _match(d.vertices, truth)
                labels += ok
                errs.append(e)
                rad.append(_radial(truth, e))
        # The first tracked frame is an acquisition: leave it out of the tracked timing.
        ts = np.array(times[1:] if track else times)
        return Result(name, ts, errs, rad, found, n, labels)

    def aruco(name: str, aruco3: bool) -> Result:
        det = _aruco_detector(aruco3)
        det.detectMarkers(aru[0])
        times, errs, rad = [], [], []
        found = labels = 0
        for img, truth in zip(aru, t_aru, strict=True):
            t0 = time.perf_counter_ns()
            corners, ids, _ = det.detectMarkers(img)
            times.append((time.perf_counter_ns() - t0) / 1e6)
            if ids is not None and 0 in ids.ravel():
                found += 1
                c = corners[int(np.nonzero(ids.ravel() == 0)[0][0])].reshape(4, 2)
                e, ok = _match(c, truth)
                labels += ok
                errs.append(e)
                rad.append(_radial(truth, e))
        return Result(name, np.array(times), errs, rad, found, n, labels)

    for name, row, option in (
        ("triangle, tracked", ours, True),
        ("triangle, full-frame", ours, False),
        ("ArUco, subpix", aruco, False),
        ("ArUco, subpix + Aruco3", aruco, True),
    ):
        stage(f"{width}×{height}: {name}")
        results.append(row(name, option))
    return results, cam, tri


def tracked_median_ms(cam: CameraModel, frames: list[np.ndarray]) -> float:
    """Median time of the tracked detections over one pass of the sequence."""
    det = TriangleDetector(camera=cam)
    times = []
    for img in frames:
        t0 = time.perf_counter_ns()
        d = det.detect(img)
        if d is not None and d.tracked:
            times.append((time.perf_counter_ns() - t0) / 1e6)
    return float(np.median(times)) if times else float("nan")


ROUNDS = 7


def format_table(title: str, results: list[Result]) -> str:
    head = (
        f"{'detector':26s} {'ms med':>7s} {'ms p95':>7s} {'detect%':>8s} "
        f"{'err RMS px':>10s} {'radial bias':>11s} {'err p95':>8s} {'labels%':>8s}"
    )
    lines = [title, head, "-" * len(head)]
    for r in results:
        if r.errors:
            e = np.linalg.norm(np.concatenate(r.errors), axis=1)
            rms, p95 = float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))
            bias = float(np.mean(np.concatenate(r.radial)))
        else:
            rms = p95 = bias = float("nan")
        lines.append(
            f"{r.name:26s} {np.median(r.times_ms):7.3f} {np.percentile(r.times_ms, 95):7.3f} "
            f"{100.0 * r.detected / r.frames:8.1f} {rms:10.4f} {bias:+11.4f} {p95:8.4f} "
            f"{100.0 * r.labels_ok / max(r.detected, 1):8.1f}"
        )
    return "\n".join(lines)


#: Progress stages: per resolution, rendering and four rows; then the alternating rounds.
STAGES = 2 * 5 + 1


def main(n: int = 200) -> str:
    from tracker.app.progress import Progress

    cv2.setNumThreads(1)
    out = []
    med, seqs = {}, {}
    with Progress("bench detect", STAGES, "stages") as progress:
        for w, h in ((640, 480), (1280, 720)):
            res, cam, tri = run_resolution(w, h, n, stage=progress.stage)
            title = f"detect, {w}×{h}, {n} frames, noise σ=2, f=800 px, 1 thread"
            out.append(format_table(title, res))
            med[(w, h)] = {r.name: float(np.median(r.times_ms)) for r in res}
            seqs[(w, h)] = (cam, tri)
        # The tables' resolutions are timed a minute apart, and this VM's speed drifts
        # within minutes: the size ratio is also taken from rounds that alternate the two.
        progress.stage(f"{ROUNDS} alternating rounds, 640×480 and 1280×720")
        rounds = [
            (tracked_median_ms(*seqs[(640, 480)]), tracked_median_ms(*seqs[(1280, 720)]))
            for _ in range(ROUNDS)
        ]
    ratios = [b / a for a, b in rounds]
    small, large = [r[0] for r in rounds], [r[1] for r in rounds]
    a, b = med[(640, 480)], med[(1280, 720)]
    out.append(
        "tracked vs ArUco3: "
        f"{a['ArUco, subpix + Aruco3'] / a['triangle, tracked']:.1f}× faster at 640×480, "
        f"{b['ArUco, subpix + Aruco3'] / b['triangle, tracked']:.1f}× at 1280×720; "
        f"tracked 1280×720 / 640×480 = {b['triangle, tracked'] / a['triangle, tracked']:.2f}; "
        f"full-frame vs ArUco3: {a['ArUco, subpix + Aruco3'] / a['triangle, full-frame']:.2f}× "
        f"and {b['ArUco, subpix + Aruco3'] / b['triangle, full-frame']:.2f}× (>1 = faster)\n"
        f"tracked, {ROUNDS} alternating rounds: 640×480 median {np.median(small):.3f} ms, "
        f"1280×720 {np.median(large):.3f} ms, ratio {np.median(ratios):.2f} "
        f"(rounds {min(ratios):.2f}–{max(ratios):.2f})"
    )
    return "\n\n".join(out)

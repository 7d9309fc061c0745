"""`tracker bench detect`: this project's triangle detector against OpenCV ArUco.

The same smooth trajectory is rendered twice per resolution — once with the tool
triangle, once with a 5 cm ArUco marker (DICT_4X4_50) in its place at the same poses —
over the same cluttered background, with noise σ = 2 and the demo lens distortion.
Both resolutions use f = 800 px, so the marks have the same size in pixels and only the
image size changes. Single thread (cv2.setNumThreads(1)).

Rows: our detector tracking through the sequence (numba's path, and the NumPy one),
the same with the pose ("+ pose": ``Pipeline.process``, the detection through P3P, the
branch choice with the robot's prior, the MAP and the quality record — what the daemon
does per frame before it encodes; "general" without the common-frame kernel of
:mod:`tracker.pose_jit`, every frame on the pipeline's general path), our detector
with no track (full-frame acquisition every frame), ArUco with subpixel corner
refinement, and ArUco3 configured as a user would to go fast: it downscales the
image by ``minMarkerLengthRatioOriginalImg`` (left at 0 it does not, and costs what
plain ArUco costs). The ratio is the largest of :data:`ARUCO3_RATIOS` (the most
downscaling, the fastest) that still finds the marker in every frame of the set, and
is printed. "paced" rows take the frames 5 ms apart, as the daemon gets them (caches
and branch predictors cold again): back to back flatters every detector. The "warmed"
row is paced too, but a second pipeline processes the previous frame
:data:`WARM_AHEAD_S` before each one: what a daemon that warms its caches ahead of an
expected frame would see, for twice the CPU (the daemon does not do this).
Errors are against the exact projections of the vertices/corners, after matching
labels (cyclically); "labels%" says how often the detector's own labels were the right
ones — ArUco's code fixes its corners, a plain triangle's outline can't.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from tracker import jit
from tracker.camera import CameraModel
from tracker.detect import TriangleDetector
from tracker.pipeline import Pipeline, PoseResult
from tracker.schema import Status
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.robot_model import Rig
from tracker.sim.scenes import demo_rig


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


#: minMarkerLengthRatioOriginalImg tried for ArUco3, largest (most downscaling) first.
ARUCO3_RATIOS = (0.2, 0.15, 0.12, 0.1, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01)
#: The paced rows' frame interval (s).
PACE_S = 0.005
#: How long before each frame the "warmed" row's second pipeline starts the previous one.
WARM_AHEAD_S = 0.0003


def _aruco_detector(ratio: float | None) -> cv2.aruco.ArucoDetector:
    """Subpixel ArUco; ``ratio``: ArUco3 downscaling to that minimum marker length (as a
    fraction of the image's larger side), None for plain ArUco."""
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    if ratio is not None:
        p.useAruco3Detection = True
        p.minMarkerLengthRatioOriginalImg = float(ratio)
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), p)


def aruco3_ratio(frames: list[np.ndarray]) -> float:
    """The largest of :data:`ARUCO3_RATIOS` with which ArUco3 finds marker 0 in every
    frame (the smallest ratio if none does: that row's detect% then says so)."""
    for r in ARUCO3_RATIOS:
        det = _aruco_detector(r)
        if all((ids := det.detectMarkers(f)[1]) is not None and 0 in ids for f in frames):
            return r
    return ARUCO3_RATIOS[-1]


def _paced(paced: bool, ahead: Callable[[], None] | None = None) -> Callable[[], None]:
    """A wait before each frame: until the next PACE_S slot when ``paced``, else none;
    ``ahead`` runs :data:`WARM_AHEAD_S` before each slot."""
    if not paced:
        return lambda: None
    nxt = [time.perf_counter()]

    def until(t: float) -> None:
        while (d := t - time.perf_counter()) > 0:
            time.sleep(d)

    def wait() -> None:
        nxt[0] += PACE_S
        if ahead is not None:
            until(nxt[0] - WARM_AHEAD_S)
            ahead()
        until(nxt[0])

    return wait


def _warm_previous(
    warm: Pipeline, frames: list[np.ndarray], reports: np.ndarray
) -> Callable[[], None]:
    """Before each frame, the previous one through ``warm`` (another pipeline: the timed
    one's state is untouched)."""
    k = [0]

    def run() -> None:
        if k[0] > 0:
            i = k[0] - 1
            warm.process(frames[i], i * FRAME_NS, i, reports[i])
        k[0] += 1

    return run


def _no_stage(name: str) -> None:
    pass


def run_resolution(
    width: int, height: int, n: int, seed: int = 0, stage: Callable[[str], None] = _no_stage
) -> tuple[list[Result], CameraModel, list[np.ndarray], float, Rig, np.ndarray]:
    """The rows at one resolution, plus the camera, the triangle frames, the ArUco3
    ratio used, and the rig and its TCP reports (N, 4, 4) the "+ pose" rows take as the
    prior; ``stage(name)`` is told as rendering and each row start."""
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

    def ours(name: str, track: bool, paced: bool = False, numpy: bool = False) -> Result:
        with jit.numpy_path() if numpy else contextlib.nullcontext():
            return _ours(name, track, paced)

    def _ours(name: str, track: bool, paced: bool) -> Result:
        det = TriangleDetector(camera=cam)
        det.detect(tri[0])  # warm-up
        det.reset()
        times, errs, rad = [], [], []
        found = labels = 0
        wait = _paced(paced)
        for img, truth in zip(tri, t_tri, strict=True):
            if not track:
                det.reset()
            wait()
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

    rig = demo_rig(seed)
    reports = rig.report(T)

    def with_pose(
        name: str,
        paced: bool = False,
        numpy: bool = False,
        general: bool = False,
        warmed: bool = False,
    ) -> Result:
        wait = _paced(paced)
        if warmed:
            warm = Pipeline(
                cam, rd.TOOL_TRIANGLE, T_base_cam=rig.T_base_cam, T_tcp_tool=rig.T_tcp_tool
            )
            wait = _paced(True, _warm_previous(warm, tri, reports))
        with jit.numpy_path() if numpy else contextlib.nullcontext():
            times, poses = posed_times_ms(cam, tri, rig, reports, wait, common_kernel=not general)
        errs, rad = [], []
        labels = 0
        for r, truth in zip(poses, t_tri, strict=True):
            if r.status in (Status.OK, Status.DEGRADED):
                e, ok = _match(r.vertices_px, truth)
                labels += ok
                errs.append(e)
                rad.append(_radial(truth, e))
        return Result(name, times, errs, rad, len(errs), n, labels)

    def aruco(name: str, ratio: float | None, paced: bool = False) -> Result:
        det = _aruco_detector(ratio)
        det.detectMarkers(aru[0])
        times, errs, rad = [], [], []
        found = labels = 0
        wait = _paced(paced)
        for img, truth in zip(aru, t_aru, strict=True):
            wait()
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

    stage(f"{width}×{height}: the ArUco3 ratio")
    ratio = aruco3_ratio(aru)
    rows: list[tuple[str, Callable[[], Result]]] = [
        (TRACKED, lambda: ours(TRACKED, True)),
        (TRACKED_PACED, lambda: ours(TRACKED_PACED, True, paced=True)),
        (TRACKED_NUMPY, lambda: ours(TRACKED_NUMPY, True, numpy=True)),
        (POSE, lambda: with_pose(POSE)),
        (POSE_PACED, lambda: with_pose(POSE_PACED, paced=True)),
        (POSE_WARMED, lambda: with_pose(POSE_WARMED, warmed=True)),
        (POSE_GENERAL, lambda: with_pose(POSE_GENERAL, general=True)),
        (POSE_GENERAL_PACED, lambda: with_pose(POSE_GENERAL_PACED, paced=True, general=True)),
        (POSE_NUMPY, lambda: with_pose(POSE_NUMPY, numpy=True)),
        (FULL, lambda: ours(FULL, False)),
        ("ArUco, subpix", lambda: aruco("ArUco, subpix", None)),
        (ARUCO3, lambda: aruco(ARUCO3, ratio)),
        (ARUCO3_PACED, lambda: aruco(ARUCO3_PACED, ratio, paced=True)),
    ]
    for name, row in rows:
        stage(f"{width}×{height}: {name}")
        results.append(row())
    return results, cam, tri, ratio, rig, reports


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


def posed_times_ms(
    cam: CameraModel,
    frames: list[np.ndarray],
    rig: Rig,
    reports: np.ndarray,
    wait: Callable[[], None] = lambda: None,
    common_kernel: bool = True,
) -> tuple[np.ndarray, list[PoseResult]]:
    """Pipeline.process on the frames with the robot's reports (T_base_tcp (N, 4, 4)) as
    the prior: each frame's time (ms, the first frame's acquisition left out) and result.
    ``common_kernel`` False: every frame on the pipeline's general path."""
    pipeline = Pipeline(cam, rd.TOOL_TRIANGLE, T_base_cam=rig.T_base_cam, T_tcp_tool=rig.T_tcp_tool)
    pipeline.common_kernel = common_kernel
    times, results = [], []
    for i, img in enumerate(frames):
        wait()
        t0 = time.perf_counter_ns()
        results.append(pipeline.process(img, i * FRAME_NS, i, reports[i]))
        times.append((time.perf_counter_ns() - t0) / 1e6)
    return np.array(times[1:]), results


ROUNDS = 7


def _posed_median_ms(
    cam: CameraModel, frames: list[np.ndarray], rig: Rig, reports: np.ndarray
) -> float:
    """Median time of Pipeline.process over one pass of the sequence, prior included."""
    return float(np.median(posed_times_ms(cam, frames, rig, reports)[0]))


def format_table(title: str, results: list[Result]) -> str:
    head = (
        f"{'detector':30s} {'ms med':>7s} {'ms p95':>7s} {'detect%':>8s} "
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
            f"{r.name:30s} {np.median(r.times_ms):7.3f} {np.percentile(r.times_ms, 95):7.3f} "
            f"{100.0 * r.detected / r.frames:8.1f} {rms:10.4f} {bias:+11.4f} {p95:8.4f} "
            f"{100.0 * r.labels_ok / max(r.detected, 1):8.1f}"
        )
    return "\n".join(lines)


TRACKED, TRACKED_PACED, TRACKED_NUMPY = (
    "triangle, tracked", "triangle, tracked, paced", "triangle, tracked, NumPy"
)  # fmt: skip
POSE, POSE_PACED, POSE_NUMPY = (
    "tracked + pose", "tracked + pose, paced", "tracked + pose, NumPy"
)  # fmt: skip
POSE_WARMED = "tracked + pose, paced, warmed"
#: The same without the common-frame kernel (tracker.pose_jit): the pipeline's general path.
POSE_GENERAL, POSE_GENERAL_PACED = "tracked + pose, general", "tracked + pose, general, paced"
FULL = "triangle, full-frame"
#: The frames' capture interval, ns (the trajectory's 60 fps).
FRAME_NS = 16_666_667
ARUCO3, ARUCO3_PACED = "ArUco3, downscaling", "ArUco3, downscaling, paced"

#: Progress stages: per resolution, rendering, the ratio and thirteen rows; then the rounds.
STAGES = 2 * 15 + 1


def main(n: int = 200) -> str:
    from tracker.app.progress import Progress

    cv2.setNumThreads(1)
    out = []
    med, seqs, posing = {}, {}, {}
    with Progress("bench detect", STAGES, "stages") as progress:
        for w, h in ((640, 480), (1280, 720)):
            res, cam, tri, ratio, rig, reports = run_resolution(w, h, n, stage=progress.stage)
            title = (
                f"detect, {w}×{h}, {n} frames, noise σ=2, f=800 px, 1 thread; kernels: "
                f"{'numba' if jit.enabled() else 'NumPy (' + str(jit.why_not()) + ')'}; "
                f"ArUco3 minMarkerLengthRatioOriginalImg {ratio:g}"
            )
            out.append(format_table(title, res))
            med[(w, h)] = {r.name: float(np.median(r.times_ms)) for r in res}
            seqs[(w, h)] = (cam, tri)
            posing[(w, h)] = (cam, tri, rig, reports)
        # The tables' resolutions are timed a minute apart, and this VM's speed drifts
        # within minutes: the size ratio is also taken from rounds that alternate the two.
        progress.stage(f"{ROUNDS} alternating rounds, 640×480 and 1280×720")
        rounds, posed = [], []
        for _ in range(ROUNDS):
            rounds.append(tuple(tracked_median_ms(*seqs[s]) for s in seqs))
            posed.append(tuple(_posed_median_ms(*posing[s]) for s in posing))
    ratios = [b / a for a, b in rounds]
    small, large = [r[0] for r in rounds], [r[1] for r in rounds]
    posed_ratios = [b / a for a, b in posed]
    a, b = med[(640, 480)], med[(1280, 720)]
    out.append(
        "\n".join(
            (
                f"tracked vs downscaling ArUco3: {a[ARUCO3] / a[TRACKED]:.1f}× faster at "
                f"640×480, {b[ARUCO3] / b[TRACKED]:.1f}× at 1280×720 (paced: "
                f"{a[ARUCO3_PACED] / a[TRACKED_PACED]:.1f}×, "
                f"{b[ARUCO3_PACED] / b[TRACKED_PACED]:.1f}×); 1280×720 / 640×480 = "
                f"{b[TRACKED] / a[TRACKED]:.2f}",
                f"tracked + pose vs downscaling ArUco3: {a[ARUCO3] / a[POSE]:.1f}× faster at "
                f"640×480, {b[ARUCO3] / b[POSE]:.1f}× at 1280×720 (paced: "
                f"{a[ARUCO3_PACED] / a[POSE_PACED]:.1f}×, "
                f"{b[ARUCO3_PACED] / b[POSE_PACED]:.1f}×); 1280×720 / 640×480 = "
                f"{b[POSE] / a[POSE]:.2f}",
                f"full-frame vs downscaling ArUco3: {a[ARUCO3] / a[FULL]:.2f}× at 640×480, "
                f"{b[ARUCO3] / b[FULL]:.2f}× at 1280×720 (>1 = faster)",
                f"{ROUNDS} alternating rounds: tracked 640×480 median {np.median(small):.3f} "
                f"ms, 1280×720 {np.median(large):.3f} ms, ratio {np.median(ratios):.2f} "
                f"(rounds {min(ratios):.2f}–{max(ratios):.2f}); tracked + pose 640×480 "
                f"{np.median([p[0] for p in posed]):.3f} ms, 1280×720 "
                f"{np.median([p[1] for p in posed]):.3f} ms, ratio "
                f"{np.median(posed_ratios):.2f} (rounds {min(posed_ratios):.2f}–"
                f"{max(posed_ratios):.2f})",
            )
        )
    )
    return "\n\n".join(out)

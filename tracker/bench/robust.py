"""`tracker bench robust`: detection rate and vertex error per image degradation.

One smooth trajectory (640×480, the demo lens, the 5 cm tool mark at 0.4–0.8 m, tilts up
to 50°) is rendered once per background and degraded many ways: noise, JPEG at the
qualities MJPG webcams use (4:2:0 chroma), defocus, motion blur, uneven light, and all of
them together. Each row runs one tracking detector through the sequence. For scale, the
must-show condition (JPEG 80 + σ 3 over a photo-like background) also has an ArUco row: a
5 cm DICT_4X4_50 marker at the same poses, subpixel corners.

Columns: detected % (a detection, right or wrong), wrong % (a detection with a vertex
more than 2 px from the truth: a detector should say nothing rather than that), vertex
RMS and p95 over the right detections (px, against the exact projection, labels matched
cyclically), and the share of lost frames by the detector's reason.
"""

from __future__ import annotations

import tempfile
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from drivers.opencv_camera import OpenCVCamera
from drivers.protocols import EndOfStream
from tracker.detect import DetectorConfig, TriangleDetector
from tracker.detect.config import COMPRESSED_CHROMA_WEIGHT, RAW_CHROMA_WEIGHT
from tracker.pipeline import Pipeline
from tracker.sim import render as rd
from tracker.sim import scenes
from tracker.sim import trajectory as tj
from tracker.sim.scenes import demo_camera
from tracker.transforms import R_from_rotvec, interpolate, make_T, pose_error

#: A detection this far (px) from the truth at any vertex is wrong, not inaccurate.
WRONG_PX = 2.0


@dataclass(frozen=True)
class Condition:
    name: str
    background: str = "photo"  # photo | clutter
    motion_blur: float = 0.0  # exposure / frame interval
    effects: dict = field(default_factory=dict)
    chroma_weight: float | None = None  # None: the daemon's choice for these frames


CONDITIONS = (
    Condition("test preset (clutter, σ 2)", "clutter", effects={"noise_sigma": 2.0}),
    Condition("clean, photo", effects={"noise_sigma": 0.0}),
    Condition("noise σ 3", effects={"noise_sigma": 3.0}),
    Condition("noise σ 8", effects={"noise_sigma": 8.0}),
    Condition("JPEG 95 + σ 3", effects={"noise_sigma": 3.0, "jpeg_quality": 95}),
    Condition("JPEG 80 + σ 3", effects={"noise_sigma": 3.0, "jpeg_quality": 80}),
    Condition("JPEG 70 + σ 3", effects={"noise_sigma": 3.0, "jpeg_quality": 70}),
    Condition(
        "JPEG 80 + σ 3, raw frames' weight",
        effects={"noise_sigma": 3.0, "jpeg_quality": 80},
        chroma_weight=RAW_CHROMA_WEIGHT,
    ),
    Condition(
        "test preset, compressed weight",
        "clutter",
        effects={"noise_sigma": 2.0},
        chroma_weight=COMPRESSED_CHROMA_WEIGHT,
    ),
    Condition("defocus 1.5 px + σ 3", effects={"noise_sigma": 3.0, "defocus_sigma": 1.5}),
    Condition("motion blur 0.5 + σ 3", motion_blur=0.5, effects={"noise_sigma": 3.0}),
    Condition(
        "uneven light + σ 3",
        effects={"noise_sigma": 3.0, "gain": 0.7, "gradient": 0.8, "gradient_angle": 0.6},
    ),
    Condition(
        "σ 8 + defocus 1.5 + blur 0.5",
        motion_blur=0.5,
        effects={"noise_sigma": 8.0, "defocus_sigma": 1.5},
    ),
    Condition(
        "all + JPEG 80",
        motion_blur=0.5,
        effects={
            "noise_sigma": 8.0,
            "defocus_sigma": 1.5,
            "jpeg_quality": 80,
            "gain": 0.8,
            "gradient": 0.5,
        },
    ),
)

#: The condition the ArUco row is measured at.
ARUCO_AT = "JPEG 80 + σ 3"


@dataclass
class Row:
    name: str
    frames: int
    detected: int = 0
    wrong: int = 0
    errors: list = field(default_factory=list)  # (3, 2) per right detection
    reasons: Counter = field(default_factory=Counter)

    def cells(self) -> tuple[float, float, float, float]:
        if self.errors:
            e = np.linalg.norm(np.concatenate(self.errors), axis=1)
            rms, p95 = float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))
        else:
            rms = p95 = float("nan")
        return 100.0 * self.detected / self.frames, 100.0 * self.wrong / self.frames, rms, p95


def _match(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    k = len(truth)
    errs = [np.roll(found, -r, axis=0) - truth for r in range(k)]
    return errs[int(np.argmin([np.abs(e).max() for e in errs]))]


class Sequence:
    """The trajectory's geometry, rendered once per background and blur."""

    def __init__(self, n: int, seed: int = 0) -> None:
        self.n, self.seed = n, seed
        self.camera = demo_camera()
        self.T = tj.smooth_random(
            n + 1, 60.0, seed=seed, depth=(0.4, 0.8), lateral=0.12, max_tilt=np.radians(50)
        )
        self._cache: dict = {}
        self._backgrounds = {
            "photo": rd.photo_like(self.camera.width, self.camera.height, seed + 5),
            "clutter": rd.clutter(self.camera.width, self.camera.height, seed + 1),
        }

    def geometry(self, background: str, motion_blur: float, aruco: bool = False) -> list:
        key = (background, motion_blur, aruco)
        if key not in self._cache:
            marker = rd.ArucoMark(side=0.05) if aruco else None
            out = []
            for i in range(self.n):
                T_end = None
                if motion_blur > 0:
                    T_end = interpolate(self.T[i], self.T[i + 1], motion_blur)
                scene = rd.Scene(
                    self.camera, T_cam_tool=self.T[i], background=self._backgrounds[background],
                    T_cam_tool_end=T_end, aruco=marker, effects=rd.Effects(seed=i),
                )  # fmt: skip
                out.append(rd.render(scene, quantize=False))
            self._cache[key] = out
        return self._cache[key]

    def truth(self, c: Condition, points: np.ndarray = rd.TOOL_TRIANGLE) -> list[np.ndarray]:
        """Exact projections (k, 2) of ``points`` per frame; with motion blur, at the middle
        of the exposure (where a blurred edge's half-level crossing lies)."""
        mid = [interpolate(self.T[i], self.T[i + 1], c.motion_blur / 2) for i in range(self.n)]
        return [rd.project_points(self.camera, T, points) for T in mid]

    def frames(self, c: Condition, aruco: bool = False) -> list[np.ndarray]:
        geo = self.geometry(c.background, c.motion_blur, aruco)
        return [
            rd.degrade(g, rd.Effects(seed=self.seed * 7919 + i, **c.effects))
            for i, g in enumerate(geo)
        ]


def detector_for(c: Condition) -> DetectorConfig:
    """What the daemon runs on such frames: the compressed stream's chroma weight for
    JPEG (an MJPG camera), the raw one otherwise (unless the condition fixes it)."""
    if c.chroma_weight is not None:
        return DetectorConfig(edge_chroma_weight=c.chroma_weight)
    jpeg = bool(c.effects.get("jpeg_quality"))
    return DetectorConfig(
        edge_chroma_weight=COMPRESSED_CHROMA_WEIGHT if jpeg else RAW_CHROMA_WEIGHT
    )


def run_ours(seq: Sequence, c: Condition) -> Row:
    det = TriangleDetector(detector_for(c), camera=seq.camera)
    row = Row(c.name, seq.n)
    for img, truth in zip(seq.frames(c), seq.truth(c), strict=True):
        d = det.detect(img)
        if d is None:
            row.reasons[getattr(det, "last_reason", None) or "?"] += 1
            continue
        row.detected += 1
        e = _match(d.vertices, truth)
        if np.abs(e).max() > WRONG_PX:
            row.wrong += 1
        else:
            row.errors.append(e)
    return row


def run_aruco(seq: Sequence, c: Condition) -> Row:
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), p)
    row = Row(f"ArUco subpix, {c.name}", seq.n)
    truths = seq.truth(c, rd.ArucoMark(side=0.05).corners())
    for img, truth in zip(seq.frames(c, aruco=True), truths, strict=True):
        corners, ids, _ = det.detectMarkers(img)
        if ids is None or 0 not in ids.ravel():
            row.reasons["not found"] += 1
            continue
        row.detected += 1
        found = corners[int(np.nonzero(ids.ravel() == 0)[0][0])].reshape(4, 2)
        e = _match(found, truth)
        if np.abs(e).max() > WRONG_PX:
            row.wrong += 1
        else:
            row.errors.append(e)
    return row


def format_table(title: str, rows: list[Row]) -> str:
    head = (
        f"{'condition':34s} {'detect%':>8s} {'wrong%':>7s} {'RMS px':>8s} {'p95 px':>7s}  "
        "lost by reason"
    )
    lines = [title, head, "-" * (len(head) + 20)]
    for r in rows:
        det, wrong, rms, p95 = r.cells()
        why = ", ".join(f"{k} {v}" for k, v in r.reasons.most_common(3))
        lines.append(f"{r.name:34s} {det:8.1f} {wrong:7.1f} {rms:8.4f} {p95:7.4f}  {why}")
    return "\n".join(lines)


#: Video encodings of the demo recording: (name, fourcc, file suffix, writer backend,
#: quality or 0 for the writer's default). FFmpeg's MJPG default is about JPEG 80 in
#: size, OpenCV's own MJPG writer at 80 is twice that.
VIDEOS = (
    ("MJPG, FFmpeg's default quality", "MJPG", ".avi", cv2.CAP_FFMPEG, 0),
    ("MJPG, OpenCV's writer, quality 80", "MJPG", ".avi", cv2.CAP_OPENCV_MJPEG, 80),
    ("MJPG, OpenCV's writer, quality 50", "MJPG", ".avi", cv2.CAP_OPENCV_MJPEG, 50),
    ("MPEG-4 part 2 (mp4v), FFmpeg", "mp4v", ".mp4", cv2.CAP_FFMPEG, 0),
)


def _detect_all(images, camera, weight: float = RAW_CHROMA_WEIGHT) -> list[np.ndarray | None]:
    det = TriangleDetector(DetectorConfig(edge_chroma_weight=weight), camera=camera)
    return [None if (d := det.detect(img)) is None else d.vertices for img in images]


def _through_opencv(
    images, fps: float, fourcc: str, suffix: str, api: int, quality: int
) -> tuple[dict, int]:
    """The frames written as a video file, read back through the OpenCV camera driver:
    {frame index: image}, and the file's size in bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / f"demo{suffix}")
        h, w = images[0].shape[:2]
        out = cv2.VideoWriter(path, api, cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
        if quality:
            out.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
        for img in images:
            out.write(img)
        out.release()
        size = Path(path).stat().st_size
        cam = OpenCVCamera(path, fps=fps)
        cam.open()
        got = {}
        try:
            while (f := cam.read_next(2.0)) is not None:
                got[f.seq] = f.image
        except EndOfStream:
            pass
        finally:
            cam.close()
        return got, size


def video_table(frames: int = 240) -> str:
    """The demo recording (rendered here, the same frames as `tracker render --preset
    demo`) as video files through the OpenCV driver, against its lossless replay."""
    opt = replace(scenes.PRESETS["demo"], frames=frames)
    cam = scenes.demo_camera(opt.width, opt.height, opt.distortion)
    images = [f[0] for f in scenes.frames(opt, cam, scenes.demo_rig(opt.seed))]
    lossless = _detect_all(images, cam)
    head = (
        f"{'encoding':34s} {'kB/frame':>8s} {'frames':>7s} {'detect%':>8s} "
        f"{'RMS px vs lossless':>19s}"
    )
    lines = [
        f"the demo recording ({frames} frames, 640×480) as video through the OpenCV driver",
        head,
        "-" * len(head),
    ]
    n_ref = sum(v is not None for v in lossless)
    lines.append(
        f"{'lossless (the recording)':34s} {'':8s} {frames:7d} {100 * n_ref / frames:8.1f} "
        f"{0:19.4f}"
    )
    for name, fourcc, suffix, api, quality in VIDEOS:
        got, size = _through_opencv(images, opt.fps, fourcc, suffix, api, quality)
        order = sorted(got)
        found = _detect_all([got[i] for i in order], cam, COMPRESSED_CHROMA_WEIGHT)
        err = [
            np.linalg.norm(v - lossless[i], axis=1)
            for i, v in zip(order, found, strict=True)
            if v is not None and lossless[i] is not None
        ]
        rms = float(np.sqrt(np.mean(np.concatenate(err) ** 2))) if err else float("nan")
        det = 100.0 * sum(v is not None for v in found) / max(len(order), 1)
        kb = size / 1000 / frames
        lines.append(f"{name:34s} {kb:8.1f} {len(order):7d} {det:8.1f} {rms:19.4f}")
    return "\n".join(lines)


def pose_table(seq: Sequence, c: Condition) -> str:
    """Pose error at condition ``c``: ours through the pipeline with the true pose as the
    prior (the right P3P branch, as a good robot prior gives), ArUco by
    cv2.solvePnP(IPPE_SQUARE) on its four subpixel corners."""
    truth = [interpolate(seq.T[i], seq.T[i + 1], c.motion_blur / 2) for i in range(seq.n)]
    pl = Pipeline(
        seq.camera, rd.TOOL_TRIANGLE, detector_for(c), T_base_cam=np.eye(4), T_tcp_tool=np.eye(4)
    )
    ours = []
    for i, (img, T) in enumerate(zip(seq.frames(c), truth, strict=True)):
        res = pl.process(img, i * 16_666_667, i, T)
        if res.T_cam_tool is not None:
            ours.append(pose_error(res.T_cam_tool, T))
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), p)
    obj = rd.ArucoMark(side=0.05).corners().astype(np.float32)
    K, D = seq.camera.K, seq.camera.D
    theirs = []
    for img, T in zip(seq.frames(c, aruco=True), truth, strict=True):
        corners, ids, _ = det.detectMarkers(img)
        if ids is None or 0 not in ids.ravel():
            continue
        found = corners[int(np.nonzero(ids.ravel() == 0)[0][0])].reshape(4, 1, 2)
        ok, rvec, tvec = cv2.solvePnP(obj, found, K, D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if ok:
            T_est = make_T(R_from_rotvec(rvec.ravel()), tvec.ravel())
            theirs.append(pose_error(T_est, T))
    head = (
        f"{'pose at ' + c.name:34s} {'found%':>7s} {'mm med':>7s} {'mm p95':>7s} "
        f"{'° med':>6s} {'° p95':>6s}"
    )
    lines = [head, "-" * len(head)]
    for name, errs in (("triangle, true pose as prior", ours), ("ArUco + IPPE_SQUARE", theirs)):
        e = np.array(errs).reshape(-1, 2)
        mm, deg = e[:, 0] * 1000, np.degrees(e[:, 1])
        lines.append(
            f"{name:34s} {100 * len(e) / seq.n:7.1f} {np.median(mm):7.2f} "
            f"{np.percentile(mm, 95):7.2f} {np.median(deg):6.2f} {np.percentile(deg, 95):6.2f}"
        )
    return "\n".join(lines)


#: Progress stages: rendering, the conditions, the pose table, the videos.
STAGES = len(CONDITIONS) + 3


def main(n: int = 120) -> str:
    """The tables; n frames per condition, and the video table over 2n frames of the
    demo recording (240 = all of it)."""
    from tracker.app.progress import Progress

    cv2.setNumThreads(1)
    with Progress("bench robust", STAGES, "stages") as progress:
        progress.stage("rendering")
        seq = Sequence(n)
        rows = []
        for c in CONDITIONS:
            progress.stage(c.name)
            rows.append(run_ours(seq, c))
        aruco = next(c for c in CONDITIONS if c.name == ARUCO_AT)
        rows.append(run_aruco(seq, aruco))
        table = format_table(
            f"robust: {n} frames per condition, 640×480, demo lens, 5 cm mark at 0.4–0.8 m, "
            "tracking detector",
            rows,
        )
        progress.stage("pose error")
        table += "\n\n" + pose_table(seq, aruco)
        progress.stage("the demo recording as video")
        return table + "\n\n" + video_table(min(2 * n, 240))

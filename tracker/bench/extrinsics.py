"""The base rectangle and the camera's pose from it, measured on rendered views: what
`tracker calibrate extrinsics` can promise. ``python -m tracker.bench.extrinsics``.

Every view is the seed's 7.8 × 4.3 cm rectangle on its plate over a photo-like
background (a new one per pose), seen by the demo camera (640×480, f = 800 px, k1 = −0.08)
or its 1280×960 twin; the geometry is rendered once per pose and degraded per view (each
view its own noise and JPEG seed, as several shots from a fixed camera are).

Tables:

* *line detectors*: the seed's Hough lines against least-squares lines through the
  colour blob's outline, both followed by the same sub-pixel pass — found %, corner error
  of the detector's own lines (their intersections) and after the sub-pixel pass.
* *pose*: per distance and condition, the error of T_cam_base from one view and from
  eight combined, and the seed's P4P (refined) against IPPE.
* *tilt*: at 1 m, the error against the viewing angle (face-on is ill-conditioned).
* *size*: at 1 m, what a larger rectangle or more pixels buy.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from tracker.calib import extrinsics as ex
from tracker.calib import rectangle as rc
from tracker.camera import CameraModel
from tracker.marks import BASE_RECTANGLE
from tracker.sim import render as rd
from tracker.sim import scenes
from tracker.sim import trajectory as tj
from tracker.transforms import pose_error

CONDITIONS = {
    "clean": {},
    "σ 2": {"noise_sigma": 2.0},
    "σ 2 + JPEG 90": {"noise_sigma": 2.0, "jpeg_quality": 90},
    "σ 2 + JPEG 75": {"noise_sigma": 2.0, "jpeg_quality": 75},
    "σ 2 + defocus 1 px": {"noise_sigma": 2.0, "defocus_sigma": 1.0},
}
MUST_SHOW = "σ 2 + JPEG 90"


def random_pose(
    rng: np.random.Generator, distance: float, tilt_deg: float | None = None
) -> np.ndarray:
    """T_cam_base (4, 4): the rectangle ``distance`` m away, tilted ``tilt_deg`` (default
    0–55° at random) in any direction, turned ±35° in the image (the labelling rule needs
    < 45°), off-centre."""
    tilt = rng.uniform(0, 55) if tilt_deg is None else tilt_deg
    return tj.facing_pose(
        np.array([[*rng.uniform(-0.12, 0.12, 2) * distance, distance]]),
        np.radians([tilt]), np.array([rng.uniform(0, 2 * np.pi)]),
        np.radians([rng.uniform(-35, 35)]), np.zeros(3),
    )[0]  # fmt: skip


def _geometry(camera: CameraModel, T: np.ndarray, rect: np.ndarray, seed: int) -> np.ndarray:
    bg = rd.photo_like(camera.width, camera.height, seed=seed)
    scene = rd.Scene(camera, T_cam_base=T, base=rd.BaseMark(corners=rect), background=bg)
    return rd.render(scene, quantize=False)


def _view(geometry: np.ndarray, effects: dict, seed: int) -> np.ndarray:
    return rd.degrade(geometry, rd.Effects(seed=seed, **effects))


# ------------------------------------------------------------------------ detectors


DETECTOR_CONDITIONS = {
    "σ 2 + JPEG 85–95": {"noise_sigma": 2.0},
    "σ 3 + JPEG 70": {"noise_sigma": 3.0, "jpeg_quality": 70},
    "dim, uneven light, σ 2 + JPEG 90": {
        "noise_sigma": 2.0, "jpeg_quality": 90, "gain": 0.5, "gradient": 0.8,
        "gradient_angle": 0.7,
    },
    "defocus 1.5 px, σ 2 + JPEG 90": {"noise_sigma": 2.0, "jpeg_quality": 90,
                                      "defocus_sigma": 1.5},
}  # fmt: skip


@dataclass
class DetectorRow:
    found: int = 0
    total: int = 0
    coarse_px: list[float] = field(default_factory=list)
    final_px: list[float] = field(default_factory=list)
    ms: float = 0.0

    def add(self, r: rc.Rectangle | rc.NotFound, truth: np.ndarray, ms: float) -> None:
        self.total += 1
        self.ms += ms
        if not isinstance(r, rc.Rectangle):
            return
        self.found += 1
        coarse = rc.corners_of(r.coarse)  # P0P1, P1P3, P3P2, P2P0 meet at P0, P1, P3, P2
        if coarse is not None:
            self.coarse_px += list(np.linalg.norm(coarse - truth[[0, 1, 3, 2]], axis=1))
        self.final_px += list(np.linalg.norm(r.corners - truth, axis=1))


def detectors(poses: int = 40, seed: int = 1) -> str:
    """The line detectors' table: ``poses`` views at 0.5–1.3 m per condition."""
    cam = scenes.demo_camera()
    rng = np.random.default_rng(seed)
    rows = {(c, m): DetectorRow() for c in DETECTOR_CONDITIONS for m in rc.METHODS}
    for i in range(poses):
        T = random_pose(rng, rng.uniform(0.5, 1.3))
        geometry = _geometry(cam, T, BASE_RECTANGLE, seed + i)
        truth = rd.project_points(cam, T, BASE_RECTANGLE)
        jpeg = int(rng.integers(85, 96))
        for c, fx in DETECTOR_CONDITIONS.items():
            img = _view(geometry, {"jpeg_quality": jpeg, **fx}, i)
            for m in rc.METHODS:
                t0 = time.perf_counter()
                r = rc.find(img, cam, method=m)
                rows[c, m].add(r, truth, 1e3 * (time.perf_counter() - t0))
    out = [
        f"line detectors: {poses} views per row, the rectangle at 0.5–1.3 m, tilt 0–55°, turned "
        "±35°, photo-like background, 640×480 demo lens",
        f"{'condition':<34} {'lines':<8} {'found':>6} {'lines alone: corner px':>24} "
        f"{'+ sub-pixel: corner px':>24} {'ms/image':>9}",
        f"{'':<34} {'':<8} {'':>6} {'median':>11} {'p95':>12} {'median':>11} {'p95':>12}",
    ]
    for (c, m), row in rows.items():
        co, f = np.array(row.coarse_px), np.array(row.final_px)
        stats = (
            f"{np.median(co):11.3f} {np.percentile(co, 95):12.3f} "
            f"{np.median(f):11.4f} {np.percentile(f, 95):12.4f}"
            if row.found
            else f"{'—':>11} {'—':>12} {'—':>11} {'—':>12}"
        )
        out.append(
            f"{c:<34} {m:<8} {100 * row.found / row.total:5.0f}% {stats} {row.ms / row.total:9.1f}"
        )
    return "\n".join(out)


# ------------------------------------------------------------------------ poses


@dataclass
class PoseStats:
    single_mm: list[float]
    single_deg: list[float]
    combined_mm: list[float]
    combined_deg: list[float]
    agree_mm: list[float]
    agree_deg: list[float]
    closed_mm: list[float]
    closed_deg: list[float]
    found: int = 0
    total: int = 0


def pose_stats(
    camera: CameraModel, rect: np.ndarray, distance: float, effects: dict, poses: int,
    views: int, seed: int, tilt_deg: float | None = None,
) -> PoseStats:  # fmt: skip
    """Errors over ``poses`` random poses at ``distance``, ``views`` images each."""
    rng = np.random.default_rng(seed)
    s = PoseStats([], [], [], [], [], [], [], [])
    for i in range(poses):
        T = random_pose(rng, distance, tilt_deg)
        geometry = _geometry(camera, T, rect, seed * 1000 + i)
        vs, cs = [], []
        for k in range(views):
            r = rc.find(_view(geometry, effects, 100 * i + k), camera, rect)
            s.total += 1
            if not isinstance(r, rc.Rectangle):
                continue
            v = ex.solve_view(r.corners, camera, rect)
            if v is None:
                continue
            s.found += 1
            vs.append(v)
            cs.append(r.corners)
            dt, dr = pose_error(v.T_cam_base, T)
            s.single_mm.append(1e3 * dt)
            s.single_deg.append(math.degrees(dr))
            a, b = v.disagreement
            s.agree_mm.append(1e3 * a)
            s.agree_deg.append(math.degrees(b))
            a, b = v.closed_form_disagreement
            s.closed_mm.append(1e3 * a)
            s.closed_deg.append(math.degrees(b))
        if vs:
            c = ex.combine(vs, np.array(cs), camera, rect)
            dt, dr = pose_error(c.T_cam_base, T)
            s.combined_mm.append(1e3 * dt)
            s.combined_deg.append(math.degrees(dr))
    return s


def _md(v: list[float], f: str = "{:.3f}") -> str:
    if not v:
        return "—"
    return f"{f.format(np.median(v))}/{f.format(max(v))}"


def pose_table(
    poses: int = 6, views: int = 8, distances=(0.65, 1.0, 1.3), conditions=tuple(CONDITIONS)
) -> str:
    """T_cam_base's error per distance and condition (demo camera, the seed's rectangle)."""
    cam = scenes.demo_camera()
    out = [
        f"pose: the seed's 7.8 × 4.3 cm rectangle, 640×480 demo lens, {poses} random poses per "
        f"row (tilt 0–55°, turned ±35°), {views} views each; median/max over the poses",
        f"{'distance':>8} {'condition':<20} {'found':>6} {'one view mm':>13} {'one view °':>13} "
        f"{f'{views} views mm':>13} {f'{views} views °':>13} "
        f"{'P4P−IPPE mm':>13} {'P4P−IPPE °':>15} {'closed forms °':>15}",
    ]
    for distance in distances:
        for name in conditions:
            s = pose_stats(cam, BASE_RECTANGLE, distance, CONDITIONS[name], poses, views, seed=7)
            out.append(
                f"{distance:7.2f}m {name:<20} {100 * s.found / s.total:5.0f}% "
                f"{_md(s.single_mm, '{:.2f}'):>13} {_md(s.single_deg, '{:.3f}'):>13} "
                f"{_md(s.combined_mm, '{:.2f}'):>13} {_md(s.combined_deg, '{:.3f}'):>13} "
                f"{_md(s.agree_mm, '{:.3f}'):>13} {_md(s.agree_deg, '{:.4f}'):>15} "
                f"{_md(s.closed_deg, '{:.2f}'):>15}"
            )
    return "\n".join(out)


def size_table(poses: int = 6, views: int = 8) -> str:
    """At 1 m, σ 2 + JPEG 90: the seed's rectangle and camera, more pixels, a larger sheet."""
    rows = [
        ("seed's 7.8 × 4.3 cm, 640×480", scenes.demo_camera(), BASE_RECTANGLE),
        ("seed's 7.8 × 4.3 cm, 1280×960", scenes.demo_camera(1280, 960), BASE_RECTANGLE),
        ("A6 card 14.8 × 10.5 cm, 640×480", scenes.demo_camera(), _rect(0.148, 0.105)),
    ]
    out = [
        f"size: at 1 m, {MUST_SHOW}, {poses} poses × {views} views; median/max over the poses",
        f"{'rectangle, camera':<34} {'one view mm':>13} {'one view °':>13} "
        f"{f'{views} views mm':>13} {f'{views} views °':>13}",
    ]
    for name, cam, rect in rows:
        s = pose_stats(cam, rect, 1.0, CONDITIONS[MUST_SHOW], poses, views, seed=9)
        out.append(
            f"{name:<34} {_md(s.single_mm, '{:.2f}'):>13} {_md(s.single_deg, '{:.3f}'):>13} "
            f"{_md(s.combined_mm, '{:.2f}'):>13} {_md(s.combined_deg, '{:.3f}'):>13}"
        )
    return "\n".join(out)


def tilt_table(poses: int = 6, views: int = 8, tilts=(0, 10, 20, 35, 50)) -> str:
    """At 1 m, σ 2 + JPEG 90, the seed's rectangle: the error against the viewing angle.
    Face-on, a small target's tilt shows only as a hair of foreshortening."""
    cam = scenes.demo_camera()
    out = [
        f"tilt: at 1 m, {MUST_SHOW}, the seed's rectangle, 640×480; {poses} poses × {views} "
        "views per row (tilt direction and turn at random); median/max over the poses",
        f"{'tilt':>5} {'one view mm':>13} {'one view °':>13} {f'{views} views mm':>13} "
        f"{f'{views} views °':>13}",
    ]
    for tilt in tilts:
        s = pose_stats(cam, BASE_RECTANGLE, 1.0, CONDITIONS[MUST_SHOW], poses, views, 11, tilt)
        out.append(
            f"{tilt:4.0f}° {_md(s.single_mm, '{:.2f}'):>13} {_md(s.single_deg, '{:.3f}'):>13} "
            f"{_md(s.combined_mm, '{:.2f}'):>13} {_md(s.combined_deg, '{:.3f}'):>13}"
        )
    return "\n".join(out)


def _rect(w: float, h: float) -> np.ndarray:
    return np.array(
        [[-w / 2, -h / 2, 0.0], [w / 2, -h / 2, 0.0], [-w / 2, h / 2, 0.0], [w / 2, h / 2, 0.0]]
    )


def main(poses: int = 6, views: int = 8, detector_views: int = 40) -> str:
    """All four tables."""
    return "\n\n".join(
        [
            detectors(detector_views), pose_table(poses, views), tilt_table(poses, views),
            size_table(poses, views),
        ]
    )  # fmt: skip


if __name__ == "__main__":
    import cv2

    cv2.setNumThreads(1)
    print(main())

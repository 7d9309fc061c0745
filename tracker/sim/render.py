"""Synthetic camera frames of the seed's marks, with exact ground truth.

A scene is a few planar objects — the tool mark (a filled triangle on a neutral plate),
the base mark (a rectangle on a base plate), optionally a checkerboard — over a cluttered
background, seen by a calibrated camera (pinhole + plumb-bob distortion), then degraded:
illumination gain and gradient, defocus and motion blur, occlusion, a distractor blob of
the mark's colour, Gaussian noise.

Geometry is exact: each pixel (centre at integer coordinates, OpenCV's convention, so
pixel (r, c) covers [c − ½, c + ½] × [r − ½, r + ½]) takes its colour from the plane point
seen through it. Pixels whose four corners see the same colour are filled directly; the
rest (edge pixels) are integrated with stratified, jittered samples (16 × 16 at the
marks' edges, 4 × 4 at plate outlines), so the
coverage estimate is unbiased and its error (≈ 0.004 px of edge position per pixel)
averages out along an edge. Rays come from the exact undistortion of the pixel corners,
interpolated bilinearly inside a pixel (the lens map is smooth at that scale).

Frames: camera x right, y down, z forward. Objects are planes z = 0 of their own frame;
``T_cam_obj`` (4×4) maps object points into the camera. Colours are BGR, 0–255.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.marks import BASE_MARK_BGR, BASE_RECTANGLE, MARK_BGR, TOOL_TRIANGLE
from tracker.transforms import apply, interpolate

PLATE_BGR = (178, 178, 178)  # neutral light grey
BASE_PLATE_BGR = (205, 205, 200)
SUPERSAMPLE = 16


@dataclass(frozen=True)
class ToolMark:
    """The triangle (3, 3) in the tool frame's z = 0 plane, on a plate ``margin`` wider."""

    points: F64 = field(default_factory=lambda: TOOL_TRIANGLE.copy())
    color: tuple[int, int, int] = MARK_BGR
    plate_color: tuple[int, int, int] = PLATE_BGR
    margin: float = 0.012


@dataclass(frozen=True)
class BaseMark:
    """The rectangle (4 corners (4, 3), base frame z = 0) on a plate ``margin`` wider."""

    corners: F64 = field(default_factory=lambda: BASE_RECTANGLE.copy())
    color: tuple[int, int, int] = BASE_MARK_BGR
    plate_color: tuple[int, int, int] = BASE_PLATE_BGR
    margin: float = 0.03


@dataclass(frozen=True)
class Checkerboard:
    """A board of ``cols`` × ``rows`` inner corners, squares of ``square`` m, origin at
    the first inner corner, in its frame's z = 0 plane (OpenCV's corner order)."""

    cols: int = 9
    rows: int = 6
    square: float = 0.025

    def corners(self) -> F64:
        """Inner corners (rows·cols, 3) in the board frame, row-major like OpenCV finds them."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.stack([j.ravel() * self.square, i.ravel() * self.square, 0 * j.ravel()], 1)


@dataclass(frozen=True)
class ArucoMark:
    """An ArUco marker of ``side`` m (black border included) centred on its frame's
    origin, on a white plate ``margin`` wider; corners (OpenCV's order: top-left,
    top-right, bottom-right, bottom-left as seen from the front) at (∓s/2, ±s/2)."""

    dictionary: int = cv2.aruco.DICT_4X4_50
    marker_id: int = 0
    side: float = 0.05
    margin: float = 0.012

    def corners(self) -> F64:
        h = self.side / 2
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def bits(self) -> NDArray[np.bool_]:
        """Cells (n, n), True = black, border included; row 0 is the top (+y)."""
        d = cv2.aruco.getPredefinedDictionary(self.dictionary)
        n = d.markerSize + 2
        img = cv2.aruco.generateImageMarker(d, self.marker_id, n)
        return img < 128


@dataclass(frozen=True)
class Effects:
    """Image degradations, all off by default. Lengths in pixels, ``gradient`` is the
    relative brightness change across the image width along ``gradient_angle`` (rad)."""

    gain: float = 1.0
    gradient: float = 0.0
    gradient_angle: float = 0.0
    noise_sigma: float = 0.0
    defocus_sigma: float = 0.0
    occlusion: float = 0.0  # fraction of the tool triangle's box hidden, from one side
    occlusion_angle: float = 0.0
    distractor: tuple[float, float, float] | None = None  # (u, v, radius) px, mark colour
    #: Re-encode the frame as JPEG at this quality (1–100), as an MJPG camera does; 0: off.
    jpeg_quality: int = 0
    #: The JPEG's chroma subsampling: "420" (OpenCV's and most webcams' MJPG), "422", "444".
    jpeg_sampling: str = "420"
    seed: int = 0


@dataclass
class Scene:
    """What one frame shows. Poses are ``T_cam_*`` (4×4); None leaves the object out."""

    camera: CameraModel
    T_cam_tool: F64 | None = None
    tool: ToolMark = field(default_factory=ToolMark)
    T_cam_base: F64 | None = None
    base: BaseMark = field(default_factory=BaseMark)
    T_cam_board: F64 | None = None
    board: Checkerboard = field(default_factory=Checkerboard)
    effects: Effects = field(default_factory=Effects)
    background: NDArray[np.uint8] | None = None
    #: Motion blur: the tool pose at the end of the exposure (start is T_cam_tool).
    T_cam_tool_end: F64 | None = None
    #: Draw this ArUco marker at T_cam_tool instead of the triangle (for comparisons).
    aruco: ArucoMark | None = None


# ----------------------------------------------------------------------------- rays


@lru_cache(maxsize=8)
def _corner_rays(K: bytes, D: bytes, width: int, height: int) -> F64:
    """Normalised coordinates (H+1, W+1, 2) of the pixel corners (c − ½, r − ½)."""
    cam = CameraModel(
        K=np.frombuffer(K).reshape(3, 3), D=np.frombuffer(D), width=width, height=height
    )
    u, v = np.meshgrid(np.arange(width + 1) - 0.5, np.arange(height + 1) - 0.5)
    return cam.undistort(np.stack([u, v], axis=-1))


def corner_rays(camera: CameraModel) -> F64:
    """Cached normalised coordinates of every pixel corner of ``camera``."""
    return _corner_rays(camera.K.tobytes(), camera.D.tobytes(), camera.width, camera.height)


def _plane_coords(xn: F64, T_cam_obj: F64) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Plane coordinates (x, y) where rays through normalised points xn (..., 2) meet the
    object's z = 0 plane, and whether that point is in front of the camera."""
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    n = R[:, 2]
    # Ray p = s (x, y, 1); plane n·(p − t) = 0 → s = n·t / n·(x, y, 1).
    den = n[0] * xn[..., 0] + n[1] * xn[..., 1] + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t) / den
    front = (s > 0) & np.isfinite(s)
    s = np.where(front, s, 0.0)
    px = s * xn[..., 0] - t[0]
    py = s * xn[..., 1] - t[1]
    pz = s - t[2]
    # Object coordinates: Rᵀ (p − t)
    x = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz
    y = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
    return x, y, front


# -------------------------------------------------------------------- planar layers

Labeler = Callable[[F64, F64], NDArray[np.int8]]


def _convex_inside(poly: F64, x: F64, y: F64) -> NDArray[np.bool_]:
    """Inside test of a convex polygon (K, 2), either winding, for points (x, y)."""
    area = 0.0
    k = len(poly)
    for i in range(k):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % k]
        area += x0 * y1 - x1 * y0
    sign = 1.0 if area > 0 else -1.0
    inside = np.ones(x.shape, dtype=bool)
    for i in range(k):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % k]
        inside &= sign * ((x1 - x0) * (y - y0) - (y1 - y0) * (x - x0)) >= 0.0
    return inside


def _box(points: F64, margin: float) -> F64:
    lo = points[:, :2].min(axis=0) - margin
    hi = points[:, :2].max(axis=0) + margin
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def _mark_on_plate(mark: F64, margin: float) -> tuple[Labeler, F64]:
    """Labels 1 = plate, 2 = mark; and the plate outline in plane coordinates."""
    plate = _box(mark, margin)
    hull = mark[:, :2] if len(mark) == 3 else mark[[0, 1, 3, 2], :2]

    def label(x: F64, y: F64) -> NDArray[np.int8]:
        out = _convex_inside(plate, x, y).astype(np.int8)
        out[_convex_inside(hull, x, y)] = 2
        return out

    return label, plate


def _board_labeler(board: Checkerboard) -> tuple[Labeler, F64]:
    """Labels 1 = white square (and the border), 2 = black square."""
    sq = board.square
    # Squares span from −1 to cols (rows) in square units around the inner corners.
    x0, y0 = -sq, -sq
    x1, y1 = board.cols * sq, board.rows * sq
    outline = np.array(
        [[x0 - sq, y0 - sq], [x1 + sq, y0 - sq], [x1 + sq, y1 + sq], [x0 - sq, y1 + sq]]
    )

    def label(x: F64, y: F64) -> NDArray[np.int8]:
        inside_border = _convex_inside(outline, x, y)
        squares = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        parity = (np.floor(x / sq).astype(np.int64) + np.floor(y / sq).astype(np.int64)) & 1
        out = inside_border.astype(np.int8)
        out[squares & (parity == 0)] = 2
        return out

    return label, outline


def _aruco_labeler(mark: ArucoMark) -> tuple[Labeler, F64]:
    """Labels 1 = white (plate and white cells), 2 = black cells."""
    bits = mark.bits()
    n = bits.shape[0]
    h = mark.side / 2
    cell = mark.side / n
    plate = _box(mark.corners(), mark.margin)

    def label(x: F64, y: F64) -> NDArray[np.int8]:
        out = _convex_inside(plate, x, y).astype(np.int8)
        col = np.floor((x + h) / cell).astype(np.int64)
        row = np.floor((h - y) / cell).astype(np.int64)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        black = np.zeros(x.shape, dtype=bool)
        black[inside] = bits[row[inside], col[inside]]
        out[black] = 2
        return out

    return label, plate


def _draw_plane(
    img: F64,
    camera: CameraModel,
    T_cam_obj: F64,
    label: Labeler,
    outline: F64,
    palette: Sequence[Sequence[float]],
    rng: np.random.Generator,
    extra_points: F64 | None = None,
    fine_labels: Sequence[int] = (2,),
) -> None:
    """Composite one planar object into img (H, W, 3) float, in place.

    label(x, y) gives 0 (nothing) or i ≥ 1 (colour palette[i − 1]) at plane points.
    outline: (K, 2) plane polygon that contains everything the object draws (for the
    image bounding box). extra_points: (P, 2) plane points whose pixels are always
    integrated (polygon vertices, which can hide between pixel corners).
    """
    H, W = camera.height, camera.width
    outline3 = np.c_[outline, np.zeros(len(outline))]
    # Dense outline samples, so distortion's curved edges stay inside the box.
    dense = np.concatenate(
        [
            np.linspace(outline3[i], outline3[(i + 1) % len(outline3)], 16)
            for i in range(len(outline3))
        ]
    )
    Pc = apply(T_cam_obj, dense)
    if np.any(Pc[:, 2] <= 1e-6):
        c0, r0, c1, r1 = 0, 0, W, H  # straddles the camera plane: test every pixel
    else:
        uv = camera.project(Pc)
        if not np.all(np.isfinite(uv)):
            return
        c0 = int(np.clip(np.floor(uv[:, 0].min()) - 2, 0, W))
        c1 = int(np.clip(np.ceil(uv[:, 0].max()) + 3, 0, W))
        r0 = int(np.clip(np.floor(uv[:, 1].min()) - 2, 0, H))
        r1 = int(np.clip(np.ceil(uv[:, 1].max()) + 3, 0, H))
    if c1 <= c0 or r1 <= r0:
        return
    grid = corner_rays(camera)[r0 : r1 + 1, c0 : c1 + 1]
    x, y, front = _plane_coords(grid, T_cam_obj)
    lab = np.where(front, label(x, y), 0).astype(np.int8)
    a, b, c, d = lab[:-1, :-1], lab[:-1, 1:], lab[1:, :-1], lab[1:, 1:]
    uniform = (a == b) & (a == c) & (a == d)
    if extra_points is not None and len(extra_points):
        Pv = (
            np.c_[extra_points, np.zeros(len(extra_points))] @ T_cam_obj[:3, :3].T
            + T_cam_obj[:3, 3]
        )
        if np.all(Pv[:, 2] > 0):
            uv = np.rint(camera.project(Pv)).astype(int)
            for cc, rr in uv:
                if r0 <= rr < r1 and c0 <= cc < c1:
                    uniform[rr - r0, cc - c0] = False
    pal = np.asarray(palette, dtype=np.float64)
    region = img[r0:r1, c0:c1]
    solid = uniform & (a > 0)
    region[solid] = pal[a[solid] - 1]
    edge = ~uniform
    # Edges of the fine labels (the marks) get the full sample count; the rest (plate
    # outlines) a coarse one — their exact position matters to nobody.
    fine = np.zeros_like(edge)
    for f in fine_labels:
        fine |= (a == f) | (b == f) | (c == f) | (d == f)
    for mask, s in ((edge & fine, SUPERSAMPLE), (edge & ~fine, 4)):
        er, ec = np.nonzero(mask)
        if er.size:
            region[er, ec] = _integrate(grid, er, ec, s, T_cam_obj, label, pal, region[er, ec], rng)


def _integrate(grid, er, ec, s, T_cam_obj, label, pal, under, rng) -> F64:
    """Colours (E, 3) of pixels (er, ec) from s × s stratified jittered samples."""
    base = (np.arange(s) + 0.5) / s
    fu = base[None, None, :] + rng.uniform(-0.5, 0.5, (er.size, s, s)) / s  # along u (cols)
    fv = base[None, :, None] + rng.uniform(-0.5, 0.5, (er.size, s, s)) / s  # along v (rows)
    g00 = grid[er, ec][:, None, None]
    g01 = grid[er, ec + 1][:, None, None]
    g10 = grid[er + 1, ec][:, None, None]
    g11 = grid[er + 1, ec + 1][:, None, None]
    fu, fv = fu[..., None], fv[..., None]
    xs = (1 - fv) * ((1 - fu) * g00 + fu * g01) + fv * ((1 - fu) * g10 + fu * g11)
    sx, sy, sfront = _plane_coords(xs, T_cam_obj)
    slab = np.where(sfront, label(sx, sy), 0)
    n = float(s * s)
    acc = np.zeros((er.size, 3))
    covered = np.zeros(er.size)
    for i, colour in enumerate(pal, start=1):
        frac = np.count_nonzero(slab == i, axis=(1, 2)) / n
        acc += frac[:, None] * colour
        covered += frac
    return acc + (1.0 - covered)[:, None] * under


# ------------------------------------------------------------------------ background


def clutter(width: int, height: int, seed: int = 0, shapes: int = 40) -> NDArray[np.uint8]:
    """A deterministic cluttered background (H, W, 3) BGR: soft shading, random shapes in
    muted colours (none the mark's hue), lines and texture."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    base = 90 + 40 * np.sin(xx / width * 2.1 + 0.3) * np.cos(yy / height * 1.7)
    img = np.repeat(base[..., None], 3, axis=2).astype(np.uint8)
    scale = max(width, height) / 640.0
    for _ in range(shapes):
        hue = rng.choice([rng.uniform(35, 160), rng.uniform(100, 140)])  # no orange/red
        hsv = np.uint8([[[hue / 2, rng.uniform(20, 140), rng.uniform(40, 220)]]])
        colour = tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
        kind = rng.integers(3)
        cx, cy = int(rng.uniform(0, width)), int(rng.uniform(0, height))
        size = int(rng.uniform(10, 80) * scale)
        if kind == 0:
            cv2.rectangle(
                img, (cx, cy), (cx + size, cy + int(size * rng.uniform(0.3, 1.5))), colour, -1
            )
        elif kind == 1:
            cv2.circle(img, (cx, cy), size // 2, colour, -1, cv2.LINE_AA)
        else:
            ex, ey = int(rng.uniform(0, width)), int(rng.uniform(0, height))
            cv2.line(img, (cx, cy), (ex, ey), colour, int(rng.integers(1, 4)), cv2.LINE_AA)
    tex = rng.normal(0, 4, (height, width, 1))
    return np.clip(img + tex, 0, 255).astype(np.uint8)


def photo_like(width: int, height: int, seed: int = 0) -> NDArray[np.uint8]:
    """A deterministic background (H, W, 3) BGR with the statistics of a workshop photo
    rather than flat clutter: 1/f texture at every scale (a natural image's spectrum),
    shaded objects with sharp and soft edges, specular streaks, fine grain, and saturated
    colours near the mark's (a cardboard box, a wooden bench) that the colour score must
    not take for the mark.
    """
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), np.float32)
    # 1/f noise: octaves of upsampled random fields, amplitude ∝ scale.
    for octave in range(1, 8):
        cells = 2**octave
        gh, gw = (
            max(2, cells * height // max(width, height)),
            max(2, cells * width // max(width, height)),
        )
        field_ = rng.normal(0, 1, (gh, gw, 3)).astype(np.float32)
        field_ = cv2.resize(field_, (width, height), interpolation=cv2.INTER_CUBIC)
        img += field_ * (60.0 / octave**1.1)
    grey = img.mean(axis=2, keepdims=True)
    img = 115 + 0.8 * grey + 0.2 * (img - grey)  # mostly grey, like a workshop
    scale = max(width, height) / 640.0
    for _ in range(30):
        hue = rng.uniform(0, 180)
        sat = rng.uniform(10, 120) if rng.random() < 0.8 else rng.uniform(120, 200)
        hsv = np.uint8([[[hue, sat, rng.uniform(30, 230)]]])
        colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)
        layer = np.zeros((height, width), np.float32)
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        size = rng.uniform(15, 140) * scale
        kind = rng.choice(4, p=[0.5, 0.25, 0.12, 0.13])
        if kind == 0:
            box = ((cx, cy), (size, size * rng.uniform(0.3, 1.6)), rng.uniform(0, 180))
            pts = cv2.boxPoints(box)
            cv2.fillConvexPoly(layer, np.rint(pts * 16).astype(np.int32), 1.0, cv2.LINE_AA, 4)
        elif kind == 1:
            cv2.ellipse(
                layer, ((cx, cy), (size, size * rng.uniform(0.4, 1.0)), rng.uniform(0, 180)),
                1.0, -1, cv2.LINE_AA,
            )  # fmt: skip
        elif kind == 2:
            e = (int(rng.uniform(0, width) * 16), int(rng.uniform(0, height) * 16))
            cv2.line(layer, (int(cx * 16), int(cy * 16)), e, 1.0, int(rng.integers(1, 6)),
                     cv2.LINE_AA, 4)  # fmt: skip
        else:  # a highlight: bright, soft
            cv2.circle(layer, (int(cx), int(cy)), int(size / 3), 1.0, -1, cv2.LINE_AA)
            layer = cv2.GaussianBlur(layer, (0, 0), size / 8)
            colour = np.float32([245, 245, 245])
        soft = rng.uniform(0, 2.0)
        if soft > 0.3:
            layer = cv2.GaussianBlur(layer, (0, 0), soft)
        # Shaded across the object: a gradient of ±25 %.
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        a = rng.uniform(0, 2 * math.pi)
        shade = 1 + 0.25 * ((xx - cx) * math.cos(a) + (yy - cy) * math.sin(a)) / max(size, 1)
        tex = img * 0.15  # objects keep some of the texture under them
        target = np.clip(colour[None, None, :] * shade[..., None], 0, 255) + tex - tex.mean()
        img += layer[..., None] * (target - img)
    img += rng.normal(0, 3, (height, width, 1)).astype(np.float32)  # fine grain
    return np.clip(img, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- render


def _tool_layer(img: F64, scene: Scene, T: F64, rng: np.random.Generator) -> None:
    if scene.aruco is not None:
        label, plate = _aruco_labeler(scene.aruco)
        _draw_plane(
            img, scene.camera, T, label, plate, [(240, 240, 240), (20, 20, 20)], rng,
            scene.aruco.corners()[:, :2], fine_labels=(1, 2),
        )  # fmt: skip
        return
    label, plate = _mark_on_plate(scene.tool.points, scene.tool.margin)
    _draw_plane(
        img, scene.camera, T, label, plate,
        [scene.tool.plate_color, scene.tool.color], rng, scene.tool.points[:, :2],
    )  # fmt: skip


def render(scene: Scene, quantize: bool = True) -> NDArray:
    """The frame (H, W, 3) BGR that ``scene`` shows: uint8, or float32 before rounding
    and saturation when ``quantize`` is False (for checks of the geometry)."""
    cam, fx = scene.camera, scene.effects
    rng = np.random.default_rng(fx.seed)
    if scene.background is not None:
        img = scene.background.astype(np.float32)
    else:
        img = np.full((cam.height, cam.width, 3), 110.0, dtype=np.float32)
    if scene.T_cam_base is not None:
        label, plate = _mark_on_plate(scene.base.corners, scene.base.margin)
        _draw_plane(
            img, cam, scene.T_cam_base, label, plate,
            [scene.base.plate_color, scene.base.color], rng, scene.base.corners[:, :2],
        )  # fmt: skip
    if scene.T_cam_board is not None:
        label, outline = _board_labeler(scene.board)
        _draw_plane(
            img, cam, scene.T_cam_board, label, outline, [(235, 235, 235), (25, 25, 25)], rng
        )
    if scene.T_cam_tool is not None:
        if scene.T_cam_tool_end is None:
            _tool_layer(img, scene, scene.T_cam_tool, rng)
        else:
            _motion_blurred_tool(img, scene, rng)
        if fx.occlusion > 0:
            _occlude(img, scene)
    if fx.distractor is not None:
        u, v, r = fx.distractor
        sh = 4  # draw with 1/16 px precision
        cv2.circle(
            img, (int(u * 16), int(v * 16)), int(r * 16), scene.tool.color, -1, cv2.LINE_AA, sh
        )
    return degrade(img, fx, quantize)


def degrade(img: NDArray[np.float32], fx: Effects, quantize: bool = True) -> NDArray:
    """The camera's side of :func:`render`, on a geometric image (H, W, 3) float32:
    defocus, illumination, noise, the ADC's rounding, JPEG. Returns uint8, or float32
    before rounding when ``quantize`` is False. (Benchmarks render the geometry once and
    degrade it many ways.)"""
    blur = fx.defocus_sigma > 0
    img = cv2.GaussianBlur(img, (0, 0), fx.defocus_sigma) if blur else img.copy()
    if fx.gain != 1.0 or fx.gradient != 0.0:
        H, W = img.shape[:2]
        xx = (np.arange(W) - W / 2) / W
        yy = (np.arange(H) - H / 2) / W
        ramp = math.cos(fx.gradient_angle) * xx[None, :] + math.sin(fx.gradient_angle) * yy[:, None]
        img *= (fx.gain * (1.0 + fx.gradient * ramp)).astype(np.float32)[..., None]
    if fx.noise_sigma > 0:
        noise = np.empty(img.shape, dtype=np.float32)
        # OpenCV's generator is several times faster than NumPy's for a full frame.
        cv2.setRNGSeed(int(fx.seed) & 0x7FFFFFFF)
        # One channel: a scalar σ applies to the first channel of a multi-channel array.
        cv2.randn(noise.reshape(img.shape[0], -1), 0.0, float(fx.noise_sigma))
        img += noise
    if not quantize:
        return img
    # Rounds to nearest and saturates, like a camera's ADC.
    out = cv2.convertScaleAbs(np.maximum(img, 0.0))
    return jpeg(out, fx.jpeg_quality, fx.jpeg_sampling) if fx.jpeg_quality else out


_SAMPLING = {
    "420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
    "422": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
    "444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
}


def jpeg(img: NDArray[np.uint8], quality: int, sampling: str = "420") -> NDArray[np.uint8]:
    """``img`` (H, W[, 3]) uint8 after a JPEG round trip at ``quality`` (1–100) with the
    given chroma subsampling: the blocking, ringing and colour bleeding of an MJPG stream."""
    if not 1 <= quality <= 100 or sampling not in _SAMPLING:
        raise ValueError(f"jpeg: quality {quality} (1–100), sampling {sampling!r} (420/422/444)")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    if img.ndim == 3:
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, _SAMPLING[sampling]]
    ok, buf = cv2.imencode(".jpg", img, params)
    if not ok:
        raise ValueError("jpeg: OpenCV could not encode the frame")
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)


def _motion_blurred_tool(img: F64, scene: Scene, rng: np.random.Generator) -> None:
    """Average of the tool layer over the exposure, poses interpolated start → end."""
    T_start, T_end = scene.T_cam_tool, scene.T_cam_tool_end
    tri = scene.tool.points
    uv0 = scene.camera.project(apply(T_start, tri))
    uv1 = scene.camera.project(apply(T_end, tri))
    # Half a pixel of vertex motion per step at most: the average is a smooth blur.
    steps = int(np.clip(np.ceil(np.max(np.linalg.norm(uv1 - uv0, axis=1)) * 2), 2, 24))
    acc = np.zeros_like(img)
    for T_cam_tool in interpolate(T_start, T_end, (np.arange(steps) + 0.5) / steps):
        layer = img.copy()
        _tool_layer(layer, scene, T_cam_tool, rng)
        acc += layer
    img[...] = acc / steps


def _occlude(img: F64, scene: Scene) -> None:
    """Cover ``occlusion`` of the tool triangle's image box with a grey bar from one side."""
    fx = scene.effects
    uv = scene.camera.project(apply(scene.T_cam_tool, scene.tool.points))
    centre = uv.mean(axis=0)
    d = np.array([math.cos(fx.occlusion_angle), math.sin(fx.occlusion_angle)])
    proj = (uv - centre) @ d
    lo, hi = proj.min(), proj.max()
    cut = hi - fx.occlusion * (hi - lo)  # the mark beyond `cut` along d is hidden
    n = np.array([-d[1], d[0]])
    extent = hi - lo
    half = 0.75 * extent + np.abs((uv - centre) @ n).max()
    p0 = centre + cut * d
    p1 = centre + (hi + 0.5 * extent) * d
    quad = np.array([p0 - half * n, p0 + half * n, p1 + half * n, p1 - half * n])
    cv2.fillConvexPoly(img, np.rint(quad * 16).astype(np.int32), (95, 100, 105), cv2.LINE_AA, 4)


def project_points(camera: CameraModel, T_cam_obj: F64, points: F64) -> F64:
    """Exact pixel positions (N, 2) of object points (N, 3) — the ground truth."""
    return camera.project(apply(T_cam_obj, points))

"""A camera's intrinsics from checkerboard views (seed 000 §7): corners, then OpenCV's
closed-form start and Levenberg–Marquardt over the 9 parameters (fx, fy, cx, cy and
plumb-bob k1 k2 p1 p2 k3), with per-view errors and the rejection of views that do not
fit.

Pixels follow OpenCV (the centre of the top-left pixel is (0, 0)); board points are in
metres in the board's z = 0 plane, origin at the first inner corner, x along a row of
corners (``cols`` of them), y down the ``rows``. A board of COLSxROWS counts inner
corners (the squares less one each way).

Corners: ``cv2.findChessboardCornersSB`` first (as asked, then exhaustively), OpenCV's
classic finder as the fallback, then ``cv2.cornerSubPix`` on all of them: on rendered
webcam views the sector-based finder's own corners are off by ~0.1 px, in a way that
does not average out (0.12–0.16 px RMS against 0.035–0.043 px refined, five rendered
sets); calibrated on them as found, the focal length is off by up to 0.4 % and the
principal point by up to 1.7 %, refined by at most 0.16 % (docs/calibration-intrinsics.md).
The command calibrates on both and keeps the better fit (the refined one, so far).

With ``partial``, a board cut by the image edge is taken too (``CALIB_CB_LARGER``: the
largest whole grid of corners seen, at least half the board): any rectangle of a
checkerboard's corners is a checkerboard of the same square, so such a view still
constrains the intrinsics (not a stereo pair, whose two views must number their corners
alike).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from tracker._types import F64
from tracker.camera import CameraModel
from tracker.transforms import R_from_rotvec, make_T

#: The order of OpenCV's standard deviations (stdDeviationsIntrinsics, first 9).
PARAMETERS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")

_SB_EXHAUSTIVE = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE
_LARGER = cv2.CALIB_CB_LARGER | cv2.CALIB_CB_EXHAUSTIVE
_CLASSIC = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


@dataclass(frozen=True)
class Board:
    """A checkerboard of ``cols`` × ``rows`` inner corners, squares of ``square`` m."""

    cols: int
    rows: int
    square: float

    def points(self, rows: int | None = None, cols: int | None = None) -> F64:
        """Corner positions (rows·cols, 3) in the board frame (m), row-major: OpenCV's order.
        ``rows``, ``cols``: a smaller grid of the same squares (a partial view)."""
        r = self.rows if rows is None else rows
        c = self.cols if cols is None else cols
        j, i = np.meshgrid(np.arange(c), np.arange(r))
        return np.stack([j.ravel(), i.ravel(), np.zeros(j.size)], axis=1) * self.square


@dataclass(frozen=True)
class View:
    """The corners found in one image.

    image_points: (rows, cols, 2) pixels, ``image_points[i, j]`` the corner in row i,
      column j of the grid; raw: the same as the finder gave them (before cornerSubPix).
    finder: which finder found them: "sb", "sb-exhaustive", "classic", "sb-partial".
    """

    image_points: F64
    raw: F64
    finder: str

    @property
    def grid(self) -> tuple[int, int]:
        """(rows, cols) of the corners found."""
        return self.image_points.shape[0], self.image_points.shape[1]

    def object_points(self, board: Board) -> F64:
        """Board points (rows·cols, 3) in m matching :meth:`pixels`."""
        return board.points(*self.grid)

    def pixels(self, raw: bool = False) -> F64:
        """Corners (rows·cols, 2) in px, row-major (refined unless ``raw``)."""
        p = self.raw if raw else self.image_points
        return p.reshape(-1, 2)


def _gray(image: NDArray) -> NDArray[np.uint8]:
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(1.0, float(np.iinfo(image.dtype).max)))
    return image


def _spacing(grid: F64) -> float:
    """The shortest distance (px) between neighbouring corners of a grid (rows, cols, 2)."""
    d = [np.linalg.norm(np.diff(grid, axis=a), axis=-1).min() for a in (0, 1) if grid.shape[a] > 1]
    return float(min(d))


def _window(grid: F64) -> int:
    """cornerSubPix's half window (px) for a grid (rows, cols, 2): ~0.4 of the shortest
    corner spacing, so the window never reaches the next corner, 2–10 px."""
    return int(np.clip(0.4 * _spacing(grid), 2, 10))


def refine(gray: NDArray[np.uint8], grid: F64) -> F64 | None:
    """Corners (rows, cols, 2) refined by cv2.cornerSubPix, or None when some corner is
    outside the image or the refinement moved one by nearly half the corner spacing
    (then it may have walked to the next corner). The finder's corners can be 2 px off
    on a steeply turned board; refinement brings those back too."""
    w = _window(grid)
    h, wd = gray.shape[:2]
    if not _inside(grid, wd, h, 0.0).all():
        return None
    pts = grid.reshape(-1, 1, 2).astype(np.float32)
    out = cv2.cornerSubPix(gray, pts.copy(), (w, w), (-1, -1), _SUBPIX_CRITERIA)
    moved = np.linalg.norm(out - pts, axis=-1).max()
    if not np.isfinite(moved) or moved > max(1.0, 0.45 * _spacing(grid)):
        return None
    return out.reshape(grid.shape).astype(np.float64)


def _inside(grid: F64, width: int, height: int, margin: float) -> NDArray[np.bool_]:
    """Which corners (rows, cols) lie ``margin`` px or more inside the image."""
    u, v = grid[..., 0], grid[..., 1]
    return (u >= margin) & (v >= margin) & (u <= width - 1 - margin) & (v <= height - 1 - margin)


def _trim(grid: F64, width: int, height: int, margin: float) -> F64:
    """The grid less its outer rows and columns until every corner is inside the image
    by ``margin`` px (the finder extrapolates a cut board's grid past the edge)."""
    while grid.size:
        out = ~_inside(grid, width, height, margin)
        if not out.any():
            break
        edges = {
            (0, 0): out[0].sum(), (0, -1): out[-1].sum(),
            (1, 0): out[:, 0].sum(), (1, -1): out[:, -1].sum(),
        }  # fmt: skip
        axis, end = max(edges, key=lambda k: edges[k])
        keep = slice(1, None) if end == 0 else slice(None, -1)
        grid = grid[keep] if axis == 0 else grid[:, keep]
    return grid


def _candidates(grid: F64) -> list[F64]:
    """The grid's renumberings that keep its shape (rotations, mirrors)."""
    out = [grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]]
    if grid.shape[0] == grid.shape[1]:
        t = grid.transpose(1, 0, 2)
        out += [t, t[::-1], t[:, ::-1], t[::-1, ::-1]]
    return out


def _mean_at(gray: NDArray[np.uint8], p: F64, r: int) -> float:
    patch = cv2.getRectSubPix(gray, (2 * r + 1, 2 * r + 1), (float(p[0]), float(p[1])))
    return float(patch.mean())


def canonical(gray: NDArray[np.uint8], grid: F64) -> F64:
    """The same corners (rows, cols, 2), numbered as the board itself is: seen from its
    front (row → column turns clockwise in the image, x right y down), the square between
    the first four corners dark, and of what still ties (a board symmetric under that
    turn), the first row pointing most to the right in the image. Two cameras seeing the
    same board then number it alike (a stereo pair needs that; OpenCV's finders start at
    either end)."""
    best, best_key = grid, None
    for g in _candidates(grid):
        if g.shape != grid.shape:
            continue
        a, b = g[0, -1] - g[0, 0], g[-1, 0] - g[0, 0]
        if a[0] * b[1] - a[1] * b[0] <= 0:
            continue  # seen from behind: the mirror numbering
        c = 0.25 * (g[0, 0] + g[0, 1] + g[1, 0] + g[1, 1])
        side = g[0, 1] - g[0, 0] if g.shape[1] > 2 else g[1, 0] - g[0, 0]
        r = max(1, int(0.2 * np.linalg.norm(side)))
        dark = _mean_at(gray, c, r) < _mean_at(gray, c + side, r)
        key = (dark, a[0] / np.linalg.norm(a))
        if best_key is None or key > best_key:
            best, best_key = g, key
    return np.ascontiguousarray(best)


def _largest_grid(gray: NDArray[np.uint8], seeds: Sequence[int]) -> F64 | None:
    """The largest grid (rows, cols, 2) of checkerboard corners ``CALIB_CB_LARGER`` grows
    (exhaustively: otherwise it often stops short of the board's edge) from a seed of
    k × k corners, over the seeds' sizes ``seeds``, trimmed to the corners inside the
    image."""
    h, w = gray.shape[:2]
    best = None
    for k in seeds:
        ok, pts, meta = cv2.findChessboardCornersSBWithMeta(gray, (k, k), flags=_LARGER)
        if not ok or meta is None:
            continue
        grid = _trim(pts.reshape(meta.shape[0], meta.shape[1], 2).astype(np.float64), w, h, 2.0)
        if min(grid.shape[:2], default=0) >= 2 and (best is None or grid.size > best.size):
            best = grid
    return best


def _partial(gray: NDArray[np.uint8], board: Board) -> F64 | None:
    """The largest whole grid (rows', cols', 2) of the board's corners in view, at least
    half the board's, or None."""
    small = min(board.rows, board.cols)
    grid = _largest_grid(gray, sorted({max(3, small - 1), 3}, reverse=True))
    if grid is None:
        return None
    r, c = grid.shape[:2]
    big, small = sorted((board.rows, board.cols), reverse=True)
    fits = max(r, c) <= big and min(r, c) <= small
    if not fits or r * c < 0.5 * board.rows * board.cols:
        return None
    return grid


def find(image: NDArray, board: Board, partial: bool = False) -> View | None:
    """The board's corners in ``image`` ((H, W) grey or (H, W, 3) BGR, uint8 or uint16),
    or None when no finder sees the whole board (nor, with ``partial``, half of it)."""
    gray = _gray(image)
    size = (board.cols, board.rows)
    found = None
    for name, flags in (("sb", 0), ("sb-exhaustive", _SB_EXHAUSTIVE)):
        ok, pts = cv2.findChessboardCornersSB(gray, size, flags=flags)
        if ok:
            found = name, pts.reshape(board.rows, board.cols, 2).astype(np.float64)
            break
    if found is None:
        ok, pts = cv2.findChessboardCorners(gray, size, flags=_CLASSIC)
        if ok:
            found = "classic", pts.reshape(board.rows, board.cols, 2).astype(np.float64)
    if found is None and partial:
        grid = _partial(gray, board)
        if grid is not None:
            found = "sb-partial", grid
    if found is None:
        return None
    name, grid = found
    grid = canonical(gray, grid)
    refined = refine(gray, grid)
    return View(grid if refined is None else refined, grid, name)


def measure(image: NDArray) -> tuple[int, int] | None:
    """(cols, rows), cols ≥ rows, of the largest checkerboard of inner corners seen in
    ``image``, whatever its size (to tell the user the board given is not the one shown)."""
    grid = _largest_grid(_gray(image), (4, 3))
    if grid is None:
        return None
    rows, cols = grid.shape[:2]
    return (cols, rows) if cols >= rows else (rows, cols)


# ------------------------------------------------------------------------ calibration


@dataclass(frozen=True)
class Dropped:
    """A view left out: its index among the views given, its RMS (px) in the
    calibration it was dropped from, and that calibration's median view RMS (px)."""

    index: int
    rms: float
    median: float


@dataclass(frozen=True)
class Calibration:
    """The result of :func:`calibrate`.

    camera: the intrinsics. rms: RMS reprojection error over every corner of the used
    views (px). used: indices of the views used. view_rms: (len(views),) each view's RMS
    (px) — of the final calibration for used views, of the one it was dropped from for
    dropped views. std: (9,) one standard deviation of :data:`PARAMETERS` (px, then
    dimensionless). T_cam_board: (len(used), 4, 4) each used view's board pose (m).
    rms_all: the RMS (px) of the first calibration, with every view.
    """

    camera: CameraModel
    rms: float
    used: tuple[int, ...]
    view_rms: F64
    std: F64
    T_cam_board: F64
    dropped: tuple[Dropped, ...] = field(default=())
    rms_all: float = math.nan


def _fit(
    objects: Sequence[F64], images: Sequence[F64], size: tuple[int, int]
) -> tuple[float, F64, F64, F64, F64, list, list]:
    """One cv2.calibrateCameraExtended with its default flags and criteria (plumb-bob)."""
    obj = [np.asarray(o, np.float32).reshape(-1, 1, 3) for o in objects]
    img = [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in images]
    rms, K, D, rv, tv, std, _, per_view = cv2.calibrateCameraExtended(obj, img, size, None, None)
    return float(rms), K, D.ravel()[:5], std.ravel()[:9], per_view.ravel(), list(rv), list(tv)


def calibrate(
    objects: Sequence[F64],
    images: Sequence[F64],
    size: tuple[int, int],
    name: str = "camera",
    ratio: float = 3.0,
    floor: float = 0.15,
    min_views: int = 3,
) -> Calibration:
    """Intrinsics from board views, dropping views that do not fit.

    objects: per view (N_i, 3) board points (m); images: per view (N_i, 2) pixels;
    size: (width, height) px. A view whose RMS is above ``ratio`` × the median view RMS
    and above ``floor`` px is dropped (the worst first, one at a time, recalibrating each
    time) while more than ``min_views`` remain. Raises ValueError with fewer than
    ``min_views`` views.
    """
    if len(objects) != len(images) or len(objects) < min_views:
        raise ValueError(f"calibrate: {len(images)} views, need at least {min_views}")
    used = list(range(len(objects)))
    view_rms = np.full(len(objects), np.nan)
    dropped: list[Dropped] = []
    rms_all = math.nan
    while True:
        rms, K, D, std, per_view, rv, tv = _fit(
            [objects[i] for i in used], [images[i] for i in used], size
        )
        rms_all = rms if math.isnan(rms_all) else rms_all
        med = float(np.median(per_view))
        worst = int(np.argmax(per_view))
        bad = per_view[worst] > ratio * med and per_view[worst] > floor
        if not bad or len(used) <= min_views:
            break
        dropped.append(Dropped(used[worst], float(per_view[worst]), med))
        view_rms[used[worst]] = per_view[worst]
        del used[worst]
    view_rms[used] = per_view
    T = np.array([make_T(R_from_rotvec(r.ravel()), t.ravel()) for r, t in zip(rv, tv, strict=True)])
    camera = CameraModel(K=K, D=D, width=size[0], height=size[1], name=name)
    return Calibration(camera, rms, tuple(used), view_rms, std, T, tuple(dropped), rms_all)


# ---------------------------------------------------------------------------- reports


def cells(width: int, height: int, across: int = 8) -> tuple[int, int]:
    """The coverage grid: ``across`` cells along the width, square-ish cells down."""
    return across, max(1, round(across * height / width))


def coverage(points: F64, width: int, height: int, across: int = 8) -> NDArray[np.bool_]:
    """Which cells (rows, cols) of the :func:`cells` grid over the image hold a corner;
    points: (N, 2) px. Its mean is the fraction of the image the corners cover."""
    nx, ny = cells(width, height, across)
    hit = np.zeros((ny, nx), dtype=bool)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ix = np.clip(((p[:, 0] + 0.5) * nx / width).astype(int), 0, nx - 1)
    iy = np.clip(((p[:, 1] + 0.5) * ny / height).astype(int), 0, ny - 1)
    hit[iy, ix] = True
    return hit


def pixel_grid(width: int, height: int, step: float) -> F64:
    """Pixel positions (N, 2) every ``step`` px over the whole image, its edges included."""
    u = np.linspace(-0.5, width - 0.5, max(2, round(width / step) + 1))
    v = np.linspace(-0.5, height - 0.5, max(2, round(height / step) + 1))
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def grid_residuals(estimate: CameraModel, truth: CameraModel, points: F64, T_cam_grid: F64) -> F64:
    """How well ``estimate`` reproduces what ``truth`` images: a test grid ``points``
    (N, 3) in its own frame (m) at poses ``T_cam_grid`` (V, 4, 4) is projected through
    ``truth`` (exact pixels), its pose fitted through ``estimate`` (cv2.solvePnP, from
    the true pose) and reprojected; returns the residuals (V, N) in px. The pose absorbs
    what a pose can (a principal point shifted with a small turn of the camera), the
    rest is the intrinsics' error where the grid was."""
    out = []
    X = np.asarray(points, dtype=np.float64)
    for T in np.asarray(T_cam_grid, dtype=np.float64).reshape(-1, 4, 4):
        px = truth.project(X @ T[:3, :3].T + T[:3, 3])
        rv, tv = cv2.Rodrigues(T[:3, :3])[0], T[:3, 3].copy()
        ok, rv, tv = cv2.solvePnP(X, px, estimate.K, estimate.D, rv, tv, True)
        if not ok:
            raise ValueError("grid_residuals: solvePnP failed")
        rp, _ = cv2.projectPoints(X, rv, tv, estimate.K, estimate.D)
        out.append(np.linalg.norm(rp.reshape(-1, 2) - px, axis=1))
    return np.array(out)


def distortion_field(camera: CameraModel, step: float = 40.0) -> tuple[F64, F64]:
    """Where distortion moves points: ideal (undistorted) pixel positions (N, 2) on a grid
    every ``step`` px, and the displacement (N, 2) px to where the lens images them."""
    px = pixel_grid(camera.width, camera.height, step)
    K = camera.K
    xn = (px - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    return px, camera.normalized_to_pixels(xn) - px

"""`tracker calibrate extrinsics`: the camera's pose in the robot base frame from views of
the base rectangle (seed 001 §2.1, §3) → an ``[extrinsics]`` config fragment.

Each image: the rectangle's sides by Hough lines and a sub-pixel pass, the corners
labelled P0…P3 by the seed's rule (:mod:`tracker.calib.rectangle`); the seed's P4P,
refined, with IPPE as a check (:mod:`tracker.calib.extrinsics`). All images: a robust
centre, the far ones dropped, one refinement over the rest. The fragment's comments give
the reprojection residual and the two solvers' disagreement; an overlay PNG shows, per
image, the lines and labelled corners found. Both files are written beside their names
and renamed into place together: a failed run writes neither.
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tracker import camera_info
from tracker._types import F64
from tracker.app.files import write_all
from tracker.app.progress import Progress
from tracker.calib import extrinsics as ex
from tracker.calib import rectangle as rc
from tracker.camera import CameraModel
from tracker.errors import InputError
from tracker.marks import BASE_MARK_BGR, BASE_RECTANGLE, bgr_problem
from tracker.transforms import inv

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Beyond this roll (degrees) the seed's labelling rule is close to its 45° limit.
LABEL_WARN_DEG = 35.0
#: A view whose P4P and IPPE differ by more than this is poorly conditioned (m, rad).
DISAGREE_WARN = (1e-3, math.radians(0.1))
#: Below this viewing angle (degrees) the rectangle's tilt is poorly determined: at 1 m
#: the seed's rectangle gives 0.6° face-on, 0.05° at 20° (median of 8 views, bench).
FACE_ON_WARN_DEG = 20.0
TILE = (360, 270)  # one image's tile in the overlay, px
CAPTION_PX = 34  # its caption's height


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command's arguments."""
    p.add_argument(
        "images",
        nargs="+",
        type=Path,
        metavar="IMAGE",
        help="views of the base rectangle from the fixed camera (files or folders)",
    )
    p.add_argument(
        "--camera", required=True, type=Path, help="the camera's intrinsics, ROS camera_info YAML"
    )
    p.add_argument(
        "--rect",
        nargs=2,
        type=float,
        metavar=("W", "H"),
        default=(2 * BASE_RECTANGLE[1, 0], 2 * BASE_RECTANGLE[2, 1]),
        help="the rectangle in metres, W along the base's x, H along y; the base "
        "frame is at its centre (default: the seed's 0.078 0.043)",
    )
    p.add_argument(
        "--color",
        nargs=3,
        type=int,
        metavar=("B", "G", "R"),
        default=list(BASE_MARK_BGR),
        help=f"the printed rectangle's colour (default {list(BASE_MARK_BGR)})",
    )
    p.add_argument(
        "--method",
        choices=rc.METHODS,
        default="hough",
        help="the coarse lines: Hough on the edges (the seed's) or the colour blob's outline",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("extrinsics.toml"),
        help="the config fragment to write (default extrinsics.toml)",
    )
    p.add_argument("--overlay", type=Path, default=None,
                   help="the overlay PNG (default: beside --out, <out>-overlay.png)")  # fmt: skip


@dataclass
class _View:
    path: Path
    image: np.ndarray
    found: rc.Rectangle | rc.NotFound
    pose: ex.ViewPose | None = None


def rect_points(w: float, h: float) -> F64:
    """The rectangle's corners P0…P3 (4, 3) in the base frame: (∓w/2, ∓h/2, 0)."""
    return np.array(
        [[-w / 2, -h / 2, 0.0], [w / 2, -h / 2, 0.0], [-w / 2, h / 2, 0.0], [w / 2, h / 2, 0.0]]
    )


def _images(args: list[Path]) -> list[Path]:
    out: list[Path] = []
    for a in args:
        if a.is_dir():
            found = sorted(p for p in a.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise InputError(f"{a}: no images in the folder ({', '.join(IMAGE_SUFFIXES)})")
            out += found
        elif a.exists():
            out.append(a)
        else:
            raise InputError(f"{a}: no such image")
    return out


def _read(path: Path, camera: CameraModel, source: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot read the image")
    h, w = img.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise InputError(f"{path}: {w}×{h} px, but {source} is for {camera.width}×{camera.height}")
    return img


def _check_args(args: argparse.Namespace) -> None:
    w, h = args.rect
    if not (0 < w <= 10 and 0 < h <= 10):
        raise InputError(f"--rect: {w:g} {h:g}: expected two sizes in metres, 0–10")
    problem = bgr_problem(list(args.color), chromatic=True)
    if problem:
        raise InputError(f"--color: {problem}")
    if not args.out.parent.is_dir():
        raise InputError(f"{args.out}: --out: no folder {args.out.parent}")


def _measure(args: argparse.Namespace, camera: CameraModel, rect: F64) -> list[_View]:
    paths = _images(args.images)
    views = []
    with Progress("extrinsics", total=len(paths), unit="images") as prog:
        for path in paths:
            img = _read(path, camera, args.camera)
            found = rc.find(img, camera, rect, tuple(args.color), args.method)
            view = _View(path, img, found)
            if isinstance(found, rc.Rectangle):
                view.pose = ex.solve_view(found.corners, camera, rect)
                if view.pose is None:
                    view.found = rc.NotFound("the corners give no pose (degenerate)")
            views.append(view)
            prog.update()
    return views


def _names(views: list[_View]) -> str:
    return ", ".join(str(v.path) for v in views)


def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


def _warnings(views: list[_View], result: ex.Combined) -> None:
    angle = math.degrees(ex.viewing_angle(result.T_cam_base))
    if angle < FACE_ON_WARN_DEG:
        _warn(
            f"the camera sees the rectangle nearly face-on ({angle:.0f}° from its normal): its "
            "tilt is poorly determined (tenths of a degree); view it at 30–60°"
        )
    missing = [v for v in views if v.pose is None]
    if missing:
        _warn(f"no base rectangle in {len(missing)} image(s), skipped: {_names(missing)}")
    used = [v for v in views if v.pose is not None]
    outliers = [v for v, ok in zip(used, result.inlier, strict=True) if not ok]
    if outliers:
        _warn(f"{len(outliers)} image(s) far from the others, not used: {_names(outliers)}")
    for v in used:
        f = v.found
        assert isinstance(f, rc.Rectangle) and v.pose is not None
        if abs(f.x_angle_deg) > LABEL_WARN_DEG:
            _warn(
                f"{v.path}: the rectangle's x axis is at {f.x_angle_deg:.0f}° in the image; "
                "the labelling rule needs under 45° (check P0…P3 in the overlay)"
            )
        if f.others:
            _warn(
                f"{v.path}: {f.others + 1} rectangles of that colour; took the one nearest "
                "the rectangle's shape (check the overlay)"
            )
        dt, dr = v.pose.disagreement
        if dt > DISAGREE_WARN[0] or dr > DISAGREE_WARN[1]:
            _warn(
                f"{v.path}: P4P and IPPE differ by {dt * 1e3:.2f} mm / {math.degrees(dr):.3f}°"
                " (a view close to face-on or far away is poorly conditioned)"
            )


def _stats(views: list[_View], result: ex.Combined) -> dict[str, float]:
    used = [v for v in views if v.pose is not None]
    poses = [v.pose for v in used]
    dis = np.array([p.disagreement for p in poses if p is not None])
    closed = np.array([p.closed_form_disagreement for p in poses if p is not None])
    r = result.residual_px[result.inlier]
    return {
        "rms": result.rms_px, "max": float(r.max()), "corners": float(r.size),
        "dis_t": float(np.median(dis[:, 0])), "dis_r": float(np.median(dis[:, 1])),
        "dis_t_max": float(dis[:, 0].max()), "dis_r_max": float(dis[:, 1].max()),
        "cf_t": float(np.median(closed[:, 0])), "cf_r": float(np.median(closed[:, 1])),
        "dev_t": float(np.median(result.deviation_m[result.inlier])),
        "dev_r": float(np.median(result.deviation_rad[result.inlier])),
    }  # fmt: skip


def _num(x: float) -> str:
    return f"{x + 0.0:.12g}"


def fragment(
    T_base_cam: F64, views: list[_View], result: ex.Combined, args: argparse.Namespace
) -> str:
    """The config fragment's text: ``[extrinsics]`` with ``T_base_cam``, and comments."""
    s = _stats(views, result)
    deg = math.degrees
    n_used = int(result.inlier.sum())
    rows = ",\n".join("  [" + ", ".join(_num(x) for x in row) + "]" for row in T_base_cam)
    w, h = args.rect
    return (
        f"# The camera in the robot base frame, from the base rectangle ({w:g} × {h:g} m,\n"
        "# the base frame at its centre, x along its width): tracker calibrate extrinsics\n"
        f"# with {args.camera}, {n_used} of {len(views)} image(s) used.\n"
        f"# Reprojection residual: RMS {s['rms']:.3f} px, max {s['max']:.3f} px "
        f"({s['corners']:.0f} corners).\n"
        f"# P4P (seed, refined) vs IPPE per image: median {s['dis_t'] * 1e3:.3f} mm / "
        f"{deg(s['dis_r']):.4f}°, max {s['dis_t_max'] * 1e3:.3f} mm / {deg(s['dis_r_max']):.4f}°;\n"
        f"# their closed forms before refinement: median {s['cf_t'] * 1e3:.2f} mm / "
        f"{deg(s['cf_r']):.3f}°.\n"
        f"# Images about the result: median {s['dev_t'] * 1e3:.3f} mm / {deg(s['dev_r']):.4f}°;"
        f" seen {deg(ex.viewing_angle(result.T_cam_base)):.0f}° from the rectangle's normal.\n"
        "# Merge into the daemon's config (T_tcp_tool: tracker calibrate tool).\n"
        "[extrinsics]\n"
        'source = "inline"\n'
        f"T_base_cam = [\n{rows},\n]\n"
    )


def _table(views: list[_View], result: ex.Combined) -> str:
    lines = [
        f"{'image':<28} {'found':<6} {'x°':>6} {'fit px':>7} {'resid px':>9} "
        f"{'P4P−IPPE mm/°':>16} {'off mm/°':>15}  used"
    ]
    k = 0
    for v in views:
        name = v.path.name[-28:]
        if v.pose is None:
            assert isinstance(v.found, rc.NotFound)
            lines.append(f"{name:<28} no     {v.found.reason}")
            continue
        f = v.found
        assert isinstance(f, rc.Rectangle)
        dt, dr = v.pose.disagreement
        lines.append(
            f"{name:<28} yes    {f.x_angle_deg:6.1f} {f.fit_rms:7.3f} "
            f"{result.residual_px[k].max():9.3f} "
            f"{dt * 1e3:8.3f}/{math.degrees(dr):7.4f} "
            f"{result.deviation_m[k] * 1e3:7.3f}/{math.degrees(result.deviation_rad[k]):7.4f}"
            f"  {'yes' if result.inlier[k] else 'OUTLIER'}"
        )
        k += 1
    return "\n".join(lines)


# ------------------------------------------------------------------------ overlay


def _pt(p) -> tuple[int, int]:
    q = np.rint(np.asarray(p, dtype=np.float64) * 16)  # 4 fractional bits (shift=4)
    return int(q[0]), int(q[1])


def _tile(view: _View, camera: CameraModel, used: bool | None) -> np.ndarray:
    """One image's tile (TILE) BGR: a crop around the rectangle, scaled, drawn on."""
    W, H = TILE
    f = view.found
    if not isinstance(f, rc.Rectangle):
        tile = cv2.resize(view.image, TILE, interpolation=cv2.INTER_AREA)
        _caption(tile, view.path.name, f"not found: {f.reason}", (60, 60, 255))
        return tile
    lo, hi = f.corners.min(axis=0), f.corners.max(axis=0)
    centre, size = (lo + hi) / 2, max(hi - lo) * 1.6 + 24
    scale = min(W, H - CAPTION_PX) / size
    # Image point p → tile point (p − origin) · scale: the centre below the caption.
    origin = centre - np.array([W, H + CAPTION_PX]) / (2 * scale)
    M = np.array([[scale, 0, -origin[0] * scale], [0, scale, -origin[1] * scale]])
    tile = cv2.warpAffine(view.image, M, TILE, flags=cv2.INTER_NEAREST)

    def to_tile(p):
        return (np.asarray(p) - origin) * scale + 0.5 * (scale - 1)  # pixel centres

    for line in f.coarse:  # the detector's lines, across the tile
        n, c = line[:2], line[2]
        foot = centre - (n @ centre + c) * n
        d = np.array([-n[1], n[0]]) * size
        a, b = to_tile(foot - d), to_tile(foot + d)
        cv2.line(tile, _pt(a), _pt(b), (0, 200, 255), 1, cv2.LINE_AA, 4)
    for k in range(4):  # the sub-pixel sides, through the lens
        a, b = f.ideal[[0, 1, 3, 2][k]], f.ideal[[1, 3, 2, 0][k]]
        path = rc.to_image(camera, a + np.linspace(0, 1, 20)[:, None] * (b - a))
        pts = np.array([_pt(to_tile(p)) for p in path], np.int32).reshape(-1, 1, 2)
        cv2.polylines(tile, [pts], False, (60, 255, 60), 2, cv2.LINE_AA, 4)
        for p in f.edge_points[k][::3]:
            cv2.circle(tile, _pt(to_tile(p)), 16, (255, 60, 200), -1, cv2.LINE_AA, 4)
    for i, p in enumerate(f.corners):
        q = to_tile(p)
        cv2.circle(tile, _pt(q), 4 * 16, (255, 255, 0), 1, cv2.LINE_AA, 4)
        off = np.sign(q - to_tile(centre)) * 14 - [6, -5]
        cv2.putText(tile, f"P{i}", tuple(int(x) for x in q + off), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (255, 255, 0), 1, cv2.LINE_AA)  # fmt: skip
    state = "used" if used else "OUTLIER: not used"
    colour = (60, 255, 60) if used else (60, 60, 255)
    _caption(tile, view.path.name, f"fit {f.fit_rms:.3f} px, x at {f.x_angle_deg:.0f} deg, {state}",
             colour)  # fmt: skip
    return tile


def _caption(tile: np.ndarray, title: str, text: str, colour) -> None:
    """The image's name and a line of text (wrapped) in a black band at the top."""
    lines = textwrap.wrap(text, 56) or [""]
    h = CAPTION_PX + 15 * (len(lines) - 1)
    cv2.rectangle(tile, (0, 0), (tile.shape[1], h), (0, 0, 0), -1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(tile, title[-44:], (4, 14), font, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    for i, line in enumerate(lines):
        cv2.putText(tile, line, (4, 29 + 15 * i), font, 0.38, colour, 1, cv2.LINE_AA)


def overlay(views: list[_View], camera: CameraModel, result: ex.Combined) -> np.ndarray:
    """The overlay (H, W, 3) BGR: a tile per image, three to a row. Orange: the detector's
    lines; green: the sub-pixel sides; magenta: edge points (every third); cyan: P0…P3."""
    tiles, k = [], 0
    for v in views:
        used = None
        if v.pose is not None:
            used = bool(result.inlier[k])
            k += 1
        tiles.append(_tile(v, camera, used))
    cols = min(3, len(tiles))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)]
    return np.vstack(rows)


# ------------------------------------------------------------------------ command


def run(args: argparse.Namespace) -> int:
    """The command: measure every image, combine, write the fragment and the overlay."""
    _check_args(args)
    camera = camera_info.load(args.camera)
    rect = rect_points(*args.rect)
    views = _measure(args, camera, rect)
    used = [v for v in views if v.pose is not None]
    if not used:
        by_reason: dict[str, list[_View]] = {}
        for v in views:
            assert isinstance(v.found, rc.NotFound)
            by_reason.setdefault(v.found.reason, []).append(v)
        why = "; ".join(f"{_names(vs)}: {reason}" for reason, vs in by_reason.items())
        raise InputError(f"no base rectangle found in any of the {len(views)} image(s): {why}")
    corners = np.array([v.found.corners for v in used if isinstance(v.found, rc.Rectangle)])
    result = ex.combine([v.pose for v in used if v.pose is not None], corners, camera, rect)
    T_base_cam = inv(result.T_cam_base)
    overlay_path = args.overlay or args.out.with_name(f"{args.out.stem}-overlay.png")
    ok, png = cv2.imencode(".png", overlay(views, camera, result))
    if not ok:
        raise InputError(f"{overlay_path}: OpenCV could not encode the overlay")
    text = fragment(T_base_cam, views, result, args)
    write_all({args.out: text.encode(), overlay_path: png.tobytes()})
    _warnings(views, result)
    print(_table(views, result))
    s = _stats(views, result)
    print(f"RMS {s['rms']:.3f} px")
    print(f"viewing angle {math.degrees(ex.viewing_angle(result.T_cam_base)):.0f}°")
    print(
        f"P4P vs IPPE: {s['dis_t'] * 1e3:.3f} mm / {math.degrees(s['dis_r']):.4f}° "
        "(median over the images)"
    )
    print(f"wrote {args.out} and {overlay_path}")
    return 0


COMMANDS = {
    "extrinsics": (
        "the camera's pose from the base rectangle (Hough lines + P4P) → [extrinsics] T_base_cam",
        add_arguments,
        run,
    )
}

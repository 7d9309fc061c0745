"""`tracker calibrate intrinsics` and `tracker calibrate stereo`: checkerboard photos in,
camera_info YAML (and for two cameras a TOML fragment with ``T_cam0_cam1``) out.

stdout carries the per-image table, the parameters and the last line ``RMS 0.041 px``;
progress, warnings and the files written go to stderr. Every file is written only when
the whole calibration succeeded (temporary files, then renamed). Bad input is one line
naming the image, directory or option, exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import tempfile
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from tracker import camera_info
from tracker.app.progress import Progress
from tracker.calib import intrinsics as ci
from tracker.calib import stereo as cs
from tracker.camera import CameraModel
from tracker.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm")
#: Fewer usable views than this: a warning (the seed's 9 parameters want many views).
MIN_GOOD_VIEWS = 10
#: Corners in fewer of the coverage cells than this: a warning (distortion is only
#: measured where corners were).
MIN_COVERAGE = 0.5
#: One standard deviation of fx above this fraction of fx, or of cx above this fraction
#: of the image width: a warning (a good calibration has ~0.05 % and ~0.1 %).
MAX_FOCAL_STD, MAX_CENTRE_STD = 0.005, 0.01
#: How many images to look at for the board actually shown when none shows the board given.
_MEASURE_AT_MOST = 5
_PLOTS_HINT = "pip install 'marker-tracker[plots]' (matplotlib)"


# ----------------------------------------------------------------------------- input


def parse_board(text: str, square: float) -> ci.Board:
    """``COLSxROWS`` (inner corners) and the square's side in m → a Board, or InputError."""
    m = re.fullmatch(r"\s*(\d+)\s*[x×X*]\s*(\d+)\s*", text)
    if m is None:
        raise InputError(f"--board: {text!r}: expected COLSxROWS inner corners, e.g. 9x6")
    cols, rows = int(m.group(1)), int(m.group(2))
    if min(cols, rows) < 2 or max(cols, rows) > 200:
        raise InputError(f"--board: {text}: each count must be 2–200 inner corners")
    if not (math.isfinite(square) and 0 < square <= 1.0):
        hint = f" ({square:g} mm is {square / 1000:g})" if 1.0 < square < 1000 else ""
        raise InputError(f"--square: {square:g}: expected the square's side in metres{hint}")
    return ci.Board(cols, rows, square)


def image_paths(inputs: Sequence[str], what: str = "IMAGES_OR_DIR") -> list[Path]:
    """The image files named, or found (sorted, by suffix) in the directories named."""
    out: list[Path] = []
    for text in inputs:
        p = Path(text)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise InputError(f"{p}: no images in this directory ({' '.join(IMAGE_SUFFIXES)})")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or directory")
    if not out:
        raise InputError(f"{what}: no images given")
    return out


def read_image(path: Path) -> np.ndarray:
    """The image at ``path`` as OpenCV reads it, or InputError naming it."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise InputError(f"{path}: cannot read as an image")
    return img


def _labels(paths: Sequence[Path]) -> list[str]:
    """How to name each image in a table: its file name, or the path where names repeat."""
    names = [p.name for p in paths]
    return names if len(set(names)) == len(names) else [str(p) for p in paths]


def find_all(
    paths: Sequence[Path], board: ci.Board, partial: bool, what: str
) -> tuple[list[ci.View | None], tuple[int, int]]:
    """Every image's corners (None: no board) and the images' (width, height). While no
    image has shown the board, the first few are measured for the board they do show:
    two that agree on another size stop the run with the error that says so (the
    finders are slow to fail, a whole folder would take long to say it)."""
    views: list[ci.View | None] = []
    size: tuple[int, int] | None = None
    seen: Counter[tuple[int, int]] = Counter()
    with Progress(f"{what}: corners", total=len(paths), unit="images") as prog:
        for k, p in enumerate(paths):
            img = read_image(p)
            h, w = img.shape[:2]
            if size is None:
                size = (w, h)
            elif (w, h) != size:
                raise InputError(
                    f"{p}: {w}×{h} px, the images before it are {size[0]}×{size[1]}: "
                    "one camera and one resolution per calibration"
                )
            views.append(ci.find(img, board, partial=partial))
            prog.update()
            if views[-1] is None and not any(views) and k < _MEASURE_AT_MOST:
                seen.update([ci.measure(img)])
                hint = other_board(seen, k + 1, board, need=2)
                if hint and k + 1 < len(paths):
                    raise InputError(
                        f"no {board.cols}x{board.rows} board (inner corners) in the first "
                        f"{k + 1} images{hint}"
                    )
    assert size is not None
    return views, size


def _list(names: Sequence[str], most: int = 8) -> str:
    shown = ", ".join(names[:most])
    return shown if len(names) <= most else f"{shown} and {len(names) - most} more"


def other_board(seen: Counter, looked: int, board: ci.Board, need: int = 2) -> str:
    """What to say when images show a board of another size than ``board``: "; they show
    a 9x6 board ...", or "" unless ``need`` of them agree on it. seen:
    how many of the ``looked`` images showed each (cols, rows) (None: no board)."""
    sizes = [(s, n) for s, n in seen.most_common() if s is not None]
    if not sizes:
        return ""
    (cols, rows), n = sizes[0]
    if {cols, rows} == {board.cols, board.rows} or n < need:
        return ""
    hint = (
        f"; they show a {cols}x{rows} board ({n} of {looked} looked at): "
        f"--board {cols}x{rows}? (COLSxROWS counts inner corners, the squares less one)"
    )
    if cols * rows < board.cols * board.rows:
        hint += ", or --partial for boards cut by the image edge"
    return hint


def no_board_error(paths: Sequence[Path], board: ci.Board, where: str = "") -> InputError:
    """The error for images none of which shows ``board``: which images, and the board
    they do show when it is another size (measured on a few of them)."""
    size = f"{board.cols}x{board.rows}"
    text = f"no {size} board (inner corners) found in any of the {len(paths)} images{where}"
    step = max(1, len(paths) // _MEASURE_AT_MOST)
    tried = paths[::step][:_MEASURE_AT_MOST]
    seen = Counter(ci.measure(read_image(p)) for p in tried)
    hint = other_board(seen, len(tried), board, need=1)
    return InputError(text + hint if hint else f"{text}: {_list(_labels(paths))}")


# ---------------------------------------------------------------------------- output


def commit(files: dict[Path, bytes]) -> None:
    """Write every file or none: each to a temporary beside it, then all renamed."""
    temps: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            temps.append((tmp, path))
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        for tmp, path in temps:
            os.replace(tmp, path)
    finally:
        for tmp, _ in temps:
            Path(tmp).unlink(missing_ok=True)


def check_writable(path: Path, option: str) -> None:
    """The file can be created: its directory exists and it is not a directory."""
    if path.is_dir():
        raise InputError(f"{option} {path}: is a directory, expected a file name")
    if not path.parent.is_dir():
        raise InputError(f"{option} {path}: directory {path.parent} does not exist")


def calibration_failed(name: str, e: Exception) -> InputError:
    """The error for views that do not determine a camera (OpenCV gave up, or what it gave
    is no camera: a principal point outside the image, a negative focal length)."""
    why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
    return InputError(
        f"{name}: the calibration failed ({why}): the views do not pin the camera down; "
        "add views at other angles, distances and places in the image"
    )


def check_ratio(ratio: float) -> None:
    """--outlier-ratio is a number above 1."""
    if not ratio > 1.0:
        raise InputError(f"--outlier-ratio: {ratio}: expected a ratio above 1")


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr)


def parameter_lines(cal: ci.Calibration) -> list[str]:
    """The 9 parameters with their standard deviations, one a line."""
    cam = cal.camera
    values = [cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], *cam.D]
    lines = [f"{'parameter':<10} {'value':>12} {'±1σ':>10}"]
    for i, (name, v, s) in enumerate(zip(ci.PARAMETERS, values, cal.std, strict=True)):
        unit = " px" if i < 4 else ""
        digits = 3 if i < 4 else 5
        lines.append(f"{name + unit:<10} {v:>12.{digits}f} {s:>10.{digits}f}")
    return lines


# ------------------------------------------------------------------------ intrinsics


def _add_intrinsics(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", metavar="IMAGES_OR_DIR", help="photos, or folders of them")
    p.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    p.add_argument("--square", required=True, type=float, metavar="METRES", help="e.g. 0.025")
    p.add_argument("--out", default="camera.yaml", help="camera_info YAML (default camera.yaml)")
    p.add_argument("--name", help="camera_name in the file (default: --out's stem)")
    p.add_argument("--report", help="the PNG report (default: beside --out, <stem>-report.png)")
    p.add_argument("--no-report", action="store_true", help="write no PNG report")
    p.add_argument("--corners", metavar="JSON", help="also write every image's corners here")
    p.add_argument(
        "--partial", action="store_true", help="use boards cut by the image edge (≥ half in view)"
    )
    p.add_argument(
        "--outlier-ratio", type=float, default=3.0, metavar="R",
        help="drop views whose RMS is above R × the median (and 0.15 px); default 3",
    )  # fmt: skip


def _choose(
    views: Sequence[ci.View], board: ci.Board, size: tuple[int, int], name: str, ratio: float
) -> tuple[ci.Calibration, ci.Calibration, bool]:
    """Calibrations on the refined and on the finders' own corners; the refined one
    unless the finders' corners fit better (then those: never worse than OpenCV's own)."""
    obj = [v.object_points(board) for v in views]
    try:
        refined = ci.calibrate(obj, [v.pixels() for v in views], size, name, ratio)
        raw = ci.calibrate(obj, [v.pixels(raw=True) for v in views], size, name, ratio)
    except (ValueError, cv2.error) as e:
        raise calibration_failed(name, e) from None
    use_raw = raw.rms < refined.rms
    return (raw if use_raw else refined), (refined if use_raw else raw), use_raw


def _table(
    labels: Sequence[str],
    views: Sequence[ci.View | None],
    found: Sequence[int],
    cal: ci.Calibration,
) -> list[str]:
    width = max(8, *(len(s) for s in labels))
    lines = [f"{'image':<{width}} {'corners':>7} {'finder':<13} {'RMS px':>7}"]
    where = {k: i for i, k in enumerate(found)}  # image index → view index
    dropped = {d.index: d for d in cal.dropped}
    for k, label in enumerate(labels):
        v = views[k]
        if v is None:
            lines.append(f"{label:<{width}} {'-':>7} {'-':<13} {'no board':>7}")
            continue
        i = where[k]
        line = f"{label:<{width}} {v.grid[0] * v.grid[1]:>7} {v.finder:<13} {cal.view_rms[i]:>7.3f}"
        if i in dropped:
            d = dropped[i]
            line += f"  dropped: {d.rms / d.median:.0f}× the median {d.median:.3f} px"
        lines.append(line)
    return lines


def _corners_json(
    paths: Sequence[Path], views: Sequence[ci.View | None], found: Sequence[int],
    cal: ci.Calibration, board: ci.Board, size: tuple[int, int], use_raw: bool,
) -> bytes:  # fmt: skip
    where = {k: i for i, k in enumerate(found)}
    images = []
    for k, (p, v) in enumerate(zip(paths, views, strict=True)):
        entry: dict = {"path": str(p), "found": v is not None}
        if v is not None:
            i = where[k]
            entry.update(
                finder=v.finder, rows=v.grid[0], cols=v.grid[1], used=i in cal.used,
                rms_px=float(cal.view_rms[i]),
                object_points=v.object_points(board).tolist(),
                image_points=v.pixels(raw=use_raw).tolist(),
                refined_points=v.pixels().tolist(), finder_points=v.pixels(raw=True).tolist(),
            )  # fmt: skip
        images.append(entry)
    doc = {
        "board": {"cols": board.cols, "rows": board.rows, "square_m": board.square},
        "image_size": list(size),
        "points_used": "finder" if use_raw else "refined",
        "rms_px": cal.rms,
        "images": images,
    }
    return json.dumps(doc, indent=1).encode()


def _report_png(cal: ci.Calibration, views, found, labels, ratio: float) -> bytes | None:
    try:
        from tracker.app import intrinsics_report
    except ImportError as e:
        if (e.name or "").split(".")[0] != "matplotlib":
            raise  # our own bug, not a missing extra
        _warn(f"no PNG report: matplotlib is not installed ({_PLOTS_HINT})")
        return None
    return intrinsics_report.png(cal, views, found, labels, ratio)


def _warnings(cal: ci.Calibration, views: Sequence[ci.View], size: tuple[int, int]) -> float:
    used = [views[i] for i in cal.used]
    cover = float(ci.coverage(np.concatenate([v.pixels() for v in used]), *size).mean())
    if len(used) < MIN_GOOD_VIEWS:
        _warn(f"only {len(used)} views used: {MIN_GOOD_VIEWS} or more make a steadier calibration")
    fx = cal.camera.K[0, 0]
    if cal.std[0] > MAX_FOCAL_STD * fx or cal.std[2] > MAX_CENTRE_STD * size[0]:
        _warn(
            f"the views leave the camera uncertain: fx ±{cal.std[0]:.1f} px, "
            f"cx ±{cal.std[2]:.1f} px (1σ); add views at other angles and distances"
        )
    if cover < MIN_COVERAGE:
        _warn(
            f"the corners reach {cover:.0%} of the image: distortion is measured only where "
            "they are; add views with the board near the edges and corners"
        )
    return cover


def _run_intrinsics(args: argparse.Namespace) -> int:
    board = parse_board(args.board, args.square)
    out = Path(args.out)
    check_writable(out, "--out")
    report = (
        None if args.no_report else Path(args.report or out.with_name(f"{out.stem}-report.png"))
    )
    for path, opt in ((report, "--report"), (args.corners and Path(args.corners), "--corners")):
        if path:
            check_writable(path, opt)
    check_ratio(args.outlier_ratio)
    paths = image_paths(args.images)
    labels = _labels(paths)
    views, size = find_all(paths, board, args.partial, "intrinsics")
    found = [k for k, v in enumerate(views) if v is not None]
    if not found:
        raise no_board_error(paths, board)
    if len(found) < 3:
        names = _list([labels[k] for k in found])
        raise InputError(f"a board in only {len(found)} of {len(paths)} images ({names}): need 3")
    good = [v for v in views if v is not None]
    cal, other, use_raw = _choose(good, board, size, args.name or out.stem, args.outlier_ratio)
    print("\n".join(_table(labels, views, found, cal)))
    print("\n".join(parameter_lines(cal)))
    cover = _warnings(cal, good, size)
    print(
        f"views: {len(cal.used)} used, {len(cal.dropped)} dropped, "
        f"{len(paths) - len(found)} without a board, of {len(paths)} images"
    )
    refined, own = (other, cal) if use_raw else (cal, other)
    print(
        f"corners: {'the finders’ own' if use_raw else 'refined by cornerSubPix'} "
        f"(RMS {refined.rms:.3f} px refined, {own.rms:.3f} px as found)"
    )
    if cal.dropped:
        print(f"before dropping: RMS {cal.rms_all:.3f} px over {len(good)} views")
    print(f"coverage: the corners reach {cover:.0%} of the image")
    for d in cal.dropped:
        _warn(f"{labels[found[d.index]]}: dropped, RMS {d.rms:.3f} px is {d.rms / d.median:.0f}× "
              f"the median {d.median:.3f} px")  # fmt: skip
    files = {out: camera_info.dumps(cal.camera).encode()}
    if args.corners:
        files[Path(args.corners)] = _corners_json(paths, views, found, cal, board, size, use_raw)
    if report is not None:
        png = _report_png(cal, views, found, labels, args.outlier_ratio)
        if png is not None:
            files[report] = png
    commit(files)
    print(f"wrote {', '.join(str(p) for p in files)}", file=sys.stderr)
    print(f"RMS {cal.rms:.3f} px")
    return 0


# ---------------------------------------------------------------------------- stereo


def _add_stereo(p: argparse.ArgumentParser) -> None:
    p.add_argument("cam0", metavar="CAM0_DIR", help="camera 0's photos (the reference)")
    p.add_argument("cam1", metavar="CAM1_DIR", help="camera 1's, the same file names for a pair")
    p.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x6")
    p.add_argument("--square", required=True, type=float, metavar="METRES", help="e.g. 0.025")
    p.add_argument("--out", default="stereo.toml", help="the TOML fragment (default stereo.toml)")
    p.add_argument("--cam0-info", help="camera 0's camera_info (default <out stem>-cam0.yaml)")
    p.add_argument("--cam1-info", help="camera 1's camera_info (default <out stem>-cam1.yaml)")
    p.add_argument(
        "--intrinsics0", metavar="YAML",
        help="camera 0's intrinsics from this file (either file given: both kept as they are)",
    )  # fmt: skip
    p.add_argument("--intrinsics1", metavar="YAML", help="camera 1's, likewise")
    p.add_argument("--outlier-ratio", type=float, default=3.0, metavar="R")


def _pairs(dir0: Path, dir1: Path) -> tuple[list[Path], list[Path], list[str]]:
    """Each camera's images and the file stems both have (the pairs), or InputError."""
    lists = []
    for d, opt in ((dir0, "CAM0_DIR"), (dir1, "CAM1_DIR")):
        if not d.is_dir():
            raise InputError(f"{d}: not a directory ({opt}: a folder of one camera's photos)")
        lists.append(image_paths([str(d)], opt))
    stems1 = {p.stem for p in lists[1]}
    common = [p.stem for p in lists[0] if p.stem in stems1]
    if not common:
        raise InputError(
            f"{dir0} and {dir1}: no file name in both (a pair is two photos of the same name)"
        )
    return lists[0], lists[1], common


def _intrinsics(
    given: str | None, views: Sequence[ci.View | None], paths: Sequence[Path],
    board: ci.Board, size: tuple[int, int], name: str, ratio: float,
) -> tuple[CameraModel, set[int]]:  # fmt: skip
    """A camera's model (from a file, or calibrated from its own views) and the indices of
    the images whose views it trusts (all with a board, less those dropped)."""
    found = [k for k, v in enumerate(views) if v is not None]
    if given is not None:
        cam = camera_info.load(given)
        if (cam.width, cam.height) != size:
            raise InputError(
                f"{given}: {cam.width}×{cam.height} px, the photos are {size[0]}×{size[1]}"
            )
        return cam, set(found)
    if len(found) < 3:
        raise InputError(f"{name}: a board in only {len(found)} of {len(paths)} images: need 3")
    good = [views[k] for k in found]
    cal, _, _ = _choose(good, board, size, name, ratio)
    print(f"{name}: intrinsics from {len(cal.used)} views, RMS {cal.rms:.3f} px", file=sys.stderr)
    for d in cal.dropped:
        _warn(f"{paths[found[d.index]]}: dropped from {name}'s intrinsics (RMS {d.rms:.3f} px)")
    return cal.camera, {found[i] for i in cal.used}


def stereo_toml(res: cs.StereoCalibration, info0: str, info1: str, pairs: int, ratio: float) -> str:
    """The TOML fragment: camera 1's pose in camera 0's frame and what it rests on."""
    T = res.T_cam0_cam1
    rows = ",\n    ".join("[" + ", ".join(f"{v:.9g}" for v in row) + "]" for row in T)
    return (
        "# tracker calibrate stereo: x_cam0 = T_cam0_cam1 @ x_cam1 (metres)\n"
        f"# {len(res.used)} of {pairs} pairs (outliers above {ratio:g}× the median dropped), "
        f"RMS {res.rms:.4f} px; baseline {np.linalg.norm(T[:3, 3]):.5f} m, "
        f"rotation {cs.rotation_deg(T):.4f}°\n"
        "[stereo]\n"
        f"cam0_calibration = {json.dumps(info0)}\n"
        f"cam1_calibration = {json.dumps(info1)}\n"
        f"T_cam0_cam1 = [\n    {rows},\n]\n"
    )


def _run_stereo(args: argparse.Namespace) -> int:
    board = parse_board(args.board, args.square)
    out = Path(args.out)
    check_writable(out, "--out")
    info = [
        Path(getattr(args, f"cam{i}_info") or out.with_name(f"{out.stem}-cam{i}.yaml"))
        for i in (0, 1)
    ]
    for i, p in enumerate(info):
        check_writable(p, f"--cam{i}-info")
    if len({out.resolve(), *(p.resolve() for p in info)}) < 3:
        raise InputError("--out, --cam0-info and --cam1-info must be three different files")
    check_ratio(args.outlier_ratio)
    dir0, dir1 = Path(args.cam0), Path(args.cam1)
    paths0, paths1, common = _pairs(dir0, dir1)
    found = []
    for i, (paths, d) in enumerate(((paths0, dir0), (paths1, dir1))):
        views, size = find_all(paths, board, False, f"stereo cam{i}")
        if all(v is None for v in views):
            raise no_board_error(paths, board, where=f" of {d}")
        found.append((views, size))
    (views0, size0), (views1, size1) = found
    names = [dir0.resolve().name or "cam0", dir1.resolve().name or "cam1"]
    cam0, trust0 = _intrinsics(args.intrinsics0, views0, paths0, board, size0, names[0],
                               args.outlier_ratio)  # fmt: skip
    cam1, trust1 = _intrinsics(args.intrinsics1, views1, paths1, board, size1, names[1],
                               args.outlier_ratio)  # fmt: skip
    k0 = {p.stem: k for k, p in enumerate(paths0)}
    k1 = {p.stem: k for k, p in enumerate(paths1)}
    both = [s for s in common if k0[s] in trust0 and k1[s] in trust1]
    if len(both) < 3:
        raise InputError(
            f"{dir0}, {dir1}: the board found in both photos of only {len(both)} of "
            f"{len(common)} pairs ({_list(both)}): need 3"
        )
    if (board.cols + board.rows) % 2 == 0:
        _warn(
            f"a {board.cols}x{board.rows} board looks the same turned half round: pairs are "
            "numbered with its first row pointing right in both photos (an odd and an even "
            "count, e.g. 9x6, has no such doubt)"
        )
    obj = [board.points() for _ in both]
    px0 = [views0[k0[s]].pixels() for s in both]
    px1 = [views1[k1[s]].pixels() for s in both]
    keep = args.intrinsics0 is not None or args.intrinsics1 is not None
    try:
        res = cs.calibrate(obj, px0, px1, cam0, cam1, keep, ratio=args.outlier_ratio)
    except (ValueError, cv2.error) as e:
        raise calibration_failed(f"{dir0} + {dir1}", e) from None
    print("\n".join(_stereo_table(both, res)))
    T = res.T_cam0_cam1
    print(f"T_cam0_cam1 translation [m]: {' '.join(f'{v:+.5f}' for v in T[:3, 3])}")
    print(f"baseline {np.linalg.norm(T[:3, 3]):.5f} m, rotation {cs.rotation_deg(T):.4f}°")
    print(f"pairs: {len(res.used)} used, {len(res.dropped)} dropped, of {len(common)}")
    named = [
        CameraModel(c.K, c.D, c.width, c.height, name=n)
        for c, n in zip((res.cam0, res.cam1), names, strict=True)
    ]
    rel = [os.path.relpath(p, out.parent) for p in info]
    files = {
        out: stereo_toml(res, rel[0], rel[1], len(both), args.outlier_ratio).encode(),
        info[0]: camera_info.dumps(named[0]).encode(),
        info[1]: camera_info.dumps(named[1]).encode(),
    }
    commit(files)
    print(f"wrote {', '.join(str(p) for p in files)}", file=sys.stderr)
    print(f"RMS {res.rms:.3f} px")
    return 0


def _stereo_table(stems: Sequence[str], res: cs.StereoCalibration) -> list[str]:
    width = max(6, *(len(s) for s in stems))
    lines = [f"{'pair':<{width}} {'cam0 px':>8} {'cam1 px':>8}"]
    dropped = {d.index: d for d in res.dropped}
    for i, s in enumerate(stems):
        e0, e1 = res.view_rms[i]
        line = f"{s:<{width}} {e0:>8.3f} {e1:>8.3f}"
        if i in dropped:
            d = dropped[i]
            line += f"  dropped: {d.rms / d.median:.0f}× the median {d.median:.3f} px"
        lines.append(line)
    return lines


COMMANDS = {
    "intrinsics": (
        "a camera's intrinsics from checkerboard photos → camera_info YAML",
        _add_intrinsics,
        _run_intrinsics,
    ),
    "stereo": (
        "two cameras' relative pose from checkerboard photo pairs → T_cam0_cam1 (TOML)",
        _add_stereo,
        _run_stereo,
    ),
}

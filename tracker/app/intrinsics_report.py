"""The PNG report of `tracker calibrate intrinsics` (matplotlib, the ``plots`` extra):
each image's RMS reprojection error (dropped views red, no board grey), where the corners
fell on the image (the coverage cells shaded), and the lens's distortion field.

Importing this module raises ImportError without matplotlib; the command then writes no
report and says how to get one.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from tracker.calib import intrinsics as ci

USED, DROPPED, NONE = "#2ca02c", "#d62728", "#7f7f7f"


def _errors(ax, cal: ci.Calibration, views, found: Sequence[int], labels, ratio: float) -> None:
    where = {k: i for i, k in enumerate(found)}
    dropped = {d.index for d in cal.dropped}
    x = np.arange(len(labels))
    for k in x:
        if views[k] is None:
            ax.plot(k, 0, "x", color=NONE)
            continue
        i = where[k]
        ax.bar(k, cal.view_rms[i], color=DROPPED if i in dropped else USED, width=0.8)
    med = float(np.median(cal.view_rms[list(cal.used)]))
    ax.axhline(med, color="k", lw=0.8, ls="--", label=f"median {med:.3f} px")
    ax.axhline(max(ratio * med, 0.15), color=DROPPED, lw=0.8, ls=":", label="drop above")
    ax.set_yscale("log" if np.nanmax(cal.view_rms) > 20 * med else "linear")
    ax.set_title(f"RMS per image: {len(cal.used)} used, {len(cal.dropped)} dropped (red),\n"
                 f"{len(labels) - len(found)} without a board (grey x)")  # fmt: skip
    ax.set_ylabel("RMS reprojection error [px]")
    if len(labels) <= 40:
        ax.set_xticks(x, labels, rotation=90, fontsize=6)
    else:
        ax.set_xlabel("image")
    ax.legend(fontsize=7)


def _coverage(ax, cal: ci.Calibration, views, found: Sequence[int], w: int, h: int) -> None:
    good = [views[k] for k in found]
    used = [good[i] for i in cal.used]
    hit = ci.coverage(np.concatenate([v.pixels() for v in used]), w, h)
    ny, nx = hit.shape
    for r in range(ny):
        for c in range(nx):
            colour = "#d9f2d9" if hit[r, c] else "#f8d7d7"
            ax.add_patch(Rectangle((c * w / nx - 0.5, r * h / ny - 0.5), w / nx, h / ny,
                                   facecolor=colour, edgecolor="white", lw=0.5))  # fmt: skip
    for i, v in enumerate(good):
        p = v.pixels()
        if i in cal.used:
            ax.plot(p[:, 0], p[:, 1], ".", ms=1.5)
        else:
            ax.plot(p[:, 0], p[:, 1], "x", ms=2.5, color=DROPPED)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(f"corners used: {hit.mean():.0%} of the cells\n(a dropped view's: red x)")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")


def _distortion(ax, cal: ci.Calibration, views, found: Sequence[int]) -> None:
    cam = cal.camera
    good = [views[k] for k in found]
    pts = np.concatenate([good[i].pixels() for i in cal.used]).astype(np.float32)
    hull = cv2.convexHull(pts).reshape(-1, 2)
    hull = np.vstack([hull, hull[:1]])
    ax.plot(hull[:, 0], hull[:, 1], "--", color="0.4", lw=0.8)
    w, h = cam.width, cam.height
    px, d = ci.distortion_field(cam, step=max(w, h) / 16)
    fine, fd = ci.distortion_field(cam, step=max(w, h) / 80)
    nu = len(np.unique(fine[:, 0]))
    mag = np.linalg.norm(fd, axis=1).reshape(-1, nu)
    cs = ax.contour(fine[:, 0].reshape(-1, nu), fine[:, 1].reshape(-1, nu), mag,
                    levels=8, cmap="viridis", linewidths=0.8)  # fmt: skip
    ax.clabel(cs, fontsize=6, fmt="%.1f")
    # The longest arrow a grid step long, whatever the lens.
    gain = max(w, h) / 16 / max(float(np.linalg.norm(d, axis=1).max()), 1e-9)
    ax.quiver(px[:, 0], px[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy",
              scale=1 / gain, width=0.003)  # fmt: skip
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(
        f"distortion: up to {mag.max():.1f} px (contours)\n"
        f"arrows ×{gain:.2g}; dashed: the corners' hull"
    )
    ax.set_xlabel("u [px]")


def png(
    cal: ci.Calibration,
    views: Sequence[ci.View | None],
    found: Sequence[int],
    labels: Sequence[str],
    ratio: float,
) -> bytes:
    """The report as PNG bytes. views: per image (None: no board); found: the indices of
    the images with a board, in the order their views went to :func:`ci.calibrate`."""
    fig = Figure(figsize=(16, 5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    a, b, c = fig.subplots(1, 3, width_ratios=[1.2, 1, 1])
    _errors(a, cal, views, found, labels, ratio)
    _coverage(b, cal, views, found, cal.camera.width, cal.camera.height)
    _distortion(c, cal, views, found)
    cam = cal.camera
    fig.suptitle(
        f"{cam.name}: fx {cam.K[0, 0]:.2f} fy {cam.K[1, 1]:.2f} cx {cam.K[0, 2]:.2f} "
        f"cy {cam.K[1, 2]:.2f} px, k1 {cam.D[0]:+.4f} k2 {cam.D[1]:+.4f} "
        f"p1 {cam.D[2]:+.5f} p2 {cam.D[3]:+.5f} k3 {cam.D[4]:+.4f}; RMS {cal.rms:.3f} px"
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()

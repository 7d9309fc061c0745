"""`tracker replay --report DIR`: each frame's error against the truth, its σ and NEES.

``DIR/frames.csv``: one row per frame (:data:`COLUMNS`); an empty cell is a value the
frame does not have (no pose, no truth, no covariance). Errors are
``tracker.posterior.difference(T_cam_tool, T_true)``: position along the camera's x, y,
z (mm), rotation about the camera's fixed x, y, z axes (deg); the σ are the square roots
of the covariance's diagonal in the same convention and units.

``DIR/report.png`` (matplotlib, the ``plots`` extra, imported only to draw it): each
axis's error over time with its ±2σ band, the NEES with the χ²(6) 95 % bound, and a
strip of the frames' status. Without matplotlib the CSV alone is written, and the
summary says so.

The directory is built under a hidden sibling name and renamed into place, so it is
either the old one, absent, or complete.
"""

from __future__ import annotations

import csv
import io
import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tracker.app.evaluate import CHI2_6_95, FrameEval
from tracker.errors import InputError

_PLOTS_HINT = "pip install 'marker-tracker[plots]' (matplotlib)"
_AXES = ("x", "y", "z")

#: The CSV's columns, in order.
COLUMNS = (
    "seq", "t_capture_ns", "status", "selected_by", "reason",
    *(f"err_{a}_mm" for a in _AXES), *(f"err_r{a}_deg" for a in _AXES),
    *(f"sigma_{a}_mm" for a in _AXES), *(f"sigma_r{a}_deg" for a in _AXES),
    "nees", "pos_err_mm", "rot_err_deg", "right_branch",
    "prior_pos_err_mm", "prior_rot_err_deg",
    "q_sigma_position_mm", "q_sigma_rotation_deg", "q_branch_ratio",
)  # fmt: skip

#: Scale of the six components into the CSV's and the plot's units (mm, deg).
_SCALE = np.array([1e3] * 3 + [180.0 / math.pi] * 3)

STATUS_COLORS = {"ok": "#2ca02c", "degraded": "#f0c419", "ambiguous": "#ff7f0e", "lost": "#d62728"}


def _num(v: float | None) -> str:
    return "" if v is None else f"{v:.6g}"


def row_cells(r: FrameEval) -> list[str]:
    """The CSV cells of one frame (:data:`COLUMNS`)."""
    e = None if r.error is None else r.error * _SCALE
    s = None if r.sigma is None else r.sigma * _SCALE
    pe = None if r.prior_error is None else r.prior_error * _SCALE
    q = r.quality or {}

    def six(v: np.ndarray | None) -> list[str]:
        return [""] * 6 if v is None else [_num(float(x)) for x in v]

    def norm(v: np.ndarray | None, part: slice) -> str:
        return "" if v is None else _num(float(np.linalg.norm(v[part])))

    return [
        str(r.seq), str(r.t_capture_ns), str(r.status), r.selected_by or "", r.reason or "",
        *six(e), *six(s), _num(r.nees), norm(e, slice(0, 3)), norm(e, slice(3, 6)),
        "" if r.right_branch is None else str(int(r.right_branch)),
        norm(pe, slice(0, 3)), norm(pe, slice(3, 6)),
        _num(None if "sigma_position_m" not in q else q["sigma_position_m"] * 1e3),
        _num(None if "sigma_rotation_rad" not in q else math.degrees(q["sigma_rotation_rad"])),
        _num(q.get("branch_ratio")),
    ]  # fmt: skip


def csv_text(rows: Sequence[FrameEval]) -> str:
    """frames.csv: a header of :data:`COLUMNS`, then one line per frame."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow(row_cells(r))
    return buf.getvalue()


def _six(rows: Sequence[FrameEval], attr: str) -> np.ndarray:
    """(n, 6) of ``attr`` in mm/deg, NaN where a frame has none (or not a finite one)."""
    out = np.full((len(rows), 6), np.nan)
    for i, r in enumerate(rows):
        v = getattr(r, attr)
        if v is not None:
            out[i] = v * _SCALE
    out[~np.isfinite(out)] = np.nan
    return out


def _status_runs(status: Sequence[str]) -> list[tuple[int, int, str]]:
    """[(first, end, status)] of each run of frames with the same status."""
    runs, start = [], 0
    for i in range(1, len(status) + 1):
        if i == len(status) or status[i] != status[start]:
            runs.append((start, i, status[start]))
            start = i
    return runs


def plot_png(rows: Sequence[FrameEval], title: str) -> bytes:
    """The plot of ``rows`` as PNG bytes (module docstring). Imports matplotlib."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    n = len(rows)
    t0 = rows[0].t_capture_ns if n else 0
    t = np.array([(r.t_capture_ns - t0) / 1e9 for r in rows])
    err, sig = _six(rows, "error"), _six(rows, "sigma")
    nees = np.array([np.nan if r.nees is None else r.nees for r in rows])
    fig = Figure(figsize=(11.0, 9.5), dpi=100)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(5, 2, height_ratios=[1, 1, 1, 1.2, 0.25])
    names = [f"{a} [mm]" for a in _AXES] + [f"about {a} [deg]" for a in _AXES]
    first = None
    for k in range(6):
        ax = fig.add_subplot(gs[k % 3, k // 3], sharex=first)
        first = first or ax
        band = 2.0 * sig[:, k]
        if np.any(np.isfinite(band)):
            ax.fill_between(t, -band, band, color="#1f77b4", alpha=0.2, lw=0, label="±2σ")
        ax.plot(t, err[:, k], ".", ms=2.5, color="#1f77b4", label="error vs truth")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_ylabel(names[k], fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7, labelbottom=False)
        if k == 0:
            ax.set_title("position error (camera axes)", fontsize=9)
            ax.legend(fontsize=7, loc="upper right")
        if k == 3:
            ax.set_title("rotation error (about the camera's axes)", fontsize=9)
    ax = fig.add_subplot(gs[3, :], sharex=first)
    ok = np.isfinite(nees) & (nees > 0)
    if ok.any():
        ax.semilogy(t[ok], nees[ok], ".", ms=3, color="#9467bd", label="NEES")
        inside = 100.0 * np.mean(nees[np.isfinite(nees)] <= CHI2_6_95)
        ax.set_title(
            f"NEES: mean {np.nanmean(nees):.2f} (6 if calibrated), {inside:.1f} % inside "
            "the 95 % bound", fontsize=9,
        )  # fmt: skip
    else:
        ax.text(0.5, 0.5, "no covariance on any pose", ha="center", va="center",
                transform=ax.transAxes, color="0.4")  # fmt: skip
        ax.set_title("NEES", fontsize=9)
    ax.axhline(CHI2_6_95, color="#d62728", lw=0.9, ls="--", label=f"χ²(6) 95 % ({CHI2_6_95:.2f})")
    ax.axhline(6.0, color="0.4", lw=0.7, ls=":", label="χ²(6) mean (6)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_ylabel("NEES", fontsize=8)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7, labelbottom=False)
    ax = fig.add_subplot(gs[4, :], sharex=first)
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    status = [str(r.status) for r in rows]
    for a, b, s in _status_runs(status):
        end = t[b] if b < n else t[-1] + dt
        ax.broken_barh([(t[a], end - t[a])], (0, 1), color=STATUS_COLORS.get(s, "0.5"), lw=0)
    ax.set_yticks([])
    ax.set_xlabel("time [s]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(
        handles=[Patch(color=c, label=s) for s, c in STATUS_COLORS.items()],
        fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.9), frameon=False,
    )  # fmt: skip
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


class ReportDir:
    """The report directory ``out``: refused at construction if it exists and not
    ``force``; :meth:`write` fills a hidden sibling, :meth:`commit` renames it into
    place (an old ``out`` moved aside first and deleted after), :meth:`discard` deletes
    it."""

    def __init__(self, out: str | os.PathLike[str], force: bool = False) -> None:
        self.out = Path(out)
        if self.out.exists() and not force:
            raise InputError(f"{self.out}: exists (use --force to replace it)")
        if not self.out.parent.is_dir():
            raise InputError(f"{self.out.parent}: does not exist")
        self.tmp = self.out.with_name(f".{self.out.name}.partial-{os.getpid()}")
        self.png_note: str | None = None

    def write(self, rows: Sequence[FrameEval], title: str) -> None:
        """frames.csv and report.png of ``rows`` into the temporary directory."""
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir()
        (self.tmp / "frames.csv").write_text(csv_text(rows), encoding="utf-8")
        try:
            png = plot_png(rows, title)
        except ImportError as e:
            if (e.name or "").split(".")[0] != "matplotlib":
                raise  # our own bug, not a missing extra
            self.png_note = f"no report.png: matplotlib is not installed ({_PLOTS_HINT})"
        else:
            (self.tmp / "report.png").write_bytes(png)

    def commit(self) -> None:
        old = None
        if self.out.exists() or self.out.is_symlink():
            old = self.out.with_name(f".{self.out.name}.old-{os.getpid()}")
            shutil.rmtree(old, ignore_errors=True)  # left by a run that died here
            os.replace(self.out, old)
        try:
            os.replace(self.tmp, self.out)
        except BaseException:
            if old is not None:  # put the previous report back: never neither
                os.replace(old, self.out)
            raise
        if old is not None:
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old, ignore_errors=True)
            else:
                old.unlink(missing_ok=True)

    def discard(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def summary(self) -> list[str]:
        files = "frames.csv" if self.png_note else "frames.csv, report.png"
        line = f"report: {files} in {self.out}"
        return [line + f" ({self.png_note})" if self.png_note else line]

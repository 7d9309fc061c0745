"""The PNG of a servo run (matplotlib, the ``plots`` extra): the tool's position and
rotation error against the target, and the commanded TCP speed, against time — with
the time the safety gate held or stopped the arm shaded.

Importing this module raises ImportError without matplotlib; `tracker servo` and
`tracker demo --closed-loop` then write the trajectory but no plot, and say so.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

SHADE = {"holding": "#fff2cc", "stopped": "#f8d7d7"}


def _shade(ax, t: np.ndarray, states: Sequence[str]) -> None:
    start = None
    for i, s in enumerate([*states, "armed"]):
        if start is not None and (s != states[start] if i < len(states) else True):
            end = t[i] if i < len(t) else t[-1]
            ax.axvspan(t[start], end, color=SHADE[states[start]], lw=0, zorder=0)
            start = None
        if start is None and i < len(states) and s in SHADE:
            start = i


def plot_png(
    samples: Sequence[dict], title: str, bounds: tuple[float, float] | None = None
) -> bytes:
    """The plot of ``samples`` (each: ``t_s`` from the start, ``error_mm``,
    ``error_deg``, ``v_mm_s`` and ``w_deg_s`` of the commanded twist, ``state``; in a
    simulation ``true_error_mm``/``_deg`` too) as PNG bytes. ``bounds``: (mm, deg)
    lines drawn on the error panels (the convergence test)."""
    t = np.array([s["t_s"] for s in samples], dtype=np.float64)

    def col(k: str) -> np.ndarray:
        return np.array([np.nan if s.get(k) is None else s[k] for s in samples], dtype=float)

    states = [s.get("state", "armed") for s in samples]
    fig = Figure(figsize=(8.0, 7.5), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    panels = (
        (col("error_mm"), col("true_error_mm"), "position error [mm]",
         bounds[0] if bounds else None),
        (col("error_deg"), col("true_error_deg"), "rotation error [deg]",
         bounds[1] if bounds else None),
    )  # fmt: skip
    for ax, (y, truth, label, bound) in zip(axes[:2], panels, strict=True):
        _shade(ax, t, states)
        positive = y[np.isfinite(y) & (y > 0)]
        ax.plot(t, y, lw=1.2, color="#1f77b4", label="the loop's estimate")
        if np.any(np.isfinite(truth)):  # a simulation knows the truth
            ax.plot(t, truth, lw=1.0, ls="--", color="#ff7f0e", label="true")
        if positive.size and positive.max() / max(positive.min(), 1e-12) > 50:
            ax.set_yscale("log")
        if bound is not None:
            ax.axhline(bound, color="#2ca02c", lw=0.9, ls=":", label=f"bound {bound:g}")
        ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax = axes[2]
    _shade(ax, t, states)
    ax.plot(t, col("v_mm_s"), lw=1.2, color="#d62728", label="linear [mm/s]")
    ax2 = ax.twinx()
    ax2.plot(t, col("w_deg_s"), lw=1.0, color="#9467bd", label="angular [deg/s]")
    ax.set_ylabel("commanded linear speed [mm/s]")
    ax2.set_ylabel("angular [deg/s]")
    ax.set_xlabel("time [s]  (shaded: yellow holding, red stopped by the safety gate)")
    ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()

"""`tracker bench pose`: pose accuracy, branch choice and covariance calibration through
the whole pipeline, on a fixed set of rendered recordings (issue 15's figures).

The set (:data:`RECORDINGS`): a fronto-parallel pass, a pass across the danger
cylinder, a smooth path with tilts up to 60°, and a servo-like approach; 640×480, the
demo lens, the 5 cm mark at 0.4–0.8 m, image noise σ 2, and a robot whose reports are
the truth with 2 mm / 0.6° Gaussian error per axis at the mark (no bias: the prior's σ
is then what the truth says it is). Each is rendered into a temporary directory (in
worker processes) and replayed as `tracker replay` does with each of :data:`PRIORS`
(fused; only choosing; only until the first pose); the figures are
:func:`tracker.app.evaluate.accuracy` of the frames, per recording and pooled.

Columns: frames; ok % (of frames); right % (frames whose chosen pose is the right branch,
ok or degraded); wrong-ok (chosen poses that were not right yet ``ok``: must be 0);
ambiguous %; position and rotation error of the chosen poses (median, p95); NEES mean
and the share inside the χ²(6) 95 % bound over the poses with a covariance (n/a: none).
"""

from __future__ import annotations

import math
import multiprocessing
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tracker.app.evaluate import Accuracy, FrameEval, accuracy
from tracker.sim.scenes import RenderOptions

#: The prior's error at the mark, per axis (m, rad).
PRIOR_SIGMA_M, PRIOR_SIGMA_RAD = 0.002, math.radians(0.6)

#: name → what differs from :func:`options`' common settings.
RECORDINGS = {
    "fronto": {"trajectory": "fronto"},
    "cylinder": {"trajectory": "cylinder"},
    "smooth, tilt 60°": {"trajectory": "smooth", "max_tilt_deg": 60.0},
    "approach": {"trajectory": "approach"},
}
#: Fused; choosing only (vision's pose and covariance); the prior until the first pose,
#: then continuity. ("none" is all ambiguous: tests/tracker/app/test_evaluate.py.)
PRIORS = ("robot", "choose", "first")

#: Progress stages: rendering and replaying, the table.
STAGES = 2

#: The table's columns and their widths (the first two left-aligned).
COLUMNS = (
    ("recording", 18), ("prior", 6), ("frames", 6), ("ok%", 6), ("right%", 6),
    ("wrong-ok", 8), ("amb%", 6), ("mm med", 7), ("mm p95", 7), ("° med", 6), ("° p95", 6),
    ("NEES mean", 9), ("in95%", 6),
)  # fmt: skip
_HEAD = " ".join(f"{c:{w}s}" if i < 2 else f"{c:>{w}s}" for i, (c, w) in enumerate(COLUMNS))


def options(name: str, frames: int, seed: int) -> RenderOptions:
    """The render options of recording ``name`` of the set."""
    return RenderOptions(
        frames=frames, fps=60.0, width=640, height=480, seed=seed, noise=2.0,
        depth=(0.4, 0.8), prior_sigma_m=PRIOR_SIGMA_M, prior_sigma_rad=PRIOR_SIGMA_RAD,
        **RECORDINGS[name],
    )  # fmt: skip


def _render_and_replay(name: str, frames: int, seed: int, tmp: str) -> dict[str, list]:
    """One recording of the set, rendered under ``tmp`` and replayed with each prior:
    {prior: [FrameEval]} (run in a worker process)."""
    import cv2

    from tracker.app.evaluate import evaluate_recording
    from tracker.app.rendering import render_recording

    cv2.setNumThreads(1)  # the workers share the machine's cores already
    out = Path(tmp) / f"rec-{list(RECORDINGS).index(name)}"
    render_recording(out, options(name, frames, seed))
    return {prior: evaluate_recording(str(out), prior) for prior in PRIORS}


def _cell(v: float, width: int, digits: int) -> str:
    return f"{'n/a':>{width}s}" if not math.isfinite(v) else f"{v:{width}.{digits}f}"


def table_row(name: str, prior: str, a: Accuracy) -> str:
    """One line of the table for the figures ``a``."""

    def q(v: np.ndarray, p: float) -> float:
        return float(np.percentile(v, p)) if len(v) else float("nan")

    nees_mean = float(np.mean(a.nees)) if len(a.nees) else float("nan")
    return (
        f"{name:18s} {prior:6s} {a.frames:6d} {_cell(a.share('ok'), 6, 1)} "
        f"{_cell(a.right_pct, 6, 1)} {a.wrong_ok:8d} {_cell(a.share('ambiguous'), 6, 1)} "
        f"{_cell(q(a.position_mm, 50), 7, 3)} {_cell(q(a.position_mm, 95), 7, 3)} "
        f"{_cell(q(a.rotation_deg, 50), 6, 3)} {_cell(q(a.rotation_deg, 95), 6, 3)} "
        f"{_cell(nees_mean, 9, 2)} {_cell(a.nees_inside_pct, 6, 1)}"
    )


def format_table(title: str, results: dict[str, dict[str, list[FrameEval]]]) -> str:
    """The table: a row per recording and prior, then a pooled "all" row per prior."""
    lines = [title, _HEAD, "-" * len(_HEAD)]
    for prior in PRIORS:
        for name, by_prior in results.items():
            lines.append(table_row(name, prior, accuracy(by_prior[prior])))
        pooled = [r for by_prior in results.values() for r in by_prior[prior]]
        lines.append(table_row("all", prior, accuracy(pooled)))
    return "\n".join(lines)


def main(frames: int = 300, seed: int = 0, workers: int = 2) -> str:
    """The table over :data:`RECORDINGS`, ``frames`` each, rendered with ``seed``."""
    from tracker.app.progress import Progress

    with (
        Progress("bench pose", STAGES, "stages") as progress,
        tempfile.TemporaryDirectory() as tmp,
    ):
        progress.stage(
            f"rendering and replaying {len(RECORDINGS)} recordings × {frames} frames "
            f"({workers} processes)"
        )
        # spawn: a clean interpreter per worker, whatever threads this process has.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {
                name: pool.submit(_render_and_replay, name, frames, seed, tmp)
                for name in RECORDINGS
            }
            results = {name: f.result() for name, f in futures.items()}
        progress.stage("the table")
        title = (
            f"pose: {len(RECORDINGS)} rendered recordings × {frames} frames (seed {seed}), "
            f"640×480, noise σ 2, 5 cm mark at 0.4–0.8 m; robot prior: the truth with "
            f"{PRIOR_SIGMA_M * 1e3:g} mm / {math.degrees(PRIOR_SIGMA_RAD):g}° per axis at "
            "the mark; right% of frames; errors over chosen poses; NEES over poses with a "
            "covariance"
        )
        return format_table(title, results)

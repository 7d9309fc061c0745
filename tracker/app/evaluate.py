"""`tracker replay`: the daemon's pipeline over a recording, as fast as it goes.

Writes one ``tracker.pose/1`` object per frame (optional), the frames with the detection
drawn (optional: a video or a PNG folder, :mod:`tracker.app.overlay`), a per-frame
report (optional: a CSV and a plot, :mod:`tracker.app.pose_report`) and, when the
recording has ground truth, an accuracy summary: position error (mm) and rotation error
(deg) of the chosen poses, how often the chosen branch was the right one (the candidate
nearest the truth), how often the frame was ambiguous, how many poses were wrong yet
``ok``, and how well the poses' covariances describe their errors (NEES).

Each frame is judged once (:func:`judge`, a :class:`FrameEval`); the figures over
frames are :func:`accuracy` of those (an :class:`Accuracy`), which `tracker bench pose`
uses too.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracker._types import F64
from tracker.app.progress import each
from tracker.detect import DetectorConfig
from tracker.errors import InputError
from tracker.pipeline import Pipeline, PoseResult, SelectionConfig
from tracker.posterior import difference
from tracker.schema import Status, encode, pose_message
from tracker.transforms import rotation_angle

#: A chosen pose further than this from the truth counts as a wrong branch even if it is
#: the nearest candidate (a detection gone wrong, not a choice gone wrong).
WRONG_ROT = np.radians(5.0)

#: The χ²(6) distribution's 95 % quantile: a calibrated 6×6 covariance has 95 % of its
#: errors' NEES below it.
CHI2_6_95 = 12.591587243743977

#: ``quality`` keys shown when a pose has them (never required): the largest σ of the
#: position (m) and rotation (rad) blocks of the covariance, and the likelihood ratio of
#: the branch choice.
QUALITY_KEYS = ("sigma_position_m", "sigma_rotation_rad", "branch_ratio")


def nees(error: F64, covariance: F64 | None) -> float | None:
    """The normalised estimation error squared eᵀ Σ⁻¹ e of ``error`` (6,) under
    ``covariance`` (6, 6), both in :mod:`tracker.posterior`'s convention (m, rad); None
    when there is no covariance or it is not finite or singular (a solve, not an
    inverse: an ill-conditioned Σ loses less)."""
    if covariance is None:
        return None
    S = np.asarray(covariance, dtype=np.float64)
    if S.shape != (6, 6) or not np.all(np.isfinite(S)):
        return None
    try:
        x = np.linalg.solve(S, error)
    except np.linalg.LinAlgError:
        return None
    v = float(error @ x)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class FrameEval:
    """One frame's result, judged against the truth where the recording has it.

    error: (6,) ``posterior.difference(T_cam_tool, T_true)`` — position along the
    camera's x, y, z (m), rotation about its fixed x, y, z axes (rad) — for a chosen
    pose with a truth, else None. sigma: (6,) the square roots of the covariance's
    diagonal (m, rad), None without a covariance. nees: :func:`nees`, None when not
    available. right_branch: the chosen pose is the candidate nearest the truth and
    within :data:`WRONG_ROT` of it (None: no pose or no truth). prior_error: (6,) the
    robot prior's own error, same convention (None: no prior used, or no truth).
    quality: the :data:`QUALITY_KEYS` the pose had.
    """

    seq: int
    t_capture_ns: int
    status: Status
    selected_by: str | None
    reason: str | None
    has_truth: bool
    error: F64 | None = None
    sigma: F64 | None = None
    nees: float | None = None
    right_branch: bool | None = None
    prior_error: F64 | None = None
    quality: dict | None = None


def judge(res: PoseResult, truth: F64 | None, T_prior: F64 | None = None) -> FrameEval:
    """``res`` against ``truth`` (4×4 ``T_cam_tool``, or None); ``T_prior``: the prior's
    ``T_cam_tool`` (4×4) if one was used."""
    q = {k: float(res.quality[k]) for k in QUALITY_KEYS if res.quality.get(k) is not None}
    reason = res.quality.get("reason")
    base = dict(
        seq=res.seq, t_capture_ns=res.t_capture_ns, status=Status(res.status),
        selected_by=res.selected_by, reason=None if reason is None else str(reason),
        has_truth=truth is not None, quality=q or None,
    )  # fmt: skip
    if truth is None:
        return FrameEval(**base)
    prior_error = None if T_prior is None else difference(T_prior, truth)
    if res.T_cam_tool is None:
        return FrameEval(**base, prior_error=prior_error)
    error = difference(res.T_cam_tool, truth)
    sigma = None
    if res.covariance is not None:
        with np.errstate(invalid="ignore"):  # a negative variance is shown as NaN
            sigma = np.sqrt(np.diagonal(np.asarray(res.covariance, dtype=np.float64)))
    nearest = min(
        range(len(res.all_candidates)),
        key=lambda i: rotation_angle(res.all_candidates[i][:3, :3].T @ truth[:3, :3]),
    )
    # The chosen pose is the MAP refined from a candidate, not the candidate itself; where
    # two branches ended in the same MAP (branches_merged) it is either one's.
    seeded = res.chosen_index == nearest or bool(res.quality.get("branches_merged"))
    right = bool(seeded and np.linalg.norm(error[3:]) < WRONG_ROT)
    return FrameEval(
        **base, error=error, sigma=sigma, nees=nees(error, res.covariance),
        right_branch=right, prior_error=prior_error,
    )  # fmt: skip


def _pct(k: int, n: int) -> float:
    return 100.0 * k / n if n else float("nan")


@dataclass(frozen=True)
class Accuracy:
    """Figures over frames (:func:`accuracy`). Arrays hold one value per chosen pose with
    a truth (position and rotation error: mm, deg), per such pose with a NEES, per such
    pose with a prior error (``within_prior``: its rotation error ≤ the prior's own)."""

    frames: int
    by_status: dict
    truth_frames: int
    position_mm: F64
    rotation_deg: F64
    right: int
    wrong_ok: int
    nees: F64
    within_prior: np.ndarray
    prior_position_mm: F64
    prior_rotation_deg: F64
    quality: dict  # key → array of the values the poses had

    @property
    def chosen(self) -> int:
        """Chosen poses with a truth."""
        return len(self.position_mm)

    def share(self, status: str) -> float:
        """% of frames with this status."""
        return _pct(self.by_status[Status(status)], self.frames)

    @property
    def right_pct(self) -> float:
        """% of frames whose chosen pose is the right branch."""
        return _pct(self.right, self.frames)

    @property
    def nees_inside_pct(self) -> float:
        """% of the NEES values inside the χ²(6) 95 % bound."""
        return _pct(int(np.sum(self.nees <= CHI2_6_95)), len(self.nees))

    def lines(self) -> list[str]:
        """The summary's lines after the first (the status and everything measured)."""
        n = self.frames
        out = [
            "status: "
            + ", ".join(f"{k} {v} ({_pct(v, n):.1f} %)" for k, v in self.by_status.items())
        ]
        amb = self.share("ambiguous")
        if self.chosen:
            pe, re = self.position_mm, self.rotation_deg
            out.append(
                f"position error mm: median {np.median(pe):.3f}, p95 {np.percentile(pe, 95):.3f}; "
                f"rotation error deg: median {np.median(re):.3f}, p95 {np.percentile(re, 95):.3f}"
            )
            out.append(
                f"branch correct: {_pct(self.right, self.chosen):.1f} % of {self.chosen} chosen "
                f"poses; wrong but ok: {self.wrong_ok}; ambiguous: {amb:.1f} %"
            )
            if len(self.nees):
                e = self.nees
                out.append(
                    f"NEES over {len(e)} poses with a covariance: mean {np.mean(e):.2f}, median "
                    f"{np.median(e):.2f} (χ²(6): 6, 5.35); inside the χ²(6) 95 % bound "
                    f"({CHI2_6_95:.2f}): {self.nees_inside_pct:.1f} %"
                )
            else:
                out.append("NEES: no chosen pose has a covariance")
            if len(self.within_prior):
                k = int(np.sum(self.within_prior))
                out.append(
                    f"rotation error within the prior's own: {_pct(k, len(self.within_prior)):.1f} "
                    f"% of {len(self.within_prior)} chosen poses; the prior's error: position "
                    f"median {np.median(self.prior_position_mm):.3f} mm, rotation median "
                    f"{np.median(self.prior_rotation_deg):.3f} deg"
                )
            shown = {
                "sigma_position_m": ("σ position", 1e3, "mm"),
                "sigma_rotation_rad": ("σ rotation", 180.0 / math.pi, "deg"),
                "branch_ratio": ("branch ratio", 1.0, ""),
            }
            parts = [
                f"{name} {np.median(self.quality[k]) * scale:.3g}{' ' + unit if unit else ''}"
                for k, (name, scale, unit) in shown.items()
                if len(self.quality.get(k, ()))
            ]
            if parts:
                out.append("quality, median: " + ", ".join(parts))
        elif self.truth_frames:
            out.append(f"no pose chosen; ambiguous: {amb:.1f} %")
        return out


def accuracy(rows: Sequence[FrameEval]) -> Accuracy:
    """The figures over ``rows`` (one recording's, or several pooled)."""
    by_status = dict.fromkeys(Status, 0)
    for r in rows:
        by_status[r.status] += 1
    judged = [r for r in rows if r.error is not None]
    err = np.array([r.error for r in judged]).reshape(-1, 6)
    with_prior = [r for r in judged if r.prior_error is not None]
    prior_err = np.array([r.prior_error for r in with_prior]).reshape(-1, 6)
    own = np.array([r.error for r in with_prior]).reshape(-1, 6)
    prior_all = np.array([r.prior_error for r in rows if r.prior_error is not None])
    prior_all = prior_all.reshape(-1, 6)
    return Accuracy(
        frames=len(rows),
        by_status=by_status,
        truth_frames=sum(r.has_truth for r in rows),
        position_mm=np.linalg.norm(err[:, :3], axis=1) * 1e3,
        rotation_deg=np.degrees(np.linalg.norm(err[:, 3:], axis=1)),
        right=sum(bool(r.right_branch) for r in judged),
        wrong_ok=sum((not r.right_branch) and r.status == Status.OK for r in judged),
        nees=np.array([r.nees for r in judged if r.nees is not None], dtype=np.float64),
        within_prior=np.linalg.norm(own[:, 3:], axis=1) <= np.linalg.norm(prior_err[:, 3:], axis=1),
        prior_position_mm=np.linalg.norm(prior_all[:, :3], axis=1) * 1e3,
        prior_rotation_deg=np.degrees(np.linalg.norm(prior_all[:, 3:], axis=1)),
        quality={
            k: np.array([r.quality[k] for r in judged if r.quality and k in r.quality])
            for k in QUALITY_KEYS
        },
    )


class _Overlay:
    """``--overlay``: each frame with its result drawn, to a video or a PNG folder
    (:class:`tracker.app.framewriter.FrameWriter`); does nothing when ``out`` is None."""

    def __init__(self, out: str | None, rec, points: np.ndarray) -> None:
        self.writer = None
        if out is not None:
            from tracker.app.framewriter import FrameWriter
            from tracker.app.overlay import axis_length_for

            fps = (len(rec) - 1) / rec.duration_s if rec.duration_s > 0 else 30.0
            self.writer = FrameWriter(out, fps)
            self.camera, self.axis_m = rec.camera, axis_length_for(points)

    def add(self, image: np.ndarray, result) -> None:
        if self.writer is not None:
            from tracker.app.overlay import draw

            self.writer.write(draw(image, self.camera, result, axis_length_m=self.axis_m))

    def commit(self) -> None:
        if self.writer is not None:
            self.writer.commit()

    def discard(self) -> None:
        if self.writer is not None:
            self.writer.discard()

    def summary(self) -> list[str]:
        w = self.writer
        return [] if w is None else [f"overlay: {w.frames} frames to {w.out}"]


#: What ``--prior`` may be (:func:`_frames`).
PRIORS = ("robot", "choose", "first", "none")


def _pipeline_for(rec, recording: str, config: str | None, prior: str) -> tuple:
    """The pipeline the daemon would run on ``rec``: (pipeline, model points (3, 3), the
    camera's name)."""
    selection = SelectionConfig()
    if config is not None:
        from tracker.app import config as cfgmod

        cfg = cfgmod.load(config)
        points, det = np.array(cfg.marker.points), cfg.marker.detector_config()
        name, selection = cfg.camera.name, cfg.selection
    else:
        if rec.marker is None:
            from tracker.marks import MARK_BGR, TOOL_TRIANGLE

            points, color = TOOL_TRIANGLE, MARK_BGR
        else:
            points, color = rec.marker.tool_points, rec.marker.color_bgr
        det = DetectorConfig(color_bgr=color, model_points=tuple(map(tuple, points)))
        name = rec.camera.name
    if prior != "none" and (rec.T_base_cam is None or rec.T_tcp_tool is None):
        raise InputError(
            f"{recording}: --prior {prior} needs T_base_cam and T_tcp_tool in recording.json"
        )
    pl = Pipeline(
        rec.camera, points, det, selection=replace(selection, fuse_prior=prior != "choose"),
        T_base_cam=rec.T_base_cam, T_tcp_tool=rec.T_tcp_tool,
    )  # fmt: skip
    return pl, points, name


def _frames(rec, pl: Pipeline, prior: str) -> Iterator[tuple[np.ndarray, PoseResult, FrameEval]]:
    """Each frame of ``rec`` through ``pl``: (image, result, its judgement). ``prior``
    (:data:`PRIORS`): "robot" the recorded robot pose, fused; "choose" the same, only
    to choose the branch (the pose is vision's); "first" the robot pose until a pose is
    chosen, then none (continuity carries on); "none"."""
    started = False
    for fr, img in each(rec, "replay", len(rec), "frames"):
        use = prior in ("robot", "choose") or (prior == "first" and not started)
        T_base_tcp = fr.T_base_tcp if use else None
        res = pl.process(img, fr.t_ns, fr.seq, T_base_tcp)
        started = started or res.T_cam_tool is not None
        yield img, res, judge(res, fr.T_cam_tool_true, pl.prior_from_robot(T_base_tcp))


def evaluate_recording(recording: str, prior: str = "robot") -> list[FrameEval]:
    """Every frame of ``recording`` through the pipeline (the recording's marker), judged:
    what `tracker replay` measures, without its outputs."""
    from drivers.recording import Recording

    rec = Recording(recording)
    pl, _, _ = _pipeline_for(rec, recording, None, prior)
    return [row for _, _, row in _frames(rec, pl, prior)]


def replay_recording(
    recording: str,
    config: str | None,
    out: str | None,
    prior: str,
    overlay: str | None = None,
    report: str | None = None,
    force: bool = False,
) -> str:
    """Run the pipeline over ``recording``; the summary's lines. out: JSON lines of the
    poses; overlay: the overlaid frames (.mp4/.avi: a video, else a PNG folder); report:
    a directory for the per-frame CSV and the plot (:mod:`tracker.app.pose_report`),
    refused if it exists unless ``force``. Every output is written under a temporary
    name and renamed into place only when the whole replay succeeded."""
    from drivers.recording import Recording
    from tracker.app.pose_report import ReportDir

    report_dir = None if report is None else ReportDir(report, force)  # refuses before work
    rec = Recording(recording)
    pl, points, name = _pipeline_for(rec, recording, config, prior)
    sink = None
    if out is not None:
        out_path = Path(out)
        tmp = out_path.with_name(f".{out_path.name}.tmp")
        sink = open(tmp, "w", encoding="utf-8")  # noqa: SIM115 - renamed into place below
    frames_out = _Overlay(overlay, rec, points)
    rows: list[FrameEval] = []
    t0 = time.perf_counter()
    try:
        for img, res, row in _frames(rec, pl, prior):
            rows.append(row)
            frames_out.add(img, res)
            if sink is not None:
                sink.write(encode(pose_message(res, name, time.monotonic_ns())).decode() + "\n")
        elapsed = time.perf_counter() - t0
        if report_dir is not None:
            report_dir.write(rows, f"{recording}, prior: {prior}")
            report_dir.commit()  # first: replacing a directory is what can still fail
        frames_out.commit()
        if sink is not None:
            sink.close()
            os.replace(tmp, out_path)
    except BaseException:
        frames_out.discard()
        if sink is not None:
            sink.close()
            tmp.unlink(missing_ok=True)
        if report_dir is not None:
            report_dir.discard()
        raise
    n = len(rec)
    lines = [
        f"{recording}: {n} frames in {elapsed:.2f} s ({n / elapsed:.0f} frames/s), prior: {prior}",
        *accuracy(rows).lines(),
    ]
    lines += frames_out.summary()
    if report_dir is not None:
        lines += report_dir.summary()
    return "\n".join(lines)

"""Several cameras' sights of the mark at one capture → one pose of the rig (issue 18).

Each tracker (one per camera) gives, per frame, its status, its own pose if it chose one,
and the three vertices it detected with their covariance. :func:`fuse` takes the frames
of the cameras that were captured together:

- two or more with vertices: the vertices triangulated, the tool fitted, the pose refined
  against every view (:mod:`tracker.triangulation`). Two views leave no P3P ambiguity and
  no danger cylinder: a frame ``ambiguous`` for each camera alone is ``ok`` here. It is
  ``degraded`` when its covariance is wider than the single-camera thresholds
  (``uncertain``), or when the views disagree beyond χ² (``inconsistent``: a stereo
  calibration that no longer holds, or frames that were not captured together);
- one: that camera's own result (its ambiguity handling, its status), moved into the
  reference frame;
- none: ``lost``.

The result is a :class:`tracker.pipeline.PoseResult` whose ``T_cam_tool`` is the tool in
the rig's reference frame (camera 0 of ``tracker calibrate stereo``), so it publishes
as a ``tracker.pose/1`` message of its own.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tracker import posterior
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.pipeline import PoseResult, SelectionConfig
from tracker.schema import Status
from tracker.triangulation import View, refine_joint, triangulate, view_whitening

_SEL = SelectionConfig()


@dataclass(frozen=True)
class FusionSettings:
    """When a fused pose is only ``degraded``: a σ above ``max_sigma_position_m`` (m) or
    ``max_sigma_rotation_rad`` (rad) (the single-camera defaults), or views that disagree
    beyond χ² at ``1 − chi2_alpha``. ``sigma_px``: the vertex σ (px) of a view that sent no
    covariance."""

    max_sigma_position_m: float = _SEL.max_sigma_position_m
    max_sigma_rotation_rad: float = _SEL.max_sigma_rotation_rad
    chi2_alpha: float = 1e-6
    sigma_px: float = 0.5

    def __post_init__(self) -> None:
        for name in ("max_sigma_position_m", "max_sigma_rotation_rad", "chi2_alpha", "sigma_px"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"FusionSettings.{name}: {v!r}, expected a finite number > 0")


@dataclass
class CameraFrame:
    """One camera's result for the frame, as its tracker published it.

    name: the camera. status: its own. T_cam_tool: (4, 4) its chosen pose or None;
    covariance: (6, 6) of it in the camera frame or None. candidates: T_cam_tool of
    each candidate when ambiguous. view: its vertices for triangulation (None when it
    detected none). quality: its own quality record.
    """

    name: str
    status: Status
    view: View | None
    T_cam_tool: F64 | None = None
    covariance: F64 | None = None
    candidates: list[F64] = field(default_factory=list)
    quality: dict = field(default_factory=dict)


def frame_from_result(
    name: str, res: PoseResult, camera: CameraModel, T_ref_cam: F64
) -> CameraFrame:
    """A pipeline's own result as one camera's frame (in process: one daemon driving two
    cameras, the benchmark): its vertices with their covariance, its camera-frame pose
    and covariance, its candidates and quality. camera: its intrinsics; T_ref_cam (4, 4)."""
    view = None
    if res.vertices_px is not None:
        view = View(camera, T_ref_cam, res.vertices_px, res.vertex_cov_px)
    return CameraFrame(name, res.status, view, res.T_cam_tool, res.covariance,
                       list(res.candidates), dict(res.quality))  # fmt: skip


def chi2_survival(x: float, dof: int) -> float:
    """P(χ²(dof) > x), exact for integer dof (the series of the regularised upper
    incomplete gamma function at integer and half-integer order)."""
    if x <= 0.0:
        return 1.0
    h = 0.5 * x
    if dof % 2 == 0:  # e^{−h} Σ_{i<k/2} hⁱ/i!
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= h / i
            total += term
        return math.exp(-h) * total
    # erfc(√h) + e^{−h} Σ_{i=1}^{(k−1)/2} h^{i−½}/Γ(i+½)
    term = math.sqrt(h) / math.gamma(1.5)
    total = term if dof > 1 else 0.0
    for i in range(2, (dof - 1) // 2 + 1):
        term *= h / (i - 0.5)
        total += term
    return math.erfc(math.sqrt(h)) + math.exp(-h) * total


@functools.lru_cache(maxsize=64)
def chi2_quantile(dof: int, alpha: float) -> float:
    """x with P(χ²(dof) > x) = alpha (bisection on :func:`chi2_survival`)."""
    lo, hi = 0.0, float(dof)
    while chi2_survival(hi, dof) > alpha:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_survival(mid, dof) > alpha:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _turned(cov: F64, R: F64) -> F64:
    B = np.zeros((6, 6))
    B[:3, :3] = B[3:, 3:] = R
    return B @ cov @ B.T


def fuse(
    X_tool: F64,
    frames: Sequence[CameraFrame],
    seq: int,
    t_capture_ns: int,
    settings: FusionSettings | None = None,
    T_base_ref: F64 | None = None,
) -> PoseResult:
    """The rig's pose for one capture from each camera's frame (module docstring).
    X_tool: (3, 3) the tool points (m); T_base_ref: (4, 4) the reference frame in the
    robot base, if known (then ``T_base_tool`` is set)."""
    cfg = settings or FusionSettings()
    X = np.asarray(X_tool, dtype=np.float64)
    seen = [f for f in frames if f.view is not None]
    names = [f.name for f in frames]
    if len(seen) >= 2:
        res = _fused(X, seen, seq, t_capture_ns, cfg)
    elif len(seen) == 1:
        res = _single(seen[0], seq, t_capture_ns)
    else:
        res = PoseResult(seq=seq, t_capture_ns=t_capture_ns, status=Status.LOST)
        res.quality = {"reason": "no_detection"}
    res.quality["cameras"] = names
    res.quality["views"] = len(seen)
    if res.T_cam_tool is not None and T_base_ref is not None:
        res.T_base_tool = np.asarray(T_base_ref) @ res.T_cam_tool
    return res


def _single(f: CameraFrame, seq: int, t_ns: int) -> PoseResult:
    """One camera's own result, in the reference frame."""
    T_ref_cam = np.asarray(f.view.T_ref_cam, dtype=np.float64)
    res = PoseResult(seq=seq, t_capture_ns=t_ns, status=f.status)
    res.quality = {k: v for k, v in f.quality.items() if k not in ("cameras", "views")}
    res.quality["fused_by"] = f"single:{f.name}"
    if f.status.chosen and f.T_cam_tool is not None:
        res.T_cam_tool = T_ref_cam @ f.T_cam_tool
        if f.covariance is not None:
            res.covariance = _turned(f.covariance, T_ref_cam[:3, :3])
    elif f.status == Status.AMBIGUOUS:
        res.all_candidates = [T_ref_cam @ c for c in f.candidates]
        if not res.all_candidates:  # an ambiguous frame carries its candidates
            res.status = Status.LOST
            res.quality["reason"] = "no_candidates"
    if f.status.chosen and res.T_cam_tool is None:
        res.status = Status.LOST
        res.quality["reason"] = "no_pose"
    res.vertices_px = np.asarray(f.view.vertices_px)
    return res


def _fused(
    X: F64, seen: Sequence[CameraFrame], seq: int, t_ns: int, cfg: FusionSettings
) -> PoseResult:
    views = [f.view for f in seen]
    Ws = []
    for v in views:
        try:
            Ws.append(view_whitening(v, cfg.sigma_px))
        except ValueError:  # a covariance that is not one: the default σ
            Ws.append(view_whitening(View(v.camera, v.T_ref_cam, v.vertices_px), cfg.sigma_px))
    res = PoseResult(seq=seq, t_capture_ns=t_ns, status=Status.LOST)
    dof = 6 * len(views) - 6
    gate = chi2_quantile(dof, cfg.chi2_alpha)
    try:
        # The rigid fit is not the joint optimum: its χ² has 6 more degrees of freedom.
        tri = triangulate(X, views, Ws, keep_labels_chi2=chi2_quantile(dof + 6, cfg.chi2_alpha))
        joint = refine_joint(X, views, tri.T_ref_tool, Ws, tri.shifts)
    except (ValueError, np.linalg.LinAlgError) as e:
        res.quality = {"reason": "no_triangulation", "detail": str(e)[:200]}
        return res
    sigma_p, sigma_r = posterior.sigmas(joint.cov)
    res.T_cam_tool = joint.T_ref_tool
    res.covariance = joint.cov if np.isfinite(joint.cov).all() else None
    res.vertices_px = np.asarray(views[0].vertices_px)[[(i + tri.shifts[0]) % 3 for i in range(3)]]
    res.selected_by = "stereo"
    res.quality = {
        "fused_by": "stereo",
        "ray_angle_deg": [math.degrees(a) for a in tri.ray_angle_rad.tolist()],
        "triangulation_residual_px": float(np.max(tri.residuals_px)),
        "rigid_fit_rms_m": tri.rigid_rms_m,
        "reprojection_rms_px": math.sqrt(float(np.mean(joint.residuals_px**2))),
        "chi2": joint.chi2,
        "chi2_gate": gate,
        "sigma_position_m": sigma_p if math.isfinite(sigma_p) else None,
        "sigma_rotation_rad": sigma_r if math.isfinite(sigma_r) else None,
        "converged": joint.converged,
    }
    why = None
    if not joint.chi2 <= gate:
        why = "inconsistent"
    elif not (sigma_p <= cfg.max_sigma_position_m and sigma_r <= cfg.max_sigma_rotation_rad):
        why = "uncertain"
    if why is not None:
        res.quality["reason"] = why
    res.status = Status.OK if why is None else Status.DEGRADED
    return res


# ---- pairing the cameras' frames by capture time


@dataclass
class _Group:
    t_ns: int  # the first member's aligned capture time
    opened_ns: int  # when it was opened (the node's clock)
    members: dict = field(default_factory=dict)


class CaptureMatcher:
    """Groups frames of ``cameras`` whose aligned capture times are within
    ``tolerance_ns`` of the group's first frame, one frame per camera. A group is
    handed out when every camera has a frame in it, or when ``wait_ns`` has passed since
    it opened (then with the cameras that came). Each camera's frames come in order, so
    a frame newer than a group's tolerance closes that camera's chance there. Pure:
    every time is passed in (ns)."""

    def __init__(self, cameras: Sequence[str], tolerance_ns: int, wait_ns: int) -> None:
        if len(set(cameras)) != len(cameras) or not cameras:
            raise ValueError(f"CaptureMatcher: cameras must be distinct names, got {cameras}")
        self.cameras = tuple(cameras)
        self.tolerance_ns, self.wait_ns = int(tolerance_ns), int(wait_ns)
        self._open: list[_Group] = []
        #: Frames that came after their group was handed out (too late), per camera.
        self.late: dict[str, int] = dict.fromkeys(self.cameras, 0)

    def add(self, camera: str, t_ns: int, item: object, now_ns: int) -> list[tuple[int, dict]]:
        """Add one frame; the groups completed or due (``(t_ns, {camera: item})``,
        oldest first)."""
        fits = [
            g for g in self._open
            if camera not in g.members and abs(t_ns - g.t_ns) <= self.tolerance_ns
        ]  # fmt: skip
        best = min(fits, key=lambda g: abs(t_ns - g.t_ns)) if fits else None
        if best is None:
            if self._open and t_ns < min(g.t_ns for g in self._open) - self.tolerance_ns:
                # Older than anything open: its partners have been handed out already.
                self.late[camera] += 1
                return self.due(now_ns)
            best = _Group(int(t_ns), int(now_ns))
            self._open.append(best)
            self._open.sort(key=lambda g: g.t_ns)
        best.members[camera] = item
        return self.due(now_ns)

    def due(self, now_ns: int) -> list[tuple[int, dict]]:
        """The groups complete or open for longer than ``wait_ns``, oldest first; every
        group older than one handed out goes with it (its missing frames would be late)."""
        ready = [
            i for i, g in enumerate(self._open)
            if len(g.members) == len(self.cameras) or now_ns - g.opened_ns >= self.wait_ns
        ]  # fmt: skip
        if not ready:
            return []
        last = max(ready)
        out, self._open = self._open[: last + 1], self._open[last + 1 :]
        return [(g.t_ns, {c: g.members[c] for c in self.cameras if c in g.members}) for g in out]


class WallClockAlignment:
    """Each daemon run's monotonic capture times on wall time (``fuse.clock = "unix"``):
    its ``tracker.status/1`` reads ``t_ns`` (monotonic) and ``time_unix_ns`` together, so
    their difference maps the run's ``t_capture_ns`` onto its host's wall clock, which
    chrony or PTP keeps with the other hosts' (assumed). The newest status of a run is
    used: the offset drifts as the host's clock is slewed."""

    def __init__(self) -> None:
        self._offsets: dict[tuple[str, str], int] = {}

    def note_status(self, camera: str, run_id: str, t_ns: int, time_unix_ns: int) -> None:
        self._offsets[(camera, run_id)] = int(time_unix_ns) - int(t_ns)

    def to_wall(self, camera: str, run_id: str, t_capture_ns: int) -> int | None:
        """``t_capture_ns`` of that run on wall time (ns since 1970), None before its
        first status."""
        off = self._offsets.get((camera, run_id))
        return None if off is None else int(t_capture_ns) + off

"""Frame → tool pose: detection, every P3P solution, an honest choice, quality.

For each frame: the detector's three vertices (undistorted, normalised), every P3P pose
of the configured triangle for them — for each cyclic labelling when the labels are not
known from tracking — then the choice, in this order:

1. **prior**: the robot's reported TCP pose mapped into the camera,
   ``T_cam_tool_prior = inv(T_base_cam) @ T_base_tcp @ T_tcp_tool``. The candidate
   nearest to it is taken when it is within the gates and clearly nearer than the next.
   When a prior exists it alone decides: if no candidate passes, nothing is taken (the
   robot and the camera disagree, or two branches sit equally near it — not something
   for continuity to paper over);
2. **continuity**: the same test against the last accepted pose, if recent;
3. otherwise **ambiguous**: every candidate is published, none is chosen.

A prior that is not a finite rigid transform (NaN, infinity, a non-orthonormal rotation:
:func:`tracker.checks.rigid_problem`) is refused, counted, and the frame is
``ambiguous`` with reason ``bad_prior``: neither the garbage nor continuity picks.

Poses: ``T_cam_tool`` (4×4, tool → camera) and, with the extrinsics,
``T_base_tool = T_base_cam @ T_cam_tool`` (= inv(T_cam_base) @ T_cam_tool). Status:
``ok``, ``degraded`` (chosen, but near the danger cylinder, two solutions about to merge,
or a weak detection), ``ambiguous``, ``lost`` (no detection, or a detection that no
front-facing pose explains).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from tracker import p3p, singularity
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.checks import rigid_problem
from tracker.detect import Detection, DetectorConfig, TriangleDetector
from tracker.schema import Status
from tracker.transforms import angle_between, inv


@dataclass(frozen=True)
class SelectionConfig:
    """Gates of the choice. A candidate is "near" a reference pose when
    rot/rot_gate + trans/trans_gate ≤ 1; it is taken only if the next candidate is at
    least ``decisive`` times farther."""

    prior_rot_gate: float = math.radians(12.0)
    prior_trans_gate: float = 0.03
    continuity_rot_gate: float = math.radians(8.0)
    continuity_trans_gate: float = 0.02
    continuity_max_age_s: float = 0.25
    decisive: float = 3.0
    #: Drop solutions that show the mark's back (an opaque plate is never seen so); the
    #: front is DetectorConfig.front.
    front_only: bool = True
    #: Degraded below these.
    #: (0.15 for the estimated s, so that a true s within ±0.1 is not called ok: the
    #: estimate itself is least certain there.)
    min_cylinder_distance: float = 0.15
    min_score: float = 0.3
    min_gap_rotation: float = math.radians(3.0)


@dataclass
class PoseResult:
    """What one frame gave. Matrices are 4×4. quality: the singularity.PoseQuality fields
    plus residual, scores and selection for a chosen pose; counts otherwise.

    vertices_px: (3, 2) P0, P1, P2 in the distorted image (OpenCV pixels), in the labels
    of the chosen pose. all_candidates: ``T_cam_tool`` of every front-facing P3P
    solution, chosen or not.
    """

    seq: int
    t_capture_ns: int
    status: Status
    T_cam_tool: F64 | None = None
    T_base_tool: F64 | None = None
    vertices_px: F64 | None = None
    quality: dict = field(default_factory=dict)
    selected_by: str | None = None  # "prior" | "continuity"
    #: Time spent per stage (ns): detect, p3p, select.
    stage_ns: dict = field(default_factory=dict)
    all_candidates: list[F64] = field(default_factory=list)
    #: (6, 6) covariance of ``T_cam_tool`` in :mod:`tracker.posterior`'s convention:
    #: position along the camera's x, y, z (m²), then rotation about the camera's fixed
    #: x, y, z axes (rad²) — ROS PoseWithCovariance order. The error of an estimate
    #: against a truth in the same convention is ``posterior.difference(T_cam_tool,
    #: T_true)``. None when no pose was chosen.
    covariance: F64 | None = None

    @property
    def candidates(self) -> list[F64]:
        """What is published: every candidate when ambiguous, none otherwise (a chosen
        pose stands alone; ``all_candidates`` keeps them for evaluation)."""
        return self.all_candidates if self.status == Status.AMBIGUOUS else []


@dataclass
class _Candidate:
    T_cam_tool: F64
    shift: int  # cyclic relabelling of the detector's vertices that produced it


class Pipeline:
    """Stateful per camera stream (tracking and continuity). Arrays in, results out."""

    def __init__(
        self,
        camera: CameraModel,
        model_points: F64,
        detector_config: DetectorConfig | None = None,
        selection: SelectionConfig | None = None,
        T_base_cam: F64 | None = None,
        T_tcp_tool: F64 | None = None,
    ) -> None:
        self.camera = camera
        self.X = np.asarray(model_points, dtype=np.float64)
        if self.X.shape != (3, 3):
            raise ValueError(f"pipeline: model_points must be (3, 3), got {self.X.shape}")
        # The detector labels vertices against the same triangle the poses are solved for.
        det_cfg = replace(
            detector_config or DetectorConfig(), model_points=tuple(map(tuple, self.X.tolist()))
        )
        self.detector = TriangleDetector(det_cfg, camera=camera)
        self._front = tuple(float(v) for v in det_cfg.front)
        self._Xl = self.X.tolist()
        centre = self.X.mean(axis=0).tolist()
        # f·c: the front normal dotted with the mark's centre, both in the tool frame.
        self._front_dot_centre = sum(f * c for f, c in zip(self._front, centre, strict=True))
        self.sel = selection or SelectionConfig()
        for key, T in (("T_base_cam", T_base_cam), ("T_tcp_tool", T_tcp_tool)):
            if T is not None and (problem := rigid_problem(T)) is not None:
                raise ValueError(f"pipeline: {key}: {problem}")
        self.T_base_cam = None if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
        self.T_cam_base = None if T_base_cam is None else inv(self.T_base_cam)
        self.T_tcp_tool = None if T_tcp_tool is None else np.asarray(T_tcp_tool, dtype=np.float64)
        self._last_T_cam_tool: F64 | None = None
        self._last_t_ns: int | None = None
        #: Priors refused (not finite, not rigid): each such frame is ``ambiguous``,
        #: reason ``bad_prior``, whatever continuity would say.
        self.bad_priors = 0
        #: Why the last refused prior was refused.
        self.last_bad_prior: str | None = None

    def reset(self) -> None:
        self.detector.reset()
        self._last_T_cam_tool = self._last_t_ns = None

    # ------------------------------------------------------------------ public

    def prior_from_robot(self, T_base_tcp: F64 | None) -> F64 | None:
        """T_cam_tool (4×4) predicted by the robot's TCP report ``T_base_tcp`` (4×4, m),
        when the rig is calibrated; None without one, or when ``T_base_tcp`` is not a
        finite rigid transform (:func:`tracker.checks.rigid_problem`)."""
        if T_base_tcp is None or rigid_problem(T_base_tcp) is not None:
            return None
        return self._mapped_prior(T_base_tcp)

    def _mapped_prior(self, T_base_tcp: F64) -> F64 | None:
        """:meth:`prior_from_robot` for a ``T_base_tcp`` already checked."""
        if self.T_cam_base is None or self.T_tcp_tool is None:
            return None
        return self.T_cam_base @ np.asarray(T_base_tcp, dtype=np.float64) @ self.T_tcp_tool

    def process(
        self, image: NDArray, t_ns: int, seq: int, T_base_tcp: F64 | None = None
    ) -> PoseResult:
        """One frame (H, W[, 3]) uint8 captured at t_ns (monotonic ns); ``T_base_tcp``
        (4×4, m) the robot's TCP at capture, the prior, if any. A prior that is not a
        finite rigid transform is never used: counted in ``bad_priors``, and the frame
        is ``ambiguous`` with reason ``bad_prior`` (or ``lost`` for the detector's)."""
        t0 = time.perf_counter_ns()
        prior_problem = None if T_base_tcp is None else rigid_problem(T_base_tcp)
        if prior_problem is not None:
            self.bad_priors += 1
            self.last_bad_prior = prior_problem
        det = self.detector.detect(image, t_ns)
        t1 = time.perf_counter_ns()
        res = PoseResult(seq=seq, t_capture_ns=int(t_ns), status=Status.LOST)
        if det is None:
            res.quality = {"reason": str(self.detector.last_reason)}
            res.stage_ns = {"detect": t1 - t0}
            return res
        cands = self._candidates(det)
        t2 = time.perf_counter_ns()
        res.vertices_px = det.vertices
        res.all_candidates = [c.T_cam_tool for c in cands]
        if not cands:  # a detection no pose explains (degenerate, or only back views)
            res.quality = {"detector_score": det.score, "n_candidates": 0, "reason": "no_pose"}
            res.stage_ns = {"detect": t1 - t0, "p3p": t2 - t1}
            return res
        prior = None
        if T_base_tcp is not None and prior_problem is None:
            prior = self._mapped_prior(T_base_tcp)
        T_cam_ref = prior if prior is not None else self._last_T_cam_tool
        if prior_problem is not None:
            # The prior's source is broken: continuity would hide that it is.
            chosen, how = None, "bad_prior"
        else:
            chosen, how = self._select(cands, prior, t_ns)
        if chosen is None:
            res.status = Status.AMBIGUOUS
            res.quality = {
                "n_candidates": len(cands),
                "detector_score": det.score,
                "reason": how,
            }
        else:
            if chosen.shift:
                self.detector.relabel(chosen.shift)
                res.vertices_px = det.vertices[[(i + chosen.shift) % 3 for i in range(3)]]
            T_cam_tool = chosen.T_cam_tool
            self._last_T_cam_tool, self._last_t_ns = T_cam_tool, int(t_ns)
            res.T_cam_tool = T_cam_tool
            res.selected_by = how
            if self.T_base_cam is not None:
                res.T_base_tool = self.T_base_cam @ T_cam_tool
            others = [
                (c.T_cam_tool[:3, :3], c.T_cam_tool[:3, 3])
                for c in cands
                if c is not chosen and c.shift == chosen.shift
            ]
            q = singularity.analyze(self.X, T_cam_tool[:3, :3], T_cam_tool[:3, 3], others)
            # Near the cylinder the estimate itself is least certain, and so is the
            # distance computed from it: ask the reference pose (prior or last) too.
            s_ref = singularity.cylinder_distance_of(self.X, T_cam_ref)
            res.quality = {
                **q.as_dict(),
                "cylinder_distance_reference": s_ref,
                # The pose reprojects the vertices exactly, so the edge points' distance to
                # the reprojected triangle is their distance to the fitted lines.
                "reprojection_rms_px": float(np.sqrt(np.mean(det.residuals**2))),
                "detector_score": det.score,
                "selected_by": how,
            }
            why = self._degraded_by(q, s_ref, det)
            if why is not None:
                res.quality["reason"] = why
            res.quality["saturated"] = det.saturated
            res.status = Status.OK if why is None else Status.DEGRADED
        res.stage_ns = {"detect": t1 - t0, "p3p": t2 - t1, "select": time.perf_counter_ns() - t2}
        return res

    # ------------------------------------------------------------------ internals

    def _degraded_by(self, q: singularity.PoseQuality, s_ref: float, det: Detection) -> str | None:
        """Why a chosen pose is only ``degraded`` (the first cause), or None if it is ok."""
        sel = self.sel
        if min(abs(q.cylinder_distance), abs(s_ref)) < sel.min_cylinder_distance:
            return "near_singular"  # near the danger cylinder (seed 002)
        if q.gap_rotation < sel.min_gap_rotation:
            return "close_solutions"  # another P3P solution nearly the same
        if det.score < sel.min_score:
            return "weak_detection"
        if det.saturated:
            return "saturated"
        return None

    def _candidates(self, det: Detection) -> list[_Candidate]:
        m = det.normalized  # the detector has the camera model, so this is always set
        # Tracked labels are known; an acquisition's are only the detector's best guess.
        shifts = (0,) if det.tracked else (0, 1, 2)
        out = []
        ml = m.tolist()
        f0, f1, f2 = self._front
        for s in shifts:
            ms = [ml[(i + s) % 3] for i in range(3)]
            for R, t in p3p.solve_floats(self._Xl, ms):
                # The printed face must look at the camera (at the origin): with the
                # normal n = R f and the centre q = R c + t, n·q = f·c + n·t < 0.
                n = [r[0] * f0 + r[1] * f1 + r[2] * f2 for r in R]
                if (
                    self.sel.front_only
                    and self._front_dot_centre + sum(a * b for a, b in zip(n, t, strict=True)) >= 0
                ):
                    continue
                T = np.array([[*R[0], t[0]], [*R[1], t[1]], [*R[2], t[2]], [0.0, 0.0, 0.0, 1.0]])
                out.append(_Candidate(T, s))
        return out

    def _select(
        self, cands: list[_Candidate], prior: F64 | None, t_ns: int
    ) -> tuple[_Candidate | None, str]:
        """The chosen candidate and how ("prior", "continuity"), or None and why not."""
        sel = self.sel
        if prior is not None:
            c, why = self._nearest(cands, prior, sel.prior_rot_gate, sel.prior_trans_gate)
            return c, "prior" if c is not None else f"prior_{why}"
        last = self._last_T_cam_tool
        if last is None or (t_ns - self._last_t_ns) / 1e9 > sel.continuity_max_age_s:
            return None, "no_prior"
        c, why = self._nearest(cands, last, sel.continuity_rot_gate, sel.continuity_trans_gate)
        return c, "continuity" if c is not None else f"continuity_{why}"

    def _nearest(
        self, cands: list[_Candidate], T_cam_ref: F64, rot_gate: float, trans_gate: float
    ) -> tuple[_Candidate | None, str]:
        """The candidate nearest the reference pose ``T_cam_ref`` (4×4, tool → camera)
        if it is within the gates (rad, m) and decisively nearer than the next; else None
        and why: "far" (none within the gates) or "undecided" (two about as near)."""
        d = []
        R_ref, t_ref = T_cam_ref[:3, :3].tolist(), T_cam_ref[:3, 3].tolist()
        for c in cands:
            rot = angle_between(R_ref, c.T_cam_tool[:3, :3].tolist())
            trans = math.dist(t_ref, c.T_cam_tool[:3, 3].tolist())
            d.append(rot / rot_gate + trans / trans_gate)
        order = np.argsort(d)
        best = d[order[0]]
        if best > 1.0:
            return None, "far"
        if len(d) > 1 and d[order[1]] < self.sel.decisive * best:
            return None, "undecided"  # two about as near: not decidable from this reference
        return cands[order[0]], ""

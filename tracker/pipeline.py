"""Frame → tool pose: detection, every P3P solution, an honest choice, the MAP pose and
its covariance, quality.

For each frame: the detector's three vertices (undistorted, normalised) and their
covariance, every P3P pose of the configured triangle for them — for each cyclic
labelling when the labels are not known from tracking — then the choice against a
**reference** pose with its covariance:

1. **prior**: the robot's reported TCP pose mapped into the camera,
   ``T_cam_tool_prior = inv(T_base_cam) @ T_base_tcp @ T_tcp_tool``, of σ
   ``SelectionConfig.prior_sigma_m`` / ``prior_sigma_rad``. When a prior exists it
   alone decides: if no candidate is chosen, nothing is (the robot and the camera
   disagree, or two branches are equally likely — not for continuity to paper over);
2. **continuity**: a constant-velocity prediction from the last two accepted poses
   (:meth:`Pipeline._prediction`), if recent;
3. otherwise **ambiguous**: every candidate is published, none is chosen.

Each candidate's evidence p(image | candidate, reference) is linearised at it
(:func:`tracker.posterior.score_branches`); the likeliest is taken when the reference
agrees with it (χ² within ``max_chi2``) and it beats the next by ``min_branch_ratio``.
With a prior that does not decide, the two likeliest are refined with the prior: two
that end in one pose are one answer. With a prior the published pose is the MAP of the
vertices and the prior (:mod:`tracker.posterior`), else the P3P pose; either way with
its 6×6 covariance (``PoseResult.covariance``).

A prior that is not a finite rigid transform (NaN, infinity, a non-orthonormal rotation:
:func:`tracker.checks.rigid_problem`) is refused, counted, and the frame is
``ambiguous`` with reason ``bad_prior``: neither the garbage nor continuity picks.

Poses: ``T_cam_tool`` (4×4, tool → camera) and, with the extrinsics,
``T_base_tool = T_base_cam @ T_cam_tool`` (= inv(T_cam_base) @ T_cam_tool). Status:
``ok``, ``degraded`` (chosen, but its covariance too wide, a weak detection, or —
without a prior to hold what vision cannot see — near the danger cylinder or two
solutions about to merge), ``ambiguous``, ``lost`` (no detection, or a detection that
no front-facing pose explains).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from tracker import jit, p3p, posterior, singularity
from tracker._types import F64
from tracker.camera import CameraModel
from tracker.checks import LAST_ROW_TOL, MAX_TRANSLATION_M, ROTATION_TOL, rigid_problem
from tracker.detect import Detection, DetectorConfig, TriangleDetector
from tracker.schema import Status
from tracker.transforms import inv

#: χ²(6) at 1 − 1e-6 and 1 − 1e-4: a reference this far from the best branch disagrees
#: with the image.
CHI2_6_1E6, CHI2_6_1E4 = 38.26, 27.86


@dataclass(frozen=True)
class SelectionConfig:
    """How a pose is chosen among the P3P branches and how sure it must be.

    The robot's prior has σ ``prior_sigma_m`` (m, each position axis) and
    ``prior_sigma_rad`` (rad, each rotation axis) in the camera frame; the defaults are an
    uncalibrated arm's absolute accuracy (a few mm: its 0.03 mm repeatability is not what
    the prior compares), the extrinsics' (≈0.5 mm / 0.1° from ``tracker calibrate
    extrinsics``) and the time alignment of report and frame at speed. A branch is taken
    when its evidence beats every other branch's by ``min_branch_ratio`` and the reference
    is within χ² ``max_chi2`` of it — ``max_chi2_vision`` where the pose will rest on
    vision alone (continuity, or a prior that only judges): near the danger cylinder the
    right branch can vanish (merged with its partner, gone complex) and leave one degrees
    off that a looser gate lets through, where a fused pose would absorb it. Without a
    prior the reference is a constant-velocity
    prediction from the last two poses, with the tool's acceleration of σ
    ``motion_sigma_accel`` (m/s²) and ``motion_sigma_angular_accel`` (rad/s²), or, from
    a single last pose, speeds of σ ``motion_sigma_speed`` (m/s) and
    ``motion_sigma_angular_speed`` (rad/s). ``fuse_prior``: the prior is also a
    measurement of the pose (the MAP), not only the judge of the branch.
    """

    prior_sigma_m: float = 0.002
    prior_sigma_rad: float = math.radians(0.6)
    fuse_prior: bool = True
    min_branch_ratio: float = 1000.0
    max_chi2: float = CHI2_6_1E6
    max_chi2_vision: float = CHI2_6_1E4
    continuity_max_age_s: float = 0.25
    motion_sigma_accel: float = 5.0
    motion_sigma_angular_accel: float = 20.0
    motion_sigma_speed: float = 0.5
    motion_sigma_angular_speed: float = 2.0
    #: Drop solutions that show the mark's back (an opaque plate is never seen so); the
    #: front is DetectorConfig.front.
    front_only: bool = True
    #: ``degraded`` ("uncertain") when the pose's covariance has a σ above these.
    max_sigma_position_m: float = 0.005
    max_sigma_rotation_rad: float = math.radians(1.0)
    #: Without a prior, degraded below these.
    #: (0.15 for the estimated s, so that a true s within ±0.1 is not called ok: the
    #: estimate itself is least certain there.)
    min_cylinder_distance: float = 0.15
    min_score: float = 0.3
    min_gap_rotation: float = math.radians(3.0)

    def __post_init__(self) -> None:
        for name in (
            "prior_sigma_m", "prior_sigma_rad", "min_branch_ratio", "max_chi2", "max_chi2_vision",
            "continuity_max_age_s", "motion_sigma_accel", "motion_sigma_angular_accel",
            "motion_sigma_speed", "motion_sigma_angular_speed", "max_sigma_position_m",
            "max_sigma_rotation_rad",
        ):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"SelectionConfig.{name}: {v!r}, expected a finite number > 0")
        if self.min_branch_ratio < 1.0:
            raise ValueError(f"SelectionConfig.min_branch_ratio: {self.min_branch_ratio} < 1")

    @property
    def prior(self) -> posterior.PriorModel:
        return posterior.PriorModel(self.prior_sigma_m, self.prior_sigma_rad)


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
    #: Time spent per stage (ns): detect, p3p, choose (the branch), map (the MAP pose
    #: and its covariance, when a pose was chosen), quality (the singularity record).
    stage_ns: dict = field(default_factory=dict)
    all_candidates: list[F64] = field(default_factory=list)
    #: (6, 6) covariance of ``T_cam_tool`` in :mod:`tracker.posterior`'s convention:
    #: position along the camera's x, y, z (m²), then rotation about the camera's fixed
    #: x, y, z axes (rad²) — ROS PoseWithCovariance order. The error of an estimate
    #: against a truth in the same convention is ``posterior.difference(T_cam_tool,
    #: T_true)``. None when no pose was chosen.
    covariance: F64 | None = None
    #: Which of ``all_candidates`` the chosen pose was refined from (None if none was).
    chosen_index: int | None = None
    #: (3, 2, 2) the covariance of ``vertices_px`` in undistorted pixels (px²,
    #: ``Detection.vertex_cov``), in the same labels: what a fusion of several cameras
    #: weighs the vertices by (:mod:`tracker.fusion`). None without a detection.
    vertex_cov_px: F64 | None = None

    @property
    def candidates(self) -> list[F64]:
        """What is published: every candidate when ambiguous, none otherwise (a chosen
        pose stands alone; ``all_candidates`` keeps them for evaluation)."""
        return self.all_candidates if self.status == Status.AMBIGUOUS else []


@dataclass(eq=False)  # compared by identity: which candidate, not what it holds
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
        # A copy: the kernels take writable arrays only (a read-only one is another type).
        self.X = np.array(model_points, dtype=np.float64)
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
        self._front_arr = np.array(self._front)
        self.sel = selection or SelectionConfig()
        for key, T in (("T_base_cam", T_base_cam), ("T_tcp_tool", T_tcp_tool)):
            if T is not None and (problem := rigid_problem(T)) is not None:
                raise ValueError(f"pipeline: {key}: {problem}")
        self.T_base_cam = None if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
        self.T_cam_base = None if T_base_cam is None else inv(self.T_base_cam)
        self.T_tcp_tool = None if T_tcp_tool is None else np.asarray(T_tcp_tool, dtype=np.float64)
        #: (3, 4, 4) T_cam_base, T_tcp_tool, T_base_cam: the kernels' rig (None without one).
        self._rig = None
        if self.T_cam_base is not None and self.T_tcp_tool is not None:
            self._rig = np.stack([self.T_cam_base, self.T_tcp_tool, self.T_base_cam])
        # Undistorted pixels (the detector's vertex covariances are in them) through a
        # pinhole of the same K: the lens is already taken out of the vertices.
        self._pinhole = CameraModel(
            K=camera.K, D=np.zeros(5), width=camera.width, height=camera.height, name=camera.name
        )
        self._prior_model = self.sel.prior
        self._prior_cov = self._prior_model.cov
        self._prior_info = np.linalg.inv(self._prior_cov)
        #: The last two accepted poses, oldest first: (t_ns, T_cam_tool, covariance).
        self._history: list[tuple[int, F64, F64]] = []
        #: Priors refused (not finite, not rigid): each such frame is ``ambiguous``,
        #: reason ``bad_prior``, whatever continuity would say.
        self.bad_priors = 0
        #: Why the last refused prior was refused.
        self.last_bad_prior: str | None = None
        #: Frames by what the common-frame kernel said (:mod:`tracker.pose_jit`'s codes:
        #: [0] done in it, the others taken by the general path, by why).
        self.common_frames = [0] * 5
        #: False: every frame on the general path (the equivalence tests' other side).
        self.common_kernel = True

    def reset(self) -> None:
        self.detector.reset()
        self._history = []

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
        if self._rig is None:
            return None
        if jit.enabled():  # as the common-frame kernel maps it, to the bit
            out = np.empty((4, 4))
            _pose_kernels().map_prior(self._rig, jit.array_arg(T_base_tcp), out)
            return out
        return self.T_cam_base @ np.asarray(T_base_tcp, dtype=np.float64) @ self.T_tcp_tool

    def _in_base(self, T_cam_tool: F64) -> F64:
        """T_base_tool (4, 4) of a T_cam_tool, when the extrinsics are known."""
        if jit.enabled():
            out = np.empty((4, 4))
            _pose_kernels().compose_into(self.T_base_cam, T_cam_tool, out)
            return out
        return self.T_base_cam @ T_cam_tool

    def process(
        self, image: NDArray, t_ns: int, seq: int, T_base_tcp: F64 | None = None
    ) -> PoseResult:
        """One frame (H, W[, 3]) uint8 captured at t_ns (monotonic ns); ``T_base_tcp``
        (4×4, m) the robot's TCP at capture, the prior, if any. A prior that is not a
        finite rigid transform is never used: counted in ``bad_priors``, and the frame
        is ``ambiguous`` with reason ``bad_prior`` (or ``lost`` for the detector's)."""
        t0 = time.perf_counter_ns()
        prior_problem = None if T_base_tcp is None else self._prior_problem(T_base_tcp)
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
        res.vertices_px = det.vertices
        res.vertex_cov_px = det.vertex_cov
        prior = None
        if T_base_tcp is not None and prior_problem is None and self._rig is not None:
            prior = self._common_frame(det, T_base_tcp, res, int(t_ns))
            if prior is None:
                res.stage_ns = {"detect": t1 - t0, "pose": time.perf_counter_ns() - t1}
                return res
        cands = self._candidates(det)
        t2 = time.perf_counter_ns()
        res.all_candidates = [c.T_cam_tool for c in cands]
        if not cands:  # a detection no pose explains (degenerate, or only back views)
            res.quality = {"detector_score": det.score, "n_candidates": 0, "reason": "no_pose"}
            res.stage_ns = {"detect": t1 - t0, "p3p": t2 - t1}
            return res
        if prior_problem is not None:
            # The prior's source is broken: continuity would hide that it is.
            choice = _Choice(None, "bad_prior")
        else:
            choice = self._choose(cands, det, prior, t_ns)
        t3 = t4 = time.perf_counter_ns()
        chosen = choice.candidate
        if chosen is None:
            res.status = Status.AMBIGUOUS
            res.quality = {
                "n_candidates": len(cands),
                "detector_score": det.score,
                "reason": choice.how,
            }
            if choice.ratio is not None:
                res.quality["branch_ratio"] = choice.ratio
        else:
            order = [(i + chosen.shift) % 3 for i in range(3)]
            if chosen.shift:
                self.detector.relabel(chosen.shift)
                res.vertices_px = det.vertices[order]
                if det.vertex_cov is not None:
                    res.vertex_cov_px = det.vertex_cov[order]
            fused = prior is not None and self.sel.fuse_prior
            T_cam_tool, cov = self._estimate(
                chosen, choice.score, det, prior, fused, choice.fit, choice.whitening
            )
            t4 = time.perf_counter_ns()
            res.chosen_index = cands.index(chosen)
            res.selected_by = choice.how
            if self.T_base_cam is not None:
                res.T_base_tool = self._in_base(T_cam_tool)
            others = [c.T_cam_tool for c in cands if c is not chosen and c.shift == chosen.shift]
            q = singularity.analyze_pose(self.X, T_cam_tool, np.array(others) if others else None)
            # Near the cylinder the estimate itself is least certain, and so is the
            # distance computed from it: ask the reference pose (prior or prediction) too.
            s_ref = singularity.cylinder_distance_of(self.X, choice.reference)
            if not fused and self._near_cylinder(q.cylinder_distance, s_ref):
                cov = _unreliable_vision_cov(cov, T_cam_tool, choice)
            self._remember(int(t_ns), T_cam_tool, cov)
            res.T_cam_tool, res.covariance = T_cam_tool, cov
            sigma_p, sigma_r = posterior.sigmas(cov)
            res.quality = {
                **q.as_dict(),
                "cylinder_distance_reference": s_ref,
                # The P3P pose reprojects the vertices exactly, so the edge points'
                # distance to the reprojected triangle is their distance to the lines.
                "reprojection_rms_px": _rms(det.residuals.tolist()),
                "detector_score": det.score,
                "selected_by": choice.how,
                "sigma_position_m": _finite_or_none(sigma_p),
                "sigma_rotation_rad": _finite_or_none(sigma_r),
                "branch_ratio": choice.ratio,
                # the MAP's own after a second look (its 2 × cost), else the linearised
                "chi2_reference": 2.0 * choice.fit.cost if choice.fit else choice.score.chi2,
            }
            if choice.merged:
                res.quality["branches_merged"] = True
            why = self._degraded_by(q, s_ref, det, sigma_p, sigma_r, fused)
            if why is not None:
                res.quality["reason"] = why
            res.quality["saturated"] = det.saturated
            res.status = Status.OK if why is None else Status.DEGRADED
        res.stage_ns = {
            "detect": t1 - t0, "p3p": t2 - t1, "choose": t3 - t2, "map": t4 - t3,
            "quality": time.perf_counter_ns() - t4,
        }  # fmt: skip
        return res

    # ------------------------------------------------------------------ internals

    def _prior_problem(self, T_base_tcp: F64) -> str | None:
        """:func:`~tracker.checks.rigid_problem` of the prior, a kernel's yes first for a
        float array (the per-frame case: a third of the Python check's cost)."""
        if (
            type(T_base_tcp) is np.ndarray
            and T_base_tcp.shape == (4, 4)
            and T_base_tcp.dtype == np.float64
            and jit.enabled()
            and _pose_kernels().rigid_ok(
                jit.array_arg(T_base_tcp), LAST_ROW_TOL, ROTATION_TOL, MAX_TRANSLATION_M
            )
        ):
            return None
        return rigid_problem(T_base_tcp)

    def _common_frame(
        self, det: Detection, T_base_tcp: F64, res: PoseResult, t_ns: int
    ) -> F64 | None:
        """The common frame (tracked, the prior fused, the branch decided by the
        linearised evidence, the MAP one linear step away) in one kernel
        (:mod:`tracker.pose_jit`), from the robot's report ``T_base_tcp`` (checked):
        ``res`` filled as the general path fills it, and None; for any other frame the
        prior T_cam_tool (4, 4) the kernel mapped (``res`` untouched), which the general
        path then takes (the prior mapped alone when the kernel may not take the frame).
        ``common_frames`` counts the kernel's answers."""
        if not (
            det.tracked
            and self.sel.fuse_prior
            and det.vertex_cov is not None
            and self.common_kernel
            and jit.enabled()
        ):
            return self._mapped_prior(T_base_tcp)
        pk = _pose_kernels()
        cands, T, cov = np.empty((4, 4, 4)), np.empty((4, 4)), np.empty((6, 6))
        q, scal, frames = np.empty(8), np.empty(pk.N_SCALARS), np.empty((2, 4, 4))
        arg = jit.array_arg
        code = pk.tracked_prior_kernel(
            self.X, arg(det.normalized), arg(det.vertex_cov), arg(det.residuals),
            self._pinhole.K, self._pinhole.D, self._front_arr, self._front_dot_centre,
            self.sel.front_only, self._rig, arg(T_base_tcp), self._prior_info,
            self.sel.max_chi2, self.sel.min_branch_ratio, LINEAR_STEP_M**2,
            LINEAR_STEP_RAD**2, cands, T, cov, q, scal, frames,
        )  # fmt: skip
        self.common_frames[code] += 1
        if code != pk.DONE:
            return frames[0]
        n, k0, ratio, chi2, s_ref, sigma_p, sigma_r, rms = scal.tolist()
        res.all_candidates = [cands[k] for k in range(int(n))]
        res.chosen_index = int(k0)
        res.selected_by = "prior"
        res.T_base_tool = frames[1]
        self._remember(t_ns, T, cov)
        res.T_cam_tool, res.covariance = T, cov
        res.quality = {
            **singularity.quality_dict(q),
            "cylinder_distance_reference": s_ref,
            "reprojection_rms_px": rms,
            "detector_score": det.score,
            "selected_by": "prior",
            "sigma_position_m": _finite_or_none(sigma_p),
            "sigma_rotation_rad": _finite_or_none(sigma_r),
            "branch_ratio": None if n == 1 else ratio,
            "chi2_reference": chi2,
        }
        why = self._uncertain_by(det, sigma_p, sigma_r)  # fused: only the covariance judges
        if why is not None:
            res.quality["reason"] = why
        res.quality["saturated"] = det.saturated
        res.status = Status.OK if why is None else Status.DEGRADED
        return None

    def _degraded_by(
        self,
        q: singularity.PoseQuality,
        s_ref: float,
        det: Detection,
        sigma_p: float,
        sigma_r: float,
        fused: bool,
    ) -> str | None:
        """Why a chosen pose is only ``degraded`` (the first cause), or None if it is ok.
        A pose fused with the prior is judged by its covariance alone: near the cylinder,
        or between two merging branches, the prior holds what vision cannot."""
        sel = self.sel
        if not fused:
            if self._near_cylinder(q.cylinder_distance, s_ref):
                return "near_singular"  # near the danger cylinder (seed 002)
            if q.gap_rotation < sel.min_gap_rotation:
                return "close_solutions"  # another P3P solution nearly the same
        return self._uncertain_by(det, sigma_p, sigma_r)

    def _uncertain_by(self, det: Detection, sigma_p: float, sigma_r: float) -> str | None:
        """What :meth:`_degraded_by` asks of every pose, fused or not."""
        sel = self.sel
        if sigma_p > sel.max_sigma_position_m or sigma_r > sel.max_sigma_rotation_rad:
            return "uncertain"
        if det.score < sel.min_score:
            return "weak_detection"
        if det.saturated:
            return "saturated"
        return None

    def _near_cylinder(self, s_est: float, s_ref: float) -> bool:
        """The estimate or the reference near the danger cylinder, or the two on either
        side of it: there a branch of the true configuration has vanished from the
        measured one (two merge and turn complex), and the P3P pose left is off by more
        than vision's linearised covariance says (measured: NEES up to 360 on a pass
        across the cylinder with s_est 0.66, s_ref −0.28)."""
        lim = self.sel.min_cylinder_distance
        return min(abs(s_est), abs(s_ref)) < lim or s_est * s_ref < 0.0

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

    def _choose(
        self, cands: list[_Candidate], det: Detection, prior: F64 | None, t_ns: int
    ) -> _Choice:
        """The branch the reference (the prior, else the motion model's prediction)
        makes decisively the most likely, or none and why: "no_prior" (no reference),
        "<kind>_far" (the reference disagrees with every branch: χ² beyond max_chi2, or
        max_chi2_vision where the pose will rest on vision alone),
        "<kind>_undecided" (two branches about as likely)."""
        sel = self.sel
        if prior is not None:
            kind, ref_T, ref_cov = "prior", prior, self._prior_cov
        else:
            predicted = self._prediction(t_ns)
            if predicted is None:
                return _Choice(None, "no_prior")
            kind, (ref_T, ref_cov) = "continuity", predicted
        W = {}
        for c in cands:
            if c.shift not in W:
                W[c.shift] = posterior.vertex_whitening(
                    det.vertex_cov[[(i + c.shift) % 3 for i in range(3)]]
                )
        Ts = [c.T_cam_tool for c in cands]
        # (P3P's poses put every point in front of the camera: no ValueError here.)
        infos = posterior.vision_informations(
            self.X, [W[c.shift] for c in cands], self._pinhole, Ts
        )
        info = self._prior_info if kind == "prior" else None
        scores = posterior.score_branches(Ts, infos, ref_T, ref_cov, info)
        order = sorted(range(len(cands)), key=lambda k: -scores[k].log_evidence)
        best = scores[order[0]]
        ratio = None
        if len(order) > 1:
            log_ratio = best.log_evidence - scores[order[1]].log_evidence
            # (−inf − −inf: neither is a likelihood; undecided, not NaN in the message)
            ratio = math.exp(min(log_ratio, _MAX_LOG_RATIO)) if log_ratio == log_ratio else 1.0
        fused = kind == "prior" and sel.fuse_prior
        gate = sel.max_chi2 if fused else sel.max_chi2_vision
        if best.chi2 <= gate and (ratio is None or ratio >= sel.min_branch_ratio):
            c = cands[order[0]]
            return _Choice(c, kind, ratio, best, ref_T, whitening=W[c.shift], reference_cov=ref_cov)
        if fused:
            return self._choose_by_map(cands, det, prior, order, scores, ratio, W)
        if not best.chi2 <= gate:
            return _Choice(None, f"{kind}_far", ratio)
        return _Choice(None, f"{kind}_undecided", ratio)

    def _choose_by_map(
        self,
        cands: list[_Candidate],
        det: Detection,
        prior: F64,
        order: list[int],
        scores: list[posterior.BranchScore],
        ratio: float | None,
        W: dict[int, F64],
    ) -> _Choice:
        """The linearised evidence did not decide: refine with the prior from the two
        likeliest branches (and any other within ``min_branch_ratio`` of the first), and
        from the prior's own pose (near fronto-parallel both
        branches can sit degrees off, the truth between or beyond them on the valley
        the prior's pose is in), and compare the modes found by their evidence. Modes
        within a tenth of σ of each other are one (two branches that end in one mode
        have merged under the prior); the likeliest is taken when it is decisively
        likelier than every other mode, or nothing is."""
        sel = self.sel
        k0 = order[0]
        from_prior = self._refine((prior,), cands[k0].shift, det, prior, W[cands[k0].shift])
        if (
            from_prior is not None
            and from_prior.converged
            and not 2.0 * from_prior.cost <= sel.max_chi2
        ):
            # The mode the prior itself sits in disagrees with the image: robot and camera
            # disagree (an extrinsic off, a wrong T_tcp_tool). Refining from the branches
            # too would only cost, every frame for as long as that lasts.
            return _Choice(None, "prior_far", ratio)
        # The two likeliest, and any other the linearised evidence could not rule out.
        band = scores[k0].log_evidence - math.log(sel.min_branch_ratio)
        tried = [k for j, k in enumerate(order) if j < 2 or scores[k].log_evidence >= band]
        runs = [(k, self._map(cands[k], det, prior, W[cands[k].shift], scores[k])) for k in tried]
        runs.append((None, from_prior))
        # A run stopped half-way along a valley is not a mode.
        fits = [(k, f) for k, f in runs if f is not None and f.converged]
        if not fits:
            return _Choice(None, "prior_far", ratio)
        evidence = [-f.cost + 0.5 * np.linalg.slogdet(f.cov)[1] for _, f in fits]
        i = int(np.argmax(evidence))
        k_best, best = fits[i]

        def same(f: posterior.MapResult) -> bool:
            return _mahalanobis2(f.T_cam_tool, best.T_cam_tool, best.cov) < _MERGED

        rivals = [e for (_, f), e in zip(fits, evidence, strict=True) if not same(f)]
        ratio = None if not rivals else math.exp(min(evidence[i] - max(rivals), _MAX_LOG_RATIO))
        merged = sum(1 for k, f in fits if k is not None and same(f)) >= 2
        if not 2.0 * best.cost <= sel.max_chi2:
            return _Choice(None, "prior_far", ratio)
        if ratio is not None and ratio < sel.min_branch_ratio:
            return _Choice(None, "prior_undecided", ratio)
        if k_best is None:  # the prior's start found it: the branch of its basin
            same_labels = [k for k in range(len(cands)) if cands[k].shift == cands[k0].shift]
            k_best = min(
                same_labels,
                key=lambda k: _mahalanobis2(cands[k].T_cam_tool, best.T_cam_tool, best.cov),
            )
        return _Choice(
            cands[k_best], "prior", ratio, scores[k_best], prior, best, merged,
            W[cands[k_best].shift],
        )  # fmt: skip

    def _map(
        self,
        c: _Candidate,
        det: Detection,
        prior: F64,
        W: F64,
        score: posterior.BranchScore,
    ) -> posterior.MapResult | None:
        """The MAP pose from branch ``c`` with the prior, started one Gauss–Newton step
        on (``score.step``, already computed to score it); W the vertex whitening of
        its labels. None if it would go behind the camera.

        A step within :data:`LINEAR_STEP_M` and :data:`LINEAR_STEP_RAD` is the MAP
        already: at the branch the image residual is zero and both residuals are linear
        in the step to second order, so what a second iteration would add is below
        1 % of the posterior's σ (typically 0.2 %: tests/tracker/test_posterior.py
        measures it); its covariance is taken there, as :func:`refine` would. Larger steps (near
        fronto-parallel, where the prior pulls along a valley) are iterated to
        convergence."""
        step = score.step
        T1 = posterior.perturb(c.T_cam_tool, step)
        if (
            step[0] ** 2 + step[1] ** 2 + step[2] ** 2 <= LINEAR_STEP_M**2
            and step[3] ** 2 + step[4] ** 2 + step[5] ** 2 <= LINEAR_STEP_RAD**2
        ):
            cov = posterior.posterior_covariance(
                self.X, W, self._pinhole, T1, prior, self._prior_info
            )
            return posterior.MapResult(
                T_cam_tool=T1, cov=cov, cost=0.5 * score.chi2, chi2_image=math.nan,
                chi2_prior=math.nan, iterations=0, converged=True,
            )  # fmt: skip
        return self._refine((T1, c.T_cam_tool), c.shift, det, prior, W)

    def _refine(
        self, starts: tuple[F64, ...], shift: int, det: Detection, prior: F64, W: F64
    ) -> posterior.MapResult | None:
        """The MAP with the prior from the first of ``starts`` that puts every point in
        front of the camera, for the vertices in the labels ``shift`` (whitening W)."""
        order = [(i + shift) % 3 for i in range(3)]
        K = self.camera.K
        m_px = det.normalized[order] @ K[:2, :2].T + K[:2, 2]
        # Checked where they came in: the detector's own arrays, the prior at the boundary.
        for T0 in starts:
            try:
                return posterior.refine_whitened(
                    self.X, m_px, W, self._pinhole, T0, prior, self._prior_model,
                    max_iter=_MAX_ITER,
                )  # fmt: skip
            except ValueError:
                continue  # that start puts a point behind the camera: the next
        return None

    def _prediction(self, t_ns: int) -> tuple[F64, F64] | None:
        """The pose at ``t_ns`` (T_cam_tool 4×4, covariance 6×6) from the last accepted
        poses moving at constant velocity (position of the tool origin and rotation about
        the camera axes, each its own), or None when there is no recent pose."""
        sel, h = self.sel, self._history
        if not h:
            return None
        t1, T1, C1 = h[-1]
        dt = (t_ns - t1) / 1e9
        if not 0.0 <= dt <= sel.continuity_max_age_s or not np.all(np.isfinite(C1)):
            return None
        Q = np.zeros((6, 6))
        if len(h) == 2 and 0.0 < (t1 - h[0][0]) / 1e9 <= sel.continuity_max_age_s:
            t0, T0, C0 = h[0]
            k = dt / ((t1 - t0) / 1e9)
            if np.all(np.isfinite(C0)):
                T_pred = posterior.perturb(T1, k * posterior.difference(T1, T0))
                # T1 + k (T1 − T0): the error is (1 + k) e1 − k e0.
                cov = (1.0 + k) ** 2 * C1 + k * k * C0
            else:
                T_pred, cov = T1, None
            a, alpha = (
                0.5 * sel.motion_sigma_accel * dt * dt,
                0.5 * sel.motion_sigma_angular_accel * dt * dt,
            )
        else:
            T_pred, cov = T1, None
        if cov is None:  # from one pose: it may be moving at any speed
            cov = C1.copy()
            a, alpha = sel.motion_sigma_speed * dt, sel.motion_sigma_angular_speed * dt
        Q[:3, :3] = np.eye(3) * a * a
        Q[3:, 3:] = np.eye(3) * alpha * alpha
        return T_pred, cov + Q

    def _estimate(
        self,
        chosen: _Candidate,
        score: posterior.BranchScore,
        det: Detection,
        prior: F64 | None,
        fused: bool,
        fit: posterior.MapResult | None,
        W: F64,
    ) -> tuple[F64, F64]:
        """The pose of the chosen branch and its covariance (6, 6): the MAP with the prior
        when ``fused``, else the P3P pose with vision's covariance (three points: the P3P
        pose is vision's own MAP)."""
        if fused:
            r = fit if fit is not None else self._map(chosen, det, prior, W, score)
            if r is not None:
                return r.T_cam_tool, r.cov
            # else: a refinement that would go behind the camera: keep the branch
        cov = posterior.covariance_from_information(score.vision_info)
        if np.isfinite(cov).all():
            try:  # nearly singular vision rounds past definite: say so, as a singular one
                np.linalg.cholesky(cov)
            except np.linalg.LinAlgError:
                cov = np.full((6, 6), np.inf)
        return chosen.T_cam_tool, cov

    def _remember(self, t_ns: int, T_cam_tool: F64, cov: F64) -> None:
        self._history = [*self._history[-1:], (t_ns, T_cam_tool, cov)]


#: A Gauss–Newton step from a branch within these (m, rad) lands on the MAP (:meth:`_map`).
LINEAR_STEP_M, LINEAR_STEP_RAD = 0.001, math.radians(0.2)


def _unreliable_vision_cov(cov: F64, T_cam_tool: F64, choice: _Choice) -> F64:
    """The covariance of a vision-only pose that cannot be trusted to its own (6, 6)
    ``cov`` (near the danger cylinder): its error is its offset d from the reference
    plus the reference's own error, so Σ + Σ_ref + d dᵀ (the second moment of that
    sum; Σ for what vision still adds). Without a reference covariance, unknown (inf)."""
    if choice.reference is None or choice.reference_cov is None:
        return np.full((6, 6), np.inf)
    d = posterior.difference(T_cam_tool, choice.reference)
    out = cov + choice.reference_cov + np.outer(d, d)
    return out if np.isfinite(out).all() else np.full((6, 6), np.inf)


#: Two MAPs this close (Mahalanobis², in the better one's covariance) are one pose.
_MERGED = 0.01
#: Iterations of a MAP from a start degrees off (near fronto-parallel the valley is long).
_MAX_ITER = 20
#: exp() of more than this would overflow; a ratio this large is already certainty (the
#: common-frame kernel's ``tracker.pose_jit.MAX_LOG_RATIO``: the same, tested).
_MAX_LOG_RATIO = 700.0


def _mahalanobis2(T: F64, T_ref: F64, cov: F64) -> float:
    d = posterior.difference(T, T_ref)
    return float(d @ np.linalg.solve(cov, d))


#: :mod:`tracker.pose_jit`, imported at the first frame that runs it.
_pose_kernels = jit.lazy_module("tracker.pose_jit")


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


@dataclass
class _Choice:
    candidate: _Candidate | None
    how: str
    ratio: float | None = None
    score: posterior.BranchScore | None = None
    reference: F64 | None = None
    #: The MAP already computed for the choice, and whether two branches ended in it.
    fit: posterior.MapResult | None = None
    merged: bool = False
    #: (3, 2, 2) the vertex whitening in the chosen candidate's labels.
    whitening: F64 | None = None
    #: (6, 6) the reference's covariance (the prior's, or the prediction's).
    reference_cov: F64 | None = None

"""Rendered scenes: the presets behind `tracker render`, the benchmarks and the test fixtures.

A preset fixes the camera, the rig (camera beside the robot, mark on the TCP), the
trajectory and the effects; :func:`frames` yields its images with the robot's reports
and the ground truth (``tracker.app.rendering`` writes them as a recording).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tracker.camera import CameraModel
from tracker.errors import InputError
from tracker.sim import render as rd
from tracker.sim import trajectory as tj
from tracker.sim.robot_model import Rig
from tracker.transforms import R_from_rotvec, interpolate, make_T

TRAJECTORIES = ("smooth", "approach", "fronto", "cylinder")
BACKGROUNDS = ("clutter", "photo")


def demo_camera(width: int = 640, height: int = 480, distortion: bool = True) -> CameraModel:
    """The demo camera: f = 800 px at 640×480 (scaled for other sizes), mild barrel."""
    f = 800.0 * width / 640.0
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    D = np.array([-0.08, 0.02, 0.0, 0.0, 0.0]) if distortion else np.zeros(5)
    return CameraModel(K=K, D=D, width=width, height=height, name="demo")


def demo_rig(seed: int = 0) -> Rig:
    """Camera 0.65 m from the base mark, looking down 50° onto the base plane; the mark
    3 cm off the TCP; a robot that reports its TCP with 0.5 mm / 0.1° bias and 0.1 mm /
    0.02° jitter."""
    T_cam_base = tj.facing_pose(
        np.array([[0.0, 0.11, 0.65]]), np.array([0.9]), np.array([0.0]), np.array([0.0]),
        np.zeros(3),
    )[0]  # fmt: skip
    T_base_cam = np.linalg.inv(T_cam_base)
    T_tcp_tool = make_T(R_from_rotvec([0.0, 0.0, np.pi / 2]), [0.0, 0.0, 0.03])
    return Rig(
        T_base_cam, T_tcp_tool,
        bias_translation=0.0005, bias_rotation=np.radians(0.1),
        jitter_translation=0.0001, jitter_rotation=np.radians(0.02), seed=seed,
    )  # fmt: skip


@dataclass(frozen=True)
class RenderOptions:
    frames: int = 240
    fps: float = 60.0
    width: int = 640
    height: int = 480
    trajectory: str = "smooth"
    seed: int = 0
    noise: float = 2.0
    clutter: bool = True
    #: With clutter: "clutter" (shapes, the default) or "photo" (rd.photo_like).
    background: str = "clutter"
    #: JPEG round trip of every frame at this quality (an MJPG camera), 0: off.
    jpeg: int = 0
    base: bool = True
    distortion: bool = True
    defocus: float = 0.0
    motion_blur: float = 0.0  # exposure as a fraction of the frame interval
    max_tilt_deg: float = 50.0
    depth: tuple[float, float] = (0.4, 0.6)
    #: The robot's report with an error of this σ per axis at the mark (m, rad) and no
    #: bias or TCP jitter (:func:`rig_for`), so that the configured prior σ is the truth's;
    #: both 0: the demo rig's bias and jitter (:func:`demo_rig`).
    prior_sigma_m: float = 0.0
    prior_sigma_rad: float = 0.0


PRESETS = {
    "demo": RenderOptions(),
    "test": RenderOptions(frames=60, fps=60.0),
    "720p": RenderOptions(width=1280, height=720, frames=120),
}


def rig_for(opt: RenderOptions) -> Rig:
    """The rig ``opt`` is rendered with: the demo rig, or, with a prior σ, its camera and
    mark with that error at the mark and nothing else (no bias, no TCP jitter)."""
    demo = demo_rig(opt.seed)
    if opt.prior_sigma_m == 0 and opt.prior_sigma_rad == 0:
        return demo
    return Rig(
        demo.T_base_cam, demo.T_tcp_tool, seed=opt.seed,
        mark_sigma_translation=opt.prior_sigma_m, mark_sigma_rotation=opt.prior_sigma_rad,
    )  # fmt: skip


def tool_poses(opt: RenderOptions) -> np.ndarray:
    """T_cam_tool (frames, 4, 4) of the chosen trajectory."""
    n = opt.frames
    if opt.trajectory == "smooth":
        return tj.smooth_random(
            n, opt.fps, seed=opt.seed, depth=opt.depth, lateral=0.15,
            max_tilt=np.radians(opt.max_tilt_deg),
        )  # fmt: skip
    if opt.trajectory == "approach":
        a = tj.smooth_random(2, 1.0, seed=opt.seed, depth=opt.depth, lateral=0.15)
        return tj.approach(a[0], a[1], n, opt.fps, time_constant=0.2 * n / opt.fps)
    if opt.trajectory == "fronto":
        return tj.fronto_parallel_pass(n, depth=float(np.mean(opt.depth)))
    if opt.trajectory == "cylinder":
        return tj.danger_cylinder_pass(n, depth=float(np.mean(opt.depth)))[0]
    raise InputError(
        f"render: trajectory: {opt.trajectory!r} unknown (one of {', '.join(TRAJECTORIES)})"
    )


def frames(opt: RenderOptions, cam: CameraModel, rig: Rig):
    """Yield (image, t_ns, T_base_tcp, T_cam_tool) for every frame of ``opt``."""
    T = tool_poses(opt)
    reports = rig.report(T)
    times = tj.frame_times_ns(opt.frames, opt.fps)
    draw = rd.photo_like if opt.background == "photo" else rd.clutter
    background = draw(opt.width, opt.height, opt.seed) if opt.clutter else None
    for i in range(opt.frames):
        T_end = None
        if opt.motion_blur > 0:
            # The exposure covers this fraction of the way to the next frame's pose.
            T_end = interpolate(T[i], T[min(i + 1, opt.frames - 1)], opt.motion_blur)
        scene = rd.Scene(
            cam,
            T_cam_tool=T[i],
            T_cam_base=rig.T_cam_base if opt.base else None,
            background=background,
            effects=rd.Effects(
                noise_sigma=opt.noise,
                defocus_sigma=opt.defocus,
                jpeg_quality=opt.jpeg,
                seed=opt.seed * 100003 + i,
            ),
            T_cam_tool_end=T_end,
        )
        yield rd.render(scene), int(times[i]), reports[i], T[i]


def options_from(preset: str, **overrides) -> RenderOptions:
    """A preset with command-line overrides (None: keep the preset's), validated."""
    if preset not in PRESETS:
        raise InputError(f"render: preset: {preset!r} unknown (one of {', '.join(PRESETS)})")
    given = {k: v for k, v in overrides.items() if v is not None}
    opt = replace(PRESETS[preset], **given)
    checks = (
        ("frames", opt.frames >= 1, "at least 1"),
        ("fps", 0 < opt.fps <= 10000, "0–10000"),
        ("width", 16 <= opt.width <= 8192, "16–8192"),
        ("height", 16 <= opt.height <= 8192, "16–8192"),
        ("noise", 0 <= opt.noise <= 100, "0–100"),
        ("defocus", 0 <= opt.defocus <= 50, "0–50"),
        ("motion-blur", 0 <= opt.motion_blur <= 1, "0–1 (exposure / frame interval)"),
        ("jpeg", opt.jpeg == 0 or 1 <= opt.jpeg <= 100, "1–100, or 0 for none"),
        ("max-tilt-deg", 0 <= opt.max_tilt_deg <= 80, "0–80"),
    )
    for name, ok, what in checks:
        if not ok:
            raise InputError(
                f"render: --{name}: {getattr(opt, name.replace('-', '_'))} (expected {what})"
            )
    # Shown as the command line gives them (mm, degrees); a σ of 10 cm or 30° is no prior.
    if not 0 <= opt.prior_sigma_m <= 0.1:
        raise InputError(f"render: --prior-sigma-mm: {opt.prior_sigma_m * 1e3:g} (expected 0–100)")
    if not 0 <= opt.prior_sigma_rad <= np.radians(30.0):
        raise InputError(
            f"render: --prior-sigma-deg: {np.degrees(opt.prior_sigma_rad):g} (expected 0–30)"
        )
    if opt.background not in BACKGROUNDS:
        raise InputError(
            f"render: --background: {opt.background!r} unknown (one of {', '.join(BACKGROUNDS)})"
        )
    if opt.trajectory not in TRAJECTORIES:
        raise InputError(
            f"render: --trajectory: {opt.trajectory!r} unknown (one of {', '.join(TRAJECTORIES)})"
        )
    return opt

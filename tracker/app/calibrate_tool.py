"""`tracker calibrate tool` and `tracker calibrate hand-eye`: the mark on the flange
(``T_tcp_tool``), and with it the camera beside the robot (``T_base_cam``), from a
recording whose frames carry the robot's TCP pose (``tracker record`` beside the robot
or the simulator, ``tracker render``).

Every frame is detected on its own (no tracking, so every labelling of the vertices is a
candidate), its front-facing P3P poses are the candidates, and
:mod:`tracker.calib.tool` / :mod:`tracker.calib.handeye` find the branch that agrees
across frames. The result is a TOML fragment — ``[extrinsics]`` with ``source =
"inline"``, ``T_base_cam`` and ``T_tcp_tool`` — headed by comments with the residuals,
the standard errors and the frames left out and why; stdout gets a table of every
frame's residual. Bad input is one line and exit 2; the fragment is written under a
temporary name and renamed, so a failed run leaves nothing.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker._types import F64
from tracker.app.progress import Progress
from tracker.calib import handeye, tool
from tracker.camera import CameraModel
from tracker.detect import DetectorConfig
from tracker.errors import InputError
from tracker.pipeline import Pipeline
from tracker.transforms import inv, pose_error

#: Fewer used frames than this is an error: the fit would be the noise of a few reports.
MIN_FRAMES = 10
#: Fewer than this is a warning: the standard errors say how much the result can move.
FEW_FRAMES = 30
NO_ROBOT_POSE = "no robot pose"


@dataclass
class Observations:
    """What the recording gives the fit: N frames, their robot reports B (N, 4, 4; the
    identity where a frame has none) and candidates (N arrays (k_i, 4, 4)), and why a
    frame has no candidates (``why``: seq → reason)."""

    recording: str
    seqs: list[int]
    B: F64
    candidates: list[F64]
    why: dict[int, str]
    camera: CameraModel
    points: F64
    T_base_cam: F64 | None
    T_base_cam_from: str
    T_tcp_tool_known: F64 | None
    T_tcp_tool_from: str


def _marker_and_camera(args: argparse.Namespace, rec) -> tuple:
    """(camera, points, detector config, T_base_cam, its source, T_tcp_tool, its source)
    from --config if given, else from the recording."""
    T_base_cam, cam_from = rec.T_base_cam, "recording.json"
    T_tcp_tool, tool_from = rec.T_tcp_tool, "recording.json"
    camera = rec.camera
    if args.config is None:
        if rec.marker is None:
            from tracker.marks import MARK_BGR, TOOL_TRIANGLE

            points, color = TOOL_TRIANGLE, MARK_BGR
        else:
            points, color = rec.marker.tool_points, rec.marker.color_bgr
        det = DetectorConfig(color_bgr=color, model_points=tuple(map(tuple, points)))
        return camera, points, det, T_base_cam, cam_from, T_tcp_tool, tool_from
    from tracker import camera_info
    from tracker.app import config as cfgmod

    cfg = cfgmod.load(args.config)
    points = np.array(cfg.marker.points)
    det = cfg.marker.detector_config(cfgmod.compressed_stream(cfg.camera))
    if cfg.camera.calibration is not None:
        camera = camera_info.load(cfg.camera.calibration)
        if (camera.width, camera.height) != (rec.camera.width, rec.camera.height):
            raise InputError(
                f"{args.config}: camera.calibration: {camera.width}×{camera.height}, the "
                f"recording's images are {rec.camera.width}×{rec.camera.height}"
            )
    if cfg.T_base_cam is not None:
        T_base_cam, cam_from = cfg.T_base_cam, f"{args.config}"
    if cfg.T_tcp_tool is not None:
        T_tcp_tool, tool_from = cfg.T_tcp_tool, f"{args.config}"
    return camera, points, det, T_base_cam, cam_from, T_tcp_tool, tool_from


def observe(args: argparse.Namespace, what: str) -> Observations:
    """Read the recording, detect the mark in every frame, collect the candidates."""
    from drivers.recording import Recording

    rec = Recording(args.recording)
    with_pose = [f for f in rec.frames if f.T_base_tcp is not None]
    if not with_pose:
        raise InputError(
            f"{args.recording}: no robot poses (T_base_tcp) in frames.jsonl: record beside "
            'the robot (prior.source = "robot") or the simulator'
        )
    camera, points, det, T_base_cam, cam_from, T_tcp_tool, tool_from = _marker_and_camera(args, rec)
    pl = Pipeline(camera, points, det)
    seqs, B, candidates, why = [], [], [], {}
    with Progress(f"calibrate {what}", len(rec), "frames") as progress:
        for i, fr in enumerate(rec.frames):
            seqs.append(fr.seq)
            B.append(np.eye(4) if fr.T_base_tcp is None else fr.T_base_tcp)
            found: list = []
            if fr.T_base_tcp is None:
                why[fr.seq] = NO_ROBOT_POSE
            else:
                # Each frame alone: an acquisition tries every labelling of the vertices.
                pl.reset()
                res = pl.process(rec.image(i), fr.t_ns, fr.seq)
                found = res.all_candidates
                if not found:
                    r = res.quality.get("reason", "")
                    why[fr.seq] = "no pose" if r == "no_pose" else f"no detection ({r})"
            candidates.append(np.array(found).reshape(-1, 4, 4))
            progress.update()
    return Observations(
        str(args.recording), seqs, np.array(B), candidates, why, camera, np.asarray(points),
        T_base_cam, cam_from, T_tcp_tool, tool_from,
    )  # fmt: skip


def _checked(args: argparse.Namespace) -> tool.Gates:
    """The gates from the arguments, each checked (bad: one line, exit 2)."""
    if not (0 < args.gate_mm <= 1000):
        raise InputError(f"--gate-mm: {args.gate_mm} (expected 0–1000 mm)")
    if not (0 < args.gate_deg <= 45):
        raise InputError(f"--gate-deg: {args.gate_deg} (expected 0–45°)")
    if args.min_frames < 3:
        raise InputError(f"--min-frames: {args.min_frames} (expected at least 3)")
    return tool.Gates(args.gate_mm / 1000.0, math.radians(args.gate_deg))


def _out_path(args: argparse.Namespace) -> Path | None:
    if args.out is None:
        return None
    out = Path(args.out)
    if not out.parent.is_dir():
        raise InputError(f"--out: {out}: folder {out.parent} does not exist")
    if out.is_dir():
        raise InputError(f"--out: {out}: is a folder (give a file name)")
    return out


def _check_enough(obs: Observations, n_with: int, min_frames: int) -> None:
    if n_with < min_frames:
        raise InputError(
            f"{obs.recording}: only {n_with} of {len(obs.seqs)} frames have a robot pose and "
            f"a detected mark (need at least {min_frames}); {_why_summary(obs.why)}"
        )


def _why_summary(why: dict[int, str]) -> str:
    by: dict[str, list[int]] = {}
    for seq, w in why.items():
        by.setdefault(w, []).append(seq)
    return "; ".join(f"{w}: {_seqs(s)}" for w, s in sorted(by.items())) or "none"


def _seqs(seqs: list[int], limit: int = 20) -> str:
    """'seq 3, 5–9, 12' (runs joined), at most ``limit`` runs then '… (n frames)'."""
    runs: list[list[int]] = []
    for s in sorted(seqs):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    parts = [f"{a}" if a == b else f"{a}–{b}" for a, b in runs[:limit]]
    more = f", … ({len(seqs)} frames)" if len(runs) > limit else ""
    return "seq " + ", ".join(parts) + more


def _reasons(obs: Observations, frames: tool.FrameResiduals, gates: tool.Gates) -> dict:
    """seq → why a frame is not used (the app's words for the core's)."""
    words = {
        tool.FAR: f"far (no candidate within {gates.translation * 1e3:g} mm / "
        f"{math.degrees(gates.rotation):g}° of the fit)",
        tool.AMBIGUOUS: "ambiguous (two candidates within the gates)",
    }
    out = {}
    for i, seq in enumerate(obs.seqs):
        r = frames.reason[i]
        if r:
            out[seq] = obs.why.get(seq, words.get(r, r))
    return out


def _matrix(name: str, T: F64) -> str:
    rows = ",\n".join("    [" + ", ".join(f"{v: .10f}" for v in row) + "]" for row in T)
    return f"{name} = [\n{rows},\n]"


def _table(obs: Observations, frames: tool.FrameResiduals, px: dict, reasons: dict) -> str:
    lines = [f"{'seq':>7} {'used':>4} {'mm':>8} {'deg':>7} {'px':>7}  note"]
    for i, seq in enumerate(obs.seqs):
        t, r = frames.translation[i], frames.rotation[i]
        mm = f"{t * 1e3:8.2f}" if np.isfinite(t) else f"{'-':>8}"
        deg = f"{math.degrees(r):7.3f}" if np.isfinite(r) else f"{'-':>7}"
        p = f"{px[seq]:7.2f}" if seq in px else f"{'-':>7}"
        used = "yes" if frames.chosen[i] >= 0 else "no"
        lines.append(f"{seq:>7} {used:>4} {mm} {deg} {p}  {reasons.get(seq, '')}".rstrip())
    return "\n".join(lines)


def _differs(T: F64, T_known: F64 | None, name: str, source: str) -> list[str]:
    if T_known is None:
        return []
    dt, dr = pose_error(T, T_known)
    return [f"{name} differs from the one in {source} by {dt * 1e3:.2f} mm, {np.degrees(dr):.3f}°"]


def _write(out: Path | None, text: str) -> None:
    if out is None:
        print(text, end="")
        return
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise InputError(f"--out: {out}: cannot write ({e.strerror or e})") from None


def _report(
    what: str,
    obs: Observations,
    frames: tool.FrameResiduals,
    gates: tool.Gates,
    T_base_cam: F64,
    T_tcp_tool: F64,
    sigma_lines: list[str],
) -> tuple[list[str], str]:
    """(summary lines, the per-frame table, reasons) shared by both commands."""
    reasons = _reasons(obs, frames, gates)
    idx, C = tool.chosen_poses(tool.Stacked.of(obs.candidates), frames)
    px: dict = {}
    if len(idx):
        P = inv(T_base_cam)[None] @ obs.B[idx] @ T_tcp_tool
        rms = tool.reprojection_rms(obs.camera, obs.points, P, C)
        px = {obs.seqs[i]: float(v) for i, v in zip(idx, rms, strict=True)}
    t, r = frames.rms()
    n = len(obs.seqs)
    lines = [
        f"tracker calibrate {what}: {obs.recording}: {frames.n_used} of {n} frames used",
        f"residuals of the used frames (robot + camera against the fit, tool frame): "
        f"RMS {t * 1e3:.2f} mm, {math.degrees(r):.3f}°; "
        f"reprojection RMS {math.sqrt(np.mean(np.square(list(px.values())))):.2f} px",
        *sigma_lines,
        "left out: " + _why_summary(reasons),
    ]
    if frames.n_used < FEW_FRAMES:
        lines.append(
            f"warning: only {frames.n_used} frames used: the standard errors say how far "
            "the result may be off; record more poses"
        )
    if t / math.sqrt(3) > gates.translation / 3 or r / math.sqrt(3) > gates.rotation / 3:
        lines.append(
            "warning: the residuals are large next to the gates (--gate-mm, --gate-deg): "
            "good frames may be cut; widen the gates or check the timing of the robot poses"
        )
    return lines, _table(obs, frames, px, reasons)


def _finish(out: Path | None, lines: list[str], table: str, fragment: str) -> int:
    print(table)
    for line in lines:
        print(line)
    _write(out, fragment)
    if out is not None:
        print(f"wrote {out}")
    return 0


def _fragment(lines: list[str], T_base_cam: F64, T_tcp_tool: F64, cam_note: str) -> str:
    head = "".join(f"# {line}\n" for line in lines)
    return (
        f"{head}[extrinsics]\n"
        'source = "inline"\n'
        f"# T_base_cam: {cam_note}\n"
        f"{_matrix('T_base_cam', T_base_cam)}\n"
        f"{_matrix('T_tcp_tool', T_tcp_tool)}\n"
    )


# ---------------------------------------------------------------- tool


def run_tool(args: argparse.Namespace) -> int:
    gates = _checked(args)
    out = _out_path(args)
    obs = observe(args, "tool")
    if obs.T_base_cam is None:
        raise InputError(
            f"{obs.recording}: no T_base_cam in recording.json"
            + ("" if args.config is None else f" nor in {args.config} [extrinsics]")
            + ": give a config with it, or find both with `tracker calibrate hand-eye`"
        )
    n_with = sum(len(c) > 0 for c in obs.candidates)
    _check_enough(obs, n_with, args.min_frames)
    cal = tool.calibrate_tool(obs.B, obs.T_base_cam, obs.candidates, gates)
    if cal.frames.n_used < args.min_frames:
        raise InputError(
            f"{obs.recording}: only {cal.frames.n_used} usable frames (need at least "
            f"{args.min_frames}): {len(obs.seqs) - cal.frames.n_used} left out; "
            f"{_why_summary(_reasons(obs, cal.frames, gates))}"
        )
    sig = [
        f"T_tcp_tool standard error (1σ, frames taken as independent): "
        f"{cal.sigma_translation * 1e3:.2f} mm, {math.degrees(cal.sigma_rotation):.3f}°",
        f"T_base_cam: from {obs.T_base_cam_from} (held fixed)",
    ]
    lines, table = _report("tool", obs, cal.frames, gates, obs.T_base_cam, cal.T_tcp_tool, sig)
    lines += _differs(cal.T_tcp_tool, obs.T_tcp_tool_known, "T_tcp_tool", obs.T_tcp_tool_from)
    note = f"from {obs.T_base_cam_from}, unchanged (T_tcp_tool was fitted with it)"
    return _finish(out, lines, table, _fragment(lines, obs.T_base_cam, cal.T_tcp_tool, note))


# ---------------------------------------------------------------- hand-eye


def run_hand_eye(args: argparse.Namespace) -> int:
    gates = _checked(args)
    out = _out_path(args)
    obs = observe(args, "hand-eye")
    n_with = sum(len(c) > 0 for c in obs.candidates)
    _check_enough(obs, n_with, args.min_frames)
    try:
        cal = handeye.calibrate_hand_eye(obs.B, obs.candidates, gates)
    except handeye.MotionError as e:
        raise InputError(
            f"{obs.recording}: hand-eye: {e}: move the tool through rotations about "
            "different axes (tilt it both ways, and turn it)"
        ) from None
    except ValueError as e:
        raise InputError(f"{obs.recording}: hand-eye: {e}") from None
    if cal.frames.n_used < args.min_frames:
        raise InputError(
            f"{obs.recording}: only {cal.frames.n_used} usable frames (need at least "
            f"{args.min_frames}); {_why_summary(_reasons(obs, cal.frames, gates))}"
        )
    sig = [
        f"standard errors (1σ, frames taken as independent): T_base_cam "
        f"{cal.sigma_cam_translation * 1e3:.2f} mm, {math.degrees(cal.sigma_cam_rotation):.3f}°;"
        f" T_tcp_tool {cal.sigma_tool_translation * 1e3:.2f} mm, "
        f"{math.degrees(cal.sigma_tool_rotation):.3f}°",
    ]
    lines, table = _report("hand-eye", obs, cal.frames, gates, cal.T_base_cam, cal.T_tcp_tool, sig)
    lines += _differs(cal.T_base_cam, obs.T_base_cam, "T_base_cam", obs.T_base_cam_from)
    lines += _differs(cal.T_tcp_tool, obs.T_tcp_tool_known, "T_tcp_tool", obs.T_tcp_tool_from)
    note = "fitted with T_tcp_tool (hand-eye)"
    return _finish(out, lines, table, _fragment(lines, cal.T_base_cam, cal.T_tcp_tool, note))


def _add_common(p: argparse.ArgumentParser, out_default: str) -> None:
    p.add_argument("recording", help="a recording whose frames carry T_base_tcp")
    p.add_argument(
        "--config", help="TOML config: the mark, the detector, camera.calibration, extrinsics"
    )
    p.add_argument(
        "--out", help=f"the TOML fragment to write (default: stdout), e.g. {out_default}"
    )
    p.add_argument(
        "--gate-mm", type=float, default=10.0,
        help="a frame's candidate must be within this of the fit (mm, default 10)",
    )  # fmt: skip
    p.add_argument(
        "--gate-deg", type=float, default=3.0,
        help="and within this rotation (degrees, default 3)",
    )  # fmt: skip
    p.add_argument(
        "--min-frames", type=int, default=MIN_FRAMES,
        help=f"fewer usable frames is an error (default {MIN_FRAMES})",
    )  # fmt: skip


COMMANDS = {
    "tool": (
        "T_tcp_tool (the mark on the flange) from a recording with robot poses and T_base_cam",
        lambda p: _add_common(p, "tool.toml"),
        run_tool,
    ),
    "hand-eye": (
        "T_base_cam and T_tcp_tool together, from a recording with robot poses",
        lambda p: _add_common(p, "hand-eye.toml"),
        run_hand_eye,
    ),
}

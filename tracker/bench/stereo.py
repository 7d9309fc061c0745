"""`tracker bench stereo`: one camera against two on the same rendered frames (issue 18).

Two demo cameras (640×480, f = 800 px, the demo lens), camera 1 0.2 m to the right of
camera 0 and turned in to meet its axis 0.5 m ahead (:mod:`tracker.sim.stereo`); the
5 cm mark on a smooth path at 0.4–0.6 m with tilts up to 40°, image noise σ 2; the
robot's report is the truth with 2 mm / 0.6° per axis at the mark. Each camera runs its
own :class:`tracker.pipeline.Pipeline`:

- **choose**: the robot's report only picks the P3P branch (``fuse_prior = false``), so
  a single camera's pose is vision's alone — the fair comparison with the stereo pose,
  which uses no prior at all;
- **none**: no prior: a single camera is ``ambiguous`` on every frame; stereo is not.

Two paths: a smooth one (tilts ≤ 40°), and camera 0's pass across its danger cylinder
(``tracker.sim.trajectory.danger_cylinder_pass``), where one camera alone is degraded.
Rows: camera 0 alone, camera 1 alone (its errors in its own frame), and the stereo
pose (:func:`tracker.fusion.fuse`, in camera 0's frame). Accuracy columns are over the
frames where the row's estimate *and* camera 0's choose pose exist (the same frames);
posed% / ok% over all frames. Errors: position |Δp| and depth |Δz| (mm, the tool origin
in the row's camera), rotation (degrees), median and p95; NEES over poses with a finite
covariance (χ²(6): mean 6). Then the time :func:`fuse` takes per frame
(triangulation + joint refinement), in process; last, the fusion node
(`tracker fuse`) running both cameras' daemons in its own process on a rendered pair
replayed in real time: capture → fused publication, and the fusion's own time.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from tracker import posterior
from tracker.fusion import frame_from_result, fuse
from tracker.marks import TOOL_TRIANGLE
from tracker.pipeline import Pipeline, SelectionConfig
from tracker.sim.robot_model import Rig
from tracker.sim.scenes import RenderOptions, demo_camera, demo_rig
from tracker.sim.stereo import camera1_pose, stereo_frames
from tracker.transforms import angle_between, inv

PRIOR_SIGMA_M, PRIOR_SIGMA_RAD = 0.002, math.radians(0.6)
BASELINE_M, CONVERGE_M = 0.2, 0.5

COLUMNS = (
    ("estimate", 22), ("prior", 6), ("frames", 6), ("posed%", 6), ("ok%", 6), ("mm med", 7),
    ("mm p95", 7), ("dz med", 7), ("dz p95", 7), ("° med", 6), ("° p95", 6), ("NEES", 6),
)  # fmt: skip
_HEAD = " ".join(f"{c:{w}s}" if i < 2 else f"{c:>{w}s}" for i, (c, w) in enumerate(COLUMNS))


#: The paths: a smooth one, and a pass of camera 0 across its danger cylinder.
TRAJECTORIES = ("smooth", "cylinder")


def options(frames: int, seed: int, trajectory: str = "smooth") -> RenderOptions:
    return RenderOptions(
        frames=frames, fps=60.0, seed=seed, noise=2.0, depth=(0.4, 0.6), max_tilt_deg=40.0,
        prior_sigma_m=PRIOR_SIGMA_M, prior_sigma_rad=PRIOR_SIGMA_RAD, trajectory=trajectory,
    )  # fmt: skip


def _run(frames: int, seed: int, trajectory: str) -> dict:
    """Per estimate and prior: [(PoseResult, truth in its camera)] per frame; the fusion's
    times (ns)."""
    opt = options(frames, seed, trajectory)
    cam = demo_camera()
    demo = demo_rig(seed)
    rig = Rig(
        demo.T_base_cam, demo.T_tcp_tool, seed=seed,
        mark_sigma_translation=PRIOR_SIGMA_M, mark_sigma_rotation=PRIOR_SIGMA_RAD,
    )  # fmt: skip
    T01 = camera1_pose(BASELINE_M, CONVERGE_M)
    T_base_cams = (rig.T_base_cam, rig.T_base_cam @ T01)
    sel = {"choose": replace(SelectionConfig(), fuse_prior=False), "none": SelectionConfig()}
    pipes = {
        (mode, k): Pipeline(
            cam, TOOL_TRIANGLE, selection=sel[mode], T_base_cam=T_base_cams[k],
            T_tcp_tool=rig.T_tcp_tool,
        )
        for mode in sel
        for k in range(2)
    }  # fmt: skip
    rows: dict = {}
    fuse_ns = []
    for i, f in enumerate(stereo_frames(opt, (cam, cam), rig, T01)):
        truth = (f.T_cam0_tool, inv(T01) @ f.T_cam0_tool)
        for mode in sel:
            prior = f.T_base_tcp if mode == "choose" else None
            res = [pipes[(mode, k)].process(f.images[k], f.t_ns, i, prior) for k in range(2)]
            for k in range(2):
                rows.setdefault((f"camera {k} alone", mode), []).append((res[k], truth[k]))
            t0 = time.perf_counter_ns()
            fused = fuse(
                TOOL_TRIANGLE,
                [frame_from_result(f"cam{k}", res[k], cam, (np.eye(4), T01)[k]) for k in range(2)],
                i, f.t_ns,
            )  # fmt: skip
            fuse_ns.append(time.perf_counter_ns() - t0)
            rows.setdefault(("stereo", mode), []).append((fused, truth[0]))
    return {"rows": rows, "fuse_ns": fuse_ns}


def _errors(pairs: list, keep: list[bool]) -> dict[str, np.ndarray]:
    pos, dz, rot, nees = [], [], [], []
    for (res, T), k in zip(pairs, keep, strict=True):
        if not k or res.T_cam_tool is None:
            continue
        E = res.T_cam_tool
        pos.append(np.linalg.norm(E[:3, 3] - T[:3, 3]) * 1e3)
        dz.append(abs(E[2, 3] - T[2, 3]) * 1e3)
        rot.append(math.degrees(angle_between(E[:3, :3], T[:3, :3])))
        if res.covariance is not None and np.isfinite(res.covariance).all():
            d = posterior.difference(E, T)
            nees.append(float(d @ np.linalg.solve(res.covariance, d)))
    return {k: np.array(v) for k, v in (("pos", pos), ("dz", dz), ("rot", rot), ("nees", nees))}


def _cell(v: float, w: int, digits: int) -> str:
    return f"{'n/a':>{w}s}" if not math.isfinite(v) else f"{v:{w}.{digits}f}"


def _q(v: np.ndarray, p: float) -> float:
    return float(np.percentile(v, p)) if len(v) else float("nan")


def format_table(outs: dict[str, dict], frames: int, seed: int) -> str:
    lines = [
        f"stereo: {frames} rendered frames per path (seed {seed}), two 640×480 cameras "
        f"{BASELINE_M} m apart converging at {CONVERGE_M} m, noise σ 2, mark at 0.4–0.6 m; "
        "accuracy (choose) on the frames camera 0 alone posed",
    ]
    for trajectory, out in outs.items():
        lines += [f"path: {trajectory}", _HEAD, "-" * len(_HEAD), *_rows(out)]
    ns = np.concatenate([np.array(out["fuse_ns"]) for out in outs.values()]) / 1e6
    lines.append(
        f"fusion (triangulate + joint refinement, in process): median {np.median(ns):.3f} ms, "
        f"p95 {np.percentile(ns, 95):.3f} ms per frame"
    )
    return "\n".join(lines)


def _rows(out: dict) -> list[str]:
    rows = out["rows"]
    same = [r.T_cam_tool is not None for r, _ in rows[("camera 0 alone", "choose")]]
    lines = []
    for (name, mode), pairs in rows.items():
        n = len(pairs)
        posed = sum(r.status.chosen for r, _ in pairs)
        ok = sum(str(r.status) == "ok" for r, _ in pairs)
        keep = same if mode == "choose" else [True] * n
        e = _errors(pairs, keep)
        nees = float(np.mean(e["nees"])) if len(e["nees"]) else float("nan")
        lines.append(
            f"{name:22s} {mode:6s} {n:6d} {100 * posed / n:6.1f} {100 * ok / n:6.1f} "
            f"{_cell(_q(e['pos'], 50), 7, 3)} {_cell(_q(e['pos'], 95), 7, 3)} "
            f"{_cell(_q(e['dz'], 50), 7, 3)} {_cell(_q(e['dz'], 95), 7, 3)} "
            f"{_cell(_q(e['rot'], 50), 6, 3)} {_cell(_q(e['rot'], 95), 6, 3)} "
            f"{_cell(nees, 6, 2)}"
        )
    return lines


def node_latency(seconds: float = 6.0, fps: float = 50.0, seed: int = 0) -> str:
    """The fusion node with both daemons in its process (``fuse.cameras[].daemon``),
    replaying a rendered pair at ``fps`` for ``seconds``: one line of its latencies (the
    first second left out: the daemons start)."""
    import tempfile
    import threading
    from pathlib import Path

    from tracker.app import logs
    from tracker.app.fuse import FusionNode, load_fuse_config
    from tracker.app.rendering import render_stereo

    frames = max(int(fps * 2), 10)  # the replays loop: two seconds of motion
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "pair"
        render_stereo(root, RenderOptions(frames=frames, fps=fps, seed=seed, noise=2.0,
                                          depth=(0.45, 0.55), max_tilt_deg=30.0),
                      BASELINE_M, CONVERGE_M)  # fmt: skip
        cams = []
        for k in range(2):
            p = Path(tmp) / f"cam{k}.toml"
            p.write_text(
                f'[camera]\nname = "cam{k}"\ndriver = "replay"\n[camera.replay]\n'
                f'path = "{root / f"cam{k}"}"\nspeed = 1.0\nloop = true\nalign = true\n'
                '[marker]\ncolor_bgr = [20, 110, 240]\n[prior]\nsource = "none"\n'
                '[zenoh]\nmode = "peer"\nlisten = []\n'
                '[daemon]\nstatus_interval_s = 100\nlog_level = "warning"\n'
            )
            cams.append(f'[[fuse.cameras]]\nname = "cam{k}"\ndaemon = "{p}"\n')
        cfg = Path(tmp) / "fuse.toml"
        cfg.write_text(
            '[fuse]\nrig = "rig"\nstereo = "pair/stereo.toml"\ntolerance_ms = 1.0\n'
            f"wait_ms = 50\nstatus_interval_s = 100\n{''.join(cams)}"
            '[zenoh]\nmode = "peer"\nlisten = []\n'
        )
        logs.configure("warning")
        node = FusionNode(load_fuse_config(cfg))
        thread = threading.Thread(target=node.run, name="fuse")
        t0 = time.monotonic()
        thread.start()
        time.sleep(seconds)
        node.stop()
        thread.join(30.0)
        elapsed = time.monotonic() - t0
    st = node.stats
    skip = int(fps)  # the daemons' first second
    lat = np.array(st.latency_ns[skip:]) / 1e6
    comp = np.array(st.compute_ns[skip:]) / 1e6
    if not len(lat):
        return "fusion node, in process: no fused pose published"
    return (
        f"fusion node, both daemons in its process ({fps:.0f} fps replays, {elapsed:.0f} s): "
        f"{st.published} poses ({st.by_views.get(2, 0)} from two views); capture → fused "
        f"publication p50 {np.median(lat):.2f} ms, p95 {np.percentile(lat, 95):.2f} ms; "
        f"fusion p50 {np.median(comp):.2f} ms, p95 {np.percentile(comp, 95):.2f} ms"
    )


def main(frames: int = 120, seed: int = 0) -> str:
    """The table for ``frames`` rendered stereo frames of ``seed``, then the node's line."""
    import cv2

    cv2.setNumThreads(1)
    table = format_table({t: _run(frames, seed, t) for t in TRAJECTORIES}, frames, seed)
    return table + "\n" + node_latency(seed=seed)

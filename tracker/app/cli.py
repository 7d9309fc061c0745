"""The `tracker` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

from tracker.errors import InputError
from tracker.schema import (
    DEFAULT_ENDPOINT,
    DEFAULT_PREFIX,
    MAX_MESSAGE_BYTES,
    decode,
    validate_on_key,
)


def _bench(args: argparse.Namespace) -> int:
    if args.what == "p3p":
        from tracker.bench import p3p as bench_p3p

        print(bench_p3p.main(n=args.n or 20000, repeats=args.repeats))
    elif args.what in ("detect", "robust"):
        from tracker.bench import detect as bench_detect
        from tracker.bench import robust as bench_robust

        if args.what == "detect":
            print(bench_detect.main(n=args.n or 200) + "\n")
        print(bench_robust.main(n=args.n or 120))
    elif args.what == "extrinsics":
        import cv2

        from tracker.bench import extrinsics as bench_extrinsics

        cv2.setNumThreads(1)
        print(bench_extrinsics.main())
    elif args.what == "soak":
        from tracker.bench import soak as bench_soak

        fps = args.fps or 200.0
        print(bench_soak.main(fps=fps, seconds=args.seconds or 3.0, interval=args.interval))
    elif args.what == "servo":
        from tracker.bench import servo as bench_servo

        print(bench_servo.main(runs=args.n or 3))
    elif args.what == "pipeline":
        from tracker.bench import pipeline as bench_pipeline

        print(bench_pipeline.main(fps=args.fps or 200.0, seconds=args.seconds or 3.0))
    elif args.what == "pose":
        from tracker.bench import pose as bench_pose

        print(bench_pose.main(frames=args.frames or 300, seed=args.seed))
    elif args.what == "record":
        from tracker.bench import record as bench_record

        print(bench_record.main(fps=args.fps or 60.0, seconds=args.seconds or 5.0))
    elif args.what == "serial":
        from tracker.bench import serial as bench_serial

        print(bench_serial.main(n=args.n or 5000))
    elif args.what == "stereo":
        from tracker.bench import stereo as bench_stereo

        print(bench_stereo.main(frames=args.frames or 120, seed=args.seed))
    return 0


def _render(args: argparse.Namespace) -> int:
    import math

    from tracker.app.rendering import render_recording, render_stereo
    from tracker.sim import scenes

    def si(v: float | None, scale: float) -> float | None:
        return None if v is None else v * scale

    opt = scenes.options_from(
        args.preset, frames=args.frames, fps=args.fps, width=args.width, height=args.height,
        trajectory=args.trajectory, seed=args.seed, noise=args.noise, defocus=args.defocus,
        motion_blur=args.motion_blur, background=args.background, jpeg=args.jpeg,
        clutter=False if args.no_clutter else None, base=False if args.no_base else None,
        distortion=False if args.no_distortion else None, max_tilt_deg=args.max_tilt_deg,
        prior_sigma_m=si(args.prior_sigma_mm, 1e-3),
        prior_sigma_rad=si(args.prior_sigma_deg, math.pi / 180.0),
    )  # fmt: skip
    if args.stereo:
        stats = render_stereo(args.out, opt, force=args.force)
        print(
            f"rendered {stats['frames']} frames {stats['size']} to {args.out}/cam0, cam1 and "
            f"stereo.toml in {stats['seconds']:.1f} s ({stats['total_fps']:.1f} pairs/s)"
        )
        return 0
    stats = render_recording(args.out, opt, force=args.force)
    print(
        f"rendered {stats['frames']} frames {stats['size']} to {args.out} in "
        f"{stats['seconds']:.1f} s: render {stats['render_fps']:.1f} frames/s, "
        f"with PNG writing {stats['total_fps']:.1f} frames/s"
    )
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from drivers.recording import Recording

    rec = Recording(args.recording)
    if args.check_images:
        rec.check_images()
    n = len(rec)
    fps = (n - 1) / rec.duration_s if rec.duration_s > 0 else float("nan")
    cam = rec.camera
    print(
        f"{rec.path}: {n} frames, {rec.duration_s:.2f} s ({fps:.1f} fps), "
        f"{cam.width}×{cam.height} camera {cam.name!r}, source {rec.source}; "
        f"robot pose {sum(f.T_base_tcp is not None for f in rec.frames)}/{n}, "
        f"ground truth {sum(f.T_cam_tool_true is not None for f in rec.frames)}/{n}, "
        f"extrinsics {'yes' if rec.T_base_cam is not None else 'no'}"
    )
    return 0


def _run(args: argparse.Namespace) -> int:
    # First thing: a stop signal during start-up (imports, preloading, the robot's
    # connect timeout) is then a clean stop with a log line, not a silent death.
    from tracker.app.signals import StopSignals

    signals = StopSignals().install()
    from tracker.app import config as cfgmod
    from tracker.app import logs
    from tracker.app.service import Daemon, run_until_signal

    cfg = cfgmod.load(args.config)
    logs.configure(cfg.log_level)
    return run_until_signal(Daemon(cfg, signals.first_name), signals=signals)


def _fuse(args: argparse.Namespace) -> int:
    from tracker.app.signals import StopSignals

    signals = StopSignals().install()
    from tracker.app import logs
    from tracker.app.fuse import run_fuse

    logs.configure("info")
    return run_fuse(args.config, signals.first_name)


def _demo(args: argparse.Namespace) -> int:
    if args.closed_loop:
        from tracker.app import closed_loop

        return closed_loop.main(args)
    from tracker.app import demo

    return demo.main(args.config, args.host, args.port, args.seconds)


def _servo(args: argparse.Namespace) -> int:
    if args.servo_command == "teach":
        from tracker.app import servo_teach

        return servo_teach.run(args)
    from tracker.app import servo

    if args.servo_command in ("arm", "stop"):
        return servo.remote(args)
    return servo.main(args)


def _subscribe(args: argparse.Namespace) -> int:
    import time

    from tracker.checks import Refusals
    from tracker.client import TrackerClient

    n, refusals = 0, Refusals()
    with TrackerClient(connect=args.connect, key_prefix=args.prefix) as c:
        try:
            for key, payload in c.payloads(args.key or f"{args.prefix}/*/pose", args.timeout):
                line, problem = _subscribed_line(key, payload)
                if line is None:
                    # stdout stays valid JSON lines; what was skipped goes to stderr,
                    # the first of a burst, then once per 10 s with the count.
                    k = refusals.refuse(problem, time.monotonic_ns())
                    if k is not None:
                        print(f"tracker subscribe: skipped {k} invalid message(s) on {key}: "
                              f"{problem} ({refusals.count} so far)", file=sys.stderr)  # fmt: skip
                    continue
                print(line, flush=True)
                n += 1
                if args.count and n >= args.count:
                    break
        except KeyboardInterrupt:
            pass
    if refusals.count:
        print(f"tracker subscribe: {refusals.count} invalid messages skipped", file=sys.stderr)
    if args.count and n < args.count:
        print(
            f"tracker subscribe: {n} of {args.count} messages before the timeout", file=sys.stderr
        )
        return 1
    return 0


def _subscribed_line(key: str, payload: bytes | None) -> tuple[str | None, str | None]:
    """``(JSON line, None)`` for a valid message, ``(None, why)`` for any other: over the
    size limit (``None``), not strict JSON, or a pose/status message that does not
    validate (:func:`tracker.schema.validate_on_key`)."""
    if payload is None:
        return None, f"a payload over {MAX_MESSAGE_BYTES} bytes"
    try:
        msg = decode(payload)
    except ValueError as e:
        return None, f"not JSON ({e})"
    problems = validate_on_key(key, msg)
    if problems:
        return None, problems[0]
    try:
        return json.dumps(msg, allow_nan=False), None
    except (ValueError, RecursionError) as e:  # decode refuses NaN already: belt and braces
        return None, f"not printable as JSON ({e.__class__.__name__})"


def _record(args: argparse.Namespace) -> int:
    from tracker.app.record import record

    print(record(args.config, args.out, args.frames, args.seconds))
    return 0


def _replay(args: argparse.Namespace) -> int:
    from tracker.app.evaluate import replay_recording

    summary = replay_recording(
        args.recording, args.config, args.out, args.prior, args.overlay,
        report=args.report, force=args.force,
    )  # fmt: skip
    print(summary)
    return 0


def _mark(args: argparse.Namespace) -> int:
    from tracker.app.mark import write_mark

    print(write_mark(args.out, args.config, with_pdf=args.pdf))
    return 0


def _cameras(args: argparse.Namespace) -> int:
    from tracker.app import cameras

    return cameras.main(as_json=args.json, open_devices=not args.no_open)


def _sim_robot(args: argparse.Namespace) -> int:
    from tracker.app import sim_robot

    return sim_robot.main(args.host, args.version, args.rate, error=(args.error_mm, args.error_deg))


def _servo_parser(sub) -> None:
    from tracker.app import servo_teach

    sp = sub.add_parser("servo", help="the daemon + corrections streamed to the arm")
    sp.add_argument("--config", help="TOML config with [robot] and [servo]")
    sp.add_argument(
        "--target", nargs="+", metavar="X Y Z RX RY RZ",
        help="the tool's target in the base frame: m, then a rotation vector in rad",
    )  # fmt: skip
    sp.add_argument("--target-file", help="a target as `tracker servo teach` writes it")
    sp.add_argument("--seconds", type=float, default=None, help="stop after S s")
    sp.add_argument("--trajectory", help="write the run's samples (JSON lines) at the end")
    sp.add_argument("--plot", help="write the PNG of error and commanded speed vs time")
    ssub = sp.add_subparsers(dest="servo_command")
    teach = ssub.add_parser("teach", help="store the tool pose the daemon measures as a target")
    servo_teach.add_arguments(teach)
    remote = (("arm", "re-arm a running servo after a stop"),
              ("stop", "stop a running servo: it stays stopped until armed"))  # fmt: skip
    for name, what in remote:
        p = ssub.add_parser(name, help=what)
        p.add_argument("--connect", action="append", default=None, help="Zenoh endpoint")
        p.add_argument("--camera", required=True, help="the servo's camera name")
        p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix")
        p.add_argument("--timeout", type=float, default=2.0, help="s to wait for its answer")
    sp.set_defaults(func=_servo, servo_command=None)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tracker", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks that print a table")
    bench.add_argument(
        "what",
        choices=[
            "p3p",
            "detect",
            "robust",
            "pipeline",
            "soak",
            "extrinsics",
            "servo",
            "pose",
            "record",
            "serial",
            "stereo",
        ],
        help="what to benchmark (detect includes robust: rate and error per degradation)",
    )
    bench.add_argument(
        "--fps", type=float, help="pipeline, soak: replay rate (200); record: frame rate (60)"
    )
    bench.add_argument(
        "--seconds", type=float, help="pipeline, soak: duration (3); record: per row (5)"
    )
    bench.add_argument("--interval", type=float, default=30.0, help="soak: s between samples")
    bench.add_argument("--n", type=int, help="problems (p3p: 20000) or frames (detect: 200)")
    bench.add_argument("--repeats", type=int, default=5, help="batched runs, best kept")
    bench.add_argument(
        "--frames", type=int, help="pose: frames per recording (300); stereo: frames (120)"
    )
    bench.add_argument("--seed", type=int, default=0, help="pose: the recordings' seed")
    bench.set_defaults(func=_bench)

    render = sub.add_parser("render", help="render a synthetic recording with ground truth")
    render.add_argument("--out", required=True, help="recording directory to create")
    render.add_argument("--preset", default="demo", help="demo (default), test, 720p")
    render.add_argument("--frames", type=int)
    render.add_argument("--fps", type=float)
    render.add_argument("--width", type=int)
    render.add_argument("--height", type=int)
    render.add_argument("--trajectory", help="smooth, approach, fronto, cylinder")
    render.add_argument("--seed", type=int)
    render.add_argument("--noise", type=float, help="Gaussian noise σ (grey levels)")
    render.add_argument("--defocus", type=float, help="defocus blur σ (px)")
    render.add_argument("--motion-blur", type=float, help="exposure / frame interval, 0–1")
    render.add_argument("--background", help="clutter (default) or photo (photo-like texture)")
    render.add_argument("--jpeg", type=int, help="JPEG round trip at this quality (as MJPG)")
    render.add_argument("--no-clutter", action="store_true")
    render.add_argument("--no-base", action="store_true", help="leave out the base mark")
    render.add_argument(
        "--stereo", action="store_true",
        help="two cameras 0.2 m apart meeting 0.5 m ahead: OUT/cam0, OUT/cam1, OUT/stereo.toml",
    )  # fmt: skip
    render.add_argument("--no-distortion", action="store_true")
    render.add_argument("--max-tilt-deg", type=float, help="smooth: largest tilt (default 50)")
    render.add_argument(
        "--prior-sigma-mm", type=float, metavar="S",
        help="the robot's reports: the truth with Gaussian error of σ S mm per axis at the "
        "mark and no bias, so the prior's σ is known (NEES can be checked); with neither "
        "this nor --prior-sigma-deg, the demo rig's 0.5 mm / 0.1° bias, 0.1 mm / 0.02° jitter",
    )  # fmt: skip
    render.add_argument(
        "--prior-sigma-deg", type=float, metavar="A",
        help="the same for rotation: σ A degrees per axis at the mark",
    )  # fmt: skip
    render.add_argument("--force", action="store_true", help="replace an existing recording")
    render.set_defaults(func=_render)

    inspect = sub.add_parser("inspect", help="validate a recording and summarise it")
    inspect.add_argument("recording")
    inspect.add_argument("--check-images", action="store_true", help="decode every PNG")
    inspect.set_defaults(func=_inspect)

    from tracker.app import calibrate

    calibrate.add_parser(sub)

    run = sub.add_parser("run", help="the daemon: camera → pose → Zenoh")
    run.add_argument("--config", required=True, help="TOML config (see config/default.toml)")
    run.set_defaults(func=_run)

    subp = sub.add_parser("subscribe", help="print the poses a daemon publishes, as JSON lines")
    subp.add_argument(
        "--connect",
        action="append",
        default=None,
        help=f"Zenoh endpoint (repeatable; default {DEFAULT_ENDPOINT})",
    )
    subp.add_argument("--key", help="key expression (default <prefix>/*/pose)")
    subp.add_argument("--prefix", default=DEFAULT_PREFIX)
    subp.add_argument("--count", type=int, default=0, help="stop after N messages")
    subp.add_argument("--timeout", type=float, default=None, help="give up after S s of silence")
    subp.set_defaults(func=_subscribe)

    recp = sub.add_parser("record", help="write the configured camera's frames as a recording")
    recp.add_argument("--config", required=True, help="TOML config (its [camera] is used)")
    recp.add_argument("--out", required=True, help="recording directory to create")
    recp.add_argument("--frames", type=int, help="stop after N frames")
    recp.add_argument("--seconds", type=float, help="stop after S seconds")
    recp.set_defaults(func=_record)

    rep = sub.add_parser("replay", help="run the pipeline over a recording, as fast as possible")
    rep.add_argument("recording")
    rep.add_argument("--config", help="TOML config for marker/detector settings")
    rep.add_argument("--out", help="write one tracker.pose/1 object per frame (JSON lines)")
    rep.add_argument(
        "--overlay",
        metavar="OUT",
        help="write the frames with the detection drawn: a video (.mp4, .avi) or a PNG folder",
    )
    rep.add_argument(
        "--prior",
        choices=["robot", "choose", "first", "none"],
        default="robot",
        help="the recorded robot pose as the prior, fused (robot, the default), only to "
        "choose the branch (choose), only until a pose is chosen (first: then continuity), "
        "or not at all (none)",
    )
    rep.add_argument(
        "--report", metavar="DIR",
        help="write DIR/frames.csv (each frame's error vs truth, its σ, NEES) and "
        "DIR/report.png (error with ±2σ bands, NEES, status over time)",
    )  # fmt: skip
    rep.add_argument("--force", action="store_true", help="replace an existing --report DIR")
    rep.set_defaults(func=_replay)

    markp = sub.add_parser("mark", help="the mark to print at exact scale (SVG, and a PDF)")
    markp.add_argument("--out", required=True, help="the SVG file to write (mark.svg)")
    markp.add_argument("--pdf", action="store_true", help="also an A4 PDF beside it")
    markp.add_argument(
        "--config", help="TOML config whose [marker] to draw (default: the default mark)"
    )
    markp.set_defaults(func=_mark)

    camp = sub.add_parser("cameras", help="list the V4L2 and OAK cameras connected here")
    camp.add_argument("--json", action="store_true", help="as JSON instead of text")
    camp.add_argument(
        "--no-open", action="store_true", help="OAK: do not boot a device to list its sensors"
    )
    camp.set_defaults(func=_cameras)

    simr = sub.add_parser("sim-robot", help="a simulated UR controller that ur-rtde drives")
    simr.add_argument("--host", default="127.0.0.1", help="IPv4 address to bind (ports fixed)")
    simr.add_argument("--version", default="5.11.1", help="controller version, 3.x or 5.x")
    simr.add_argument("--rate", help="cycle rate in Hz (default 125 for 3.x, 500 for 5.x)")
    simr.add_argument("--error-mm", default="0", help="kinematic error of the reported TCP, mm")
    simr.add_argument("--error-deg", default="0", help="and its rotation error, degrees")
    simr.set_defaults(func=_sim_robot)

    fus = sub.add_parser("fuse", help="one pose of a rig from several daemons' cameras (Zenoh)")
    fus.add_argument("--config", required=True, help="the [fuse] TOML (docs/stereo.md)")
    fus.set_defaults(func=_fuse)

    dem = sub.add_parser("demo", help="the whole cell on loopback: simulator, camera, daemon")
    dem.add_argument("--config", default=None, help="default: config/sim-cell.toml")
    dem.add_argument("--host", default="127.0.0.1", help="the simulator's IPv4 address")
    dem.add_argument("--port", type=int, default=7447, help="the daemon's Zenoh port")
    dem.add_argument("--seconds", type=float, default=None, help="stop after S s")
    dem.add_argument(
        "--closed-loop", action="store_true",
        help="teach a target by vision, start 5 cm / 10° away, servo back to it, print the result",
    )  # fmt: skip
    dem.add_argument("--trajectory", help="closed loop: write its samples (JSON lines)")
    dem.add_argument("--plot", help="closed loop: write the PNG of error and speed vs time")
    dem.add_argument("--json", help="closed loop: write the result (JSON)")
    dem.set_defaults(func=_demo)

    _servo_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # One stream is one thread of small arrays: BLAS worker threads would only spin on
    # the cores the capture and processing threads need. Set before NumPy loads.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    args = build_parser().parse_args(argv)
    if getattr(args, "connect", "absent") is None:
        args.connect = [DEFAULT_ENDPOINT]
    try:
        return args.func(args)
    except InputError as e:
        print(f"tracker: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The `tracker` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tracker.errors import InputError


def _bench(args: argparse.Namespace) -> int:
    if args.what == "p3p":
        from tracker.app import bench_p3p

        print(bench_p3p.main(n=args.n or 20000, repeats=args.repeats))
    elif args.what == "detect":
        from tracker.app import bench_detect

        print(bench_detect.main(n=args.n or 200))
    return 0


def _render(args: argparse.Namespace) -> int:
    from tracker.app import scenes

    opt = scenes.options_from(
        args.preset, frames=args.frames, fps=args.fps, width=args.width, height=args.height,
        trajectory=args.trajectory, seed=args.seed, noise=args.noise, defocus=args.defocus,
        motion_blur=args.motion_blur,
        clutter=False if args.no_clutter else None, base=False if args.no_base else None,
        distortion=False if args.no_distortion else None,
    )  # fmt: skip
    stats = scenes.render_recording(args.out, opt, force=args.force)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tracker", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks that print a table")
    bench.add_argument("what", choices=["p3p", "detect"], help="what to benchmark")
    bench.add_argument("--n", type=int, help="problems (p3p: 20000) or frames (detect: 200)")
    bench.add_argument("--repeats", type=int, default=5, help="batched runs, best kept")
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
    render.add_argument("--no-clutter", action="store_true")
    render.add_argument("--no-base", action="store_true", help="leave out the base mark")
    render.add_argument("--no-distortion", action="store_true")
    render.add_argument("--force", action="store_true", help="replace an existing recording")
    render.set_defaults(func=_render)

    inspect = sub.add_parser("inspect", help="validate a recording and summarise it")
    inspect.add_argument("recording")
    inspect.add_argument("--check-images", action="store_true", help="decode every PNG")
    inspect.set_defaults(func=_inspect)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as e:
        print(f"tracker: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

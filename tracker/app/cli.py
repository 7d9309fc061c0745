"""The `tracker` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from tracker.errors import InputError


def _bench(args: argparse.Namespace) -> int:
    if args.what == "p3p":
        from tracker.app import bench_p3p

        print(bench_p3p.main(n=args.n, repeats=args.repeats))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tracker", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks that print a table")
    bench.add_argument("what", choices=["p3p"], help="what to benchmark")
    bench.add_argument("--n", type=int, default=20000, help="problems per set (default 20000)")
    bench.add_argument("--repeats", type=int, default=5, help="batched runs, best kept")
    bench.set_defaults(func=_bench)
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

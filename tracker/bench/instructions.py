"""The workloads that ``scripts/instructions`` counts under callgrind.

``python -m tracker.bench.instructions WHAT N run|skip`` sets up the workload and, with
``run``, executes it N times; the script subtracts a ``skip`` run (set-up only) from a
``run`` run, so the difference is the hot path alone. The numba kernels run when they
can (:mod:`tracker.jit`; ``TRACKER_JIT=0``: the NumPy path).

- ``detect``: N tracked frames of the triangle detector (640×480, noise σ = 2);
- ``pipeline``: N tracked frames through the whole pipeline (detect, P3P, the branch
  chosen against the robot prior, the MAP and its covariance, quality) — minus
  ``detect``, what pose estimation costs;
- ``p3p`` / ``p3p-mark``: N batches of 20 000 ``p3p.solve_batch`` problems (the Lambda
  Twist protocol / the tool triangle, given once);
- ``p3p-frame``: N ``p3p.solve_floats`` calls, one tool-triangle problem each, on nested
  lists as the pipeline passes them (the per-frame P3P).

Kernels are compiled or loaded in the set-up (both runs), so the difference is the hot
path alone; ``TRACKER_JIT=0`` in the environment counts the NumPy path instead.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np

WORKLOADS = ("detect", "pipeline", "pipeline-general", "p3p", "p3p-mark", "p3p-frame")
P3P_BATCH = 20000


def prepare(what: str, n: int) -> Callable[[], None]:
    """Set up ``what`` for ``n`` repetitions; returns the function that runs them."""
    from tracker import jit

    jit.warm_up()  # the kernels compiled or loaded in the set-up, not in the counted part
    if what in ("detect", "pipeline", "pipeline-general"):
        from tracker.detect import TriangleDetector
        from tracker.pipeline import Pipeline
        from tracker.sim import render as rd
        from tracker.sim import trajectory as tj
        from tracker.sim.scenes import demo_camera, demo_rig

        cam = demo_camera(640, 480)
        T = tj.smooth_random(
            n + 1, 60.0, seed=5, depth=(0.4, 0.6), lateral=0.12, max_tilt=np.radians(50)
        )
        effects = [rd.Effects(noise_sigma=2, seed=i) for i in range(n + 1)]
        images = [
            rd.render(rd.Scene(cam, T_cam_tool=t, effects=fx))
            for t, fx in zip(T, effects, strict=True)
        ]
        if what != "detect":
            rig = demo_rig()
            pl = Pipeline(cam, rd.TOOL_TRIANGLE, T_base_cam=rig.T_base_cam,
                          T_tcp_tool=rig.T_tcp_tool)  # fmt: skip
            # "pipeline-general": without the common-frame kernel (tracker.pose_jit)
            pl.common_kernel = what == "pipeline"
            reports = rig.report(T)
            pl.process(images[0], 0, 0, reports[0])  # acquisition: what follows is tracked

            def run_pipeline() -> None:
                for i in range(1, n + 1):
                    pl.process(images[i], i * 16_666_667, i, reports[i])

            return run_pipeline
        det = TriangleDetector(camera=cam)
        det.detect(images[0])  # acquisition: what follows is tracked

        def run_detect() -> None:
            for image in images[1:]:
                det.detect(image)

        return run_detect
    if what in ("p3p", "p3p-mark"):
        from tracker import p3p
        from tracker.sim.problems import lambda_protocol, triangle_set

        S = lambda_protocol(P3P_BATCH) if what == "p3p" else triangle_set(P3P_BATCH)

        def run_p3p() -> None:
            for _ in range(n):
                p3p.solve_batch(S.X_batch, S.m)

        return run_p3p
    if what == "p3p-frame":
        from tracker import p3p
        from tracker.sim.problems import triangle_set

        S = triangle_set(max(n, 1))
        X, ms = S.X[0].tolist(), S.m.tolist()

        def run_frames() -> None:
            for m in ms[:n]:
                p3p.solve_floats(X, m)

        return run_frames
    raise ValueError(f"unknown workload {what!r} (one of {', '.join(WORKLOADS)})")


def main(argv: list[str]) -> int:
    what, n, mode = argv[0], int(argv[1]), argv[2]
    run = prepare(what, n)
    if mode == "run":
        run()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

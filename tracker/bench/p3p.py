"""`tracker bench p3p`: this project's P3P solvers against OpenCV's, on the same problems.

Two problem sets, fixed seed:
  (a) the Lambda Twist protocol (Persson & Nordberg 2018): uniform random rotation, unit
      translation, image points uniform in [-1, 1]², depths uniform in [0.1, 100];
  (b) the tool triangle (5 cm base × 4 cm height) at 0.4–0.8 m, tilt 0–60°, anywhere in a
      640×480 image at f = 800 px.
Noiseless, so the ground truth is an exact solution; "missed" means no returned solution
within 1e-6 (Σ|R − R_gt| + Σ|t − t_gt|, the protocol's error).

The default solver runs twice, compiled (numba) and on the NumPy path: per frame as the
pipeline calls it (``p3p.solve_floats`` on nested lists) and as a batch. Per-call solvers
are timed in interleaved rounds (each round: a slice of the problems through every
solver, in rotating order), batches in alternating repeats: this VM's speed drifts 2–3×
within minutes, and only times taken side by side compare.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from tracker import jit, p3p
from tracker.sim.problems import Problems, lambda_protocol, triangle_set
from tracker.transforms import rotation_angle


@dataclass
class Row:
    solver: str
    us_median: float
    us_p99: float
    rate_batch: float | None
    rot_med: float
    rot_p99: float
    trans_med: float
    trans_p99: float
    missed_pct: float
    invalid: int
    mean_solutions: float


def _score(P: Problems, sols: list[list[tuple[np.ndarray, np.ndarray]]]) -> tuple:
    """Errors of the best solution and counts of misses and invalid solutions."""
    n = len(sols)
    rot = np.full(n, np.pi)
    trans = np.full(n, np.inf)
    missed = invalid = total = 0
    for i, s in enumerate(sols):
        best = np.inf
        for R, t in s:
            total += 1
            R = np.asarray(R, dtype=np.float64)
            t = np.asarray(t, dtype=np.float64).ravel()
            Pc = P.X[i] @ R.T + t if np.all(np.isfinite(R)) and np.all(np.isfinite(t)) else None
            bad = Pc is None or np.any(Pc[:, 2] <= 0)
            if not bad:
                ortho = np.abs(R.T @ R - np.eye(3)).max() <= 1e-6 and np.linalg.det(R) > 0
                rep = np.abs(Pc[:, :2] / Pc[:, 2:3] - P.m[i]).max()
                bad = not ortho or rep > 1e-5
            if bad:
                invalid += 1
                continue
            err = np.abs(R - P.R[i]).sum() + np.abs(t - P.t[i]).sum()
            if err < best:
                best = err
                rot[i] = rotation_angle(P.R[i].T @ R)
                trans[i] = np.linalg.norm(t - P.t[i])
        missed += best > 1e-6
    return rot, trans, 100.0 * missed / n, invalid, total / n


def _cv2_solver(flag: int) -> tuple[Callable, Callable]:
    """The timed call (cv2.solveP3P alone) and the conversion of its output to (R, t)."""
    K = np.eye(3)

    def run(X: np.ndarray, m: np.ndarray):
        try:
            return cv2.solveP3P(X, m, K, None, flags=flag)
        except cv2.error:
            return 0, (), ()

    def convert(out) -> list:
        _, rvecs, tvecs = out
        return [(cv2.Rodrigues(r)[0], tv.ravel()) for r, tv in zip(rvecs, tvecs, strict=True)]

    return run, convert


def _ours(method: str) -> tuple[Callable, Callable]:
    def run(X: np.ndarray, m: np.ndarray) -> list:
        return p3p.solve(X, m, method=method)

    return run, lambda out: out


def _per_frame() -> tuple[Callable, Callable]:
    """The pipeline's call: nested lists in, plain sequences out."""
    return p3p.solve_floats, lambda out: out


def _no_stage(name: str) -> None:
    pass


#: Interleaved rounds of the per-call solvers in each problem set.
CALL_ROUNDS = 10


def _solvers() -> dict[str, tuple[Callable, Callable, bool, bool]]:
    """Per-call solvers: name → (run, convert, on lists, on the NumPy path)."""
    out = {}
    if jit.enabled():
        out["ours lambda per frame (numba)"] = (*_per_frame(), True, False)
    out["ours lambda per frame (Python)"] = (*_per_frame(), True, True)
    out["ours fischler-bolles (scalar)"] = (*_ours("fischler-bolles"), False, True)
    out["cv2 SOLVEPNP_P3P"] = (*_cv2_solver(cv2.SOLVEPNP_P3P), False, False)
    out["cv2 SOLVEPNP_AP3P"] = (*_cv2_solver(cv2.SOLVEPNP_AP3P), False, False)
    return out


def _batches() -> dict[str, tuple[str, bool]]:
    """Batch solvers: name → (method, on the NumPy path)."""
    out = {}
    if jit.enabled():
        out["ours lambda batch (numba)"] = ("lambda", False)
    out["ours lambda batch (NumPy)"] = ("lambda", True)
    out["ours fischler-bolles (batch)"] = ("fischler-bolles", True)
    return out


def _path(numpy: bool):
    return jit.numpy_path() if numpy else contextlib.nullcontext()


def run_set(P: Problems, repeats: int = 5, stage: Callable[[str], None] = _no_stage) -> list[Row]:
    """The table's rows for one problem set; ``stage(name)`` is told as each part starts."""
    n = len(P.m)
    rows = []
    solvers = _solvers()
    arrays = [np.ascontiguousarray(x) for x in P.X], [np.ascontiguousarray(x) for x in P.m]
    lists = [x.tolist() for x in P.X], [x.tolist() for x in P.m]
    times = {name: np.empty(n) for name in solvers}
    outs: dict[str, list] = {name: [None] * n for name in solvers}
    stage(f"{P.name}: per-call solvers, {CALL_ROUNDS} interleaved rounds")
    bounds = np.linspace(0, n, CALL_ROUNDS + 1).astype(int)
    names = list(solvers)
    for r in range(CALL_ROUNDS):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            fn, _, on_lists, numpy = solvers[name]
            X, m = lists if on_lists else arrays
            t_name, o_name = times[name], outs[name]
            with _path(numpy):
                for i in range(bounds[r], bounds[r + 1]):
                    t0 = time.perf_counter_ns()
                    o_name[i] = fn(X[i], m[i])
                    t_name[i] = time.perf_counter_ns() - t0
    for name, (_, convert, _, _) in solvers.items():
        us = (float(np.median(times[name]) / 1e3), float(np.percentile(times[name], 99) / 1e3))
        rows.append(_row(name, us, None, _score(P, [convert(o) for o in outs[name]])))
    stage(f"{P.name}: batch solvers, {repeats} alternating repeats")
    batches = _batches()
    best = dict.fromkeys(batches, np.inf)
    for _ in range(repeats):
        for name, (method, numpy) in batches.items():
            with _path(numpy):
                t0 = time.perf_counter()
                p3p.solve_batch(P.X_batch, P.m, method=method)
                best[name] = min(best[name], time.perf_counter() - t0)
    for name, (method, numpy) in batches.items():
        with _path(numpy):
            R, t, valid = p3p.solve_batch(P.X_batch, P.m, method=method)
        sols = [[(R[i, k], t[i, k]) for k in range(4) if valid[i, k]] for i in range(n)]
        rows.append(_row(name, (float("nan"),) * 2, n / best[name], _score(P, sols)))
    return rows


def _row(name: str, us: tuple[float, float], rate: float | None, scored: tuple) -> Row:
    rot, trans, missed, invalid, mean_n = scored
    return Row(
        name, us[0], us[1], rate,
        float(np.median(rot)), float(np.percentile(rot, 99)),
        float(np.median(trans)), float(np.percentile(trans, 99)),
        missed, invalid, mean_n,
    )  # fmt: skip


def format_table(title: str, rows: list[Row]) -> str:
    head = (
        f"{'solver':32s} {'µs med':>7s} {'µs p99':>7s} {'batch/s':>10s} "
        f"{'rot med':>9s} {'rot p99':>9s} {'t med':>9s} {'t p99':>9s} "
        f"{'missed%':>8s} {'invalid':>8s} {'mean n':>7s}"
    )
    lines = [title, head, "-" * len(head)]
    for r in rows:
        rate = f"{r.rate_batch:10.0f}" if r.rate_batch else f"{'':>10s}"
        us = (
            f"{r.us_median:7.1f} {r.us_p99:7.1f}"
            if np.isfinite(r.us_median)
            else f"{'':>7s} {'':>7s}"
        )
        lines.append(
            f"{r.solver:32s} {us} {rate} {r.rot_med:9.1e} {r.rot_p99:9.1e} "
            f"{r.trans_med:9.1e} {r.trans_p99:9.1e} {r.missed_pct:8.3f} {r.invalid:8d} "
            f"{r.mean_solutions:7.3f}"
        )
    return "\n".join(lines)


#: Progress stages a problem set: making it, the per-call solvers, the batches, the
#: interleaved rounds against cv2.
STAGES_PER_SET = 4


def main(n: int = 20000, repeats: int = 5) -> str:
    from tracker.app.progress import Progress

    cv2.setNumThreads(1)
    out = []
    summary = []
    with Progress("bench p3p", 2 * STAGES_PER_SET, "stages") as progress:
        for make in (lambda_protocol, triangle_set):
            progress.stage(f"making {n} problems ({make.__name__}), loading the kernels")
            P = make(n)
            jit.warm_up()  # compiled or loaded before anything is timed (once: cached)
            rows = run_set(P, repeats, progress.stage)
            out.append(
                format_table(
                    f"P3P, {P.name}, N = {n} (rot rad, t m; batch/s = best of {repeats}"
                    + (", one triangle given once to the batch" if P.one_triangle else "")
                    + ")",
                    rows,
                )
            )
            progress.stage(f"{P.name}: {ROUNDS} interleaved rounds against cv2")
            summary.append((P.name, interleaved_rounds(P)))
    lines = [
        f"interleaved rounds (median of {ROUNDS}, range in brackets): the default solver per "
        "frame (p3p.solve_floats, µs per call), and its batch rate ÷ cv2 SOLVEPNP_P3P's "
        "per-call rate"
        + ("" if jit.enabled() else f" — numba off ({jit.why_not()}): NumPy path only")
    ]
    for name, res in summary:
        for key, label, unit in (
            ("frame numba", "per frame, numba", " µs"),
            ("frame Python", "per frame, Python", " µs"),
            ("batch numba", "batch numba ÷ cv2", "×"),
            ("batch NumPy", "batch NumPy ÷ cv2", "×"),
        ):
            if key in res:
                med, lo, hi = res[key]
                lines.append(f"  {name:28s} {label:20s} {med:7.2f}{unit} ({lo:.2f}–{hi:.2f})")
    out.append("\n".join(lines))
    return "\n\n".join(out)


ROUNDS = 9


def interleaved_rounds(
    P: Problems, rounds: int = ROUNDS, calls: int = 2000
) -> dict[str, tuple[float, float, float]]:
    """Each round, back to back: cv2's median per-call time over ``calls`` problems, the
    default solver per frame on the same problems (numba and the NumPy path), and one
    batch over all of P per path.

    Returns {"frame numba" | "frame Python": µs per call, "batch numba" | "batch NumPy":
    batch rate ÷ cv2 per-call rate} as (median, min, max) over rounds; the numba entries
    only when the kernels run.
    """
    run = _cv2_solver(cv2.SOLVEPNP_P3P)[0]
    calls = min(calls, len(P.m))
    X, m = [x.tolist() for x in P.X[:calls]], P.m[:calls].tolist()  # as the pipeline passes
    paths = (("numba", False), ("Python", True)) if jit.enabled() else (("Python", True),)
    res: dict[str, list[float]] = {}

    def per_call(fn: Callable, args: Callable[[int], tuple]) -> float:
        times = np.empty(calls)
        for i in range(calls):
            a = args(i)
            t0 = time.perf_counter_ns()
            fn(*a)
            times[i] = time.perf_counter_ns() - t0
        return float(np.median(times)) / 1e3

    for _ in range(rounds):
        cv_us = per_call(run, lambda i: (P.X[i], P.m[i]))
        for label, numpy in paths:
            with _path(numpy):
                us = per_call(p3p.solve_floats, lambda i: (X[i], m[i]))
                res.setdefault(f"frame {label}", []).append(us)
                t0 = time.perf_counter()
                p3p.solve_batch(P.X_batch, P.m)
                rate = len(P.m) / (time.perf_counter() - t0)
            res.setdefault(f"batch {'numba' if not numpy else 'NumPy'}", []).append(
                rate * cv_us / 1e6
            )
    return {k: (float(np.median(v)), min(v), max(v)) for k, v in res.items()}

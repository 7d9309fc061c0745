"""`tracker bench p3p`: this project's P3P solvers against OpenCV's, on the same problems.

Two problem sets, fixed seed:
  (a) the Lambda Twist protocol (Persson & Nordberg 2018): uniform random rotation, unit
      translation, image points uniform in [-1, 1]², depths uniform in [0.1, 100];
  (b) the tool triangle (5 cm base × 4 cm height) at 0.4–0.8 m, tilt 0–60°, anywhere in a
      640×480 image at f = 800 px.
Noiseless, so the ground truth is an exact solution; "missed" means no returned solution
within 1e-6 (Σ|R − R_gt| + Σ|t − t_gt|, the protocol's error).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from tracker import p3p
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


def _no_stage(name: str) -> None:
    pass


def run_set(P: Problems, repeats: int = 5, stage: Callable[[str], None] = _no_stage) -> list[Row]:
    """The table's rows for one problem set; ``stage(name)`` is told as each solver starts."""
    n = len(P.m)
    rows = []
    scalar = {
        "ours lambda (scalar)": _ours("lambda"),
        "ours fischler-bolles (scalar)": _ours("fischler-bolles"),
        "cv2 SOLVEPNP_P3P": _cv2_solver(cv2.SOLVEPNP_P3P),
        "cv2 SOLVEPNP_AP3P": _cv2_solver(cv2.SOLVEPNP_AP3P),
    }
    X = [np.ascontiguousarray(x) for x in P.X]
    m = [np.ascontiguousarray(x) for x in P.m]
    for name, (fn, convert) in scalar.items():
        stage(f"{P.name}: {name}")
        times = np.empty(n)
        outs = []
        for i in range(n):
            t0 = time.perf_counter_ns()
            out = fn(X[i], m[i])
            times[i] = time.perf_counter_ns() - t0
            outs.append(out)
        us = (float(np.median(times) / 1e3), float(np.percentile(times, 99) / 1e3))
        rows.append(_row(name, us, None, _score(P, [convert(o) for o in outs])))
    for method in ("lambda", "fischler-bolles"):
        stage(f"{P.name}: ours {method} (batch)")
        R, t, valid = p3p.solve_batch(P.X_batch, P.m, method=method)
        sols = [[(R[i, k], t[i, k]) for k in range(4) if valid[i, k]] for i in range(n)]
        rate = _batch_rate(P, method, repeats)
        rows.append(_row(f"ours {method} (batch)", (float("nan"),) * 2, rate, _score(P, sols)))
    return rows


def _row(name: str, us: tuple[float, float], rate: float | None, scored: tuple) -> Row:
    rot, trans, missed, invalid, mean_n = scored
    return Row(
        name, us[0], us[1], rate,
        float(np.median(rot)), float(np.percentile(rot, 99)),
        float(np.median(trans)), float(np.percentile(trans, 99)),
        missed, invalid, mean_n,
    )  # fmt: skip


def _batch_rate(P: Problems, method: str, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        p3p.solve_batch(P.X_batch, P.m, method=method)
        best = min(best, time.perf_counter() - t0)
    return len(P.m) / best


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


#: Progress stages a problem set: making it, six solvers, the interleaved rounds.
STAGES_PER_SET = 8


def main(n: int = 20000, repeats: int = 5) -> str:
    from tracker.app.progress import Progress

    cv2.setNumThreads(1)
    out = []
    cv2_rate = None
    ratios = []
    with Progress("bench p3p", 2 * STAGES_PER_SET, "stages") as progress:
        for make in (lambda_protocol, triangle_set):
            progress.stage(f"making {n} problems ({make.__name__})")
            P = make(n)
            rows = run_set(P, repeats, progress.stage)
            out.append(
                format_table(
                    f"P3P, {P.name}, N = {n} (rot rad, t m; batch/s = best of {repeats}"
                    + (", one triangle given once to the batch" if P.one_triangle else "")
                    + ")",
                    rows,
                )
            )
            cv2_rate = 1e6 / next(r.us_median for r in rows if r.solver == "cv2 SOLVEPNP_P3P")
            ours = next(r.rate_batch for r in rows if r.solver == "ours lambda (batch)")
            progress.stage(f"{P.name}: interleaved rounds")
            ratios.append((ours / cv2_rate, *interleaved_ratio(P)))
    out.append(
        "batched default solver vs cv2 SOLVEPNP_P3P per-call rate (this machine's speed drifts "
        "2–3× within minutes, so the interleaved figure — alternating rounds of each, "
        f"median of {ROUNDS} — is the one to read):\n"
        + "\n".join(
            f"  {name}: from the tables {a:.1f}×; interleaved {b:.1f}× (rounds {lo:.1f}–{hi:.1f}×)"
            for name, (a, b, lo, hi) in zip(("protocol", "triangle"), ratios, strict=True)
        )
    )
    return "\n\n".join(out)


ROUNDS = 9


def interleaved_ratio(P: Problems, rounds: int = ROUNDS, calls: int = 2000):
    """Batch rate ÷ cv2 per-call rate, each round timing both back to back.

    Returns (median, min, max) over rounds: cv2's median per-call time over ``calls``
    problems, then one batch over all of P.
    """
    run = _cv2_solver(cv2.SOLVEPNP_P3P)[0]
    out = []
    for _ in range(rounds):
        times = np.empty(calls)
        for i in range(calls):
            t0 = time.perf_counter_ns()
            run(P.X[i], P.m[i])
            times[i] = time.perf_counter_ns() - t0
        t0 = time.perf_counter()
        p3p.solve_batch(P.X_batch, P.m)
        rate = len(P.m) / (time.perf_counter() - t0)
        out.append(rate * float(np.median(times)) / 1e9)
    return float(np.median(out)), min(out), max(out)
